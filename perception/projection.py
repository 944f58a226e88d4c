"""Projection of 3D points in the OpenCV camera frame into the image with K and the OpenCV distortion model.

Pixel convention (OpenCV): integer pixel coordinates are pixel centres, so the pixel that contains the sub-pixel point
``(u, v)`` is ``(round(u), round(v))`` = ``(floor(u + 0.5), floor(v + 0.5))`` as (column, row). A point is *in the image*
when that pixel exists. Points with ``z <= min_depth_m`` are *behind* the camera (or in its plane) and are dropped before
projection, because the pinhole model mirrors them into the image; both kinds of dropped points are counted.

The distortion model is OpenCV's (``cv2.projectPoints``): coefficients ``k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4]]]``
(4, 5, 8 or 12 values; the tilted-sensor model with 14 values is not supported). It is evaluated in numpy so that a frame's
30 taxels cost microseconds; the tests check it against ``cv2.projectPoints``. Unlike ``cv2.projectPoints`` the skew term
``K[0, 1]`` is applied (OpenCV ignores it; real depth cameras have zero skew, where both agree).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hal.errors import ConfigError
from hal.types import CameraIntrinsics, DepthFrame
from perception.errors import PerceptionInputError

SUPPORTED_DIST_LENGTHS = (0, 4, 5, 8, 12)


@dataclass(frozen=True, eq=False)
class Projection:
    """Where N points land in the image.

    ``uv`` (N, 2) sub-pixel (u, v) for every point (NaN for points behind the camera); ``pixel`` (N, 2) integer
    (column, row), meaningful where ``in_image``; ``depth_m`` (N,) the points' camera z.
    """

    uv: NDArray[np.float64]
    pixel: NDArray[np.int64]
    depth_m: NDArray[np.float64]
    in_image: NDArray[np.bool_]
    behind: NDArray[np.bool_]

    @property
    def n_behind(self) -> int:
        """Points dropped because they are behind the camera (z <= min_depth_m)."""
        return int(self.behind.sum())

    @property
    def n_outside(self) -> int:
        """Points in front of the camera that land outside the image."""
        return int((~self.behind & ~self.in_image).sum())

    @property
    def n_in_image(self) -> int:
        return int(self.in_image.sum())


def check_points(name: str, points: ArrayLike) -> NDArray[np.float64]:
    """Validate an (N, 3) array of finite 3D points/vectors; returns it as float64."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise PerceptionInputError(name, f"must have shape (N, 3), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise PerceptionInputError(name, f"must be a floating-point array, got dtype {arr.dtype}")
    out = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(out)):
        bad = np.flatnonzero(~np.all(np.isfinite(out), axis=1))
        raise PerceptionInputError(
            name, f"contains NaN or infinite values at rows {bad[:8].tolist()}", hint="check the kinematics input (joint angles, poses)"
        )
    return out


def check_intrinsics(intrinsics: CameraIntrinsics) -> None:
    """Re-check K and the distortion length (frames can be built around hal.types' validation with object.__setattr__)."""
    K = np.asarray(intrinsics.K)
    if K.shape != (3, 3):
        raise ConfigError("intrinsics.K", f"camera matrix must be 3x3, got shape {K.shape}")
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ConfigError("intrinsics.K", "camera matrix must be finite with fx, fy > 0")
    n = np.asarray(intrinsics.dist).size
    if n not in SUPPORTED_DIST_LENGTHS:
        raise ConfigError("intrinsics.dist", f"distortion must have one of {SUPPORTED_DIST_LENGTHS} coefficients, got {n}")


def distort_normalized(xy: NDArray[np.float64], dist: NDArray[np.float64]) -> NDArray[np.float64]:
    """Apply OpenCV's distortion to normalized image coordinates (N, 2) = (X/Z, Y/Z)."""
    d = np.zeros(12)
    dist = np.asarray(dist, dtype=np.float64).reshape(-1)
    if dist.size not in SUPPORTED_DIST_LENGTHS:
        raise ConfigError("intrinsics.dist", f"distortion must have one of {SUPPORTED_DIST_LENGTHS} coefficients, got {dist.size}")
    if dist.size == 0 or not np.any(dist):
        return xy
    d[: dist.size] = dist
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1.0 + k1 * r2 + k2 * r4 + k3 * r6) / (1.0 + k4 * r2 + k5 * r4 + k6 * r6)
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y + s3 * r2 + s4 * r4
    return np.stack([xd, yd], axis=1)


def project_points(points_cam: ArrayLike, intrinsics: CameraIntrinsics, *, min_depth_m: float = 1e-3) -> Projection:
    """Project (N, 3) points given in the OpenCV camera frame (metres) into the image of ``intrinsics``."""
    check_intrinsics(intrinsics)
    P = check_points("points_cam", points_cam)
    z = P[:, 2]
    behind = z <= min_depth_m
    uv = np.full((len(P), 2), np.nan)
    front = ~behind
    if np.any(front):
        xy = P[front, :2] / z[front, None]
        xy = distort_normalized(xy, intrinsics.dist)
        K = intrinsics.K
        u = K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2]
        v = K[1, 1] * xy[:, 1] + K[1, 2]
        uv[front, 0] = u
        uv[front, 1] = v
    pixel = np.zeros((len(P), 2), dtype=np.int64)
    with np.errstate(invalid="ignore"):
        finite = np.all(np.isfinite(uv), axis=1)
        # clip before the integer cast so that points far outside cannot overflow
        pixel[finite] = np.floor(np.clip(uv[finite], -1e9, 1e9) + 0.5).astype(np.int64)
    in_image = (
        finite
        & (pixel[:, 0] >= 0)
        & (pixel[:, 0] < intrinsics.width)
        & (pixel[:, 1] >= 0)
        & (pixel[:, 1] < intrinsics.height)
    )
    return Projection(uv=uv, pixel=pixel, depth_m=z.copy(), in_image=in_image, behind=behind)


def backproject(depth_m: NDArray[np.floating], intrinsics: CameraIntrinsics, *, stride: int = 1) -> NDArray[np.float64]:
    """(H', W', 3) camera-frame points of a depth image (pinhole, no undistortion), every ``stride``-th pixel."""
    return np.stack(list(backproject_planes(depth_m, intrinsics, stride=stride)), axis=-1)


def backproject_planes(depth_m: NDArray[np.floating], intrinsics: CameraIntrinsics, *, stride: int = 1) -> NDArray[np.float64]:
    """:func:`backproject` as (3, H', W') x, y, z planes (what per-coordinate code reads without a copy)."""
    K = intrinsics.K
    h, w = depth_m.shape
    vs = np.arange(0, h, stride, dtype=np.float64)
    us = np.arange(0, w, stride, dtype=np.float64)
    out = np.empty((3, len(vs), len(us)))
    z = out[2]
    z[...] = depth_m[::stride, ::stride]
    np.multiply((vs[:, None] - K[1, 2]) / K[1, 1], z, out=out[1])
    np.multiply((us[None, :] - K[0, 2] - K[0, 1] * (vs[:, None] - K[1, 2]) / K[1, 1]) / K[0, 0], z, out=out[0])
    return out


MIN_DEPTH_M = 1e-4  # depths outside (MIN_DEPTH_M, MAX_DEPTH_M) count as invalid pixels whatever ``valid`` says
MAX_DEPTH_M = 1e4


def check_depth_frame(frame: DepthFrame, *, min_valid_fraction: float = 0.0) -> tuple[NDArray[np.float32], NDArray[np.bool_], int]:
    """Validate a depth frame; returns (depth_m, effective valid mask, number of invalid pixels).

    Raises PerceptionInputError for a wrong type, shape or dtype, and for a frame with no valid pixel (or fewer than
    ``min_valid_fraction``); ConfigError for a K that is not 3x3 or a distortion of unsupported length.
    """
    if not isinstance(frame, DepthFrame):
        raise PerceptionInputError("depth", f"must be a hal.types.DepthFrame, got {type(frame).__name__}")
    check_intrinsics(frame.intrinsics)
    d = frame.depth_m
    shape = (frame.intrinsics.height, frame.intrinsics.width)
    if not isinstance(d, np.ndarray) or d.dtype != np.float32 or d.shape != shape:
        got = f"{getattr(d, 'dtype', type(d).__name__)} {getattr(d, 'shape', '')}"
        raise PerceptionInputError("depth_m", f"must be float32 with shape {shape} (the intrinsics' size), got {got}")
    v = frame.valid
    if not isinstance(v, np.ndarray) or v.dtype != np.bool_ or v.shape != shape:
        got = f"{getattr(v, 'dtype', type(v).__name__)} {getattr(v, 'shape', '')}"
        raise PerceptionInputError("valid", f"must be bool with shape {shape}, got {got}")
    valid = (d > MIN_DEPTH_M) & (d < MAX_DEPTH_M) & v  # the comparisons are False for NaN
    n_valid = int(np.count_nonzero(valid))
    if n_valid == 0:
        raise PerceptionInputError("depth_m", "has no valid pixel (all invalid)", hint="check the camera's range and exposure")
    if n_valid < min_valid_fraction * d.size:
        raise PerceptionInputError("depth_m", f"only {n_valid} of {d.size} pixels are valid (min_valid_fraction = {min_valid_fraction})")
    return d, valid, d.size - n_valid
