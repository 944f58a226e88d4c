"""The one grasp-attempt executor. Collection in sim and the daemon on the robot both call it; only the HAL behind it differs.

The executor owns the motions and the sensing; the caller (:class:`policy.selection.GraspSelector` on the robot and in sim,
:class:`runtime.collect.scene.SceneCollector` for collection) calls its steps in order and makes the decision itself::

    prepare()                                  activate, pinch mode, open
    observe()                                  the depth frame
    approach(goal)                             pre-grasp pose (backed off along -approach), then the goal wrist pose
        -> an approach failure (is_approach_failure): release(retreat=moved) and try another candidate
    close_and_sense(frame, goal, reached)      close in pinch mode, read the taxels and the gripper joint state,
                                               kinematics gives the taxel poses in the camera frame -> GraspObservation
    ... the caller decides (the predictor, or "always" for collection and the vision baseline) ...
    lift_and_judge()                           commit: lift 50 cm and judge the hold -> LiftOutcome
    release()                                  or reject (or put down): open and back off upward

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
from hal.errors import ConfigError, DeviceTimeoutError, WorkspaceError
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
class AttemptOutcome:
    """What one closed grasp produced, as its caller assembled it from the steps: the observation, whether it was lifted,
    the robot's hold judgement and the readings after the lift, the step timings."""

    observation: GraspObservation
    lifted: bool
    held: bool | None  # None when not lifted
    gripper_after_lift: GripperStatus | None
    tactile_after_lift: TactileFrame | None
    timings_s: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class LiftOutcome:
    """After a committed lift: the robot's own judgement of the hold and the readings it was made from."""

    held: bool
    gripper: GripperStatus
    tactile: TactileFrame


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

    def pregrasp_pose(self, T_world_wrist_goal: Pose) -> Pose:
        """The pose the approach starts from: the goal backed off ``pregrasp_offset_m`` along the wrist's approach axis."""
        goal = as_pose(T_world_wrist_goal, name="T_world_wrist_goal")
        pre = goal.copy()
        pre[:3, 3] -= self.config.pregrasp_offset_m * (goal[:3, :3] @ APPROACH_AXIS_WRIST)
        return pre

    def approach(self, T_world_wrist_goal: Pose, timings: dict[str, float]) -> Pose:
        """Move to the pre-grasp pose, then to the goal; returns the wrist pose reached (a short stop on first contact is
        tolerated, see ``blocked_approach_tolerance_m``). Raises WorkspaceError for a goal the arm cannot reach and
        DeviceTimeoutError for a move that stopped short: both before the fingers close (:meth:`is_approach_failure`)."""
        cfg, arm = self.config, self.hal.arm
        goal = as_pose(T_world_wrist_goal, name="T_world_wrist_goal")
        t0 = time.perf_counter()
        arm.move_to(self.pregrasp_pose(goal), speed_m_s=cfg.approach_speed_m_s, timeout_s=cfg.move_timeout_s)
        reached = self._move_tolerating_a_short_stop(
            lambda: arm.move_to(goal, speed_m_s=cfg.approach_speed_m_s, timeout_s=cfg.move_timeout_s), goal,
            cfg.blocked_approach_tolerance_m, "approach", "contact; closing there", timings)
        timings["approach_s"] = time.perf_counter() - t0
        return reached

    def is_approach_failure(self, exc: BaseException) -> bool:
        """Whether ``exc``, raised by :meth:`approach`, means "this candidate cannot be reached" (skip it and back off)
        rather than a device failure: a goal outside the arm's workspace, or a move of this arm that stopped short."""
        return isinstance(exc, WorkspaceError) or (isinstance(exc, DeviceTimeoutError) and exc.device == str(self.hal.arm))

    def close_and_sense(self, frame: DepthFrame, T_world_wrist_goal: Pose, reached: Pose,
                        timings: dict[str, float]) -> GraspObservation:
        """Close in the configured mode where the wrist is, read the settled taxels, place them in the camera frame."""
        cfg, g = self.config, self.hal.gripper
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
            frame=frame, T_world_wrist_goal=as_pose(T_world_wrist_goal, name="T_world_wrist_goal"), T_world_wrist=reached,
            command=sent, gripper_before=before, gripper_after=after, tactile=tactile, joint_angles=q,
            taxel_positions_cam=pos, taxel_normals_cam=nrm, T_camera_wrist=T_cw,
        )

    def grasp_and_sense(self, frame: DepthFrame, T_world_wrist_goal: Pose, timings: dict[str, float]) -> GraspObservation:
        """:meth:`approach` then :meth:`close_and_sense`."""
        reached = self.approach(T_world_wrist_goal, timings)
        return self.close_and_sense(frame, T_world_wrist_goal, reached, timings)

    def _lift_tolerating_a_short_stop(self, height_m: float, speed_m_s: float, what: str, why: str,
                                      timings: dict[str, float]) -> Pose:
        """Lift the wrist ``height_m`` straight up, tolerating a stop within ``blocked_lift_tolerance_m`` of the goal."""
        cfg = self.config
        arm = self.hal.arm
        goal = as_pose(arm.wrist_pose(), name="wrist_pose").copy()
        goal[2, 3] += height_m
        return self._move_tolerating_a_short_stop(
            lambda: arm.lift(height_m, speed_m_s=speed_m_s, timeout_s=cfg.move_timeout_s), goal,
            cfg.blocked_lift_tolerance_m, what, why, timings)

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

    def lift_and_judge(self, timings: dict[str, float]) -> LiftOutcome:
        """Lift ``lift_height_m`` (a short stop under the load is tolerated) and judge the hold by ``held_rule``."""
        cfg = self.config
        t0 = time.perf_counter()
        self._lift_tolerating_a_short_stop(cfg.lift_height_m, cfg.lift_speed_m_s, "lift", "the load; judging the hold there",
                                           timings)
        timings["lift_s"] = time.perf_counter() - t0
        status = self.hal.gripper.status()
        tactile = self._read_settled()
        return LiftOutcome(held=cfg.judge_held(status, tactile), gripper=status, tactile=tactile)

    def release(self, timings: dict[str, float] | None = None, *, retreat: bool = True) -> None:
        """Open the fingers and, with ``retreat``, back the wrist off ``retreat_height_m`` upward (after a rejected grasp,
        a put-down, or an approach that moved toward the object and failed). ``retreat=False``: open only (an approach
        refused before the arm moved)."""
        cfg = self.config
        t0 = time.perf_counter()
        times = timings if timings is not None else {}
        self.hal.gripper.open(speed=cfg.close_speed, force=cfg.close_force, timeout_s=cfg.gripper_timeout_s)
        if retreat and cfg.retreat_height_m > 0:
            # an open finger dragging along the object can twist the wrist a degree or two or stop it a little short:
            # clear of the object is all the retreat is for (the next approach starts from where the wrist is)
            self._lift_tolerating_a_short_stop(cfg.retreat_height_m, cfg.approach_speed_m_s, "retreat",
                                               "contact while backing off", times)
        times["release_s"] = time.perf_counter() - t0
