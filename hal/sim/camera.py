"""A simulated depth camera (:class:`hal.interfaces.DepthCamera`) rendered by SAPIEN, with ground-truth task heat maps.

Intrinsics are a real camera's (default: a RealSense D435's colour stream at 640x480, depth aligned to it), set on the
SAPIEN camera with ``set_perspective_parameters`` so that rendered pixels follow ``K`` exactly. The camera sits like a robot's
head camera (``mount="head"``: at ``eye_m`` looking at ``target_m``) or rides on the wrist (``mount="wrist"``: rigidly on the
palm at ``wrist_offset_m``, looking along the approach axis). Depth is float32 metres along the optical axis; pixels with
no surface, nearer than ``min_depth_m`` or beyond ``max_depth_m`` are invalid (``valid`` False, depth 0).

Noise model ``"d435"`` (documented stand-in for an active-stereo camera; ``"none"`` gives the exact render):

- axial noise with sigma ``z^2 * 0.08 px / (fx * 0.05 m)`` (stereo disparity error of 0.08 px subpixel accuracy over the
  D435's 50 mm baseline);
- depth quantised to 1 mm (the D435's default depth unit);
- stereo shadows: pixels next to a depth step of more than 2 cm drop out with probability 0.5;
- random holes in 0.2 % of the pixels.

The noise is seeded by (``noise_seed``, the world's seed, the frame's number since the reset): a seed gives the same frames.

Ground truth that a real camera does not have (the stand-in for the paper's visual semantics predictor):
:meth:`SimDepthCamera.task_map` renders, for the last captured frame, per pixel whether that surface is compatible with a
task (1.0) or not (0.0, also the table and background), from the labels of the object part each pixel shows;
:meth:`object_mask` and :meth:`part_mask` give the object index and part index per pixel.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError, DeviceInitError, NotConnectedError
from hal.geometry import Pose, invert, look_at, make_pose
from hal.interfaces import DepthCamera
from hal.sim.config import SimCameraConfig
from hal.sim.device import SimDeviceLifecycle
from hal.sim.world import SimWorld, matrix_to_pose, pose_to_matrix
from hal.tasks import TASKS
from hal.types import CameraIntrinsics, DepthFrame

log = logging.getLogger(__name__)

# SAPIEN's camera entity frame is x forward, y left, z up; the OpenCV camera frame is x right, y down, z forward.
R_CV_SAPIEN = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
T_CV_SAPIEN = make_pose(R_CV_SAPIEN)
# wrist camera: optical axis along the palm's approach axis (+y), image x along the palm's x
R_WRIST_CV = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

D435_BASELINE_M = 0.05
D435_SUBPIXEL_PX = 0.08
DEPTH_UNIT_M = 0.001
EDGE_STEP_M = 0.02
EDGE_DROP_P = 0.5
HOLE_P = 0.002


class SimDepthCamera(SimDeviceLifecycle, DepthCamera):
    """A depth (+ colour) camera in a :class:`~hal.sim.world.SimWorld` (``SimDepthCamera(config, world=world)``)."""

    config_class = SimCameraConfig

    def __init__(self, config: SimCameraConfig | None = None, *, world: SimWorld) -> None:
        self.config = config if config is not None else SimCameraConfig()
        self.world = world
        c = self.config
        K = np.array([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]])
        self._intrinsics = CameraIntrinsics(width=c.width, height=c.height, K=K)
        self._camera: Any = None
        self._connected = False
        self._seq = 0
        self._since_reset = 0
        self._shape_object = np.zeros(0, dtype=np.int32)
        self._shape_part = np.zeros(0, dtype=np.int32)
        self._entity_object = np.zeros(0, dtype=np.int32)
        self._last: dict[str, Any] | None = None
        self._T_wrist_camera = make_pose(R_WRIST_CV, c.wrist_offset_m)

    def __str__(self) -> str:
        return f"SimDepthCamera({self.config.name}, {self.config.mount})"

    # --- lifecycle -------------------------------------------------------------------------------------------------------

    def _check_can_connect(self) -> None:
        if not self.world.config.render:
            raise DeviceInitError("the world was built without rendering (SimWorldConfig.render=False)", device=str(self),
                                  hint="use a world with render=True for cameras")

    def _on_connect(self) -> None:
        self._on_reset()

    def _on_disconnect(self) -> None:
        self._camera = None

    def _on_reset(self) -> None:
        c = self.config
        scene = self.world.scene
        hand = self.world.hand
        assert scene is not None and hand is not None
        sapien = self.world.sapien
        fovy = 2.0 * float(np.arctan(c.height / 2.0 / c.fy))
        try:
            if c.mount == "head":
                cam = scene.add_camera(c.name, c.width, c.height, fovy, c.near_m, c.far_m)
                cam.entity.set_pose(matrix_to_pose(sapien, self._head_pose() @ T_CV_SAPIEN))
            else:
                cam = scene.add_mounted_camera(c.name, hand.palm.entity, matrix_to_pose(sapien, self._T_wrist_camera @ T_CV_SAPIEN),
                                               c.width, c.height, fovy, c.near_m, c.far_m)
            cam.set_perspective_parameters(c.near_m, c.far_m, c.fx, c.fy, c.cx, c.cy, 0.0)
        except RuntimeError as exc:
            raise DeviceInitError(f"SAPIEN could not create the camera: {exc}", device=str(self),
                                  hint="check Vulkan (vtgrasp doctor): lavapipe >= 24.3 on machines without a GPU") from exc
        self._camera = cam
        # lookup tables: render shape id -> (object, part); entity id -> object
        n_shape = 1 + max([0, *(sid for o in self.world.objects for sid in o.render_part)])
        self._shape_object = np.full(n_shape + 1, -1, dtype=np.int32)
        self._shape_part = np.full(n_shape + 1, -1, dtype=np.int32)
        for o in self.world.objects:
            for sid, part in o.render_part.items():
                self._shape_object[sid] = o.index
                self._shape_part[sid] = part
        self._since_reset = 0
        self._labels = {t: [np.array([p.labels[t] for p in o.spec.parts], dtype=np.float32) for o in self.world.objects] for t in TASKS}
        self._last = None

    def _head_pose(self) -> Pose:
        return look_at(self.config.eye_m, self.config.target_m)

    # --- DepthCamera interface -------------------------------------------------------------------------------------------

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    @property
    def T_world_camera(self) -> Pose:
        """Where the camera is believed to be: its true pose, off by the regime's hand-eye error (hal.sim.regime)."""
        if self.config.mount == "head":
            return self._reported(self._head_pose())
        hand = self.world.hand
        if hand is None:
            raise NotConnectedError("no scene", device=str(self))
        return self._reported(hand.wrist_pose() @ self._T_wrist_camera)

    def _reported(self, T_world_camera_true: Pose) -> Pose:
        draw = self.world.regime_draw
        return T_world_camera_true if draw is None else T_world_camera_true @ draw.T_camera_reported

    def capture(self, *, timeout_s: float = 1.0) -> DepthFrame:
        """Render the scene as it is now (rendering takes no simulated time; ``timeout_s`` is not used)."""
        self._require_connected()
        c = self.config
        scene = self.world.scene
        cam = self._camera
        scene.update_render()
        cam.take_picture()
        pos = cam.get_picture("Position")  # OpenGL camera frame; [..., 3] > 0 beyond the far plane
        seg = cam.get_picture("Segmentation")
        rgb = None
        if c.rgb:
            col = cam.get_picture("Color")
            rgb = np.clip(col[..., :3] * 255.0 + 0.5, 0, 255).astype(np.uint8)
        depth_true = (-pos[..., 2]).astype(np.float32)
        hit = (pos[..., 3] < 1.0) & (depth_true > 0.0)
        self._seq += 1
        seed = 0 if self.world.seed is None else self.world.seed
        self._since_reset += 1
        rng = np.random.default_rng([c.noise_seed, seed & 0xFFFFFFFF, self._since_reset])
        depth = depth_true.copy()
        draw = self.world.regime_draw
        if draw is not None:  # the regime's depth scale and offset error (the range limits apply to what the sensor measures)
            depth = np.where(hit, depth_true * draw.depth_scale + draw.depth_offset_m, 0.0).astype(np.float32)
        valid = hit & (depth >= c.min_depth_m) & (depth <= c.max_depth_m)
        if c.noise == "d435":
            depth, valid = _d435_noise(depth, valid, c.fx, rng)
        depth = np.where(valid, depth, 0.0).astype(np.float32)
        T_wc = self._reported(pose_to_matrix(cam.get_global_pose()) @ invert(T_CV_SAPIEN))
        self._last = {
            "seq": self._seq, "shape": seg[..., 0].astype(np.int64), "entity": seg[..., 1].astype(np.int64),
            "depth_true": np.where(hit, depth_true, 0.0).astype(np.float32),
        }
        return DepthFrame(depth_m=depth, valid=valid.astype(bool), timestamp_s=self.world.time_s, seq=self._seq,
                          intrinsics=self._intrinsics, T_world_camera=T_wc, rgb=rgb)

    # --- ground truth ------------------------------------------------------------------------------------------------------

    def _require_picture(self) -> dict[str, Any]:
        self._require_connected()
        if self._last is None:
            raise ConfigError("task_map", "no frame captured since the last reset", hint="call capture() first")
        return self._last

    def object_mask(self) -> NDArray[np.int32]:
        """Object index per pixel of the last capture (-1: table, hand or background)."""
        last = self._require_picture()
        shape = np.clip(last["shape"], 0, len(self._shape_object) - 1)
        out = np.where(last["shape"] < len(self._shape_object), self._shape_object[shape], -1)
        return np.asarray(out, dtype=np.int32)

    def part_mask(self) -> NDArray[np.int32]:
        """Part index (within its object) per pixel of the last capture (-1 off the objects)."""
        last = self._require_picture()
        shape = np.clip(last["shape"], 0, len(self._shape_part) - 1)
        out = np.where(last["shape"] < len(self._shape_part), self._shape_part[shape], -1)
        return np.asarray(out, dtype=np.int32)

    def task_map(self, task: str) -> NDArray[np.float32]:
        """Ground-truth task heat map of the last capture: 1.0 where the visible surface is compatible with ``task``,
        0.0 on incompatible parts, the table, the hand and the background (float32, image size)."""
        if task not in TASKS:
            raise ConfigError("task", f"must be one of {list(TASKS)}, got {task!r}")
        obj = self.object_mask()
        part = self.part_mask()
        out = np.zeros(obj.shape, dtype=np.float32)
        for k, labels in enumerate(self._labels[task]):
            m = obj == k
            if np.any(m):
                out[m] = labels[part[m]]
        return out

    def true_depth(self) -> NDArray[np.float32]:
        """The last capture's depth without noise or range limits (0 where nothing was hit)."""
        return np.asarray(self._require_picture()["depth_true"])


def _d435_noise(depth: NDArray[np.float32], valid: NDArray[np.bool_], fx: float,
                rng: np.random.Generator) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    sigma = depth.astype(np.float64) ** 2 * D435_SUBPIXEL_PX / (fx * D435_BASELINE_M)
    noisy = depth + rng.normal(0.0, 1.0, depth.shape) * sigma
    noisy = np.round(noisy / DEPTH_UNIT_M) * DEPTH_UNIT_M
    d = np.where(valid, depth, np.inf)
    step = np.zeros(depth.shape, dtype=bool)
    for axis in (0, 1):
        with np.errstate(invalid="ignore"):
            diff = np.abs(np.diff(d, axis=axis))
        big = ~(diff <= EDGE_STEP_M)  # also True next to invalid pixels (inf - inf is NaN)
        if axis == 0:
            step[1:, :] |= big
            step[:-1, :] |= big
        else:
            step[:, 1:] |= big
            step[:, :-1] |= big
    drop = (step & (rng.uniform(size=depth.shape) < EDGE_DROP_P)) | (rng.uniform(size=depth.shape) < HOLE_P)
    out_valid = valid & ~drop & (noisy > 0)
    return noisy.astype(np.float32), out_valid


__all__ = ["SimDepthCamera"]
