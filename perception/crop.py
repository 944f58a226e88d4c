"""The two views of the encoder: the full frame resized, and a grasp-centred crop rotated to the grasp axis.

A view maps the camera image onto the (H_out, W_out) network input. Both views resample with area averaging so that no
contact blob or thin depth edge is lost when the image shrinks:

- ``full``: the whole image resized (``cv2.INTER_AREA``). When the image size is an integer multiple of the output size
  (640x480 -> 160x120) the resize is a plain block mean, so a tactile canvas aligned to the blocks can be resized on its own
  and pasted (exactly what resizing the whole map would give, at a fraction of the cost).
- ``crop``: a square-pixel window of fixed metric width ``crop_size_m`` (measured in the plane through the grasp centre
  parallel to the image plane) centred on the grasp centre's pixel, its x axis along the image of the gripper's closing axis
  (wrist x, toward finger A) and its y axis 90 degrees clockwise from it on the screen (image y is down), so the crop is a
  rotation, never a mirror. It is sampled bilinearly at k times the output resolution (k = ceil(source pixels per output
  pixel)), then block-averaged by k. Pixels outside the camera image carry no depth (they are inpainted like holes).

Every resampling of depth is *valid-aware*: depth x valid and valid are resampled alike and divided, so holes never pull the
depth toward 0; output pixels with no valid source are holes and the encoder inpaints them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hal.geometry import as_pose
from hal.types import CameraIntrinsics
from perception.errors import PerceptionInputError
from perception.projection import project_points


@dataclass(frozen=True, eq=False)
class View:
    """Geometry of one view. ``M_stage_to_src`` (2, 3) maps stage-image pixel coordinates to camera-image pixel coordinates;
    the stage image (``stage_height`` x ``stage_width``) is ``block`` times the output in each axis and is block-averaged down.

    For the full view with integer factors, ``block`` = (fx, fy) and the stage image *is* the camera image (identity map).
    """

    kind: str
    image_height: int
    image_width: int
    output_height: int
    output_width: int
    block_x: int
    block_y: int
    M_stage_to_src: NDArray[np.float64]
    integer_full: bool = False  # full view whose image is an integer multiple of the output
    center_px: tuple[float, float] | None = None  # crop: grasp centre in the image (u, v)
    angle_rad: float = 0.0  # crop: image-plane angle of the crop's x axis (from +u toward +v)
    metres_per_output_px: float | None = None  # crop: metric size of one output pixel at the grasp centre
    source_px_per_output_px: float = 1.0  # how many camera pixels one output pixel spans (the larger axis)

    @property
    def stage_height(self) -> int:
        return self.output_height * self.block_y

    @property
    def stage_width(self) -> int:
        return self.output_width * self.block_x

    def output_to_image(self, cols: NDArray[np.float64], rows: NDArray[np.float64]) -> NDArray[np.float64]:
        """Camera-image (u, v) of output pixel coordinates (column, row), (N, 2)."""
        cs = (np.asarray(cols, dtype=np.float64) + 0.5) * self.block_x - 0.5
        rs = (np.asarray(rows, dtype=np.float64) + 0.5) * self.block_y - 0.5
        M = self.M_stage_to_src
        return np.stack([M[0, 0] * cs + M[0, 1] * rs + M[0, 2], M[1, 0] * cs + M[1, 1] * rs + M[1, 2]], axis=-1)

    def image_to_output(self, uv: NDArray[np.float64]) -> NDArray[np.float64]:
        """Output (column, row) coordinates of camera-image points (N, 2)."""
        M = np.vstack([self.M_stage_to_src, [0.0, 0.0, 1.0]])
        Minv = np.linalg.inv(M)
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        st = uv @ Minv[:2, :2].T + Minv[:2, 2]
        return np.stack([(st[:, 0] + 0.5) / self.block_x - 0.5, (st[:, 1] + 0.5) / self.block_y - 0.5], axis=-1)


def full_view(image_size: tuple[int, int], output_size: tuple[int, int]) -> View:
    """The whole (H, W) image resized to (H_out, W_out)."""
    h, w = image_size
    ho, wo = output_size
    integer = h % ho == 0 and w % wo == 0
    bx, by = (w // wo, h // ho) if integer else (1, 1)
    if integer:
        M = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    else:  # not used for warping (cv2.resize handles it); kept for the coordinate helpers
        M = np.array([[w / wo, 0.0, 0.5 * w / wo - 0.5], [0.0, h / ho, 0.5 * h / ho - 0.5]])
    return View(
        kind="full", image_height=h, image_width=w, output_height=ho, output_width=wo, block_x=bx, block_y=by,
        M_stage_to_src=M, integer_full=integer, source_px_per_output_px=max(w / wo, h / ho),
    )


def crop_view(
    intrinsics: CameraIntrinsics,
    T_camera_wrist: NDArray[np.float64],
    *,
    grasp_center_in_wrist_m: tuple[float, float, float],
    crop_size_m: float,
    output_size: tuple[int, int],
) -> View:
    """The grasp-centred crop for a wrist pose in the camera frame (see the module text for the axes)."""
    T = as_pose(T_camera_wrist, name="T_camera_wrist")
    center = T[:3, :3] @ np.asarray(grasp_center_in_wrist_m, dtype=np.float64) + T[:3, 3]
    if center[2] <= 1e-3:
        raise PerceptionInputError("T_camera_wrist", f"the grasp centre is behind the camera (z = {center[2]:.3f} m)")
    proj = project_points(center[None, :], intrinsics)
    uc, vc = (float(x) for x in proj.uv[0])
    # direction of the closing axis in normalized image coordinates (pinhole), at the grasp centre
    axis = T[:3, 0]
    eps = 1e-3
    p1 = center + eps * axis
    if p1[2] <= 1e-3:
        raise PerceptionInputError("T_camera_wrist", "the closing axis points behind the camera at the grasp centre")
    e = p1[:2] / p1[2] - center[:2] / center[2]
    n = float(np.hypot(e[0], e[1]))
    if n < 1e-9:
        raise PerceptionInputError(
            "T_camera_wrist", "the closing axis is parallel to the optical axis: the crop has no defined rotation"
        )
    e = e / n
    angle = math.atan2(float(e[1]), float(e[0]))
    ho, wo = output_size
    m_per_px = crop_size_m / wo
    K = intrinsics.K
    fx, fy, skew = K[0, 0], K[1, 1], K[0, 1]
    z = float(center[2])
    # output offsets (metres) -> normalized offsets -> pixels: A maps (dcol, drow) in output pixels to (du, dv) in image pixels
    R = np.array([[e[0], -e[1]], [e[1], e[0]]])  # columns: crop x axis, crop y axis (in normalized coordinates)
    Kp = np.array([[fx, skew], [0.0, fy]])
    A = Kp @ R * (m_per_px / z)
    src_per_out = float(max(np.linalg.norm(A[:, 0]), np.linalg.norm(A[:, 1])))
    k = max(1, int(math.ceil(src_per_out - 1e-9)))
    As = A / k  # per stage pixel
    # stage pixel (cs, rs) -> output coordinate ((cs + 0.5) / k - 0.5); centre of the output is ((wo - 1) / 2, (ho - 1) / 2)
    cs0, rs0 = (wo * k - 1) / 2.0, (ho * k - 1) / 2.0
    t = np.array([uc, vc]) - As @ np.array([cs0, rs0])
    M = np.hstack([As, t[:, None]])
    return View(
        kind="crop", image_height=intrinsics.height, image_width=intrinsics.width, output_height=ho, output_width=wo,
        block_x=k, block_y=k, M_stage_to_src=M, center_px=(uc, vc), angle_rad=angle, metres_per_output_px=m_per_px,
        source_px_per_output_px=src_per_out,
    )


def _as3(a: Any) -> NDArray[np.float32]:
    a = np.asarray(a, dtype=np.float32)
    return a[:, :, None] if a.ndim == 2 else a


def _block_mean(stage: NDArray[np.float32], view: View) -> NDArray[np.float32]:
    if view.block_x == 1 and view.block_y == 1:
        return stage
    out = cv2.resize(stage, (view.output_width, view.output_height), interpolation=cv2.INTER_AREA)
    return _as3(out)


def resample(view: View, image: Any, *, x0: int = 0, y0: int = 0) -> NDArray[np.float32]:
    """Resample an (h, w[, C]) image that holds the camera image's rows y0:y0+h and columns x0:x0+w (zero elsewhere) into
    the (H_out, W_out, C) output of ``view``."""
    img = _as3(image)
    h, w, c = img.shape
    ho, wo = view.output_height, view.output_width
    if h == 0 or w == 0:
        return np.zeros((ho, wo, c), dtype=np.float32)
    if view.kind == "full":
        if view.integer_full:
            bx, by = view.block_x, view.block_y
            if x0 % bx or y0 % by or (w % bx and x0 + w != view.image_width) or (h % by and y0 + h != view.image_height):
                raise ValueError("a canvas resampled into the full view must be aligned to the output blocks")
            out = np.zeros((ho, wo, c), dtype=np.float32)
            oh, ow = h // by, w // bx
            if oh and ow:
                out[y0 // by : y0 // by + oh, x0 // bx : x0 // bx + ow] = _as3(
                    cv2.resize(np.ascontiguousarray(img[: oh * by, : ow * bx]), (ow, oh), interpolation=cv2.INTER_AREA)
                )
            return out
        if (x0, y0, h, w) != (0, 0, view.image_height, view.image_width):
            full = np.zeros((view.image_height, view.image_width, c), dtype=np.float32)
            full[y0 : y0 + h, x0 : x0 + w] = img
            img = full
        return _as3(cv2.resize(img, (wo, ho), interpolation=cv2.INTER_AREA))
    M = view.M_stage_to_src.copy()
    M[0, 2] -= x0
    M[1, 2] -= y0
    stage = cv2.warpAffine(
        img, M, (view.stage_width, view.stage_height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT, borderValue=0,
    )
    return _block_mean(_as3(stage), view)


def resample_depth(
    view: View, depth_m: NDArray[np.float32], valid: NDArray[np.bool_]
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Valid-aware resampling of a depth image: returns (depth (H_out, W_out), known (H_out, W_out))."""
    num = cv2.copyTo(depth_m, valid.view(np.uint8))  # depth where valid, 0 elsewhere (whatever the frame holds there)
    num_o = resample(view, num)[:, :, 0]
    den = resample(view, valid.astype(np.float32))[:, :, 0]
    known = den > 1e-3
    depth = np.where(known, num_o / np.maximum(den, 1e-3), 0.0).astype(np.float32)
    return depth, known
