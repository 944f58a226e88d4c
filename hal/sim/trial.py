"""A complete simulated rig (world + the four HAL devices + oracle) and the planner-free scripted grasp trial.

:class:`SimRig` builds every device through the backend registry (type ``"sim"``), exactly as a config file would, on one
shared :class:`~hal.sim.world.SimWorld`. :func:`run_scripted_trial` is the paper's collection step with a scripted grasp in
place of a planner: reset the scene from a seed, take the one depth frame of the scene, pinch the largest object from above
(approach, close in pinch mode, read the taxels, lift 50 cm, hold), and report what happened with the ground truth.
An exploding simulation makes the trial invalid (``valid`` False), never a failed grasp.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import numpy as np

from hal.errors import DeviceTimeoutError
from hal.geometry import Pose, make_pose, rot_z
from hal.registry import create
from hal.sim.arm import SimArm
from hal.sim.camera import SimDepthCamera
from hal.sim.config import SimWorldConfig
from hal.sim.gripper import SimGripper
from hal.sim.oracle import Oracle
from hal.sim.tactile import SimTactileArray
from hal.sim.world import R_APPROACH_DOWN, SimulationDivergedError, SimWorld
from hal.types import GripperMode

log = logging.getLogger(__name__)

FINGERTIP_REACH_M = 0.165  # palm origin to the fingertips along the approach axis at pinch counts 90..140
PRE_GRASP_M = 0.10  # the approach starts this far back along the approach axis
APPROACH_SPEED_M_S = 0.1
LIFT_M = 0.5  # the paper lifts 50 cm
LIFT_SPEED_M_S = 0.25
HOLD_S = 0.5


class SimRig:
    """World + gripper + arm + tactile array (+ camera) + oracle, all built from plain config dicts via the registry."""

    def __init__(self, world_config: SimWorldConfig | None = None, *, camera: bool = True,
                 gripper: dict[str, Any] | None = None, arm: dict[str, Any] | None = None,
                 tactile: dict[str, Any] | None = None, camera_config: dict[str, Any] | None = None,
                 world: SimWorld | None = None) -> None:
        """``world``: devices on this existing world (its owner closes it; ``world_config`` must then be None), e.g. the
        pinch oracle's hand on a benchmark's world, connected only while it tries its pinches."""
        if world is not None and world_config is not None:
            raise ValueError("give either world_config or an existing world, not both")
        if world is None:
            world = SimWorld(world_config if world_config is not None else SimWorldConfig(render=camera))
            world.reset(0)
        self.world = world
        self.gripper: SimGripper = create("gripper", {"type": "sim", **(gripper or {})}, world=self.world)
        self.arm: SimArm = create("arm", {"type": "sim", **(arm or {})}, world=self.world)
        self.tactile: SimTactileArray = create("tactile", {"type": "sim", **(tactile or {})}, world=self.world)
        self.camera: SimDepthCamera | None = (create("camera", {"type": "sim", **(camera_config or {})}, world=self.world)
                                              if camera else None)
        self.oracle = Oracle(self.world)
        self.devices = [d for d in (self.gripper, self.arm, self.tactile, self.camera) if d is not None]

    def connect(self) -> SimRig:
        done = []
        try:
            for d in self.devices:
                d.connect()
                done.append(d)
        except Exception:
            for d in reversed(done):
                d.close()
            raise
        return self

    def close(self) -> None:
        for d in reversed(self.devices):
            d.close()

    def __enter__(self) -> SimRig:
        return self.connect()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def largest_object(world: SimWorld) -> int:
    return max(range(len(world.objects)), key=lambda i: world.objects[i].spec.volume_m3)


def scripted_grasp_pose(world: SimWorld, object_index: int, *, offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Pose:
    """A top-down pinch on an object: fingers close across the narrow side of its footprint, the fingertips reach a
    little below its top (between 2 and 4.5 cm, about half of a short object), ``offset_m`` shifts the wrist in the world."""
    obj = world.objects[object_index]
    T = obj.pose()
    pts = obj.spec.surface_points() @ T[:3, :3].T + T[:3, 3]
    xy = pts[:, :2]
    centre = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    # closing axis: the object's own horizontal axis across which its footprint is narrowest (faces of boxes stay square to
    # the pads); the footprint's principal axis when none of its axes is horizontal
    candidates = [T[:2, k] / np.linalg.norm(T[:2, k]) for k in range(3) if np.linalg.norm(T[:2, k]) > 0.9]
    if not candidates:
        evecs = np.linalg.eigh(np.cov((xy - xy.mean(axis=0)).T))[1]
        candidates = [evecs[:, 0]]
    minor = min(candidates, key=lambda a: float(np.ptp(xy @ a)))
    yaw = math.atan2(minor[1], minor[0])
    top = float(pts[:, 2].max())
    height = top - float(pts[:, 2].min())
    depth = float(np.clip(0.45 * height, 0.02, 0.045))
    R = rot_z(yaw) @ R_APPROACH_DOWN  # palm x (closing axis) along `minor`, approach straight down
    return make_pose(R, (centre[0] + offset_m[0], centre[1] + offset_m[1], top + FINGERTIP_REACH_M - depth + offset_m[2]))


@dataclass
class TrialResult:
    seed: int
    task: str | None
    valid: bool
    success: bool
    task_success: bool | None
    taxels_in_contact: int
    object: dict[str, Any]
    contacts: list[dict[str, Any]] = field(default_factory=list)
    taxels: list[str] = field(default_factory=list)
    gripper: dict[str, Any] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)  # wall seconds per phase
    sim_timings_s: dict[str, float] = field(default_factory=dict)  # simulated seconds per phase (= real-time duration)
    cpu_timings_s: dict[str, float] = field(default_factory=dict)  # CPU seconds of this process per phase
    sim_time_s: float = 0.0
    physics_steps: int = 0
    wall_s: float = 0.0
    error: str | None = None
    scene: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        motion = self.sim_time_s
        return {
            "seed": self.seed, "task": self.task, "valid": self.valid, "success": self.success, "task_success": self.task_success,
            "taxels_in_contact": self.taxels_in_contact, "taxels": self.taxels, "object": self.object, "contacts": self.contacts,
            "gripper": self.gripper, "timings_s": {k: round(v, 4) for k, v in self.timings_s.items()},
            "sim_timings_s": {k: round(v, 4) for k, v in self.sim_timings_s.items()},
            "cpu_timings_s": {k: round(v, 4) for k, v in self.cpu_timings_s.items()},
            "sim_time_s": round(motion, 4), "physics_steps": self.physics_steps, "wall_s": round(self.wall_s, 4),
            "speedup_vs_realtime": round(motion / self.wall_s, 2) if self.wall_s > 0 else None, "error": self.error,
            "scene": self.scene,
        }


def run_scripted_trial(rig: SimRig, seed: int, *, task: str | None = None, object_index: int | None = None,
                       offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0), render: bool = True, grasp_force: int = 60,
                       lift_m: float = LIFT_M, objects: Any = None) -> TrialResult:
    """One scripted pinch trial on ``seed``'s scene (the largest object unless ``object_index``); see the module doc."""
    world, gripper, arm, tactile, oracle = rig.world, rig.gripper, rig.arm, rig.tactile, rig.oracle
    timings: dict[str, float] = {}
    sim_timings: dict[str, float] = {}
    cpu_timings: dict[str, float] = {}
    t_all = time.perf_counter()
    t = t_all
    t_sim = 0.0
    t_cpu = time.process_time()

    def lap(name: str) -> None:
        nonlocal t, t_sim, t_cpu
        now, cpu = time.perf_counter(), time.process_time()
        timings[name] = now - t
        cpu_timings[name] = cpu - t_cpu
        sim_timings[name] = world.time_s - t_sim
        t, t_sim, t_cpu = now, world.time_s, cpu

    info = world.reset(seed, objects=objects)
    t_sim = world.time_s
    lap("reset")
    steps0 = world.steps
    k = largest_object(world) if object_index is None else int(object_index)
    result = TrialResult(seed=seed, task=task, valid=True, success=False, task_success=None if task is None else False,
                         taxels_in_contact=0, object=world.objects[k].to_dict(), scene=info.to_dict())
    try:
        if render and rig.camera is not None:
            rig.camera.capture()
            if task is not None:
                rig.camera.task_map(task)
            lap("render")
        goal = scripted_grasp_pose(world, k, offset_m=offset_m)
        pre = goal.copy()
        pre[:3, 3] -= PRE_GRASP_M * goal[:3, 1]  # back along the approach axis (palm +y)
        if not gripper.status().ready:
            gripper.activate(timeout_s=5.0)
        gripper.set_mode(GripperMode.PINCH, timeout_s=5.0)
        arm.teleport(pre)
        lap("prepare")
        try:
            arm.move_to(goal, speed_m_s=APPROACH_SPEED_M_S, timeout_s=5.0)
        except DeviceTimeoutError as exc:
            result.error = f"approach: {exc}"  # stopped on contact: close where the hand is, as a robot would
        lap("approach")
        status = gripper.grasp(speed=255, force=grasp_force, timeout_s=4.0)
        lap("close")
        frame = tactile.read(timeout_s=0.1)
        frame = tactile.read(timeout_s=0.1)
        contacts = oracle.contacts()
        lap("read")
        z_before = float(world.objects[k].pose()[2, 3])
        arm.lift(lift_m, speed_m_s=LIFT_SPEED_M_S, timeout_s=lift_m / LIFT_SPEED_M_S + 2.0)
        world.step_for(HOLD_S)
        lap("lift")
        held = oracle.grasp_success(k, z_before_m=z_before, lift_m=lift_m)
        world.check_health()
        result.success = bool(held)
        result.task_success = oracle.task_success(task, contacts, k)
        result.taxels_in_contact = int(frame.contact.sum())
        names = tactile.layout.names()
        result.taxels = [names[i] for i in np.flatnonzero(frame.contact)]
        result.contacts = [c.to_dict() for c in contacts]
        result.gripper = {"counts": list(status.counts()), "object_detected": status.object_detected, "motion": status.motion.name.lower()}
    except SimulationDivergedError as exc:
        log.warning("seed %d: simulation diverged: %s", seed, exc)
        result.valid = False
        result.success = False
        result.task_success = None
        result.error = str(exc)
    result.timings_s = timings
    result.sim_timings_s = sim_timings
    result.cpu_timings_s = cpu_timings
    result.sim_time_s = world.time_s
    result.physics_steps = world.steps - steps0
    result.wall_s = time.perf_counter() - t_all
    return result


__all__ = ["SimRig", "TrialResult", "largest_object", "run_scripted_trial", "scripted_grasp_pose"]
