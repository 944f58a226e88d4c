"""The visuotactile encoder: one config object, one code path, the network input of sim and robot alike.

Channels (C, H, W) float32, in this order:

0. ``depth``: the depth image in the chosen view, holes inpainted (GQ-CNN style) and normalised (``depth_normalization``).
1. tactile channels of the representation (:mod:`perception.representations`): none, 1 (constant, z, thickness, pressure) or
   3 (normal).
2. ``task`` (when ``task_channel``): the task heat map in [0, 1], resampled like the depth.

The inputs are what the robot and the simulator both have: the depth frame taken *before* the grasp (the gripper is not in
it), the taxel positions and unit normals in the OpenCV camera frame (from :mod:`perception.kinematics` and the hand-eye
pose), the per-taxel contact flags of the tactile frame (and, for the pressure representation, its ``delta_kpa``), and for
the crop view the wrist pose ``T_camera_wrist``.

The tactile map is built on the camera image (contacts projected with K and distortion, then the maximum and Gaussian
filters of :mod:`perception.tactile_map`, sized from metric tolerances at the contacts' median depth), then resampled by the
same view as the depth. :class:`EncoderConfig` is stored in every dataset and every exported model (``to_dict`` / ``to_json``,
with a ``version``), so training and runtime build the same channels.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hal.config import check_choice, check_int, check_positive, check_range, config_from_dict, config_to_dict
from hal.errors import ConfigError
from hal.types import DepthFrame
from perception.crop import View, crop_view, full_view, resample, resample_depth
from perception.errors import PerceptionInputError
from perception.inpaint import fill_holes
from perception.projection import check_depth_frame, check_points, project_points
from perception.representations import (
    NEEDS_CAMERA_DEPTH,
    NEEDS_PRESSURE,
    REPRESENTATIONS,
    contact_values,
    rotate_image_plane,
    sample_depth,
)
from perception.tactile_map import BlobKernel, TactileMap, kernel_for_depth, render_tactile_map

log = logging.getLogger(__name__)

ENCODER_CONFIG_VERSION = 1
VIEWS = ("full", "crop")
DEPTH_NORMALIZATIONS = ("none", "range", "median")

# Where the pinch contact sits in the wrist frame (metres), the crop centre: on the approach axis (+y) where the distal pads
# meet an object of mid-range width. From the URDF's pinch profile (perception.gripper_model): 0.144 to 0.158 m over all
# widths, 0.156 m at 6 cm; tests/perception/test_gripper_model.py checks this value against it.
DEFAULT_GRASP_CENTER_IN_WRIST_M = (0.0, 0.155, 0.0)


@dataclass(frozen=True, kw_only=True)
class EncoderConfig:
    """Everything that decides the network input. Frozen, validated, serialisable (``to_dict``/``from_dict``/JSON)."""

    version: int = ENCODER_CONFIG_VERSION  # schema version of this config; from_dict refuses versions it does not know
    representation: str = "constant"  # tactile representation: none | constant | z | thickness | normal | pressure
    view: str = "full"  # full: the whole frame resized; crop: grasp-centred, rotated to the closing axis, fixed metric size
    task_channel: bool = False  # append the task heat map as the last channel (task-aware success prediction)
    output_height_px: int = 120  # network input height (640x480 / 4 by default: integer factors take the fast exact path)
    output_width_px: int = 160  # network input width
    crop_size_m: float = 0.20  # crop view: metric width of the crop along the closing axis at the grasp centre's depth
    # crop view: the grasp centre (crop centre) in the wrist frame, metres; the crop's x axis is the wrist x (closing) axis
    grasp_center_in_wrist_m: tuple[float, float, float] = DEFAULT_GRASP_CENTER_IN_WRIST_M
    blur_tolerance_m: float = 0.01  # half-width of the maximum filter, metres at the contact depth (calibration error, slip)
    blur_sigma_m: float = 0.005  # sigma of the Gaussian after it, metres at the contact depth (0: no Gaussian)
    gaussian_truncate: float = 3.0  # Gaussian kernel half-width in sigmas
    constant_peak: float = 1.0  # value of a contact in the constant representation
    tactile_scale_per_m: float = 1.0  # z / thickness / normal channels: value per metre
    tactile_scale_per_kpa: float = 0.1  # pressure channel: value per kPa above baseline (1.0 = 10 kPa, a cell's headroom)
    depth_normalization: str = "range"  # none: metres | range: (z - min) / (max - min) clipped to [0, 1] | median: (z - median) / scale
    depth_min_m: float = 0.2  # range normalisation: depth mapped to 0
    depth_max_m: float = 1.5  # range normalisation: depth mapped to 1
    depth_scale_m: float = 0.1  # median normalisation: metres per unit
    inpaint: bool = True  # fill depth holes (invalid pixels) before normalising; off: holes stay 0 in the depth channel
    min_valid_fraction: float = 0.01  # refuse frames with fewer valid depth pixels than this (nothing sensible to inpaint from)

    def __post_init__(self) -> None:
        if self.version != ENCODER_CONFIG_VERSION:
            raise ConfigError(
                "version", f"encoder config version {self.version} is not supported (this code reads {ENCODER_CONFIG_VERSION})",
                hint="rebuild the dataset/model with this version of vtgrasp or use the vtgrasp version that wrote it",
            )
        check_choice("representation", self.representation, REPRESENTATIONS)
        check_choice("view", self.view, VIEWS)
        check_choice("depth_normalization", self.depth_normalization, DEPTH_NORMALIZATIONS)
        for name in ("output_height_px", "output_width_px"):
            v = getattr(self, name)
            check_int(name, v, low=4, high=4096)
        for name in ("task_channel", "inpaint"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(name, f"must be true or false, got {getattr(self, name)!r}")
        check_positive("crop_size_m", self.crop_size_m)
        check_positive("blur_tolerance_m", self.blur_tolerance_m, allow_zero=True)
        check_positive("blur_sigma_m", self.blur_sigma_m, allow_zero=True)
        check_range("gaussian_truncate", self.gaussian_truncate, 1.0, 8.0)
        check_positive("constant_peak", self.constant_peak)
        check_positive("tactile_scale_per_m", self.tactile_scale_per_m)
        check_positive("tactile_scale_per_kpa", self.tactile_scale_per_kpa)
        check_positive("depth_min_m", self.depth_min_m, allow_zero=True)
        check_positive("depth_max_m", self.depth_max_m)
        if self.depth_max_m <= self.depth_min_m:
            raise ConfigError("depth_max_m", f"must be greater than depth_min_m ({self.depth_min_m}), got {self.depth_max_m}")
        check_positive("depth_scale_m", self.depth_scale_m)
        check_range("min_valid_fraction", self.min_valid_fraction, 0.0, 1.0)
        c = tuple(float(x) for x in self.grasp_center_in_wrist_m)
        if len(c) != 3 or not all(math.isfinite(x) for x in c):
            raise ConfigError("grasp_center_in_wrist_m", f"must be 3 finite numbers, got {self.grasp_center_in_wrist_m!r}")
        object.__setattr__(self, "grasp_center_in_wrist_m", c)

    @property
    def output_size(self) -> tuple[int, int]:
        return (self.output_height_px, self.output_width_px)

    @property
    def channel_names(self) -> tuple[str, ...]:
        return ("depth", *REPRESENTATIONS[self.representation], *(("task",) if self.task_channel else ()))

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EncoderConfig:
        """Build from a plain dict (as written by ``to_dict``). A missing ``version`` is read as the current one."""
        return config_from_dict(cls, data, path="encoder")

    def to_json(self, *, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, indent=indent)

    @classmethod
    def from_json(cls, text: str) -> EncoderConfig:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError("encoder", f"not valid JSON: {exc}") from exc
        return cls.from_dict(data)

    def fingerprint(self) -> str:
        """Short hash of the canonical JSON: equal for configs that build the same channels."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]

    def replace(self, **changes: Any) -> EncoderConfig:
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class EncodeInfo:
    """What one encode dropped, filled and used (for logs, dataset statistics and the viz)."""

    n_taxels: int
    n_contacts: int  # taxels flagged in contact
    n_contacts_used: int  # contacts that made it into the tactile map
    n_behind_camera: int  # contacts dropped: behind the camera
    n_outside_image: int  # contacts dropped: outside the image
    n_without_depth: int  # contacts dropped (thickness, normal): no valid camera depth within the blur tolerance
    invalid_px: int  # invalid pixels in the input depth frame
    inpainted_px: int  # output pixels filled by inpainting (holes, and crop pixels outside the image)
    kernel: BlobKernel | None  # filter sizes in camera pixels (None without contacts or tactile channels)
    view: View


class VisuotactileEncoder:
    """Builds the (C, H, W) network input of :class:`EncoderConfig` from a depth frame and the taxels' poses and contacts."""

    def __init__(self, config: EncoderConfig | None = None) -> None:
        self.config = config if config is not None else EncoderConfig()
        if not isinstance(self.config, EncoderConfig):
            raise ConfigError("encoder", f"expected an EncoderConfig, got {type(self.config).__name__}")

    def __repr__(self) -> str:
        c = self.config
        return f"VisuotactileEncoder({c.representation}, {c.view}, {self.input_shape}, task={c.task_channel})"

    @property
    def channel_names(self) -> tuple[str, ...]:
        return self.config.channel_names

    @property
    def n_channels(self) -> int:
        return len(self.channel_names)

    @property
    def input_shape(self) -> tuple[int, int, int]:
        return (self.n_channels, self.config.output_height_px, self.config.output_width_px)

    # ---------------------------------------------------------------- public API

    def encode(
        self,
        depth: DepthFrame,
        taxel_positions_cam: ArrayLike,
        taxel_normals_cam: ArrayLike,
        contact: ArrayLike,
        *,
        task_map: NDArray[np.float32] | None = None,
        T_camera_wrist: NDArray[np.float64] | None = None,
        pressure_kpa: ArrayLike | None = None,
    ) -> NDArray[np.float32]:
        """The (C, H, W) float32 network input. See :meth:`encode_with_info` for the arguments."""
        return self.encode_with_info(
            depth, taxel_positions_cam, taxel_normals_cam, contact, task_map=task_map, T_camera_wrist=T_camera_wrist,
            pressure_kpa=pressure_kpa,
        )[0]

    def encode_batch(
        self,
        depths: Sequence[DepthFrame],
        taxel_positions_cam: ArrayLike,
        taxel_normals_cam: ArrayLike,
        contact: ArrayLike,
        *,
        task_maps: Sequence[NDArray[np.float32]] | None = None,
        T_camera_wrist: ArrayLike | None = None,
        pressure_kpa: ArrayLike | None = None,
    ) -> NDArray[np.float32]:
        """(B, C, H, W) for B frames; positions/normals (B, N, 3), contact (B, N), T_camera_wrist (B, 4, 4) or None,
        pressure_kpa (B, N) or None."""
        b = len(depths)
        P = np.asarray(taxel_positions_cam)
        Nn = np.asarray(taxel_normals_cam)
        c = np.asarray(contact)
        if P.shape[:1] != (b,) or Nn.shape[:1] != (b,) or c.shape[:1] != (b,):
            raise PerceptionInputError("batch", f"positions, normals and contact must have a leading size {b} (one per frame)")
        if task_maps is not None and len(task_maps) != b:
            raise PerceptionInputError("task_maps", f"must have {b} maps, got {len(task_maps)}")
        T = None if T_camera_wrist is None else np.asarray(T_camera_wrist, dtype=np.float64)
        if T is not None and T.shape != (b, 4, 4):
            raise PerceptionInputError("T_camera_wrist", f"must have shape ({b}, 4, 4), got {T.shape}")
        kpa = None if pressure_kpa is None else np.asarray(pressure_kpa, dtype=np.float64)
        if kpa is not None and kpa.shape[:1] != (b,):
            raise PerceptionInputError("pressure_kpa", f"must have a leading size {b} (one per frame), got {kpa.shape}")
        out = np.empty((b, *self.input_shape), dtype=np.float32)
        for i in range(b):
            out[i] = self.encode(
                depths[i], P[i], Nn[i], c[i],
                task_map=None if task_maps is None else task_maps[i], T_camera_wrist=None if T is None else T[i],
                pressure_kpa=None if kpa is None else kpa[i],
            )
        return out

    def encode_with_info(
        self,
        depth: DepthFrame,
        taxel_positions_cam: ArrayLike,
        taxel_normals_cam: ArrayLike,
        contact: ArrayLike,
        *,
        task_map: NDArray[np.float32] | None = None,
        T_camera_wrist: NDArray[np.float64] | None = None,
        pressure_kpa: ArrayLike | None = None,
    ) -> tuple[NDArray[np.float32], EncodeInfo]:
        """Encode one grasp.

        depth: the pre-grasp :class:`hal.types.DepthFrame` (float32 metres, OpenCV camera frame).
        taxel_positions_cam, taxel_normals_cam: (N, 3) taxel positions (m) and sensor normals in that camera's frame.
        contact: (N,) bool, the tactile frame's contact flags (invalid cells are never in contact).
        task_map: (H, W) float32 in [0, 1] on the camera image; required when the config has a task channel.
        T_camera_wrist: the wrist pose in the camera frame; required for the crop view (its centre and axis).
        pressure_kpa: (N,) each taxel's pressure above its baseline (the tactile frame's ``delta_kpa``); required for the
        pressure representation, ignored by the others.
        """
        cfg = self.config
        d, valid, n_invalid = self._check_depth(depth)
        intr = depth.intrinsics
        P, Nn, con = self._check_taxels(taxel_positions_cam, taxel_normals_cam, contact)
        kpa = self._check_pressure(pressure_kpa, con)
        tmap_in = self._check_task_map(task_map, d.shape) if cfg.task_channel else None
        view = self.view_for(depth, T_camera_wrist)

        # depth channel
        dep, known = resample_depth(view, d, valid)
        inpainted = 0
        if cfg.inpaint:
            dep, inpainted = fill_holes(dep, known)
        depth_ch = self._normalise_depth(dep, known if not cfg.inpaint else None)
        channels: list[NDArray[np.float32]] = [depth_ch[:, :, None]]

        # tactile channels
        stats = {"used": 0, "behind": 0, "outside": 0, "no_depth": 0}
        kernel: BlobKernel | None = None
        if cfg.representation != "none":
            tmap, kernel = self._tactile_map(d, valid, intr, P, Nn, con, view, stats, kpa)
            channels.append(resample(view, tmap.data, x0=tmap.x0, y0=tmap.y0))

        if tmap_in is not None:
            channels.append(np.clip(resample(view, tmap_in), 0.0, 1.0))

        out = np.ascontiguousarray(np.concatenate(channels, axis=2).transpose(2, 0, 1), dtype=np.float32)
        info = EncodeInfo(
            n_taxels=len(P), n_contacts=int(con.sum()), n_contacts_used=stats["used"], n_behind_camera=stats["behind"],
            n_outside_image=stats["outside"], n_without_depth=stats["no_depth"], invalid_px=n_invalid,
            inpainted_px=inpainted, kernel=kernel, view=view,
        )
        if stats["behind"] or stats["outside"] or stats["no_depth"]:
            log.debug("encode dropped contacts: %s", stats)
        return out, info

    def tactile_maps_full(
        self,
        depth: DepthFrame,
        taxel_positions_cam: ArrayLike,
        taxel_normals_cam: ArrayLike,
        contact: ArrayLike,
        *,
        T_camera_wrist: NDArray[np.float64] | None = None,
        pressure_kpa: ArrayLike | None = None,
    ) -> NDArray[np.float32]:
        """The tactile channels (C_t, H, W) at the camera image's size, before the view (for pictures)."""
        d, valid, _ = self._check_depth(depth)
        P, Nn, con = self._check_taxels(taxel_positions_cam, taxel_normals_cam, contact)
        kpa = self._check_pressure(pressure_kpa, con)
        view = self.view_for(depth, T_camera_wrist)
        if self.config.representation == "none":
            return np.zeros((0, *d.shape), dtype=np.float32)
        stats = {"used": 0, "behind": 0, "outside": 0, "no_depth": 0}
        tmap, _ = self._tactile_map(d, valid, depth.intrinsics, P, Nn, con, view, stats, kpa)
        return np.ascontiguousarray(tmap.full().transpose(2, 0, 1))

    def view_for(self, depth: DepthFrame, T_camera_wrist: NDArray[np.float64] | None) -> View:
        """The view geometry this config uses for ``depth`` (and the wrist pose, for the crop)."""
        cfg = self.config
        intr = depth.intrinsics
        if cfg.view == "full":
            return full_view((intr.height, intr.width), cfg.output_size)
        if T_camera_wrist is None:
            raise PerceptionInputError("T_camera_wrist", "is required for the crop view (it gives the crop's centre and axis)")
        return crop_view(
            intr, np.asarray(T_camera_wrist, dtype=np.float64), grasp_center_in_wrist_m=cfg.grasp_center_in_wrist_m,
            crop_size_m=cfg.crop_size_m, output_size=cfg.output_size,
        )

    # ---------------------------------------------------------------- steps

    def _tactile_map(
        self,
        d: NDArray[np.float32],
        valid: NDArray[np.bool_],
        intr: Any,
        P: NDArray[np.float64],
        Nn: NDArray[np.float64],
        con: NDArray[np.bool_],
        view: View,
        stats: dict[str, int],
        kpa: NDArray[np.float64] | None = None,
    ) -> tuple[TactileMap, BlobKernel | None]:
        cfg = self.config
        n_ch = len(REPRESENTATIONS[cfg.representation])
        h, w = d.shape
        align = (view.block_x, view.block_y) if view.integer_full else (1, 1)
        empty = TactileMap(np.zeros((0, 0, n_ch), dtype=np.float32), 0, 0, h, w)
        idx = np.flatnonzero(con)
        if len(idx) == 0:
            return empty, None
        proj = project_points(P[idx], intr)
        stats["behind"] = proj.n_behind
        stats["outside"] = proj.n_outside
        sel = proj.in_image
        if not np.any(sel):
            return empty, None
        pix = proj.pixel[sel]
        z_t = proj.depth_m[sel]
        normals = Nn[idx][sel]
        pressure = None if kpa is None else kpa[idx][sel]
        focal = 0.5 * (intr.fx + intr.fy)
        kernel = kernel_for_depth(
            tolerance_m=cfg.blur_tolerance_m, sigma_m=cfg.blur_sigma_m, depth_m=float(np.median(z_t)), focal_px=focal,
            truncate=cfg.gaussian_truncate, min_radius_px=int(math.ceil(view.source_px_per_output_px - 1e-9)) // 2,
        )
        z_c = np.zeros_like(z_t)
        if cfg.representation in NEEDS_CAMERA_DEPTH:
            z_c, found = sample_depth(d, valid, pix, radius_px=kernel.radius_px)
            stats["no_depth"] = int((~found).sum())
            pix, z_t, z_c, normals = pix[found], z_t[found], z_c[found], normals[found]
        vals = contact_values(
            cfg.representation, taxel_depth_m=z_t, camera_depth_m=z_c, normals_cam=normals,
            constant_peak=cfg.constant_peak, scale_per_m=cfg.tactile_scale_per_m,
            pressure_kpa=pressure, scale_per_kpa=cfg.tactile_scale_per_kpa,
        )
        if cfg.representation == "normal" and view.kind == "crop":
            vals = rotate_image_plane(vals, view.angle_rad)
        stats["used"] = len(pix)
        return render_tactile_map(pix, vals, image_size=(h, w), kernel=kernel, align=align), kernel

    def _normalise_depth(self, dep: NDArray[np.float32], holes_known: NDArray[np.bool_] | None) -> NDArray[np.float32]:
        cfg = self.config
        if cfg.depth_normalization == "range":
            out = np.clip((dep - cfg.depth_min_m) / (cfg.depth_max_m - cfg.depth_min_m), 0.0, 1.0)
        elif cfg.depth_normalization == "median":
            ref = dep if holes_known is None else dep[holes_known]
            med = float(np.median(ref)) if ref.size else 0.0
            out = (dep - med) / cfg.depth_scale_m
        else:
            out = dep
        if holes_known is not None:
            out = np.where(holes_known, out, 0.0)
        return np.asarray(out, dtype=np.float32)

    # ---------------------------------------------------------------- validation

    def _check_depth(self, frame: DepthFrame) -> tuple[NDArray[np.float32], NDArray[np.bool_], int]:
        return check_depth_frame(frame, min_valid_fraction=self.config.min_valid_fraction)

    @staticmethod
    def _check_taxels(
        positions: ArrayLike, normals: ArrayLike, contact: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        P = check_points("taxel_positions_cam", positions)
        Nn = check_points("taxel_normals_cam", normals)
        if Nn.shape != P.shape:
            raise PerceptionInputError("taxel_normals_cam", f"must have the positions' shape {P.shape}, got {Nn.shape}")
        c = np.asarray(contact)
        if c.dtype != np.bool_ or c.shape != (len(P),):
            raise PerceptionInputError("contact", f"must be a bool array of shape ({len(P)},), got {c.dtype} {c.shape}")
        norms = np.linalg.norm(Nn, axis=1)
        if np.any(norms[c] < 1e-6):
            raise PerceptionInputError("taxel_normals_cam", "a contact taxel has a zero normal")
        Nn = Nn / np.maximum(norms, 1e-12)[:, None]
        return P, Nn, c

    def _check_pressure(self, pressure_kpa: ArrayLike | None, con: NDArray[np.bool_]) -> NDArray[np.float64] | None:
        if self.config.representation not in NEEDS_PRESSURE:
            return None
        if pressure_kpa is None:
            raise PerceptionInputError("pressure_kpa", "is required: the pressure representation writes each contact's pressure",
                                       hint="pass the tactile frame's delta_kpa")
        p = np.asarray(pressure_kpa, dtype=np.float64)
        if p.shape != con.shape:
            raise PerceptionInputError("pressure_kpa", f"must have shape {con.shape} (one per taxel), got {p.shape}")
        if not np.all(np.isfinite(p[con])):
            raise PerceptionInputError("pressure_kpa", "a taxel in contact has no finite pressure (an invalid cell in contact?)")
        return p

    @staticmethod
    def _check_task_map(task_map: NDArray[np.float32] | None, shape: tuple[int, ...]) -> NDArray[np.float32]:
        if task_map is None:
            raise PerceptionInputError("task_map", "is required: this encoder config has a task channel")
        t = np.asarray(task_map)
        if t.shape != shape or not np.issubdtype(t.dtype, np.floating):
            raise PerceptionInputError("task_map", f"must be a float (H, W) = {shape} map, got {t.dtype} {t.shape}")
        if not np.all(np.isfinite(t)) or t.min() < 0.0 or t.max() > 1.0:
            raise PerceptionInputError("task_map", "values must be finite and in [0, 1]")
        return t.astype(np.float32, copy=False)
