"""The 3-Finger pinch planner (type ``pinch``, the default): height map *and* point cloud with normals, task-conditioned.

It keeps the antipodal planner's gripper model, collision check and wrist placement (:mod:`perception.antipodal`: the URDF's
pinch profile, the open gripper's surface points tested against the seen free space, the closing sweep above the table) and
adds the grasps a 2.5D height map cannot represent:

1. **Cloud seeds.** The depth image (holes inpainted) becomes an organised point cloud; each point's normal is the cross
   product of its neighbours ``normal_step_px`` pixels apart along the image rows and columns, oriented toward the camera,
   and dropped across depth discontinuities (an object's silhouette is no wall). Seeds are object points whose normal leaves
   a closing axis within ``max_axis_elevation_rad`` of the horizontal inside the friction cone: side walls at any height,
   so a cap above a neck, a lid above a box, a can's top, a mug's handle bar or a bowl's rim seed grasps as much as the
   outline does (the antipodal planner seeds only on the footprint's outline, at a fixed depth below the top).
2. **Closing line through the seen occupancy.** From the seed (the B/C contact) the line along the inward normal (jittered)
   is followed in 3D. A point is *inside* when it is both under the height map's column there and at or behind the observed
   surface seen from the camera; the far contact (A) is where the line leaves. A bowl's or mug's wall is left after its
   thickness, into the seen empty inside: a rim pinch with one finger inside, which the height map's level march turns
   into a 0-width sliver. The far normal is the cloud's where the far side is seen, the height map's gradient where it is
   not, and, on a thin wall with neither, the wall's own normal (a shell's two faces are parallel).
3. **Tests** as the antipodal planner's, with their counts in ``last_rejections``: width (no far side within the opening,
   or thinner than ``min_width_m``), friction (both contacts, the cone of ``friction_coefficient``), table (a contact lower
   than ``min_contact_height_m``, or fingers that would reach the table), collision, and top (a contact closer than
   ``grasp_depth_range_m[0]`` below the top of its column: the pad would sit on an edge).
4. **Approaches**: straight down to tilted (``max_tilt_rad`` about the closing axis, which itself may tilt out of the
   horizontal for sloped walls and lying tools). The height-map sampler of the antipodal planner contributes
   ``1 - cloud_fraction`` of the seeds (its level march is the better model of solid walls seen from one side).
5. **Distinct candidates**: in score order, a collision-free grasp is kept only when its centre is at least
   ``separation_m`` from every kept one or its closing axis differs by ``separation_rad``; so ``n_candidates`` different
   grasps come back whenever the scene offers them, not sixteen copies of the best.
6. **Task-conditioned** (``task_map``: per-pixel compatibility in [0, 1]): ``task_seed_fraction`` of the seeds are drawn
   from the compatible pixels (the map, dilated by ``task_window_px``, at least ``task_threshold``). Each grasp's task
   value is the map over its **footprint**, what the closed fingers would touch (the distal and medial phalanges at the
   touching count, pressed ``footprint_margin_m`` into the seen occupancy, read where the camera sees them), not only at its
   two contacts: the task succeeds only when every contact suits it, and a 2 cm tilted pad on a can's 8 mm top or under a
   box's wider lid touches two parts. A grasp seeded on a compatible part whose fingers also reach an incompatible one is
   backed off along its approach (``task_backoff_m``) to the first pose whose footprint is compatible: a cap, a lid or a
   can's top taken with the fingertips. The value is the candidate's ``quality["task"]``, which the selection's ranking
   blends in (with ``task_footprint`` off there is none, and the ranking reads the map at the two contacts itself). The
   returned set is filled with compatible grasps first, then the others; the list stays ordered by the geometric score.
   Without a map the planner is task-blind (no ``quality["task"]``).
7. **Every pad meets the object** (``pad_check``, on the collision-free grasps): the contact model above puts B and C at one
   point on the wrist's centre line, but in pinch mode their pads sit 17-45 mm either side of it. A bottle's cap or neck,
   or a rod, narrower than that gap passes between them, and A alone pushes it over: on 80 validation scenes such grasps
   held 14 % of the time. Each distal pad is swept from its touching pose toward the grasp centre through the seen
   occupancy; a grasp is kept when A meets the object and B or C does (``"one"``; ``"both"`` asks for all three), and one
   that meets it with a single B/C pad (held 56 % against 83 % with both) has its score scaled by ``single_pad_factor``.
8. **A top-band round for a short plan** (``top_band_below``): the closing fingertips sweep 3 cm below the pads, so on a
   low object (a wide bowl 46 mm tall) most pinches reach the table. When the rounds above found fewer than
   ``top_band_below`` candidates, one more round seeds every cloud contact in the top band of its wall
   (``top_band_depth_m`` below its column's top) and approaches straight down with a horizontal closing axis, the pose
   that reaches least far below its pads; its seeds come from the whole scene, with a task map too (the map still ranks
   them). A plan that was full is left as it was.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hal.config import check_choice, check_int, check_positive, check_range, config_to_dict
from hal.errors import ConfigError
from hal.geometry import invert
from hal.types import DepthFrame
from perception.antipodal import AntipodalPlanner, AntipodalPlannerConfig, SceneModel, _clamp, _world_points
from perception.planner import GraspCandidate, check_n_candidates, check_task_map

log = logging.getLogger(__name__)

Arrays = dict[str, NDArray[np.float64]]


@dataclass(frozen=True, kw_only=True)
class PinchPlannerConfig(AntipodalPlannerConfig):
    """Config of :class:`PinchPlanner`: the antipodal planner's fields (some with new defaults) and the cloud's own."""

    min_width_m: float = 0.003  # a bowl's or mug's 5 mm wall is pinched (the pads meet at 0 width)
    grasp_depth_range_m: tuple[float, float] = (0.004, 0.03)  # contacts at least 4 mm below their column's top (a lid, a
    # can's top or a rim is only 6-15 mm tall); the height-map seeds draw their depth in this range
    min_contact_height_m: float = 0.012  # above the table (a lying tool's handle is 2-4 cm tall)
    max_tilt_rad: float = 0.7
    samples_per_candidate: int = 6
    cloud_fraction: float = 0.75  # share of the seeds drawn on the point cloud (the rest on the height map's outline)
    max_axis_elevation_rad: float = 0.45  # the closing axis may leave the horizontal this far (flared bowls, sloped walls)
    normal_step_px: int = 3  # normals from neighbours this many cloud pixels apart (x cloud_stride_px image pixels)
    max_normal_jump_m: float = 0.012  # neighbours further apart than this are across a silhouette: no normal there
    march_step_m: float = 0.002  # step along the closing line (the width's resolution)
    entry_within_m: float = 0.006  # the closing line must be inside within this distance of the seed (depth noise)
    surface_margin_m: float = 0.002  # a point more than this in front of the observed surface is seen free space
    column_margin_m: float = 0.002  # ... or more than this above the height map's column
    thin_wall_m: float = 0.02  # narrower than this with no seen far side: a shell, its far face parallel to the near one
    separation_m: float = 0.01  # returned grasps are this far apart (grasp centres) ...
    separation_rad: float = 0.4  # ... or their closing axes differ by this much
    task_seed_fraction: float = 0.8  # with a task map: this share of the cloud seeds from compatible pixels
    task_threshold: float = 0.5  # a pixel (and a grasp's mean over its two contacts) is compatible from this value
    task_window_px: int = 4  # the map is read as its maximum within this many pixels (as the selection's ranking reads it)
    weight_centering: float = 0.15  # a rim or a handle is far from the footprint's centre and still a grasp
    # the task footprint (with a task map): where the closed distal pads would touch, not only the two contact points
    task_footprint: bool = True
    footprint_margin_m: float = 0.0025  # a pad point this close to the seen occupancy (toward the grasp centre) touches
    footprint_seen_tol_m: float = 0.01  # ... and is read on the map where it lies this close to the observed surface
    footprint_min_points: int = 3  # fewer seen touching points than this: the two contacts' reading stands
    # every finger's pad must meet the object (B and C straddle the centre line 17-45 mm out in pinch mode)
    pad_check: str = "one"  # "off", "one" (A and B or C) or "both" (A, B and C)
    pad_min_points: int = 2  # points of a pad's volume inside the seen occupancy for it to meet the object
    single_pad_factor: float = 0.7  # the score of a grasp whose pads meet the object with A and only one of B, C (0.4-0.7
    # gave the same top candidates on the validation scenes of docs/benchmarks.md)
    # the top-band round: when the sampling rounds found fewer than this many candidates, one more round draws every cloud
    # contact in the top band of its wall, ``top_band_depth_m`` below the column's top, approached straight down with a
    # horizontal closing axis. The closing fingertips sweep 3 cm below the pads, and a tilt of 0.05 rad lowers the open
    # hand's outer fingers (6 cm out) by another 3 mm: on a 46 mm bowl only a rim pinch near the top and straight down
    # clears the table. 0: never
    top_band_below: int = 8
    top_band_depth_m: tuple[float, float] = (0.004, 0.009)
    task_backoff_m: tuple[float, ...] = (0.004, 0.008, 0.012, 0.016)  # wrist back-offs along the approach tried when a
    # compatible seed's pads also touch an incompatible part (a pad 2 cm long on an 8 mm can top or lid reaches the body)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("cloud_fraction", self.cloud_fraction, 0.0, 1.0)
        check_range("max_axis_elevation_rad", self.max_axis_elevation_rad, 0.0, math.pi / 3)
        for name in ("normal_step_px", "task_window_px"):
            v = getattr(self, name)
            check_int(name, v, low=1 if name == "normal_step_px" else 0)
        for name in ("max_normal_jump_m", "march_step_m", "thin_wall_m"):
            check_positive(name, getattr(self, name))
        for name in ("entry_within_m", "surface_margin_m", "column_margin_m", "separation_m", "separation_rad"):
            check_positive(name, getattr(self, name), allow_zero=True)
        check_range("task_seed_fraction", self.task_seed_fraction, 0.0, 1.0)
        check_range("task_threshold", self.task_threshold, 0.0, 1.0)
        for name in ("footprint_margin_m", "footprint_seen_tol_m"):
            check_positive(name, getattr(self, name))
        check_int("footprint_min_points", self.footprint_min_points, low=1)
        check_choice("pad_check", self.pad_check, ("off", "one", "both"))
        check_int("pad_min_points", self.pad_min_points, low=1)
        check_range("single_pad_factor", self.single_pad_factor, 0.0, 1.0)
        for v in self.task_backoff_m:
            check_range("task_backoff_m", v, 0.0, 0.05)
        check_int("top_band_below", self.top_band_below, low=0)
        lo, hi = self.top_band_depth_m
        check_range("top_band_depth_m[0]", lo, 0.0, 0.05)
        check_range("top_band_depth_m[1]", hi, lo, 0.05)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "pinch", **config_to_dict(self)}


@dataclass(frozen=True, eq=False)
class CloudModel:
    """The object points of one frame with their normals (world frame) and pixels (exposed for tests and pictures)."""

    points_world: NDArray[np.float64]  # (N, 3) object points with a valid normal
    normals_world: NDArray[np.float64]  # (N, 3) unit, toward the camera
    pixels: NDArray[np.int64]  # (N, 2) (u, v) in the full image
    grid: NDArray[np.int64]  # (H', W') the point of each cloud pixel, -1 where none (the far contacts' lookups)


class PinchPlanner(AntipodalPlanner):
    """3-Finger pinch grasps on the height map and the point cloud; see the module text."""

    config_class = PinchPlannerConfig
    name = "pinch"

    config: PinchPlannerConfig
    _MARCH_BLOCKS = (16, 28, 40, 56)  # the closing line's samples are taken up to these steps, then to the full opening

    def __init__(self, config: PinchPlannerConfig | None = None) -> None:
        super().__init__(config if config is not None else PinchPlannerConfig())
        self._pad_cache: dict[int, tuple[list[NDArray[np.float64]], NDArray[np.float64]]] = {}  # see _pad_profiles

    def __repr__(self) -> str:
        return f"PinchPlanner(max_width={self.max_width_m:.3f} m, mu={self.config.friction_coefficient})"

    # ---------------------------------------------------------------- the cloud

    def cloud_model(self, frame: DepthFrame, scene: SceneModel) -> CloudModel:
        """Object points with normals from the inpainted depth image of ``scene``."""
        cfg = self.config
        s, k = cfg.cloud_stride_px, cfg.normal_step_px
        T_wc = np.asarray(frame.T_world_camera, dtype=np.float64)
        planes, zw = scene.cloud_camera, scene.cloud_world_z  # (3, H', W') camera frame, (H', W') world heights
        h, w = planes.shape[1:]
        # the pixels that can have a normal, first: k cloud pixels from the border, no jump in depth to the neighbours k
        # pixels either side (an object's silhouette), in front of the camera, at an object's height above the table
        ok = np.zeros((h, w), dtype=bool)
        ok[k:-k, k:-k] = True
        jump = 2.0 * cfg.max_normal_jump_m
        Z = planes[2]
        du_z = np.zeros((h, w))
        dv_z = np.zeros((h, w))
        du_z[:, k:-k] = Z[:, 2 * k:] - Z[:, : -2 * k]
        dv_z[k:-k, :] = Z[2 * k:, :] - Z[: -2 * k, :]
        ok &= (np.abs(du_z) < jump) & (np.abs(dv_z) < jump) & (Z > 1e-3)
        rel = zw - scene.table_z_m
        ok &= (rel > cfg.object_min_height_m) & (rel < cfg.max_object_height_m)
        flat = np.flatnonzero(ok)
        # the normal there: the cross product of the central differences (only at these pixels, a tenth of the image)
        P = planes.reshape(3, -1)
        du = (np.take(P, flat + k, axis=1) - np.take(P, flat - k, axis=1)).T
        dv = (np.take(P, flat + k * w, axis=1) - np.take(P, flat - k * w, axis=1)).T
        n = np.cross(du, dv)
        nn = np.linalg.norm(n, axis=-1)
        n = n / np.maximum(nn, 1e-12)[:, None]
        n *= np.where(np.einsum("nk,kn->n", n, np.take(P, flat, axis=1)) > 0, -1.0, 1.0)[:, None]  # toward the camera
        good = np.flatnonzero(nn > 1e-12)
        flat, n = flat[good], n[good]
        nw = np.einsum("ij,nj->ni", T_wc[:3, :3], n)
        rows, cols = np.divmod(flat, w)
        pix = np.stack([cols * s, rows * s], axis=1).astype(np.int64)
        Pw = _world_points(T_wc, planes, flat)
        grid = np.full((h, w), -1, dtype=np.int64)
        grid.reshape(-1)[flat] = np.arange(len(flat))
        return CloudModel(points_world=Pw, normals_world=nw, pixels=pix, grid=grid)

    # ---------------------------------------------------------------- planning

    def plan(self, frame: DepthFrame, *, n_candidates: int, seed: int, task_map: Any = None) -> list[GraspCandidate]:
        check_n_candidates(n_candidates)
        tm = check_task_map(task_map, frame)
        self.last_rejections = self._new_rejections()
        self.last_rejections["top"] = 0
        self.last_rejections["pads"] = 0
        if n_candidates == 0:
            return []
        scene = self.scene_model(frame)
        if scene is None:
            log.info("planner: no object above the table in frame %d", frame.seq)
            self.last_rejections["no_object"] = 1
            return []
        cloud = self.cloud_model(frame, scene)
        cfg = self.config
        # the map two ways: eroded where a contact is seen (the seed, B/C: well inside a compatible region, so a pinch just
        # below a cap does not read as one on it) and dilated where it is usually hidden (A, behind the object: its pixel
        # shows the surface in front of it, often a neighbour of the compatible region)
        maps: tuple[NDArray[np.float32], NDArray[np.float32]] | None = None
        if tm is not None:
            kk = np.ones((2 * cfg.task_window_px + 1,) * 2, np.uint8)
            eroded = np.asarray(cv2.erode(tm, np.ones((3, 3), np.uint8)), dtype=np.float32)
            dilated = np.asarray(cv2.dilate(tm, kk), dtype=np.float32) if cfg.task_window_px > 0 else tm
            maps = (eroded, dilated)
        rng = np.random.default_rng(seed)
        seeds = self._seed_pools(cloud, tm, scene.table_z_m)  # the same for every round of this plan
        pools: list[Arrays] = []
        kept: list[int] = []
        kept_pool: Arrays = {}
        n_total = 0
        for r in range(cfg.max_rounds + 1):
            if r == cfg.max_rounds:  # the top-band round, only where the others left the scene short
                if n_total >= min(n_candidates, cfg.top_band_below):
                    break
                band: tuple[float, float] | None = cfg.top_band_depth_m
            else:
                band = None
            n = cfg.samples_per_candidate * n_candidates
            n_cloud = n if band is not None else int(round(cfg.cloud_fraction * n))
            # seeds from the map itself: a compatible band can be 3 pixels tall (a can's top seen from 70 degrees up)
            parts = [b for b in (self._sample_cloud(scene, frame, cloud, seeds, rng, n_cloud, top_band=band),
                                 self._sample(scene, rng, n - n_cloud) if n - n_cloud > 0 else None) if b is not None]
            if not parts:
                continue
            batch = _concat(parts)
            m = len(batch["score"])
            batch["task"] = np.zeros(m)
            if maps is not None and tm is not None:
                batch["task"] = self._task_values(frame, maps, batch)
                if cfg.task_footprint:
                    self._fit_footprint(scene, frame, tm, batch)
                    batch["q_task"] = batch["task"].copy()  # the candidate's quality["task"]: what the ranking blends in
            if cfg.pad_check != "off":
                batch["q_pads"] = np.ones(m)  # set when the pads are checked (with the collision test)
            batch["free"] = np.zeros(m)  # collision-free (once checked)
            batch["checked"] = np.zeros(m)
            pools.append(batch)
            pool = _concat(pools)
            kept, kept_pool = self._select(scene, frame, pool, n_candidates, maps is not None)
            pools = [kept_pool]  # what survived the collision check (checked once) stays; the rest was tried
            n_total = len(kept)
            if n_total >= n_candidates:
                break
        if n_total == 0:
            return []
        c = kept_pool
        order = sorted(kept, key=lambda i: (-c["score"][i], i))[:n_candidates]
        return self._candidates(c, order)

    def _select(self, scene: SceneModel, frame: DepthFrame, pool: Arrays, n_wanted: int,
                task_first: bool) -> tuple[list[int], Arrays]:
        """Collision-check ``pool`` in score order (task-compatible first with a map) and keep up to ``n_wanted`` distinct
        free grasps. Returns the kept indices into the returned pool, which holds only collision-free grasps."""
        cfg = self.config
        score = pool["score"]
        compatible = pool["task"] >= cfg.task_threshold if task_first else np.zeros(len(score), dtype=bool)
        order = np.lexsort((-score, ~compatible))  # compatible first, then by score
        # the first of each (centre cell, axis bin) only: near-copies of a better grasp are never checked (cheap, exact
        # separation is enforced below on what survives)
        keys = self._keys(pool)[order]
        order = order[_first_of_each(keys)]
        free = pool["free"].astype(bool)
        done = pool["checked"].astype(bool)
        kept: list[int] = []
        pos = 0
        while pos < len(order) and len(kept) < n_wanted:
            chunk = order[pos: pos + max(32, 2 * (n_wanted - len(kept)))]
            pos += len(chunk)
            chunk = chunk[self._distinct_from(pool, chunk, kept)]  # only grasps distinct from the kept are worth a check
            todo = chunk[~done[chunk]]
            if len(todo):
                free[todo] = self._collision_free(scene, frame, pool["T"][todo], pool["count"][todo])
                self._check_pads(scene, frame, pool, todo[free[todo]], free)
                done[todo] = True
            cand = chunk[free[chunk]]
            if len(cand) == 0:
                continue
            # in order, each is kept unless one kept before it in this chunk is near it: those kept before the chunk are
            # already apart from all of them (the filter above)
            near = ~self._distinct_pairs(pool, cand, cand)  # (c, c) symmetric
            blocked = np.zeros(len(cand), dtype=bool)
            for j in range(len(cand)):
                if len(kept) >= n_wanted:
                    break
                if not blocked[j]:
                    kept.append(int(cand[j]))
                    blocked |= near[j]
        # the checked free ones stay for the next round (never checked twice)
        keep_idx = np.flatnonzero(free & done)
        remap = {int(old): new for new, old in enumerate(keep_idx)}
        out = {k: v[keep_idx] for k, v in pool.items()}
        out["free"] = np.ones(len(keep_idx))
        out["checked"] = np.ones(len(keep_idx))
        return [remap[i] for i in kept], out

    def _keys(self, pool: Arrays) -> NDArray[np.int64]:
        cfg = self.config
        sep_rad = max(cfg.separation_rad, 1e-3)
        cell = np.floor(pool["center"] / max(cfg.separation_m, 1e-4))
        ax = pool["axis"]
        yaw = np.floor((np.arctan2(ax[:, 1], ax[:, 0]) + math.pi) / sep_rad)
        elev = np.floor((np.arcsin(np.clip(ax[:, 2], -1.0, 1.0)) + math.pi / 2) / sep_rad)
        return np.concatenate([cell, yaw[:, None], elev[:, None]], axis=1).astype(np.int64)

    def _distinct_from(self, pool: Arrays, idx: NDArray[np.int64], kept: list[int]) -> NDArray[np.bool_]:
        """(len(idx),) True where the grasp is far enough (centre or axis) from every kept one."""
        if not kept:
            return np.ones(len(idx), dtype=bool)
        return np.asarray(np.all(self._distinct_pairs(pool, idx, np.asarray(kept)), axis=1))

    def _distinct_pairs(self, pool: Arrays, a: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.bool_]:
        """(len(a), len(b)) True where grasps a_i and b_j are far enough apart: centres ``separation_m`` or closing axes
        ``separation_rad``."""
        ca, cb = pool["center"][a], pool["center"][b]
        # per coordinate, (len(a), len(b)) each (a broadcast over a last axis of 3 runs numpy's inner loop 3 at a time); the
        # sum in einsum's order
        d2 = np.square(ca[:, 0:1] - cb[None, :, 0])
        d2 += np.square(ca[:, 1:2] - cb[None, :, 1])
        d2 += np.square(ca[:, 2:3] - cb[None, :, 2])
        near = d2 < self.config.separation_m ** 2
        # einsum over (3, n) operands: no BLAS threads, a SIMD inner loop
        same = np.einsum("ki,kj->ij", pool["axis"][a].T, pool["axis"][b].T) > math.cos(self.config.separation_rad)
        return np.asarray(~(near & same))

    def _task_values(self, frame: DepthFrame, maps: tuple[NDArray[np.float32], NDArray[np.float32]],
                     batch: Arrays) -> NDArray[np.float64]:
        """Mean of the map at the two contacts' pixels (eroded at B/C, dilated at A; see plan); 0 outside the image."""
        T_cw = invert(np.asarray(frame.T_world_camera, dtype=np.float64))
        K = frame.intrinsics.K
        h, w = maps[0].shape
        vals = []
        for key, tmd in (("p_bc", maps[0]), ("p_a", maps[1])):
            pc = batch[key] @ T_cw[:3, :3].T + T_cw[:3, 3]
            z = np.maximum(pc[:, 2], 1e-6)
            u = np.floor(K[0, 0] * pc[:, 0] / z + K[0, 1] * pc[:, 1] / z + K[0, 2]).astype(np.int64)
            v = np.floor(K[1, 1] * pc[:, 1] / z + K[1, 2]).astype(np.int64)
            inside = (pc[:, 2] > 1e-3) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
            vals.append(np.where(inside, tmd[np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)], 0.0))
        return np.asarray(0.5 * (vals[0] + vals[1]), dtype=np.float64)

    def _footprint(self, scene: SceneModel, frame: DepthFrame, tm: NDArray[np.float32], T: NDArray[np.float64],
                   width: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """The task map over where each grasp's closed fingers would touch: (mean, number of points read).

        The distal and medial phalanges' volume at the touching count (perception.gripper_model), moved
        ``footprint_margin_m`` toward the grasp centre, is tested against the seen occupancy (as the closing line is); the
        touching points that lie on the observed surface are read on the map at their own pixels (a hidden one would read
        the surface in front of it, often another part, and is left out). The task succeeds only when everything the hand
        touches suits it, which two contact points cannot tell: a 2 cm pad on a box's body under its 2 mm wider lid, or on a
        can's 8 mm top, touches both parts."""
        cfg = self.config
        m = len(T)
        if m == 0:
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        pts, is_a = self.geometry.finger_points_at(width, per_axis=4)  # (m, P, 3) wrist frame, distal and medial
        inward = np.where(is_a, -cfg.footprint_margin_m, cfg.footprint_margin_m)  # toward the grasp centre
        world, cam = self._wrist_to_world_and_camera(frame, T, pts[..., 0] + inward[None, :], pts[..., 1], pts[..., 2])
        touching, pixel, obs = self._inside_at_pixels(scene, frame, *world, *cam)
        read = touching & (np.abs(cam[2] - obs) < cfg.footprint_seen_tol_m)  # ... and seen where it touches
        n = read.sum(axis=1)
        mean = np.where(n > 0, np.where(read, np.take(tm.reshape(-1), pixel), 0.0).sum(axis=1) / np.maximum(n, 1), 0.0)
        return np.asarray(mean, dtype=np.float64), np.asarray(n, dtype=np.int64)

    def _fit_footprint(self, scene: SceneModel, frame: DepthFrame, tm: NDArray[np.float32], batch: Arrays) -> None:
        """Read each grasp's task value over its pads' footprint (in place of its two contacts where enough of it is
        seen), and back off along the approach a compatible seed whose pads also reach an incompatible part, to the first
        back-off in ``task_backoff_m`` that leaves them on compatible parts only (a cap, a lid or a can's top taken with
        the fingertips)."""
        cfg = self.config
        contact_ok = batch["task"] >= cfg.task_threshold
        mean, n = self._footprint(scene, frame, tm, batch["T"], batch["width"])
        have = n >= cfg.footprint_min_points
        batch["task"] = np.where(have, mean, batch["task"])
        # only a seed on a compatible part is worth moving: its fingers reach an incompatible one too
        todo = np.flatnonzero(contact_ok & have & (mean < 0.99))
        for back in cfg.task_backoff_m:
            if len(todo) == 0:
                break
            T = batch["T"][todo].copy()
            shift = -back * batch["approach"][todo]
            T[:, :3, 3] += shift
            mb, nb = self._footprint(scene, frame, tm, T, batch["width"][todo])
            good = (nb >= cfg.footprint_min_points) & (mb >= 0.99)
            moved = todo[good]
            batch["T"][moved] = T[good]
            for key in ("p_a", "p_bc", "center"):
                batch[key][moved] += shift[good]
            batch["task"][moved] = mb[good]
            todo = todo[~good]

    def pads_meet(self, scene: SceneModel, frame: DepthFrame, T: NDArray[np.float64], width: NDArray[np.float64]
                  ) -> NDArray[np.bool_]:
        """(m, 3): whether the distal pad of finger A, B and C would meet the seen occupancy while closing on each grasp.

        The planner's contact model puts B and C's pads at one point on the wrist's centre line, but in pinch mode their
        pads sit 17-45 mm either side of it (the URDF's palm joints): an object narrower than that gap there (a bottle's
        cap or neck, a thin handle across the approach) passes between them, and A, alone, pushes it over. Each pad's
        volume at the touching count is swept toward the grasp centre (``footprint_margin_m`` up to half the width past its
        contact) and tested against the seen occupancy; a pad meets the object where ``pad_min_points`` of its points
        fall inside."""
        cfg = self.config
        m = len(T)
        met = np.zeros((m, 3), dtype=bool)
        if m == 0:
            return met
        # 5 points along each edge of the distal box: 1 cm apart along the 4 cm pad, so a 6 mm lid or a rim is not missed
        per_axis = 5  # 125 points per pad
        groups, inward = self._pad_profiles(per_axis)
        # each point's sweep runs along wrist x: from footprint_margin_m in, by t (0, 1/2, 1) times half the width in.
        # Every third point of a pad first (spread over it: one in three of the points inside is among them), the others
        # only for the pads those left short of pad_min_points; the two counts added are the count over all the points.
        # Per group, each wrist-frame coordinate as (m * 3, points of the group): row 3 i + k is grasp i's pad k, so the
        # loop below takes whole rows (a fancy index over three axes per sweep step costs more than the arithmetic)
        by_group = []
        for prof in groups:  # (M, 3 coordinates, 3 pads, points)
            xyz = self.geometry.interpolate_profile(width, prof)  # (m, 3 coordinates, 3 pads, points)
            px = xyz[:, 0] + cfg.footprint_margin_m * inward[None, :, None]
            by_group.append([px.reshape(3 * m, -1), xyz[:, 1].reshape(3 * m, -1), xyz[:, 2].reshape(3 * m, -1)])
        # a pad's sweep is the same for all its points: one value per (grasp, pad), rows grasp-major as above
        dx_pad = (inward[None, :] * (0.5 * width)[:, None]).reshape(-1)
        M, oc = self._wrist_in_camera(frame, T)
        rows = np.arange(m)
        for t in (0.0, 0.5, 1.0):  # most pads meet the object where they touch: sweep further only the grasps that have not
            r, k = np.nonzero(~met[rows])  # the (grasp, pad) pairs still open
            r = rows[r]
            counts = np.zeros(len(r), dtype=np.int64)
            for g, (gx, gy, gz) in enumerate(by_group):
                todo = np.arange(len(r)) if g == 0 else np.flatnonzero(counts < cfg.pad_min_points)
                if len(todo) == 0:
                    break
                rr = r[todo]
                row = 3 * rr + k[todo]
                px = np.take(gx, row, axis=0)
                px += t * dx_pad[row][:, None]
                world, cam = self._to_world_and_camera(T[rr], M[rr], oc[rr], px, np.take(gy, row, axis=0),
                                                       np.take(gz, row, axis=0))
                counts[todo] += self._inside_xyz(scene, frame, *world, *cam).sum(axis=1)
            met[r, k] = counts >= cfg.pad_min_points
            rows = rows[~met[rows].all(axis=1)]
            if len(rows) == 0:
                break
        return met

    def _pad_profiles(self, per_axis: int) -> tuple[list[NDArray[np.float64]], NDArray[np.float64]]:
        """The distal pads' points at every profile sample, arranged for :meth:`pads_meet`: per group of points (every
        third one, then the others) an (M, 3 coordinates, 3 pads A B C, points) array; and each pad's closing direction
        along wrist x (A closes along -x, B and C along +x: wrist x points from B/C toward A). Built once per planner."""
        cached = self._pad_cache.get(per_axis)
        if cached is not None:
            return cached
        profile, _ = self.geometry.points_profile(per_axis=per_axis, distal_only=True)  # (M, P, 3)
        finger = self.geometry.finger_of_points(per_axis=per_axis, distal_only=True)
        q = per_axis ** 3
        if np.bincount(finger, minlength=3).tolist() != [q, q, q]:
            raise ConfigError("pad_check", "needs one distal collision box per finger in the gripper's URDF",
                              hint="set pad_check: off for a gripper description with another finger layout")
        by_pad = np.argsort(finger, kind="stable").reshape(3, q)  # pad k's points
        first = np.arange(0, q, 3)
        groups = [np.ascontiguousarray(profile[:, by_pad[:, g]].transpose(0, 3, 1, 2))
                  for g in (first, np.setdiff1d(np.arange(q), first))]
        out = (groups, np.where(finger[by_pad[:, 0]] == 0, -1.0, 1.0))
        self._pad_cache[per_axis] = out
        return out

    def _check_pads(self, scene: SceneModel, frame: DepthFrame, pool: Arrays, idx: NDArray[np.int64],
                    free: NDArray[np.bool_]) -> None:
        """The ``pad_check`` on the collision-free grasps ``idx`` of ``pool`` (the costlier test, on fewer): those whose pads
        fail it are no longer ``free``; one meeting with only one of B and C (it holds 0.56 of the time against 0.83 with
        both, on the validation scenes of docs/benchmarks.md) has its score scaled by ``single_pad_factor``, and
        ``q_pads`` is 1 with both, 0.5 with one."""
        cfg = self.config
        if cfg.pad_check == "off" or len(idx) == 0:
            return
        met = self.pads_meet(scene, frame, pool["T"][idx], pool["width"][idx])
        both = met[:, 1] & met[:, 2]
        good = met[:, 0] & (both if cfg.pad_check == "both" else met[:, 1] | met[:, 2])
        self._reject("pads", int(np.sum(~good)))
        free[idx[~good]] = False
        pool["q_pads"][idx] = np.where(both, 1.0, 0.5)
        pool["score"][idx] *= np.where(both, 1.0, cfg.single_pad_factor)

    @staticmethod
    def _wrist_to_world_and_camera(frame: DepthFrame, T: NDArray[np.float64], px: NDArray[np.float64],
                                   py: NDArray[np.float64], pz: NDArray[np.float64]
                                   ) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
        """Points given in each grasp's wrist frame, (m, P) per coordinate, in the world and camera frames: ([x, y, z],
        [x, y, z]), (m, P) each (one coordinate at a time: numpy's inner loops over a last axis of 3 are slow)."""
        return PinchPlanner._to_world_and_camera(T, *PinchPlanner._wrist_in_camera(frame, T), px, py, pz)

    @staticmethod
    def _wrist_in_camera(frame: DepthFrame, T: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Each grasp's wrist frame in the camera frame: rotations (m, 3, 3) and origins (m, 3)."""
        T_cw = invert(np.asarray(frame.T_world_camera, dtype=np.float64))
        return np.matmul(T_cw[:3, :3], T[:, :3, :3]), T[:, :3, 3] @ T_cw[:3, :3].T + T_cw[:3, 3]

    @staticmethod
    def _to_world_and_camera(T: NDArray[np.float64], M: NDArray[np.float64], oc: NDArray[np.float64], px: NDArray[np.float64],
                             py: NDArray[np.float64], pz: NDArray[np.float64]
                             ) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
        """:meth:`_wrist_to_world_and_camera` given the wrists in the camera frame (:meth:`_wrist_in_camera`), which a
        caller transforming many batches of the same grasps computes once."""
        world = [T[:, i:i + 1, 0] * px + T[:, i:i + 1, 1] * py + T[:, i:i + 1, 2] * pz + T[:, i:i + 1, 3] for i in range(3)]
        cam = [M[:, i:i + 1, 0] * px + M[:, i:i + 1, 1] * py + M[:, i:i + 1, 2] * pz + oc[:, i:i + 1] for i in range(3)]
        return world, cam

    def _sample_cloud(self, scene: SceneModel, frame: DepthFrame, cloud: CloudModel, seeds: _SeedPools,
                      rng: np.random.Generator, n: int, *, top_band: tuple[float, float] | None = None) -> Arrays | None:
        """Grasps seeded on the cloud (drawn from ``seeds``): width, friction and top tests passed, scored (not yet
        collision-checked). With ``top_band`` (depths below the column's top) every seed on a wall is moved up or down
        it into that band, as the seeds on a rim's or lid's edge always are."""
        cfg = self.config
        cone = math.atan(cfg.friction_coefficient)
        emax = cfg.max_axis_elevation_rad
        if n <= 0 or len(seeds.eligible[0]) == 0:
            if n > 0:
                self._reject("no_normal", n)
            return None
        # the top-band round draws from the whole scene: a short task-conditioned plan has already spent its rounds on the
        # task's regions (a bowl's body, whose pinches all reach the table), and the ranking still reads the map
        pick = self._draw_seeds(seeds, rng, n, task_first=top_band is None)
        p1 = cloud.points_world[pick]
        n1 = cloud.normals_world[pick]
        d0 = -n1
        yaw = np.arctan2(d0[:, 1], d0[:, 0]) + rng.uniform(-cfg.axis_jitter_rad, cfg.axis_jitter_rad, n) * 0.5
        # the closing axis as near the horizontal as the friction cone at the seed allows: a tilted axis lowers one open
        # finger by half the opening times its sine (4 cm at 25 degrees), into the table beside a low object
        e0 = np.arcsin(np.clip(d0[:, 2], -1.0, 1.0))
        elev = np.sign(e0) * np.maximum(0.0, np.abs(e0) - 0.7 * cone) + rng.uniform(-0.05, 0.05, n)
        elev = np.clip(elev, -emax, emax)
        d = np.stack([np.cos(elev) * np.cos(yaw), np.cos(elev) * np.sin(yaw), np.sin(elev)], axis=1)
        ang1 = np.arccos(np.clip(np.einsum("ij,ij->i", d, d0), -1.0, 1.0))
        ok = ang1 <= cone
        self._reject("friction", np.sum(~ok))
        # contacts on a column's top edge: the pad would half hang over it
        z_top1 = self._column_top(scene, p1, d)
        table = scene.table_z_m
        low = ok & (p1[:, 2] < table + cfg.min_contact_height_m)
        self._reject("table", np.sum(low))
        ok &= ~low
        # a seed in the top band of its column (a rim's or lid's edge, where the normal mixes top and side) is moved down
        # its wall to a contact depth drawn in grasp_depth_range_m (at most 1.5 cm), the wall taken as vertical there:
        # foreshortened side walls leave the edges most of the seeds, and a pad on an edge holds nothing
        lo_d, hi_d = cfg.grasp_depth_range_m
        band_lo, band_hi = (lo_d, max(lo_d, min(hi_d, 0.015))) if top_band is None else top_band
        top = ok & (p1[:, 2] > z_top1 - lo_d) if top_band is None else ok.copy()
        h1 = np.linalg.norm(n1[:, :2], axis=1)
        movable = top & (h1 > 0.3)
        self._reject("top", np.sum(top & ~movable))
        ok &= ~(top & ~movable)
        if np.any(movable):
            mv = np.flatnonzero(movable)
            p1 = p1.copy()
            p1[mv, 2] = z_top1[mv] - rng.uniform(band_lo, band_hi, len(mv))
            # the wall's normal there: the height map's gradient (the edge's own normal mixes in the top, and at a corner
            # the neighbouring side); the closing axis along it, jittered, and the friction test against it
            g = self._grad_at(scene, p1[mv, :2])
            gn = np.linalg.norm(g, axis=1)
            n1 = n1.copy()
            n1[mv, :2] = -g / np.maximum(gn, 1e-9)[:, None]
            n1[mv, 2] = 0.0
            a = np.arctan2(-n1[mv, 1], -n1[mv, 0]) + rng.uniform(-0.5, 0.5, len(mv)) * cfg.axis_jitter_rad
            d = d.copy()
            d[mv] = np.stack([np.cos(a), np.sin(a), np.zeros(len(mv))], axis=1)
            ang1 = ang1.copy()
            ang1[mv] = np.arccos(np.clip(np.einsum("ij,ij->i", d[mv], -n1[mv]), -1.0, 1.0))
            bad = np.zeros(len(p1), dtype=bool)
            bad[mv] = (gn < 0.5) | (ang1[mv] > cone)
            self._reject("friction", np.sum(bad & ok))
            ok &= ~bad
            low = ok & (p1[:, 2] < table + cfg.min_contact_height_m)
            self._reject("table", np.sum(low))
            ok &= ~low
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            return None
        p1, n1, d, ang1 = p1[idx], n1[idx], d[idx], ang1[idx]
        m = len(idx)
        # march along the closing line through the seen occupancy, from entry_within_m outside the seed (depth noise, a
        # moved seed in front of a sloped wall) to the first two free samples after the entry
        step = cfg.march_step_m
        back = cfg.entry_within_m
        n_steps = int(math.ceil((self.max_width_m + 2 * back) / step)) + 2
        T_cw = invert(np.asarray(frame.T_world_camera, dtype=np.float64))
        start = p1 - back * d
        k_entry_max = max(1, int(2 * back / step))
        k_in, k_out, entered, left = self._march_cloud(scene, frame, start, d, T_cw, n_steps, k_entry_max)
        width = (k_out - k_in) * step  # between the boundaries: before the first inside sample, before the first outside one
        p1 = start + (k_in * step)[:, None] * d
        ok = entered & left & (width >= cfg.min_width_m) & (width <= self.max_width_m)
        self._reject("width", m - int(np.sum(ok)))
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            return None
        p1, n1, d, ang1, width = p1[idx], n1[idx], d[idx], ang1[idx], width[idx]
        p2 = p1 + width[:, None] * d
        n2, assumed = self._far_normals(scene, frame, cloud, p2, d, n1, width, T_cw)
        ang2 = np.arccos(np.clip(np.einsum("ij,ij->i", d, n2), -1.0, 1.0))
        z_top2 = self._column_top(scene, p2, -d)
        ok = ang2 <= cone
        self._reject("friction", np.sum(~ok))
        top = ok & (p2[:, 2] > z_top2 - cfg.grasp_depth_range_m[0])
        self._reject("top", np.sum(top))
        ok &= ~top
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            return None
        p1, d, ang1, ang2, width, p2, assumed = p1[idx], d[idx], ang1[idx], ang2[idx], width[idx], p2[idx], assumed[idx]
        return self._poses(scene, rng, p1, p2, d, width, np.maximum(ang1, ang2), assumed,
                           max_tilt_rad=cfg.max_tilt_rad if top_band is None else 0.0)

    def _march_cloud(self, scene: SceneModel, frame: DepthFrame, start: NDArray[np.float64], d: NDArray[np.float64],
                     T_cw: NDArray[np.float64], n_steps: int, k_entry_max: int
                     ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_]]:
        """The march along start + t d, t = (k + 1/2) march_step_m, k < n_steps, through the seen occupancy: per line the
        first inside sample within the first ``k_entry_max`` (k_in; entered: there is one) and the first k > k_in where two
        samples in a row are outside (k_out; left: there is one). Samples are taken in blocks, each only on the lines not
        yet decided: most lines leave within 30 steps, and the test of every sample to the full opening was most of the
        cloud sampler's time."""
        step = self.config.march_step_m
        m = len(start)
        t = (np.arange(n_steps) + 0.5) * step
        # the line in the camera frame is linear in t too: P0 + t D
        P0 = np.einsum("ij,mj->mi", T_cw[:3, :3], start) + T_cw[:3, 3]
        D = np.einsum("ij,mj->mi", T_cw[:3, :3], d)
        inside = np.zeros((m, n_steps), dtype=bool)
        k_in = np.zeros(m, dtype=np.int64)
        k_out = np.zeros(m, dtype=np.int64)
        entered = np.zeros(m, dtype=bool)
        left = np.zeros(m, dtype=bool)
        active = np.arange(m)
        e0 = 0
        for e1 in (*self._MARCH_BLOCKS, n_steps):
            e1 = min(max(e1, k_entry_max + 1), n_steps)
            if e1 <= e0:
                continue
            a = active
            inside[a, e0:e1] = self._inside_lines(scene, frame, start[a], d[a], P0[a], D[a], t[e0:e1])
            if e0 == 0:
                entered[a] = inside[a, :k_entry_max].any(axis=1)
                k_in[a] = np.argmax(inside[a, :k_entry_max], axis=1)
            # leaving needs two free samples in a row (one noisy pixel is no far side): pairs starting in [lo, e1 - 1)
            lo = max(e0 - 1, 0)
            out_after = ~inside[a, lo:e1] & (np.arange(lo, e1)[None, :] > k_in[a, None])
            out2 = out_after[:, :-1] & out_after[:, 1:]
            found = out2.any(axis=1)
            k_out[a[found]] = lo + np.argmax(out2[found], axis=1)
            left[a[found]] = True
            active = a[~found & entered[a]]
            e0 = e1
            if len(active) == 0 or e0 >= n_steps:
                break
        return k_in, k_out, entered, left

    def _inside_lines(self, scene: SceneModel, frame: DepthFrame, start: NDArray[np.float64], d: NDArray[np.float64],
                      P0: NDArray[np.float64], D: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(m, len(t)) :meth:`_inside_xyz` at start + t d (world; P0 + t D in the camera frame), one coordinate at a time."""
        x = start[:, 0:1] + t[None, :] * d[:, 0:1]
        y = start[:, 1:2] + t[None, :] * d[:, 1:2]
        z = start[:, 2:3] + t[None, :] * d[:, 2:3]
        pc0 = P0[:, 0:1] + t[None, :] * D[:, 0:1]
        pc1 = P0[:, 1:2] + t[None, :] * D[:, 1:2]
        pc2 = P0[:, 2:3] + t[None, :] * D[:, 2:3]
        return self._inside_xyz(scene, frame, x, y, z, pc0, pc1, pc2)

    def _inside_xyz(self, scene: SceneModel, frame: DepthFrame, x: NDArray[np.float64], y: NDArray[np.float64],
                    z: NDArray[np.float64], pc0: NDArray[np.float64], pc1: NDArray[np.float64], pc2: NDArray[np.float64]
                    ) -> NDArray[np.bool_]:
        """Whether points, given one coordinate array at a time, world (x, y, z) and camera (pc0, pc1, pc2), are inside the
        seen occupancy: under the height map's column *and* at or behind the observed surface."""
        return self._inside_at_pixels(scene, frame, x, y, z, pc0, pc1, pc2)[0]

    def _inside_at_pixels(self, scene: SceneModel, frame: DepthFrame, x: NDArray[np.float64], y: NDArray[np.float64],
                          z: NDArray[np.float64], pc0: NDArray[np.float64], pc1: NDArray[np.float64],
                          pc2: NDArray[np.float64]) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.float32]]:
        """:meth:`_inside_xyz`, with each point's flat pixel index and the observed depth there (what the task footprint
        reads the map with)."""
        cfg = self.config
        under = z <= self._heights(scene, x, y) + cfg.column_margin_m
        inimg, pixel, obs = self._pixels(scene, frame, pc0, pc1, pc2)
        return np.asarray(under & inimg & (obs > 0) & (pc2 >= obs - cfg.surface_margin_m)), pixel, obs

    @staticmethod
    def _pixels(scene: SceneModel, frame: DepthFrame, pc0: NDArray[np.float64], pc1: NDArray[np.float64],
                pc2: NDArray[np.float64]) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.float32]]:
        """Camera-frame points, one coordinate at a time: whether each projects into the image, its flat pixel index (clamped
        into the image) and the observed depth there."""
        K = frame.intrinsics.K
        zc = np.maximum(pc2, 1e-6)
        # the pixel: floor(K00 x / z + K01 y / z + K02) (the skew term only when there is one: adding 0 changes nothing);
        # the bounds tests on the unfloored value say the same, and where it is in the image truncation is the floor
        uf = np.multiply(K[0, 0], pc0)
        uf /= zc
        if K[0, 1] != 0.0:
            uf += K[0, 1] * pc1 / zc
        uf += K[0, 2]
        vf = np.multiply(K[1, 1], pc1)
        vf /= zc
        vf += K[1, 2]
        depth = scene.depth_filled
        h, w = depth.shape
        inimg = (uf >= 0) & (uf < w) & (vf >= 0) & (vf < h)
        u = _clamp(uf.astype(np.int64), 0, w - 1)  # a negative value truncates to 0 or below: clamped to 0 as its floor is
        v = _clamp(vf.astype(np.int64), 0, h - 1)
        v *= w
        v += u
        return inimg, v, np.take(depth.reshape(-1), v)

    def _column_top(self, scene: SceneModel, p: NDArray[np.float64], inward: NDArray[np.float64]) -> NDArray[np.float64]:
        """The height map's top just inside a contact (the highest of the cells 0 to 1 cell inward: a 5 mm wall is
        crossed within 2 cells)."""
        res = scene.resolution_m
        f = np.array([0.0, 0.5, 1.0])[:, None] * res  # x and y as p + (f res) inward, the arithmetic of the (n, 3) expression
        return np.asarray(self._heights(scene, p[:, 0] + f * inward[:, 0], p[:, 1] + f * inward[:, 1]).max(axis=0))

    def _draw_seeds(self, seeds: _SeedPools, rng: np.random.Generator, n: int, *, task_first: bool = True
                    ) -> NDArray[np.int64]:
        def draw(pool: tuple[NDArray[np.int64], NDArray[np.float64]], k: int) -> NDArray[np.int64]:
            idx, c = pool
            if k <= 0 or len(idx) == 0:
                return np.zeros(0, dtype=np.int64)
            return np.asarray(idx[np.minimum(np.searchsorted(c, rng.uniform(0.0, c[-1], size=k)), len(idx) - 1)])

        if seeds.compatible is None or not task_first:
            return draw(seeds.eligible, n)
        n_task = int(round(self.config.task_seed_fraction * n)) if len(seeds.compatible[0]) else 0
        return np.concatenate([draw(seeds.compatible, n_task), draw(seeds.eligible, n - n_task)]).astype(np.int64)

    def _seed_pools(self, cloud: CloudModel, tmd: NDArray[np.float32] | None, table_z: float) -> _SeedPools:
        """The cloud points a seed can be drawn from and their draw weights, once per plan."""
        cfg = self.config
        # a seed's normal must leave a closing axis within max_axis_elevation_rad of the horizontal inside its friction cone
        cone = math.atan(cfg.friction_coefficient)
        nz = cloud.normals_world[:, 2]
        eligible = np.flatnonzero(np.abs(nz) < math.sin(min(math.pi / 2, cfg.max_axis_elevation_rad + cone)))
        # weighted toward points well above the table: below ~3 cm the closing fingertips (up to 3 cm past the pads)
        # reach the table, so a low seed is mostly a wasted sample (a low object keeps its few feasible seeds)
        z = cloud.points_world[eligible, 2] - table_z
        w = np.clip((z - 0.01) / 0.03, 0.05, 1.0)
        compatible = None
        if tmd is not None:
            u, v = cloud.pixels[eligible, 0], cloud.pixels[eligible, 1]
            sel = tmd[v, u] >= cfg.task_threshold
            compatible = (eligible[sel], np.cumsum(w[sel]))
        return _SeedPools(eligible=(eligible, np.cumsum(w)), compatible=compatible)

    def _far_normals(self, scene: SceneModel, frame: DepthFrame, cloud: CloudModel, p2: NDArray[np.float64],
                     d: NDArray[np.float64], n1: NDArray[np.float64], width: NDArray[np.float64],
                     T_cw: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Outward normals at the far contacts: the cloud's where it is seen there, else the height map's gradient, else
        (a thin wall) the near face's; and whether the normal was assumed (the last case)."""
        cfg = self.config
        m = len(p2)
        n2 = np.zeros((m, 3))
        have = np.zeros(m, dtype=bool)
        # seen: the cloud point at p2's pixel lies within 4 mm of p2
        pc = p2 @ T_cw[:3, :3].T + T_cw[:3, 3]
        K = frame.intrinsics.K
        z = np.maximum(pc[:, 2], 1e-6)
        u = K[0, 0] * pc[:, 0] / z + K[0, 1] * pc[:, 1] / z + K[0, 2]
        v = K[1, 1] * pc[:, 1] / z + K[1, 2]
        s = cfg.cloud_stride_px
        grid = cloud.grid
        gi = np.clip(np.round(v / s).astype(np.int64), 0, grid.shape[0] - 1)
        gj = np.clip(np.round(u / s).astype(np.int64), 0, grid.shape[1] - 1)
        j = grid[gi, gj]
        seen = j >= 0
        if np.any(seen):
            q = cloud.points_world[np.maximum(j, 0)]
            close = seen & (np.linalg.norm(q - p2, axis=1) < 0.004)
            nq = cloud.normals_world[np.maximum(j, 0)]
            n2[close] = nq[close]
            have |= close
        g = self._grad_at(scene, p2[:, :2])
        gn = np.linalg.norm(g, axis=1)
        use_g = ~have & (gn > 0.5)  # a wall in the height map (slope > 0.5): its outward normal is -gradient
        n2[use_g, :2] = -g[use_g] / gn[use_g, None]
        n2[use_g, 2] = 0.0
        have |= use_g
        thin = ~have & (width < cfg.thin_wall_m)
        n2[thin] = -n1[thin]
        have |= thin
        n2[~have] = -d[~have]  # no evidence: fails the friction test
        return n2, thin

    def _poses(self, scene: SceneModel, rng: np.random.Generator, p_bc: NDArray[np.float64], p_a: NDArray[np.float64],
               d: NDArray[np.float64], width: NDArray[np.float64], worst_angle: NDArray[np.float64],
               assumed: NDArray[np.bool_], *, max_tilt_rad: float) -> Arrays | None:
        """Wrist poses (tilted about the closing axis up to ``max_tilt_rad``), scores, and the arrays the antipodal
        planner's steps use."""
        cfg = self.config
        m = len(d)
        # tilts drawn toward straight down (u^2): a tilt about the closing axis lowers the fingers' spread (wrist z) toward
        # the table, which low contacts (a bowl's rim at 4 cm, a lying handle) cannot afford
        tilt = max_tilt_rad * rng.uniform(0.0, 1.0, size=m) ** 2 * rng.choice([-1.0, 1.0], size=m)
        down = np.array([0.0, 0.0, -1.0])
        dp = down[None, :] - (d @ down)[:, None] * d
        dn = np.linalg.norm(dp, axis=1)
        ok = dn > 0.3  # the closing axis is never that steep here (max_axis_elevation_rad); kept as a guard
        self._reject("reach", np.sum(~ok))
        if not np.any(ok):
            return None
        sel = np.flatnonzero(ok)
        d, dp, dn, tilt, p_bc, p_a, width = d[sel], dp[sel], dn[sel], tilt[sel], p_bc[sel], p_a[sel], width[sel]
        worst_angle, assumed = worst_angle[sel], assumed[sel]
        m = len(sel)
        dp = dp / dn[:, None]
        side = np.cross(d, dp)
        y_w = np.cos(tilt)[:, None] * dp + np.sin(tilt)[:, None] * side
        z_w = np.cross(d, y_w)
        R = np.stack([d, y_w, z_w], axis=2)
        center = 0.5 * (p_bc + p_a)
        origin = center - np.einsum("mij,mj->mi", R, self.geometry.contact_center_for_width(width))
        T = np.zeros((m, 4, 4))
        T[:, :3, :3] = R
        T[:, :3, 3] = origin
        T[:, 3, 3] = 1.0
        cone = math.atan(cfg.friction_coefficient)
        q_f = np.clip(1.0 - worst_angle / cone, 0.0, 1.0) * np.where(assumed, 0.7, 1.0)
        r, c, _ = self._cells(scene, p_bc[:, :2] + 0.5 * scene.resolution_m * d[:, :2])
        lab = scene.labels[r, c]
        dist = np.linalg.norm(center[:, :2] - scene.centroids_xy[lab], axis=1)
        q_c = np.where(lab > 0, np.clip(1.0 - dist / np.maximum(scene.radii_m[lab], 1e-6), 0.0, 1.0), 0.0)
        q_w = np.clip(1.0 - width / self.max_width_m, 0.0, 1.0)
        q_a = 1.0 - np.abs(tilt) / (math.pi / 2.0)
        wts = np.array([cfg.weight_friction, cfg.weight_centering, cfg.weight_width, cfg.weight_approach])
        wts = wts / wts.sum()
        score = wts[0] * q_f + wts[1] * q_c + wts[2] * q_w + wts[3] * q_a
        return {
            "T": T, "score": score, "width": width, "p_a": p_a, "p_bc": p_bc, "approach": y_w, "axis": d.copy(),
            "center": center, "count": self.geometry.count_for_width(width), "q_friction": q_f, "q_centering": q_c,
            "q_width": q_w, "q_approach": q_a,
        }


@dataclass(frozen=True)
class _SeedPools:
    """A plan's seed draw pools, each (cloud point indices, cumulative draw weights): every eligible point and, with a
    task map, the compatible ones."""

    eligible: tuple[NDArray[np.int64], NDArray[np.float64]]
    compatible: tuple[NDArray[np.int64], NDArray[np.float64]] | None


def _first_of_each(keys: NDArray[np.int64]) -> NDArray[np.int64]:
    """The sorted positions of each distinct row's first occurrence in ``keys`` (n, k): ``np.unique(axis=0)``'s
    first indices, from one int64 code per row (the rows' columns offset to 0 and packed; unique over rows is 5x slower)."""
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64)
    k = keys - keys.min(axis=0)
    span = k.max(axis=0) + 1
    if float(np.prod(span.astype(np.float64))) >= 2.0 ** 62:  # too wide to pack (never for a scene on a table)
        return np.sort(np.unique(keys, axis=0, return_index=True)[1])
    code = k[:, 0]
    for j in range(1, k.shape[1]):
        code = code * span[j] + k[:, j]
    return np.sort(np.unique(code, return_index=True)[1])


def _concat(parts: list[Arrays]) -> Arrays:
    keys = [k for k in parts[0] if all(k in p for p in parts)]
    return {k: np.concatenate([p[k] for p in parts]) for k in keys}


__all__ = ["CloudModel", "PinchPlanner", "PinchPlannerConfig"]
