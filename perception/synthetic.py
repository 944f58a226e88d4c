"""Analytic depth images of boxes and upright cylinders on a table, by ray casting (for tests, benchmarks and demos).

The world is z-up with the table top at ``table_z_m``. Each pixel's ray goes through the pixel centre (OpenCV: integer
coordinates, no half-pixel offset), so a rendered depth agrees exactly with :func:`perception.projection.project_points`.
Depth is the camera-frame z of the nearest hit, as :class:`hal.types.DepthFrame` wants; pixels that hit nothing within
``max_range_m`` are invalid.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from hal.geometry import invert, look_at
from hal.types import CameraIntrinsics, DepthFrame, GripperMode
from perception.kinematics import GripperKinematics

if TYPE_CHECKING:
    from perception.kinematics import GripperKinematics


@dataclass(frozen=True, kw_only=True)
class Box:
    """A box resting on (or floating above) the table: centre (m, world), full size (m), yaw about world z (rad)."""

    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float = 0.0


@dataclass(frozen=True, kw_only=True)
class Cylinder:
    """An upright cylinder (axis = world z): centre of its axis (m, world), radius and height (m)."""

    center_m: tuple[float, float, float]
    radius_m: float
    height_m: float


@dataclass(frozen=True, kw_only=True)
class Scene:
    objects: tuple[Box | Cylinder, ...] = ()
    table_z_m: float = 0.0
    table_half_extent_m: float = 1.0  # the table is a square of this half-size around the world origin


def box_on_table(x: float, y: float, size: tuple[float, float, float], *, yaw_rad: float = 0.0, table_z_m: float = 0.0) -> Box:
    return Box(center_m=(x, y, table_z_m + size[2] / 2.0), size_m=size, yaw_rad=yaw_rad)


def cylinder_on_table(x: float, y: float, radius_m: float, height_m: float, *, table_z_m: float = 0.0) -> Cylinder:
    return Cylinder(center_m=(x, y, table_z_m + height_m / 2.0), radius_m=radius_m, height_m=height_m)


def default_intrinsics(width: int = 640, height: int = 480, *, fx: float = 600.0, fy: float | None = None) -> CameraIntrinsics:
    fy = fx if fy is None else fy
    K = np.array([[fx, 0.0, width / 2.0], [0.0, fy, height / 2.0], [0.0, 0.0, 1.0]])
    return CameraIntrinsics(width=width, height=height, K=K)


def default_camera_pose(
    *, distance_m: float = 0.6, elevation_deg: float = 70.0, azimuth_deg: float = -90.0, target: tuple[float, float, float] = (0, 0, 0)
) -> NDArray[np.float64]:
    """T_world_camera looking at ``target`` from ``distance_m`` at the given elevation (90 = straight down)."""
    el, az = np.deg2rad(elevation_deg), np.deg2rad(azimuth_deg)
    eye = np.asarray(target, dtype=np.float64) + distance_m * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    up = (0.0, 1.0, 0.0) if elevation_deg > 89.9 else (0.0, 0.0, 1.0)
    return look_at(eye, target, up)


def _rays(intr: CameraIntrinsics) -> NDArray[np.float64]:
    """(H, W, 3) camera-frame ray directions with z = 1 through the pixel centres."""
    Kinv = np.linalg.inv(intr.K)
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    return np.einsum("ij,hwj->hwi", Kinv, pix)  # einsum: no BLAS threads for a 3x3 product


def _hit_box(o: NDArray[np.float64], d: NDArray[np.float64], box: Box) -> NDArray[np.float64]:
    c, s = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    ol = (o - np.asarray(box.center_m)) @ R  # into the box frame (R^T x)
    dl = np.einsum("hwj,jk->hwk", d, R)
    half = np.asarray(box.size_m) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - ol) / dl
        t2 = (half - ol) / dl
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    hit = (tmax >= tmin) & (tmax > 0)
    return np.where(hit, np.where(tmin > 0, tmin, np.inf), np.inf)


def _hit_cylinder(o: NDArray[np.float64], d: NDArray[np.float64], cyl: Cylinder) -> NDArray[np.float64]:
    cx, cy, cz = cyl.center_m
    z0, z1 = cz - cyl.height_m / 2.0, cz + cyl.height_m / 2.0
    ox, oy, oz = o[0] - cx, o[1] - cy, o[2]
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    a = dx * dx + dy * dy
    b = 2.0 * (ox * dx + oy * dy)
    c = ox * ox + oy * oy - cyl.radius_m**2
    disc = b * b - 4.0 * a * c
    t = np.full(d.shape[:-1], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
        zs = oz + ts * dz
        side = (disc >= 0) & (a > 1e-12) & (ts > 0) & (zs >= z0) & (zs <= z1)
        t = np.where(side, ts, t)
        for zc in (z1, z0):  # caps
            tc = (zc - oz) / dz
            xc, yc = ox + tc * dx, oy + tc * dy
            cap = (tc > 0) & (xc * xc + yc * yc <= cyl.radius_m**2)
            t = np.where(cap & (tc < t), tc, t)
    return t


def render_depth(
    scene: Scene, intrinsics: CameraIntrinsics, T_world_camera: NDArray[np.float64], *, max_range_m: float = 3.0
) -> tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.int32]]:
    """(depth_m float32, valid bool, object index int32: -1 nothing, 0 table, i + 1 object i)."""
    rays_c = _rays(intrinsics)
    R, o = T_world_camera[:3, :3], T_world_camera[:3, 3]
    d = np.einsum("ij,hwj->hwi", R, rays_c)  # world directions; the ray parameter t is the camera depth because rays_c has z = 1
    best = np.full(d.shape[:-1], np.inf)
    ids = np.full(d.shape[:-1], -1, dtype=np.int32)
    with np.errstate(divide="ignore", invalid="ignore"):
        tt = (scene.table_z_m - o[2]) / d[..., 2]
    p = o + tt[..., None] * d
    on_table = (tt > 0) & (np.abs(p[..., 0]) <= scene.table_half_extent_m) & (np.abs(p[..., 1]) <= scene.table_half_extent_m)
    best = np.where(on_table, tt, best)
    ids[on_table] = 0
    for i, obj in enumerate(scene.objects):
        t = _hit_box(o, d, obj) if isinstance(obj, Box) else _hit_cylinder(o, d, obj)
        closer = t < best
        best = np.where(closer, t, best)
        ids[closer] = i + 1
    valid = np.isfinite(best) & (best <= max_range_m)
    depth = np.where(valid, best, 0.0).astype(np.float32)
    ids[~valid] = -1
    return depth, valid, ids


def render_frame(
    scene: Scene,
    intrinsics: CameraIntrinsics | None = None,
    T_world_camera: NDArray[np.float64] | None = None,
    *,
    seq: int = 0,
    hole_fraction: float = 0.0,
    seed: int = 0,
) -> DepthFrame:
    """A DepthFrame of the scene; ``hole_fraction`` > 0 punches random square holes (as real cameras have) into it."""
    intr = intrinsics if intrinsics is not None else default_intrinsics()
    T = T_world_camera if T_world_camera is not None else default_camera_pose()
    depth, valid, _ = render_depth(scene, intr, T)
    if hole_fraction > 0:
        rng = np.random.default_rng(seed)
        h, w = depth.shape
        target = int(hole_fraction * h * w)
        while (~valid).sum() < target:
            s = int(rng.integers(2, 12))
            y, x = int(rng.integers(0, h - s)), int(rng.integers(0, w - s))
            valid[y : y + s, x : x + s] = False
        depth[~valid] = 0.0
    return DepthFrame(depth_m=depth, valid=valid, timestamp_s=0.0, seq=seq, intrinsics=intr, T_world_camera=np.asarray(T, dtype=np.float64))


def signed_distance(obj: Box | Cylinder, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Signed distance (m) of world points (N, 3) to the object's surface: negative inside."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    if isinstance(obj, Box):
        c, s = np.cos(obj.yaw_rad), np.sin(obj.yaw_rad)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        q = np.abs((p - np.asarray(obj.center_m)) @ R) - np.asarray(obj.size_m) / 2.0
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        return np.asarray(outside + np.minimum(q.max(axis=1), 0.0), dtype=np.float64)
    r = np.linalg.norm(p[:, :2] - np.asarray(obj.center_m[:2]), axis=1) - obj.radius_m
    h = np.abs(p[:, 2] - obj.center_m[2]) - obj.height_m / 2.0
    q = np.stack([r, h], axis=1)
    return np.asarray(np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0), dtype=np.float64)


def synthetic_contacts(
    scene: Scene,
    T_world_wrist: NDArray[np.float64],
    finger_count: float,
    *,
    T_world_camera: NDArray[np.float64],
    contact_distance_m: float = 0.006,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Taxel poses in the camera frame and contact flags for a pinch closed to ``finger_count`` at ``T_world_wrist``
    (free-motion kinematics): a taxel is in contact when it lies within ``contact_distance_m`` of an object's surface.
    Returns (positions_cam (N, 3), normals_cam (N, 3), contact (N,))."""

    kin = _kinematics()
    c = float(finger_count)
    T_cw = invert(T_world_camera) @ np.asarray(T_world_wrist, dtype=np.float64)
    pos_c, nrm_c = kin.taxels_from_counts([c, c, c, 0.0], GripperMode.PINCH, T_frame_wrist=T_cw)
    pos_w, _ = kin.taxels_from_counts([c, c, c, 0.0], GripperMode.PINCH, T_frame_wrist=T_world_wrist)
    dist = np.full(kin.n_taxels, np.inf)
    for o in scene.objects:
        dist = np.minimum(dist, np.abs(signed_distance(o, pos_w[0])))
    return pos_c[0], nrm_c[0], dist <= contact_distance_m


@functools.lru_cache(maxsize=1)
def _kinematics() -> GripperKinematics:

    return GripperKinematics()
