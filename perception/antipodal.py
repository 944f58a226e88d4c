"""The antipodal pinch planner on a 2.5D height map (type ``antipodal``): finger A against fingers B and C.

Wrist frame (the URDF's ``palm``): approach = wrist +y, closing axis = wrist x (from B/C toward A), z = x cross y. The world is
z-up with a horizontal table (the simulator's and the robot base's convention); the table height is given or estimated.

How the antipodal planner works on one depth frame:

1. The valid pixels (every ``cloud_stride_px``-th), and the small holes inpainted as GQ-CNN does, become a world point cloud;
   the table height is the mode of the points' heights unless ``table_z_m`` is given; points above it are the objects.
2. The objects' points make a top-down height map (``grid_resolution_m`` cells, the highest point per cell, small gaps closed).
   This is the 2.5D model of the cloud: each object occupies its cells from the table up to the cell's height. Its surface
   normals on the walls are the horizontal gradient of the smoothed height map.
3. Seeds are wall cells (object cells next to free cells). From each, a closing direction near the inward normal (jittered by
   up to ``axis_jitter_rad``) is followed through the height map at a sampled contact height below the object's top
   (``grasp_depth_range_m``) to the far wall: the entry is the B/C contact, the exit the A contact, their distance the width.
4. Friction test: the closing direction must lie inside the friction cone (half-angle atan(friction_coefficient)) of both
   contact normals, at each contact and ``contact_patch_m`` either side of it along the wall (a pad is not a point: this keeps
   contacts off edges and corners). Width test: the width must fit the gripper's opening less a clearance on each side.
5. The approach is tilted from straight down (-z) about the closing axis by up to ``max_tilt_rad``, either way (top-down to
   angled). The wrist is placed so that the pinch contact of the URDF's pinch profile (:mod:`perception.gripper_model`), at
   the count where the free fingers touch that width, lands on the grasp centre.
6. Collision check: points on every collision box of the URDF, gripper open (count 0, how the executor approaches), at the
   goal and backed off along the approach (``approach_check_m``), must be in the free space seen by the camera: in front of
   the observed surface (a point more than ``collision_margin_m`` behind it is inside the cloud or in the space hidden behind
   it, which counts as occupied) and above the table plane. The distal and medial phalanges along the closing sweep, up to
   the touching count, must stay above the table.
7. Geometric score in [0, 1], a weighted mean of: friction margin (1 - worst contact angle / cone angle), centring (grasp
   centre near the object's centroid), width margin (1 - width / usable opening) and approach (1 - tilt / max tilt / 2).

The height map cannot hold an inner wall or an overhang (a bowl's rim with a finger inside it, a mug's handle, a lying tool's
handle under its top): :mod:`perception.pinch` builds on this planner and adds the point cloud's normals for those.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hal.config import check_int, check_positive, check_range, config_to_dict
from hal.errors import ConfigError
from hal.geometry import as_pose, invert
from hal.types import DepthFrame
from perception.gripper_model import PinchGeometry, pinch_geometry
from perception.inpaint import inpaint_depth
from perception.planner import GraspCandidate, GraspPlanner, check_n_candidates
from perception.projection import backproject_planes, check_depth_frame

log = logging.getLogger(__name__)

# the names of last_rejections (GraspPlanner): width (no far wall within the opening, or too thin / too wide), friction
# (a contact normal outside the cone), table (the fingers would reach the table, or the object is too low for a contact
# above it), collision (the open gripper enters seen-occupied space), reach (no approach left within max_tilt_rad), and the
# planner-specific no_wall / no_normal (nothing to seed from) and no_object (nothing stands on the table)
REJECTION_KEYS = ("width", "friction", "table", "collision", "reach", "no_wall", "no_normal", "no_object")

@dataclass(frozen=True, kw_only=True)
class AntipodalPlannerConfig:
    """Config of :class:`AntipodalPlanner`. Gripper geometry comes from the URDF (``urdf_path``; None: the shipped one)."""

    urdf_path: str | None = None  # gripper URDF for the pinch profile and the collision boxes
    friction_coefficient: float = 0.5  # Coulomb friction assumed at the pads (friction cone half-angle atan(mu))
    contact_patch_m: float = 0.006  # the friction test must also hold this far either side of a contact along the wall (pad width)
    finger_clearance_m: float = 0.015  # free space wanted between each open pad and the object (pose error, object motion)
    min_width_m: float = 0.01  # thinner objects are not pinched
    grasp_depth_range_m: tuple[float, float] = (0.01, 0.03)  # contact height below the lower top of the two contacts
    min_contact_height_m: float = 0.015  # contacts at least this far above the table
    max_tilt_rad: float = 0.6  # approach tilt from straight down about the closing axis (top-down to angled)
    axis_jitter_rad: float = 0.4  # closing direction sampled up to this far from the seed's inward normal
    table_z_m: float | None = None  # world height of the table top; None: the mode of the cloud's heights
    table_clearance_m: float = 0.003  # gripper points must stay this far above the table
    object_min_height_m: float = 0.008  # points higher than this above the table are objects
    max_object_height_m: float = 0.5  # points higher than this above the table are ignored (the arm, the camera mount)
    grid_resolution_m: float = 0.003  # height-map cell size
    cloud_stride_px: int = 2  # use every n-th pixel of the depth image in each direction
    max_hole_fill_px: int = 10  # depth holes are inpainted into the cloud up to this far (pixels) from valid data
    collision_margin_m: float = 0.003  # a gripper point deeper than this behind the observed surface is in collision (depth noise)
    approach_check_m: tuple[float, ...] = (0.0, 0.05, 0.10)  # also check the open gripper backed off along -approach (the
    # executor comes in straight from 0.10 m back)
    samples_per_candidate: int = 4  # seeds drawn per requested candidate in each round
    max_rounds: int = 3  # sampling rounds before returning fewer candidates than asked
    weight_friction: float = 0.4  # score weights (normalised to sum 1)
    weight_centering: float = 0.25
    weight_width: float = 0.15
    weight_approach: float = 0.2
    gripper_point_spacing_m: float = 0.006  # collision points on the distal/medial phalanges (proximal: 2x, palm: 3x this)

    def __post_init__(self) -> None:
        check_range("friction_coefficient", self.friction_coefficient, 0.01, 5.0)
        non_negative = ("contact_patch_m", "finger_clearance_m", "min_contact_height_m", "table_clearance_m", "object_min_height_m",
                        "collision_margin_m")
        for name in non_negative:
            check_positive(name, getattr(self, name), allow_zero=True)
        for name in ("min_width_m", "max_object_height_m", "grid_resolution_m", "gripper_point_spacing_m"):
            check_positive(name, getattr(self, name))
        lo, hi = (float(x) for x in self.grasp_depth_range_m)
        if not 0.0 <= lo <= hi:
            raise ConfigError("grasp_depth_range_m", f"must be (low, high) with 0 <= low <= high, got {self.grasp_depth_range_m}")
        object.__setattr__(self, "grasp_depth_range_m", (lo, hi))
        check_range("max_tilt_rad", self.max_tilt_rad, 0.0, math.pi / 2)
        check_range("axis_jitter_rad", self.axis_jitter_rad, 0.0, math.pi / 2)
        if self.table_z_m is not None:
            check_range("table_z_m", self.table_z_m, -10.0, 10.0)
        checks = tuple(float(x) for x in self.approach_check_m)
        if not checks or any(x < 0 for x in checks):
            raise ConfigError("approach_check_m", f"must be non-negative distances (at least one), got {self.approach_check_m}")
        object.__setattr__(self, "approach_check_m", checks)
        check_int("max_hole_fill_px", self.max_hole_fill_px, low=0)
        for name in ("cloud_stride_px", "samples_per_candidate", "max_rounds"):
            v = getattr(self, name)
            check_int(name, v, low=1)
        ws = [getattr(self, n) for n in ("weight_friction", "weight_centering", "weight_width", "weight_approach")]
        for n, w in zip(("weight_friction", "weight_centering", "weight_width", "weight_approach"), ws, strict=True):
            check_positive(n, w, allow_zero=True)
        if sum(ws) <= 0:
            raise ConfigError("weight_friction", "the score weights must not all be zero")

    def to_dict(self) -> dict[str, Any]:
        return {"type": "antipodal", **config_to_dict(self)}


@dataclass(frozen=True, eq=False)
class SceneModel:
    """What the planner derived from one frame (exposed for tests, pictures and debugging)."""

    table_z_m: float
    object_points_world: NDArray[np.float64]  # (P, 3)
    origin_xy: NDArray[np.float64]  # world xy of cell (0, 0)'s centre
    resolution_m: float
    height: NDArray[np.float32]  # (rows = y, cols = x) closed height map; table_z where nothing is above the table
    grad: NDArray[np.float32]  # (rows, cols, 2) d height / d (x, y) of the smoothed map
    labels: NDArray[np.int32]  # connected object footprints (0 = none)
    centroids_xy: NDArray[np.float64]  # (L + 1, 2) per label
    radii_m: NDArray[np.float64]  # (L + 1,) equivalent radius of each footprint
    depth_filled: NDArray[np.float32]  # the inpainted depth image
    depth_lookup: NDArray[np.float32]  # its 2x2 minimum (half size): the collision lookups, conservative and cache-friendly
    # (L, h, w) level k: the minimum of depth_lookup over the 2^k x 2^k window from each pixel (clipped to the image), so the
    # nearest observed surface over any rectangle is four lookups (the collision test's box bound)
    depth_min_levels: NDArray[np.float32]
    # (rows + 2, cols + 2) the height map as float64 in a ring of the table's height (as float32, what the map holds where
    # nothing stands): height lookups with the cell index clipped into the ring instead of a bounds mask
    height_padded: NDArray[np.float64]
    grad_planes: NDArray[np.float64]  # (2, rows, cols) grad as float64
    # (3, H', W') every cloud_stride_px-th pixel of depth_filled back-projected (camera frame; x, y, z planes, holes
    # included), and (H', W') their world heights: the pinch planner's normals read the whole grid
    cloud_camera: NDArray[np.float64]
    cloud_world_z: NDArray[np.float64]


class AntipodalPlanner(GraspPlanner):
    """Antipodal pinch grasps (finger A against B and C) sampled on the depth point cloud; see the module text."""

    config_class = AntipodalPlannerConfig
    name = "antipodal"

    config: AntipodalPlannerConfig
    _LEVEL_MARCH_BLOCKS = (24, 40, 56, 72)  # the level march's samples are taken up to these steps, then to the end

    def __init__(self, config: AntipodalPlannerConfig | None = None) -> None:
        super().__init__(config if config is not None else AntipodalPlannerConfig())
        sp = self.config.gripper_point_spacing_m
        self.geometry: PinchGeometry = pinch_geometry(self.config.urdf_path, palm_spacing_m=3 * sp, finger_spacing_m=sp)
        self.max_width_m = self.geometry.max_opening_m - 2.0 * self.config.finger_clearance_m
        self._boxes = _PointBoxes.of(self.geometry)
        self._sweep_blocks = _SweepBlocks.of(self.geometry)
        # the corners of the distal boxes farthest out along the approach (wrist +y): the lowest of the sweep in most poses
        geo = self.geometry
        distal = [b for b, link in enumerate(geo.sweep_box_links) if link.endswith("_link_3")] or list(range(len(geo.sweep_box_links)))
        tips = sorted(8 * b + int(j) for b in distal for j in np.argsort(-geo.sweep_corners_m[0, 8 * b: 8 * b + 8, 1])[:4])
        # the sweep's corners as (3, S, n): a prefix of counts is then a (3, N) view for the products below
        self._sweep_t = np.ascontiguousarray(geo.sweep_corners_m.transpose(2, 0, 1))
        self._sweep_tips_t = np.ascontiguousarray(geo.sweep_corners_m[:, tips].transpose(2, 0, 1))
        self._open_corners_t = np.ascontiguousarray(geo.open_corners_m.T)
        if self.max_width_m <= self.config.min_width_m:
            raise ConfigError("finger_clearance_m", f"leaves no usable opening (max opening {self.geometry.max_opening_m:.3f} m)")

    def __repr__(self) -> str:
        return f"AntipodalPlanner(max_width={self.max_width_m:.3f} m, mu={self.config.friction_coefficient})"

    # ---------------------------------------------------------------- scene

    def scene_model(self, frame: DepthFrame) -> SceneModel | None:
        """The height-map model of ``frame``; None when no object stands on the table."""
        cfg = self.config
        d, valid, _ = check_depth_frame(frame)
        T_wc = as_pose(frame.T_world_camera, name="T_world_camera")
        filled, n_invalid = inpaint_depth(d, valid, rescale_factor=0.25)
        # the cloud: valid pixels and the inpainted small holes (within max_hole_fill_px of valid data), so that a hole in an
        # object's top does not look like free space between two walls; large invalid regions (out of range) stay empty
        use = valid
        if n_invalid and cfg.max_hole_fill_px > 0:
            dist = cv2.distanceTransform((~valid).astype(np.uint8), cv2.DIST_L2, 3)
            use = valid | (dist <= cfg.max_hole_fill_px)
        s = cfg.cloud_stride_px
        cloud_c = backproject_planes(filled, frame.intrinsics, stride=s)  # (3, H', W')
        # the world height of every cloud pixel; x and y only where an object stands (the height map's points). Written out
        # per coordinate: the same arithmetic as einsum's (sequential, no FMA), several times faster than its (..., 3) loop
        R, tw = T_wc[:3, :3], T_wc[:3, 3]
        zw = R[2, 0] * cloud_c[0] + R[2, 1] * cloud_c[1] + R[2, 2] * cloud_c[2] + tw[2]
        sel = np.flatnonzero(use[::s, ::s])
        z_used = zw.reshape(-1)[sel]
        table_z = cfg.table_z_m if cfg.table_z_m is not None else self._estimate_table(z_used)
        rel = z_used - table_z
        obj_px = sel[(rel > cfg.object_min_height_m) & (rel < cfg.max_object_height_m)]
        obj = _world_points(T_wc, cloud_c, obj_px)
        if len(obj) < 10:
            return None
        res = cfg.grid_resolution_m
        margin = 4
        lo = obj[:, :2].min(axis=0) - margin * res
        n_cols, n_rows = (np.ceil((obj[:, :2].max(axis=0) + margin * res - lo) / res).astype(int) + 1).tolist()
        ij = np.floor((obj[:, :2] - lo) / res + 0.5).astype(np.int64)  # nearest cell centre
        flat = ij[:, 1] * n_cols + ij[:, 0]
        hmax = np.full(n_rows * n_cols, table_z, dtype=np.float64)
        np.maximum.at(hmax, flat, obj[:, 2])
        height = hmax.reshape(n_rows, n_cols).astype(np.float32)
        k3 = np.ones((3, 3), np.uint8)
        height = np.asarray(cv2.morphologyEx(height, cv2.MORPH_CLOSE, k3, borderType=cv2.BORDER_CONSTANT, borderValue=table_z))
        smooth = cv2.GaussianBlur(height, (5, 5), 1.0, borderType=cv2.BORDER_REPLICATE)
        gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE) / (8.0 * res)
        gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE) / (8.0 * res)
        footprint = (height > table_z + cfg.object_min_height_m).astype(np.uint8)
        n_lab, labels = cv2.connectedComponents(footprint, connectivity=8)
        rows, cols = np.nonzero(labels)
        lab = labels[rows, cols]
        counts = np.bincount(lab, minlength=n_lab).astype(np.float64)
        cx = np.bincount(lab, weights=cols, minlength=n_lab) / np.maximum(counts, 1)
        cy = np.bincount(lab, weights=rows, minlength=n_lab) / np.maximum(counts, 1)
        centroids = np.stack([lo[0] + cx * res, lo[1] + cy * res], axis=1)
        radii = np.sqrt(counts * res * res / math.pi)
        hh, ww = (filled.shape[0] // 2) * 2, (filled.shape[1] // 2) * 2
        f2 = filled[:hh, :ww]
        lookup = np.minimum(np.minimum(f2[0::2, 0::2], f2[0::2, 1::2]), np.minimum(f2[1::2, 0::2], f2[1::2, 1::2]))
        return SceneModel(
            table_z_m=float(table_z), object_points_world=obj, origin_xy=lo, resolution_m=res, height=height,
            grad=np.stack([gx, gy], axis=-1), labels=labels.astype(np.int32), centroids_xy=centroids, radii_m=radii,
            depth_filled=filled, depth_lookup=np.ascontiguousarray(lookup), depth_min_levels=_min_levels(lookup),
            height_padded=_padded(height, table_z), cloud_camera=cloud_c, cloud_world_z=zw,
            grad_planes=np.stack([gx, gy]).astype(np.float64),
        )

    @staticmethod
    def _estimate_table(z: NDArray[np.float64]) -> float:
        """The mode of the points' heights (2 mm bins), refined to the median of the points in that bin."""
        lo, hi = float(np.min(z)), float(np.max(z))
        bins = max(1, int(math.ceil((hi - lo) / 0.002)))
        hist, edges = np.histogram(z, bins=bins, range=(lo, lo + bins * 0.002))
        k = int(np.argmax(hist))
        sel = (z >= edges[k]) & (z <= edges[k + 1])
        return float(np.median(z[sel]))

    # ---------------------------------------------------------------- planning

    def plan(self, frame: DepthFrame, *, n_candidates: int, seed: int, task_map: Any = None) -> list[GraspCandidate]:
        """See :meth:`GraspPlanner.plan`; ``task_map`` is accepted and ignored (this planner is task-blind)."""
        check_n_candidates(n_candidates)
        self.last_rejections = self._new_rejections()
        if n_candidates == 0:
            return []
        scene = self.scene_model(frame)
        if scene is None:
            log.info("planner: no object above the table in frame %d", frame.seq)
            self.last_rejections["no_object"] = 1
            return []
        rng = np.random.default_rng(seed)
        accepted: list[dict[str, NDArray[np.float64]]] = []
        n_found = 0
        for _ in range(self.config.max_rounds):
            batch = self._sample(scene, rng, self.config.samples_per_candidate * n_candidates)
            if batch is None:
                continue
            # collision-check in score order, in chunks, only as many as needed (the check is the expensive step)
            order = np.argsort(-batch["score"], kind="stable")
            pos = 0
            while pos < len(order) and n_found < n_candidates:
                chunk = order[pos : pos + max(16, int(1.3 * (n_candidates - n_found)))]
                pos += len(chunk)
                free = self._collision_free(scene, frame, batch["T"][chunk], batch["count"][chunk])
                keep = chunk[free]
                if len(keep):
                    accepted.append({k: v[keep] for k, v in batch.items()})
                    n_found += len(keep)
            if n_found >= n_candidates:
                break
        if not accepted:
            return []
        allc = {k: np.concatenate([b[k] for b in accepted]) for k in accepted[0]}
        order = np.argsort(-allc["score"], kind="stable")[:n_candidates]
        return self._candidates(allc, order)

    @staticmethod
    def _new_rejections() -> dict[str, int]:
        # every test's name is present (0 when it rejected nothing), so logs of different plans line up
        return {k: 0 for k in REJECTION_KEYS}

    def _reject(self, key: str, n: int | np.integer[Any]) -> None:
        self.last_rejections[key] = self.last_rejections.get(key, 0) + int(n)

    def _candidates(self, c: dict[str, NDArray[np.float64]], order: Any) -> list[GraspCandidate]:
        """The candidates at the indices ``order`` of ``c``, the arrays gathered once (each candidate's rows are views of
        the gathered arrays, its own)."""
        idx = np.asarray(order, dtype=np.int64)
        vec = {k: c[k][idx] for k in ("T", "p_a", "p_bc", "approach", "axis", "center")}
        score = np.clip(c["score"][idx], 0.0, 1.0).tolist()
        width, count = c["width"][idx].tolist(), c["count"][idx].tolist()
        qual = {k[2:]: c[k][idx].tolist() for k in c if k.startswith("q_")}
        return [GraspCandidate._trusted(
            T_world_wrist=vec["T"][j], score=score[j], width_m=width[j], contact_a_world=vec["p_a"][j],
            contact_bc_world=vec["p_bc"][j], approach_world=vec["approach"][j], closing_axis_world=vec["axis"][j],
            grasp_center_world=vec["center"][j], finger_count=count[j], quality={k: v[j] for k, v in qual.items()},
            planner=self.name,
        ) for j in range(len(idx))]

    def _cells(self, scene: SceneModel, xy: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        f = (xy - scene.origin_xy) / scene.resolution_m
        col = np.floor(f[..., 0] + 0.5).astype(np.int64)
        row = np.floor(f[..., 1] + 0.5).astype(np.int64)
        h, w = scene.height.shape
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        return _clamp(row, 0, h - 1), _clamp(col, 0, w - 1), inside

    def _height_at(self, scene: SceneModel, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        return self._heights(scene, xy[..., 0], xy[..., 1])

    def _heights(self, scene: SceneModel, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """The height map at world (x, y) (any shape; nearest cell), the table's height off the map."""
        hp = scene.height_padded
        h2, w2 = hp.shape
        res = scene.resolution_m
        # the nearest cell, floor((x - x0) / res + 1/2), clipped into the ring; the flat index in float64 (exact integers)
        col = np.subtract(x, scene.origin_xy[0])
        col /= res
        col += 0.5
        np.floor(col, out=col)
        _clamp(col, -1.0, w2 - 2.0, out=col)  # off the map: into the ring
        row = np.subtract(y, scene.origin_xy[1])
        row /= res
        row += 0.5
        np.floor(row, out=row)
        _clamp(row, -1.0, h2 - 2.0, out=row)
        row += 1.0
        row *= w2
        row += col
        row += 1.0
        return np.asarray(np.take(hp.reshape(-1), row.astype(np.int64)))

    def _grad_at(self, scene: SceneModel, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Bilinear height gradient at world xy points (N, 2)."""
        f = (xy - scene.origin_xy) / scene.resolution_m
        h, w = scene.height.shape
        c0 = _clamp(np.floor(f[:, 0]).astype(np.int64), 0, w - 2)
        r0 = _clamp(np.floor(f[:, 1]).astype(np.int64), 0, h - 2)
        tx = _clamp(f[:, 0] - c0, 0.0, 1.0)
        ty = _clamp(f[:, 1] - r0, 0.0, 1.0)
        wts = ((1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty)
        i00 = r0 * w + c0
        cells = (i00, i00 + 1, i00 + w, i00 + w + 1)
        planes = scene.grad_planes
        out = np.empty((len(f), 2))
        for k in range(2):  # per component, flat lookups (the sum in the order of the (N, 2) expression it replaces)
            g = planes[k].reshape(-1)
            out[:, k] = wts[0] * g[cells[0]] + wts[1] * g[cells[1]] + wts[2] * g[cells[2]] + wts[3] * g[cells[3]]
        return out

    def _march(
        self, scene: SceneModel, start: NDArray[np.float64], d: NDArray[np.float64], level: NDArray[np.float64], n_steps: int, step: float,
        need: NDArray[np.bool_] | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """Along start + t d (t = k step), the first run of samples at or above ``level``: (t_entry, t_exit, ok) with both
        boundaries at the midpoints between samples. ok is False when the line never enters, enters at the first sample
        or never leaves. Only the lines in ``need`` are followed (the others come back not ok, their t meaningless), and a
        line inside from its first sample no further than that."""
        t = np.arange(n_steps) * step
        m = len(start)
        k_in = np.zeros(m, dtype=np.int64)
        k_out = np.zeros(m, dtype=np.int64)
        entered = np.zeros(m, dtype=bool)
        left = np.zeros(m, dtype=bool)
        # in blocks of samples, each only on the lines that have not left yet (most leave within a third of the opening)
        active = np.arange(m) if need is None else np.flatnonzero(need)
        e0 = 0
        for e1 in (*self._LEVEL_MARCH_BLOCKS, n_steps):
            e1 = min(e1, n_steps)
            if e1 <= e0:
                continue
            a, tt = active, t[e0:e1]
            # x and y as (m', B) each: a broadcast over a last axis of 2 runs numpy's inner loop 2 elements at a time
            x = start[a, 0:1] + tt[None, :] * d[a, 0:1]
            y = start[a, 1:2] + tt[None, :] * d[a, 1:2]
            inside = self._heights(scene, x, y) >= level[a, None]
            new = ~entered[a] & inside.any(axis=1)
            k_in[a[new]] = e0 + np.argmax(inside[new], axis=1)
            entered[a[new]] = True
            # the first sample outside after the entry
            out = ~inside & (np.arange(e0, e1)[None, :] > k_in[a, None]) & entered[a, None]
            found = out.any(axis=1)
            k_out[a[found]] = e0 + np.argmax(out[found], axis=1)
            left[a[found]] = True
            active = a[~found & ~(entered[a] & (k_in[a] == 0))]  # entered at the first sample: not ok, whatever follows
            e0 = e1
            if len(active) == 0:
                break
        if n_steps > 1:  # a line that never enters "leaves" at the second sample (what the argmax over all samples gives)
            k_out[~entered] = 1
            left[~entered] = True
        ok = entered & left & (k_in > 0)
        return (k_in - 0.5) * step, (k_out - 0.5) * step, ok

    def _sample(self, scene: SceneModel, rng: np.random.Generator, n: int) -> dict[str, NDArray[np.float64]] | None:
        """Draw n seeds; return the grasps that pass the width and friction tests, scored (not yet collision-checked)."""
        cfg = self.config
        res = scene.resolution_m
        table = scene.table_z_m
        foot = scene.labels > 0
        free = ~foot
        nb_free = np.zeros_like(foot)
        nb_free[1:, :] |= free[:-1, :]
        nb_free[:-1, :] |= free[1:, :]
        nb_free[:, 1:] |= free[:, :-1]
        nb_free[:, :-1] |= free[:, 1:]
        wall_r, wall_c = np.nonzero(foot & nb_free)
        if len(wall_r) == 0:
            self._reject("no_wall", n)
            return None
        pick = rng.integers(0, len(wall_r), size=n)
        seed_xy = scene.origin_xy + np.stack([wall_c[pick], wall_r[pick]], axis=1) * res
        g = self._grad_at(scene, seed_xy)
        gn = np.linalg.norm(g, axis=1)
        jitter = rng.uniform(-cfg.axis_jitter_rad, cfg.axis_jitter_rad, size=n)
        depth_below = rng.uniform(cfg.grasp_depth_range_m[0], cfg.grasp_depth_range_m[1], size=n)
        tilt = rng.uniform(0.0, cfg.max_tilt_rad, size=n) * rng.choice([-1.0, 1.0], size=n)
        ok = gn > 1e-3
        self._reject("no_normal", np.sum(~ok))
        inward = g / np.maximum(gn, 1e-9)[:, None]  # the height grows into the object: +gradient = inward normal
        cj, sj = np.cos(jitter), np.sin(jitter)
        d = np.stack([cj * inward[:, 0] - sj * inward[:, 1], sj * inward[:, 0] + cj * inward[:, 1]], axis=1)
        # march at the footprint level first, then at the contact height below the lower of the two tops
        back = 4 * res
        start = seed_xy - back * d
        step = 0.5 * res
        n_steps = int(math.ceil((back + self.max_width_m + 4 * res) / step)) + 1
        base_level = np.full(n, table + cfg.object_min_height_m)
        t_in, t_out, ok_base = self._march(scene, start, d, base_level, n_steps, step, need=ok)  # the rest is masked
        self._reject("width", np.sum(ok & ~ok_base))  # the line never leaves the object within the opening
        ok &= ok_base
        p_in_xy = start + t_in[:, None] * d
        p_out_xy = start + t_out[:, None] * d
        top_in = self._height_at(scene, p_in_xy + 0.5 * res * d)
        top_out = self._height_at(scene, p_out_xy - 0.5 * res * d)
        z_c = np.minimum(top_in, top_out) - depth_below
        z_c = np.maximum(z_c, table + cfg.min_contact_height_m)
        low = ok & (z_c > np.minimum(top_in, top_out) - 0.003)
        self._reject("table", np.sum(low))  # too low an object for a contact above min_contact_height_m
        ok &= ~low
        t_in, t_out, ok_lvl = self._march(scene, start, d, z_c, n_steps, step, need=ok)
        self._reject("width", np.sum(ok & ~ok_lvl))
        ok &= ok_lvl
        # a cell is an object cell when any point falls in it, so the footprint reaches half a cell beyond each wall on average
        t_in, t_out = t_in + 0.5 * res, t_out - 0.5 * res
        width = t_out - t_in
        w_ok = (width >= cfg.min_width_m) & (width <= self.max_width_m)
        self._reject("width", np.sum(ok & ~w_ok))
        ok &= w_ok
        if not np.any(ok):
            return None
        keep = np.flatnonzero(ok)
        d, start, t_in, t_out, z_c, width, tilt = d[keep], start[keep], t_in[keep], t_out[keep], z_c[keep], width[keep], tilt[keep]
        p_bc_xy = start + t_in[:, None] * d
        p_a_xy = start + t_out[:, None] * d
        # friction: the closing direction inside both friction cones (normals from the height gradient at the walls)
        # the height gradient points into the object: the inward normal. B/C push along +d, A along -d. The test holds over
        # the pad's contact patch: at the contact and contact_patch_m either side along the wall (no contact on an edge)
        tangent = np.stack([-d[:, 1], d[:, 0]], axis=1)
        cone = math.atan(cfg.friction_coefficient)
        offs = (0.0, -cfg.contact_patch_m, cfg.contact_patch_m)
        pts = np.stack([p_xy + off * tangent for off in offs for p_xy in (p_bc_xy, p_a_xy)])  # (6, m, 2): one lookup
        g = self._grad_at(scene, pts.reshape(-1, 2)).reshape(pts.shape)
        gn = np.linalg.norm(g, axis=2)
        sign = np.array([1.0, -1.0] * len(offs))[:, None]  # B/C at even rows, A at odd
        a = np.arccos(np.clip(sign * np.einsum("kij,ij->ki", g, d) / np.maximum(gn, 1e-9), -1.0, 1.0))
        fric_ok = np.all((gn > 1e-3) & (a <= cone), axis=0)
        ang_bc, ang_a = a[0::2].max(axis=0), a[1::2].max(axis=0)
        sel = np.flatnonzero(fric_ok)
        self._reject("friction", len(d) - len(sel))
        if len(sel) == 0:
            return None
        d, t_in, t_out, z_c, width, tilt = d[sel], t_in[sel], t_out[sel], z_c[sel], width[sel], tilt[sel]
        p_bc_xy, p_a_xy, ang_bc, ang_a = p_bc_xy[sel], p_a_xy[sel], ang_bc[sel], ang_a[sel]
        m = len(sel)
        p_bc = np.concatenate([p_bc_xy, z_c[:, None]], axis=1)
        p_a = np.concatenate([p_a_xy, z_c[:, None]], axis=1)
        center = 0.5 * (p_bc + p_a)
        x_w = np.concatenate([d, np.zeros((m, 1))], axis=1)
        down = np.array([0.0, 0.0, -1.0])
        side = np.cross(x_w, down)
        y_w = np.cos(tilt)[:, None] * down + np.sin(tilt)[:, None] * side
        z_w = np.cross(x_w, y_w)
        R = np.stack([x_w, y_w, z_w], axis=2)  # columns
        c_wrist = self.geometry.contact_center_for_width(width)  # (m, 3)
        origin = center - np.einsum("mij,mj->mi", R, c_wrist)
        T = np.zeros((m, 4, 4))
        T[:, :3, :3] = R
        T[:, :3, 3] = origin
        T[:, 3, 3] = 1.0
        count = self.geometry.count_for_width(width)
        # score
        q_f = 1.0 - np.maximum(ang_bc, ang_a) / cone
        r, c, _ = self._cells(scene, center[:, :2])
        lab = scene.labels[r, c]
        # the grasp centre may fall outside the footprint (concave objects): then use the label just inside the B/C wall
        r2, c2, _ = self._cells(scene, p_bc_xy + 0.5 * res * d)
        lab = np.where(lab > 0, lab, scene.labels[r2, c2])
        dist = np.linalg.norm(center[:, :2] - scene.centroids_xy[lab], axis=1)
        q_c = np.clip(1.0 - dist / np.maximum(scene.radii_m[lab], 1e-6), 0.0, 1.0)
        q_w = np.clip(1.0 - width / self.max_width_m, 0.0, 1.0)
        q_a = 1.0 - np.abs(tilt) / (math.pi / 2.0)
        weights = np.array([cfg.weight_friction, cfg.weight_centering, cfg.weight_width, cfg.weight_approach])
        weights = weights / weights.sum()
        score = weights[0] * q_f + weights[1] * q_c + weights[2] * q_w + weights[3] * q_a
        return {
            "T": T, "score": score, "width": width, "p_a": p_a, "p_bc": p_bc, "approach": y_w, "axis": x_w,
            "center": center, "count": count, "q_friction": q_f, "q_centering": q_c, "q_width": q_w, "q_approach": q_a,
        }

    def _sweep_low(self, R2: NDArray[np.float64], oz: NDArray[np.float64], reach_n: NDArray[np.int64],
                   table_min: float) -> NDArray[np.bool_]:
        """(m,) True where a corner of the distal or medial boxes at one of the first ``reach_n`` profile counts is lower
        than ``table_min`` (the wrist's z axis row ``R2`` and height ``oz``). Cheapest first, each stage only where the
        ones before found no low corner: every corner at the two ends of the sweep (open, touching: the lowest in three
        of four low poses), the distal boxes' tip corners at every count, every corner at every count."""
        ends = self._sweep_t[:, [0], :], np.take(self._sweep_t, reach_n - 1, axis=1)  # (3, 1 or m, n)
        z_end = [R2[:, 0:1] * e[0] + R2[:, 1:2] * e[1] + R2[:, 2:3] * e[2] for e in ends]
        low = (np.minimum(z_end[0].min(axis=1), z_end[1].min(axis=1)) + oz) < table_min
        rest = np.flatnonzero(~low)
        for corners in (self._sweep_tips_t, self._sweep_t):  # (3, S, n) each
            if len(rest) == 0:
                break
            n_s = int(reach_n[rest].max())
            c = corners[:, :n_s].reshape(3, -1)
            # einsum over a (3, N) operand, not @ (BLAS threads) nor over an (N, 3) one (10x slower: no SIMD inner loop)
            zs = np.einsum("mj,jk->mk", R2[rest], c).reshape(len(rest), n_s, -1).min(axis=2) + oz[rest, None]  # (m', S)
            reach = np.arange(n_s)[None, :] < reach_n[rest, None]
            low[rest] = np.any(reach & (zs < table_min), axis=1)
            rest = rest[~low[rest]]
        return low

    def _collision_free(
        self, scene: SceneModel, frame: DepthFrame, T: NDArray[np.float64], count: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """(m,) True where the open gripper (at the goal and backed off) is in seen free space and above the table, and the
        closing fingertips stay above the table."""
        cfg = self.config
        geo = self.geometry
        m = len(T)
        ok = np.ones(m, dtype=bool)
        table_min = scene.table_z_m + cfg.table_clearance_m
        # closing sweep of the distal/medial phalanges, up to the touching count: above the table (box corners suffice)
        upto = np.searchsorted(geo.counts, count, side="right")  # profile samples with count <= the touching count
        reach_n = np.maximum(upto, 1)
        R, o = T[:, :3, :3], T[:, :3, 3]
        R2 = np.ascontiguousarray(R[:, 2, :])  # the world z of the wrist axes: z of a wrist-frame point p is R2 p + o_z
        # the exact test (every corner at every reached count) only where a cheap lower bound does not clear the sweep: the
        # lowest corner of each block of counts' bounding box (wrist frame) is at most the lowest of the block's corners
        blocks = self._sweep_blocks
        lb = np.einsum("mj,jk->mk", R2, blocks.corners_t).reshape(m, -1, 8).min(axis=2) + o[:, 2:3]  # (m, blocks)
        maybe_low = np.flatnonzero(np.any((blocks.start[None, :] < reach_n[:, None]) & (lb < table_min + 1e-9), axis=1))
        if len(maybe_low):
            ok[maybe_low] &= ~self._sweep_low(R2[maybe_low], o[maybe_low, 2], reach_n[maybe_low], table_min)
        # the open gripper's boxes above the table, at the goal and backed off
        zo_min = np.einsum("mj,jk->mk", R2, self._open_corners_t).min(axis=1)
        for back in cfg.approach_check_m:
            ok &= zo_min + o[:, 2] - back * R[:, 2, 1] >= table_min
        self._reject("table", m - int(np.sum(ok)))
        T_cw = invert(frame.T_world_camera)
        # lookups in the half-size minimum image: pixel (u, v) of the full image is (u // 2, v // 2) there
        K = np.diag([0.5, 0.5, 1.0]) @ frame.intrinsics.K + np.array([[0.0, 0.0, 0.25], [0.0, 0.0, 0.25], [0.0, 0.0, 0.0]])
        depth_flat = scene.depth_lookup.reshape(-1)
        levels = scene.depth_min_levels
        boxes = self._boxes
        idx0 = np.flatnonzero(ok)
        if len(idx0) == 0:
            return ok
        # pixel-homogeneous coordinates of a wrist-frame point p in pose i: hom = M_i p + t_i, with M_i = K R_cw R_wi and
        # t_i = K (R_cw o_i + t_cw); its z is the camera depth. M_i does not depend on the back-off
        M0 = np.matmul(K @ T_cw[:3, :3], R[idx0])  # (m0, 3, 3)
        ts = []
        for back in cfg.approach_check_m:
            oi = o[idx0] - back * T[idx0, :3, 1]
            ts.append(np.einsum("ij,mj->mi", K, np.einsum("ij,mj->mi", T_cw[:3, :3], oi) + T_cw[:3, 3]).astype(np.float32))
        # a box whose corners' image footprint lies in front of the nearest observed surface there is clear as a whole; only
        # the other boxes' points are looked up (the same verdict as testing every point: the bound is conservative). The
        # bound for every back-off at once (one call: it is cheap per pose and costly per call)
        nb = len(ts)
        clear, in_image = _boxes_clear(boxes.corners, np.tile(M0, (nb, 1, 1)), np.concatenate(ts), levels,
                                       cfg.collision_margin_m)
        clear = clear.reshape(len(boxes.points), nb, len(idx0))
        in_image = in_image.reshape(len(boxes.points), nb, len(idx0))
        alive = np.ones(len(idx0), dtype=bool)
        for bi, t in enumerate(ts):
            pos = np.flatnonzero(alive)
            if len(pos) == 0:
                break
            unclear = ~clear[:, bi, pos]  # (B, m')
            bad = np.zeros(len(pos), dtype=bool)
            for b in np.argsort(-unclear.sum(axis=1), kind="stable"):  # the boxes most often unclear first
                sub = np.flatnonzero(unclear[b] & ~bad)
                if len(sub) == 0:
                    continue
                ps = pos[sub]
                bad[sub] = _points_occluded(boxes.points[b], M0[ps], t[ps], depth_flat, scene.depth_lookup.shape,
                                            cfg.collision_margin_m, in_image=bool(np.all(in_image[b, bi, ps])))
            self._reject("collision", np.sum(bad))
            alive[pos[bad]] = False
        ok[idx0] = alive
        return ok


@dataclass(frozen=True, eq=False)
class _PointBoxes:
    """The open gripper's collision points split by the box they lie on (float32, as the lookups use them)."""

    points: tuple[NDArray[np.float32], ...]  # (B,) (K_b, 3) wrist frame
    corners: NDArray[np.float32]  # (8 B, 3) the boxes' corners, in the same order

    @classmethod
    def of(cls, geo: PinchGeometry) -> _PointBoxes:
        pts = geo.open_points_m.astype(np.float32)
        n_box = len(geo.open_corners_m) // 8
        return cls(points=tuple(pts[geo.open_point_box == b] for b in range(n_box)),
                   corners=geo.open_corners_m.astype(np.float32))


@dataclass(frozen=True, eq=False)
class _SweepBlocks:
    """The closing sweep's corners in blocks of consecutive profile counts, each block bounded by a wrist-frame box."""

    start: NDArray[np.int64]  # (J,) the first profile sample of each block
    corners_t: NDArray[np.float64]  # (3, 8 J) the corners of each block's bounding box

    @classmethod
    def of(cls, geo: PinchGeometry, size: int = 6) -> _SweepBlocks:
        n = len(geo.sweep_corners_m)
        start = np.arange(0, n, size)
        corners = []
        for s in start:
            c = geo.sweep_corners_m[s: s + size].reshape(-1, 3)
            lo, hi = c.min(axis=0), c.max(axis=0)
            corners.append([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        return cls(start=start.astype(np.int64), corners_t=np.ascontiguousarray(np.asarray(corners, dtype=np.float64).reshape(-1, 3).T))


def _world_points(T: NDArray[np.float64], planes: NDArray[np.float64], flat_idx: NDArray[np.int64]) -> NDArray[np.float64]:
    """(n, 3) world points of the camera-frame cloud ``planes`` (3, H', W') at flat pixel indices (the arithmetic of
    ``einsum("ij,pj->pi", R, p) + t``)."""
    x, y, z = (planes[i].reshape(-1)[flat_idx] for i in range(3))
    out = np.empty((len(flat_idx), 3))
    for i in range(3):
        out[:, i] = T[i, 0] * x + T[i, 1] * y + T[i, 2] * z + T[i, 3]
    return out


def _clamp(x: Any, lo: Any, hi: Any, out: Any = None) -> Any:
    """``np.clip(x, lo, hi, out=out)`` as two ufunc calls (the same values; np.clip's wrapper costs ~5 us a call, and the
    lookups call it thousands of times a plan)."""
    r = np.maximum(x, lo, out=out)
    return np.minimum(r, hi, out=r)


def _padded(height: NDArray[np.float32], table_z: float) -> NDArray[np.float64]:
    out = np.full((height.shape[0] + 2, height.shape[1] + 2), float(np.float32(table_z)), dtype=np.float64)
    out[1:-1, 1:-1] = height
    return out


def _min_levels(img: NDArray[np.float32]) -> NDArray[np.float32]:
    """(L, h, w): level k holds the minimum of ``img`` over the 2^k x 2^k window from each pixel, clipped to the image;
    L = floor(log2(max(h, w))) + 1, so that four windows of one level cover any rectangle in the image."""
    h, w = img.shape
    n = max(h, w).bit_length()
    out = np.empty((n, h, w), dtype=np.float32)
    out[0] = img
    tmp = np.empty((h, w), dtype=np.float32)
    for k in range(1, n):
        s = 1 << (k - 1)
        prev, cur = out[k - 1], out[k]
        # along the rows, then the columns (the window's far part clipped at the image's edge)
        cs, rs = min(s, w), min(s, h)
        np.minimum(prev[:, : w - cs], prev[:, cs:], out=tmp[:, : w - cs])
        tmp[:, w - cs:] = prev[:, w - cs:]
        np.minimum(tmp[: h - rs], tmp[rs:], out=cur[: h - rs])
        cur[h - rs:] = tmp[h - rs:]
    return out


def _boxes_clear(corners: NDArray[np.float32], M: NDArray[np.float64], t: NDArray[np.float32], levels: NDArray[np.float32],
                 margin_m: float) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(B, m) True where every point of box b in pose i is certainly clear: the box in front of the camera and its farthest
    corner no deeper than the nearest observed surface over the pixel rectangle its corners span (plus one pixel and 10 um
    of slack for the float32 rounding of the per-point test), or that rectangle wholly outside the image. A point inside a
    box projects inside its corners' projections, no deeper than the deepest, so a clear box holds no point the per-point
    test (:func:`_points_occluded`) would find behind the surface. And (B, m) True where every point of the box certainly
    lands in the image in front of the camera (the per-point test can skip its bounds tests)."""
    m = len(M)
    n_lev, h, w = levels.shape
    X = M.transpose(2, 1, 0).reshape(3, -1).astype(np.float32)
    hom = np.einsum("kj,jn->kn", corners, X).reshape(-1, 8, 3, m)
    hom += t.T[None, None]
    z = hom[:, :, 2]
    in_front = z.min(axis=1) > 2e-3
    uv = hom[:, :, :2] * (1.0 / np.maximum(z, 1e-3))[:, :, None]  # (B, 8, 2, m) pixel (u, v) of every corner
    # the rectangle (u, v both at once: (B, 2, m)), one pixel of slack each side
    lo = np.floor(uv.min(axis=1))
    lo -= 1.0
    hi = np.floor(uv.max(axis=1))
    hi += 1.0
    lim = np.array([w, h], dtype=np.float32).reshape(1, 2, 1)
    off_image = np.any((hi < 0) | (lo >= lim), axis=1)
    in_image = in_front & np.all((lo >= 0) & (hi < lim), axis=1)
    ilo = _clamp(lo, 0.0, lim - 1).astype(np.int64)
    ihi = _clamp(hi, 0.0, lim - 1).astype(np.int64)
    size = (ihi - ilo).max(axis=1) + 1
    k = np.minimum(np.frexp(size.astype(np.float64))[1] - 1, n_lev - 1)  # floor(log2(size)): 2^k <= size < 2^(k + 1)
    far = np.maximum(ihi - (np.left_shift(1, k) - 1)[:, None], 0)  # the windows ending at the far edges
    rows = np.stack([ilo[:, 1], far[:, 1]]) * w + k * (h * w)  # (2, B, m) the 2^k windows' first rows (level offset)
    cols = np.stack([ilo[:, 0], far[:, 0]])
    near = np.take(levels.reshape(-1), rows[:, None] + cols[None, :]).min(axis=(0, 1))  # the four windows
    clear = z.max(axis=1) + 1e-5 <= near + margin_m
    return np.asarray(in_front & (clear | off_image)), np.asarray(in_image)


def _points_occluded(pts: NDArray[np.float32], M: NDArray[np.float64], t: NDArray[np.float32], depth_flat: NDArray[np.float32],
                     shape: tuple[int, ...], margin_m: float, in_image: bool = False) -> NDArray[np.bool_]:
    """(m,) True where any of ``pts`` (wrist frame) in pose i lies more than ``margin_m`` behind the observed surface
    (``depth_flat``, the lookup image of ``shape``), seen from the camera; points outside the image are free.
    ``in_image``: every point is known to land in the image in front of the camera (:func:`_boxes_clear`): the bounds
    tests are skipped (their verdict is all True)."""
    h, w = shape
    m = len(M)
    # every point in every pose with one matrix product (float32: pixel accuracy is all that is needed)
    X = M.transpose(2, 1, 0).reshape(3, -1).astype(np.float32)
    hom = np.einsum("kj,jn->kn", pts, X).reshape(len(pts), 3, m)  # einsum, not @: no BLAS threads
    hom += t.T[None]
    z = hom[:, 2]
    if in_image:
        zr = 1.0 / z  # z > 2 mm: the same as 1 / max(z, 1 mm)
        flat = (hom[:, 1] * zr).astype(np.int32)
        flat *= w
        flat += (hom[:, 0] * zr).astype(np.int32)
        return np.asarray(np.any(z > np.take(depth_flat, flat) + margin_m, axis=0))
    zr = 1.0 / np.maximum(z, 1e-3)
    u = hom[:, 0] * zr
    v = hom[:, 1] * zr
    inimg = (z > 1e-3) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    flat = v.astype(np.int32) * w + u.astype(np.int32)  # garbage where not inimg: clipped, then masked
    obs = np.take(depth_flat, _clamp(flat, 0, h * w - 1, out=flat))  # (take's own mode="clip" is ~6x slower)
    return np.asarray(np.any(inimg & (z > obs + margin_m), axis=0))


__all__ = ["AntipodalPlanner", "AntipodalPlannerConfig", "SceneModel"]
