"""Ground-truth pinch sampler on the true object shapes: "no holdable pinch exists here" vs "the planner missed it".

The vision planners see one depth frame; this oracle sees the simulator's primitives (:mod:`hal.sim.objects`) at their
true poses and asks the physics:

1. **Antipodal pairs on the primitives.** Surface points of every object (its primitives' own samplers) with outward normals
   from the gradient of the object's signed distance (the union of its primitives); points buried inside another primitive
   of the same object are dropped. From each, the closing line runs along the inward normal (jittered, kept near the
   horizontal as the planners keep it) through the object until it leaves: the far contact. The pair is kept when its
   width fits the opening (the URDF's pinch profile less ``finger_clearance_m`` per side) and both normals lie inside the
   friction cone of the object's own friction times ``friction_margin``.
2. **The same gripper collision model** as the planners (:func:`perception.gripper_model.pinch_geometry`): the open gripper's
   surface points at the goal and backed off along the approach must be outside every object (signed distance above
   ``collision_margin_m``) and above the table; the closing sweep of the distal and medial phalanges above the table.
   (The caller passes that model in, :func:`perception.gripper_model.oracle_geometry`: a copy here would drift from the
   planners', and an import of it would make the HAL floor import the one above.)
3. **A physics trial** (SAPIEN) of the best distinct pairs, up to ``max_trials``: from ``pregrasp_offset_m`` back, approach,
   close in pinch mode, lift, hold; held when the oracle of :mod:`hal.sim.oracle` says so. Each trial restarts the scene
   from its seed, so every trial sees the same settled scene the camera saw.

:meth:`GraspOracle.evaluate` returns a :class:`SceneVerdict`: whether some pinch held (``holdable``), how many geometric pairs
existed, and the trials. ``holdable`` False with pairs > 0 means pairs exist but none of the tried ones held; with 0 pairs,
no pinch of this gripper fits the scene at all.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.config import check_int, check_positive, check_range
from hal.errors import ConfigError, DeviceTimeoutError
from hal.geometry import Pose
from hal.sim.objects import ObjectSpec
from hal.sim.oracle import Oracle
from hal.sim.trial import LIFT_M, LIFT_SPEED_M_S, PRE_GRASP_M, SimRig
from hal.sim.world import SimulationDivergedError, SimWorld
from hal.tasks import TASKS
from hal.types import FingerCommand, GripperCommand, GripperMode

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class GraspOracleConfig:
    """How the oracle samples, checks and tries pinches (the planners' own values where they share a meaning)."""

    surface_points_per_object: int = 700  # antipodal seeds drawn on each object's surface
    friction_margin: float = 0.8  # the cone uses this share of the object's friction (the pads' compliance, pose error)
    axis_jitter_rad: float = 0.15  # closing direction jitter about the inward normal
    max_axis_elevation_rad: float = 0.45  # as the planners: the closing axis at most this far out of the horizontal
    max_tilt_rad: float = 0.7  # approach tilt about the closing axis
    finger_clearance_m: float = 0.015  # as the planners
    min_width_m: float = 0.003
    march_step_m: float = 0.001
    collision_margin_m: float = 0.002  # an open-gripper point this deep inside an object collides
    table_clearance_m: float = 0.003
    approach_check_m: tuple[float, ...] = (0.0, 0.05, 0.10)
    max_trials: int = 3  # physics trials per scene (the best distinct pairs, spread over objects)
    close_force: int = 120  # as the executor closes
    lift_m: float = LIFT_M
    hold_s: float = 0.3

    def __post_init__(self) -> None:
        for name in ("surface_points_per_object", "max_trials"):
            v = getattr(self, name)
            check_int(name, v, low=1)
        check_range("friction_margin", self.friction_margin, 0.1, 2.0)
        for name in ("axis_jitter_rad", "max_axis_elevation_rad", "max_tilt_rad"):
            check_range(name, getattr(self, name), 0.0, math.pi / 2)
        for name in ("finger_clearance_m", "collision_margin_m", "table_clearance_m", "hold_s"):
            check_positive(name, getattr(self, name), allow_zero=True)
        for name in ("min_width_m", "march_step_m", "lift_m"):
            check_positive(name, getattr(self, name))
        check_range("close_force", self.close_force, 0, 255)


@dataclass(frozen=True)
class OracleGrasp:
    """A geometric pinch on the true shapes: the wrist goal, its object, contacts (world) and per-task compatibility."""

    T_world_wrist: Pose
    object_index: int
    width_m: float
    contact_bc_world: NDArray[np.float64]
    contact_a_world: NDArray[np.float64]
    score: float
    parts: tuple[str, str]  # the parts under the B/C and the A contact
    task_compatible: dict[str, bool]  # both contacts on parts compatible with the task


@dataclass
class TrialOutcome:
    grasp: OracleGrasp
    held: bool
    task_success: dict[str, bool]  # held and every contact on a compatible part, per task
    error: str | None = None


@dataclass
class SceneVerdict:
    seed: int
    holdable: bool  # some tried pinch held
    pairs: int  # collision-free geometric pinches found
    trials: list[TrialOutcome] = field(default_factory=list)
    task_holdable: dict[str, bool] = field(default_factory=dict)  # a tried pinch held and did the task
    invalid: str | None = None  # the simulation diverged

    def to_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "holdable": self.holdable, "pairs": self.pairs, "trials": len(self.trials),
                "held": [t.held for t in self.trials], "task_holdable": self.task_holdable, "invalid": self.invalid}


def object_sdf(spec: ObjectSpec, T_world_object: Pose, points_world: NDArray[np.float64]) -> NDArray[np.float64]:
    """Signed distance (negative inside) of world points to the object (the union of its primitives)."""
    p = (np.asarray(points_world, dtype=np.float64) - T_world_object[:3, 3]) @ T_world_object[:3, :3]
    return np.asarray(np.min(np.stack([prim.signed_distance(p) for _, prim in spec.primitives], axis=0), axis=0))


def _sdf_normals(spec: ObjectSpec, T: Pose, pts: NDArray[np.float64], h: float = 5e-4) -> NDArray[np.float64]:
    grads = []
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        grads.append(object_sdf(spec, T, pts + e) - object_sdf(spec, T, pts - e))
    g = np.stack(grads, axis=1)
    return np.asarray(g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12))


def contact_labels(world: SimWorld, points_world: NDArray[np.float64], *, max_distance_m: float = 0.02
                   ) -> list[tuple[int, str, dict[str, bool]] | None]:
    """For each world point: (object index, part name, that part's task labels) of the nearest object surface within
    ``max_distance_m``, or None (nothing there). Used to judge planned contacts against the true parts."""
    pts = np.atleast_2d(np.asarray(points_world, dtype=np.float64))
    if not world.objects:
        return [None] * len(pts)
    poses = world.object_poses()
    d = np.stack([np.abs(object_sdf(o.spec, T, pts)) for o, T in zip(world.objects, poses, strict=True)], axis=1)
    out: list[tuple[int, str, dict[str, bool]] | None] = []
    for i, row in enumerate(d):
        k = int(np.argmin(row))
        if row[k] > max_distance_m:
            out.append(None)
            continue
        spec = world.objects[k].spec
        local = (pts[i] - poses[k][:3, 3]) @ poses[k][:3, :3]
        part = spec.parts[int(spec.part_of(local[None])[0])]
        out.append((k, part.name, dict(part.labels)))
    return out


class GraspOracle:
    """Samples pinches on the true shapes of a :class:`SimRig`'s world and tries them in physics."""

    def __init__(self, rig: SimRig, geometry: Any, config: GraspOracleConfig | None = None) -> None:
        """``geometry``: the planners' own gripper model, a :class:`perception.gripper_model.PinchGeometry`
        (``oracle_geometry()`` there), passed in so that this floor never imports the one above it."""
        self.rig = rig
        self.config = config if config is not None else GraspOracleConfig()
        self.geometry = geometry
        self.max_width_m = self.geometry.max_opening_m - 2.0 * self.config.finger_clearance_m
        self.oracle = Oracle(rig.world)

    # ---------------------------------------------------------------- geometry

    def sample(self, *, seed: int) -> list[OracleGrasp]:
        """Collision-free antipodal pinches on the world's objects as they are now, best first (deterministic per seed)."""
        world = self.rig.world
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x0AC1E])
        poses = world.object_poses()
        table_z = world.config.table_top_z_m
        out: list[OracleGrasp] = []
        for k, (obj, T) in enumerate(zip(world.objects, poses, strict=True)):
            grasps = self._pairs(k, obj.spec, T, rng)
            if grasps is None:
                continue
            Tw, width, p1, p2, score = grasps
            free = self._collision_free(Tw, width, world, poses, table_z)
            for i in np.flatnonzero(free):
                out.append(self._grasp(k, obj.spec, T, Tw[i], width[i], p1[i], p2[i], score[i]))
        out.sort(key=lambda g: -g.score)
        return out

    def _pairs(self, k: int, spec: ObjectSpec, T: Pose, rng: np.random.Generator) -> tuple[NDArray[np.float64], ...] | None:
        cfg = self.config
        n = cfg.surface_points_per_object
        prims = [p for _, p in spec.primitives]
        area = np.array([max(p.volume(), 1e-9) ** (2.0 / 3.0) for p in prims])
        which = rng.choice(len(prims), size=n, p=area / area.sum())
        local = np.concatenate([prims[j].sample_surface(rng, int(np.sum(which == j))) for j in range(len(prims))])
        pts = local @ T[:3, :3].T + T[:3, 3]
        on_surface = np.abs(object_sdf(spec, T, pts)) < 1e-3  # not buried inside another primitive
        pts = pts[on_surface]
        if len(pts) == 0:
            return None
        nrm = _sdf_normals(spec, T, pts)
        cone = math.atan(spec.friction * cfg.friction_margin)
        d0 = -nrm
        e0 = np.arcsin(np.clip(d0[:, 2], -1.0, 1.0))
        emax = cfg.max_axis_elevation_rad
        m = len(pts)
        elev = np.clip(np.sign(e0) * np.maximum(0.0, np.abs(e0) - 0.7 * cone), -emax, emax)
        yaw = np.arctan2(d0[:, 1], d0[:, 0]) + rng.uniform(-cfg.axis_jitter_rad, cfg.axis_jitter_rad, m)
        d = np.stack([np.cos(elev) * np.cos(yaw), np.cos(elev) * np.sin(yaw), np.sin(elev)], axis=1)
        ang1 = np.arccos(np.clip(np.einsum("ij,ij->i", d, d0), -1.0, 1.0))
        ok = (ang1 <= cone) & (np.abs(nrm[:, 2]) < 0.95)
        if not np.any(ok):
            return None
        pts, d, ang1 = pts[ok], d[ok], ang1[ok]
        m = len(pts)
        step = cfg.march_step_m
        t = (np.arange(int(math.ceil((self.max_width_m + 0.004) / step))) + 0.5) * step
        x = pts[:, None, :] + t[None, :, None] * d[:, None, :]
        inside = (object_sdf(spec, T, x.reshape(-1, 3)) < 0).reshape(m, len(t))
        entered = inside[:, :4].any(axis=1)
        k_in = np.argmax(inside[:, :4], axis=1)
        out_after = ~inside & (np.arange(len(t))[None, :] > k_in[:, None])
        k_out = np.argmax(out_after, axis=1)
        left = out_after[np.arange(m), k_out]
        width = k_out * step
        ok = entered & left & (width >= cfg.min_width_m) & (width <= self.max_width_m)
        if not np.any(ok):
            return None
        pts, d, ang1, width = pts[ok], d[ok], ang1[ok], width[ok]
        p2 = pts + width[:, None] * d
        n2 = _sdf_normals(spec, T, p2)
        ang2 = np.arccos(np.clip(np.einsum("ij,ij->i", d, n2), -1.0, 1.0))
        ok = ang2 <= cone
        if not np.any(ok):
            return None
        pts, d, ang1, ang2, width, p2 = pts[ok], d[ok], ang1[ok], ang2[ok], width[ok], p2[ok]
        m = len(pts)
        tilt = cfg.max_tilt_rad * rng.uniform(0.0, 1.0, m) ** 2 * rng.choice([-1.0, 1.0], m)
        down = np.array([0.0, 0.0, -1.0])
        dp = down[None, :] - (d @ down)[:, None] * d
        dp /= np.maximum(np.linalg.norm(dp, axis=1, keepdims=True), 1e-9)
        y = np.cos(tilt)[:, None] * dp + np.sin(tilt)[:, None] * np.cross(d, dp)
        R = np.stack([d, y, np.cross(d, y)], axis=2)
        center = 0.5 * (pts + p2)
        Tw = np.zeros((m, 4, 4))
        Tw[:, :3, :3] = R
        Tw[:, :3, 3] = center - np.einsum("mij,mj->mi", R, self.geometry.contact_center_for_width(width))
        Tw[:, 3, 3] = 1.0
        score = 0.6 * (1.0 - np.maximum(ang1, ang2) / cone) + 0.4 * (1.0 - np.abs(tilt) / (math.pi / 2))
        return Tw, width, pts, p2, score

    def _collision_free(self, Tw: NDArray[np.float64], width: NDArray[np.float64], world: SimWorld, poses: list[Pose],
                        table_z: float) -> NDArray[np.bool_]:
        cfg, geo = self.config, self.geometry
        R, o = Tw[:, :3, :3], Tw[:, :3, 3]
        table_min = table_z + cfg.table_clearance_m
        count = geo.count_for_width(width)
        upto = np.searchsorted(geo.counts, count, side="right")
        zs = np.einsum("mj,skj->msk", R[:, 2, :], geo.sweep_corners_m).min(axis=2) + o[:, 2:3]
        reach = np.arange(len(geo.counts))[None, :] < np.maximum(upto, 1)[:, None]
        ok = ~np.any(reach & (zs < table_min), axis=1)
        pts = geo.open_points_m
        radii = [float(np.linalg.norm(obj.spec.surface_points(), axis=1).max()) + 0.01 for obj in world.objects]
        for back in cfg.approach_check_m:
            idx = np.flatnonzero(ok)
            if len(idx) == 0:
                break
            oi = o[idx] - back * R[idx][:, :, 1]
            P = np.einsum("mij,kj->mki", R[idx], pts) + oi[:, None, :]  # (mi, K, 3)
            bad = np.any(P[..., 2] < table_min, axis=1)
            flat = P.reshape(-1, 3)
            for obj, T, r in zip(world.objects, poses, radii, strict=True):
                near = np.linalg.norm(flat - T[:3, 3], axis=1) < r
                if not np.any(near):
                    continue
                hit = np.zeros(len(flat), dtype=bool)
                hit[near] = object_sdf(obj.spec, T, flat[near]) < -cfg.collision_margin_m
                bad |= hit.reshape(len(idx), -1).any(axis=1)
            ok[idx[bad]] = False
        return ok

    def _grasp(self, k: int, spec: ObjectSpec, T: Pose, Tw: NDArray[np.float64], width: float, p1: NDArray[np.float64],
               p2: NDArray[np.float64], score: float) -> OracleGrasp:
        local = (np.stack([p1, p2]) - T[:3, 3]) @ T[:3, :3]
        parts = [spec.parts[int(i)] for i in spec.part_of(local)]
        compat = {t: bool(parts[0].labels[t] and parts[1].labels[t]) for t in TASKS}
        return OracleGrasp(T_world_wrist=Tw.copy(), object_index=k, width_m=float(width), contact_bc_world=p1.copy(),
                           contact_a_world=p2.copy(), score=float(score), parts=(parts[0].name, parts[1].name),
                           task_compatible=compat)

    # ---------------------------------------------------------------- physics

    def trial(self, seed: int, grasp: OracleGrasp, *, objects: Any = None) -> TrialOutcome:
        """Restart ``seed``'s scene (``objects`` as given to :meth:`SimWorld.reset`) and try ``grasp``: approach, pinch,
        lift, hold."""
        rig, cfg = self.rig, self.config
        world = rig.world
        world.reset(seed, objects=objects)
        goal = grasp.T_world_wrist
        pre = goal.copy()
        pre[:3, 3] -= PRE_GRASP_M * goal[:3, 1]
        g = rig.gripper
        if not g.status().ready:
            g.activate(timeout_s=5.0)
        g.set_mode(GripperMode.PINCH, timeout_s=5.0)
        rig.arm.teleport(pre)
        try:
            rig.arm.move_to(goal, speed_m_s=0.25, timeout_s=3.0)
        except DeviceTimeoutError:
            reached = rig.arm.wrist_pose()
            if float(np.linalg.norm(reached[:3, 3] - goal[:3, 3])) > 0.01:
                return TrialOutcome(grasp=grasp, held=False, task_success={t: False for t in TASKS}, error="approach blocked")
        g.command(GripperCommand(fingers=FingerCommand(position=255, speed=255, force=cfg.close_force), mode=GripperMode.PINCH))
        g.wait_for_motion(timeout_s=5.0)
        contacts = self.oracle.contacts()
        k = self.oracle.grasped_object(contacts)
        if k is None:
            return TrialOutcome(grasp=grasp, held=False, task_success={t: False for t in TASKS}, error="no pinch")
        z0 = float(world.objects[k].pose()[2, 3])
        try:
            rig.arm.lift(cfg.lift_m, speed_m_s=LIFT_SPEED_M_S, timeout_s=cfg.lift_m / LIFT_SPEED_M_S + 2.0)
        except DeviceTimeoutError:
            pass  # judged where it stopped, as the executor judges a lift stopped short by the load
        world.step_for(cfg.hold_s)
        held = bool(self.oracle.grasp_success(k, z_before_m=z0, lift_m=cfg.lift_m))
        tasks = {t: bool(held and self.oracle.task_success(t, contacts, k)) for t in TASKS}
        return TrialOutcome(grasp=grasp, held=held, task_success=tasks)

    def evaluate(self, seed: int, *, objects: Any = None, stop_on_hold: bool = True, task: str | None = None
                 ) -> SceneVerdict:
        """Sample on ``seed``'s scene (``objects`` as given to :meth:`SimWorld.reset`, None: drawn from the seed), then try
        the best distinct pinches (round-robin over objects, best first).

        With ``task``: "can this task succeed here?". Only the pinches whose two contacts lie on parts compatible with it
        are tried (``pairs`` counts those), and the trials stop at the first that does it (held, every contact on a
        compatible part): ``task_holdable[task]``. False means none of the ``max_trials`` tried did, a lower bound on
        what this hand can do, as ``holdable`` is."""
        if task is not None and task not in TASKS:
            raise ConfigError("task", f"must be one of {list(TASKS)}, got {task!r}")
        world = self.rig.world
        world.reset(seed, objects=objects)
        grasps = self.sample(seed=seed)
        if task is not None:
            grasps = [g for g in grasps if g.task_compatible[task]]
        verdict = SceneVerdict(seed=seed, holdable=False, pairs=len(grasps))
        if task is not None:
            verdict.task_holdable[task] = False
        for g in self._trial_order(grasps)[: self.config.max_trials]:
            try:
                out = self.trial(seed, g, objects=objects)
            except SimulationDivergedError as exc:
                verdict.invalid = str(exc)
                break
            verdict.trials.append(out)
            verdict.holdable |= out.held
            for t, ok in out.task_success.items():
                verdict.task_holdable[t] = verdict.task_holdable.get(t, False) or ok
            if (out.task_success[task] if task is not None else out.held and stop_on_hold):
                break
        world.reset(seed, objects=objects)  # leave the scene as the camera saw it
        return verdict

    @staticmethod
    def _trial_order(grasps: list[OracleGrasp]) -> list[OracleGrasp]:
        by_obj: dict[int, list[OracleGrasp]] = {}
        for g in grasps:
            by_obj.setdefault(g.object_index, []).append(g)
        order: list[OracleGrasp] = []
        queues = sorted(by_obj.values(), key=lambda q: -q[0].score)
        while any(queues):
            for q in queues:
                if q:
                    order.append(q.pop(0))
        return order


__all__ = ["GraspOracle", "GraspOracleConfig", "OracleGrasp", "SceneVerdict", "TrialOutcome", "contact_labels", "object_sdf"]
