"""The one grasp-attempt executor. Collection in sim and the daemon on the robot both call it; only the HAL behind it differs.

One attempt, as the paper collects it and as the runtime executes it:

    move to a pre-grasp pose (backed off along -approach) -> move to the goal wrist pose -> close in pinch mode ->
    read the taxels and the gripper joint state -> kinematics gives taxel poses in the camera frame -> ``decide`` (the predictor,
    or "always commit" for collection / vision-only) -> commit: lift 50 cm and judge the hold; or release: open and retreat.

Everything is returned in typed records so the caller can log it in the dataset format and label it (sim oracle, gripper's
object detection, human).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hal.config import check_choice, check_positive, check_range
from hal.errors import ConfigError, DeviceTimeoutError
from hal.geometry import Pose, as_pose, invert
from hal.interfaces import Arm, DepthCamera, Gripper, TactileArray
from hal.types import DepthFrame, FingerCommand, GripperCommand, GripperMode, GripperStatus, TactileFrame
from perception.kinematics import APPROACH_AXIS_WRIST, GripperKinematics, counts_to_joint_angles

log = logging.getLogger(__name__)

HELD_RULES = ("either", "both", "detection", "taxels")


@dataclass(frozen=True, kw_only=True)
class ExecutorConfig:
    pregrasp_offset_m: float = 0.10  # approach the goal from this far back along the approach axis (avoids sweeping objects)
    approach_speed_m_s: float = 0.25
    lift_height_m: float = 0.50  # the paper lifts 50 cm and checks the object is still held
    lift_speed_m_s: float = 0.25
    retreat_height_m: float = 0.15  # after a release, move up this far before the next attempt
    mode: GripperMode = GripperMode.PINCH  # pinch: fingertip grasps, maximum use of the fingertip taxels (paper)
    close_position: int = 255  # close fully; the fingers stop on the object
    close_speed: int = 255
    close_force: int = 120
    gripper_timeout_s: float = 5.0
    move_timeout_s: float = 15.0
    tactile_timeout_s: float = 0.2
    settle_frames: int = 2  # tactile frames read after closing; the last is used (the first may straddle the stall)
    min_contacts_held: int = 1  # after the lift: at least this many taxels in contact count as the taxels feeling the object
    # how the hold after the lift is judged from the gripper's object detection and the taxels:
    # "either" (default): detection or taxel contacts. The 3F in pinch mode stops at count 177 and then reports "at target",
    # not "object detected", for thin objects it pinches, and a drift-tracked taxel baseline can absorb a steady hold, so
    # each signal alone misses real holds; "both": detection and contacts; "detection" or "taxels": one signal only.
    held_rule: str = "either"
    # an approach that times out this close to the goal (the wrist stopped on first contact with the object, as the
    # simulated arm reports it) closes the fingers where the wrist is; further away, the timeout is raised. 0 = always raise
    blocked_approach_tolerance_m: float = 0.01
    # a lift that times out this close to its goal counts as done (a held load makes the wrist sag or tilt a little, which
    # the arm's own arrival check may refuse); further away, the timeout is raised. 0 = always raise
    blocked_lift_tolerance_m: float = 0.01

    def __post_init__(self) -> None:
        for name in ("approach_speed_m_s", "lift_speed_m_s", "gripper_timeout_s", "move_timeout_s", "tactile_timeout_s"):
            check_positive(name, getattr(self, name))
        for name in ("pregrasp_offset_m", "retreat_height_m", "lift_height_m", "blocked_approach_tolerance_m",
                     "blocked_lift_tolerance_m"):
            check_positive(name, getattr(self, name), allow_zero=True)
        check_range("lift_height_m", self.lift_height_m, 0.0, 2.0)
        for name in ("close_position", "close_speed", "close_force"):
            check_range(name, getattr(self, name), 0, 255)
        if self.settle_frames < 1:
            raise ConfigError("settle_frames", "must be >= 1")
        check_choice("held_rule", self.held_rule, HELD_RULES)

    def judge_held(self, status: GripperStatus, tactile: TactileFrame) -> bool:
        """Whether the object is held after the lift, by ``held_rule``."""
        detected = status.object_detected
        felt = int(tactile.contact.sum()) >= self.min_contacts_held
        if self.held_rule == "either":
            return detected or felt
        if self.held_rule == "both":
            return detected and felt
        return detected if self.held_rule == "detection" else felt


@dataclass
class HalBundle:
    """The four devices one grasp needs. Sim and real differ only in which backends fill it."""

    gripper: Gripper
    tactile: TactileArray
    camera: DepthCamera
    arm: Arm

    def close(self) -> None:
        for dev in (self.gripper, self.tactile, self.camera, self.arm):
            dev.close()


@dataclass
class GraspObservation:
    """What the robot knows after closing, before deciding: the raw inputs of the predictor (logged as such)."""

    frame: DepthFrame
    T_world_wrist_goal: Pose
    T_world_wrist: Pose  # measured after the move
    command: GripperCommand  # as actually sent
    gripper_before: GripperStatus
    gripper_after: GripperStatus
    tactile: TactileFrame
    joint_angles: NDArray[np.float64]  # (11,) from the gripper counts and mode
    taxel_positions_cam: NDArray[np.float64]  # (N, 3) in the camera frame of ``frame``
    taxel_normals_cam: NDArray[np.float64]
    T_camera_wrist: Pose

    @property
    def contact(self) -> NDArray[np.bool_]:
        return self.tactile.contact

    @property
    def n_contacts(self) -> int:
        return int(self.tactile.contact.sum())


@dataclass
class Decision:
    commit: bool
    success_probability: float | None = None
    task_probability: float | None = None
    decision_s: float = 0.0


@dataclass
class AttemptOutcome:
    observation: GraspObservation
    decision: Decision
    lifted: bool
    held: bool | None  # None when not lifted
    gripper_after_lift: GripperStatus | None
    tactile_after_lift: TactileFrame | None
    timings_s: dict[str, float] = field(default_factory=dict)


def commit_always(obs: GraspObservation) -> Decision:
    """Collection and the vision-only baseline: execute every grasp to the lift."""
    return Decision(commit=True)


class AttemptExecutor:
    def __init__(self, hal: HalBundle, kinematics: GripperKinematics | None = None, config: ExecutorConfig | None = None) -> None:
        self.hal = hal
        self.kin = kinematics if kinematics is not None else GripperKinematics(layout=hal.tactile.layout)
        self.config = config if config is not None else ExecutorConfig()
        if self.kin.taxel_names != tuple(hal.tactile.layout.names()):
            raise ConfigError("layout", "the tactile array's layout and the kinematics' taxel frames differ")

    def observe(self, *, timeout_s: float = 2.0) -> DepthFrame:
        return self.hal.camera.capture(timeout_s=timeout_s)

    def prepare(self) -> GripperStatus:
        """Activate (no-op when already active) and set the mode; open the fingers."""
        g, cfg = self.hal.gripper, self.config
        g.activate(timeout_s=cfg.gripper_timeout_s * 2)
        if g.mode != cfg.mode:
            g.set_mode(cfg.mode, timeout_s=cfg.gripper_timeout_s)
        return g.open(speed=cfg.close_speed, force=cfg.close_force, timeout_s=cfg.gripper_timeout_s)

    def _read_settled(self) -> TactileFrame:
        frame = None
        for _ in range(self.config.settle_frames):
            frame = self.hal.tactile.read(timeout_s=self.config.tactile_timeout_s)
        assert frame is not None
        return frame

    def taxels_in_camera(self, status: GripperStatus, T_world_wrist: Pose, T_world_camera: Pose) -> tuple[
        NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], Pose
    ]:
        q = counts_to_joint_angles(status.counts(), status.mode)
        T_camera_wrist = invert(T_world_camera) @ T_world_wrist
        pos, nrm = self.kin.taxel_poses(q, T_camera_wrist)
        return q[0], pos[0], nrm[0], T_camera_wrist

    def grasp_and_sense(self, frame: DepthFrame, T_world_wrist_goal: Pose, timings: dict[str, float]) -> GraspObservation:
        cfg, arm, g = self.config, self.hal.arm, self.hal.gripper
        goal = as_pose(T_world_wrist_goal, name="T_world_wrist_goal")
        pre = goal.copy()
        pre[:3, 3] -= cfg.pregrasp_offset_m * (goal[:3, :3] @ APPROACH_AXIS_WRIST)
        t0 = time.perf_counter()
        arm.move_to(pre, speed_m_s=cfg.approach_speed_m_s, timeout_s=cfg.move_timeout_s)
        reached = self._move_tolerating_a_short_stop(
            lambda: arm.move_to(goal, speed_m_s=cfg.approach_speed_m_s, timeout_s=cfg.move_timeout_s), goal,
            cfg.blocked_approach_tolerance_m, "approach", "contact; closing there", timings)
        timings["approach_s"] = time.perf_counter() - t0
        before = g.status()
        t0 = time.perf_counter()
        sent = g.command(GripperCommand(
            fingers=FingerCommand(position=cfg.close_position, speed=cfg.close_speed, force=cfg.close_force), mode=cfg.mode,
        ))
        after = g.wait_for_motion(timeout_s=cfg.gripper_timeout_s)
        timings["close_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        tactile = self._read_settled()
        t_frame = time.perf_counter()
        q, pos, nrm, T_cw = self.taxels_in_camera(after, reached, frame.T_world_camera)
        t1 = time.perf_counter()
        timings["sense_s"] = t1 - t0
        timings["kinematics_s"] = t1 - t_frame  # tactile frame in -> taxel poses: the first part of the decision latency
        return GraspObservation(
            frame=frame, T_world_wrist_goal=goal, T_world_wrist=reached, command=sent, gripper_before=before,
            gripper_after=after, tactile=tactile, joint_angles=q, taxel_positions_cam=pos, taxel_normals_cam=nrm,
            T_camera_wrist=T_cw,
        )

    def _move_tolerating_a_short_stop(self, move: Callable[[], Pose], goal: Pose, tolerance_m: float, what: str, why: str,
                                      timings: dict[str, float]) -> Pose:
        """Run ``move``; if it times out within ``tolerance_m`` of ``goal``, carry on from where the wrist stopped (recorded
        as ``timings[f"{what}_blocked_m"]``); further away, the timeout is raised."""
        try:
            return as_pose(move(), name="wrist_pose")
        except DeviceTimeoutError:
            reached = as_pose(self.hal.arm.wrist_pose(), name="wrist_pose")
            gap = float(np.linalg.norm(reached[:3, 3] - goal[:3, 3]))
            if gap > tolerance_m:
                raise
            log.info("%s stopped %.1f mm short of its goal (%s)", what, 1e3 * gap, why)
            timings[f"{what}_blocked_m"] = gap
            return reached

    def lift_and_judge(self, timings: dict[str, float]) -> tuple[bool, GripperStatus, TactileFrame]:
        cfg = self.config
        t0 = time.perf_counter()
        arm = self.hal.arm
        goal = as_pose(arm.wrist_pose(), name="wrist_pose").copy()
        goal[2, 3] += cfg.lift_height_m
        self._move_tolerating_a_short_stop(
            lambda: arm.lift(cfg.lift_height_m, speed_m_s=cfg.lift_speed_m_s, timeout_s=cfg.move_timeout_s), goal,
            cfg.blocked_lift_tolerance_m, "lift", "the load; judging the hold there", timings)
        timings["lift_s"] = time.perf_counter() - t0
        status = self.hal.gripper.status()
        tactile = self._read_settled()
        return cfg.judge_held(status, tactile), status, tactile

    def release(self, timings: dict[str, float]) -> None:
        cfg = self.config
        t0 = time.perf_counter()
        self.hal.gripper.open(speed=cfg.close_speed, force=cfg.close_force, timeout_s=cfg.gripper_timeout_s)
        if cfg.retreat_height_m > 0:
            self.hal.arm.lift(cfg.retreat_height_m, speed_m_s=cfg.approach_speed_m_s, timeout_s=cfg.move_timeout_s)
        timings["release_s"] = time.perf_counter() - t0

    def run(
        self,
        frame: DepthFrame,
        T_world_wrist_goal: Pose,
        decide: Callable[[GraspObservation], Decision] = commit_always,
        *,
        release_after_lift: bool = True,
    ) -> AttemptOutcome:
        """One attempt. With ``release_after_lift`` the object is put back down (collection); the daemon keeps holding it."""
        timings: dict[str, float] = {}
        obs = self.grasp_and_sense(frame, T_world_wrist_goal, timings)
        t0 = time.perf_counter()
        decision = decide(obs)
        decision.decision_s = time.perf_counter() - t0
        if not decision.commit:
            self.release(timings)
            return AttemptOutcome(obs, decision, lifted=False, held=None, gripper_after_lift=None, tactile_after_lift=None,
                                  timings_s=timings)
        held, status, tactile = self.lift_and_judge(timings)
        if release_after_lift:
            self.release(timings)
        return AttemptOutcome(obs, decision, lifted=True, held=held, gripper_after_lift=status, tactile_after_lift=tactile,
                              timings_s=timings)
