"""The Robotiq 3-Finger gripper in SAPIEN, implementing :class:`hal.interfaces.Gripper` with the real driver's semantics.

Commands, status and modes are the vendor's: positions, speeds and forces in 0..255, basic / pinch / wide / scissor modes,
activation and mode change that take time (gIMC), per-finger positions and object detection when a finger stalls (gDTx),
motion status (gSTA). Blocking calls advance simulated time; their timeouts are simulated seconds.

The model of the underactuated finger, and what it approximates:

- Each finger has one actuator count ``c`` (what gPOx reports). It advances toward the requested count at a rate set by the
  commanded speed (a full stroke takes ``full_stroke_fast_s`` .. ``full_stroke_slow_s``). In pinch mode it stops at 177,
  where the real fingers stop.
- Each phalanx joint is a PD drive toward the published free-motion angle of ``c`` (:func:`perception.kinematics.finger_angles_deg`)
  under a torque limit that grows with the commanded force (``proximal_torque_nm``; medial and distal joints get
  ``distal_torque_ratio`` of it). So a phalanx stopped by the object stays where it is, pressing with the limited torque.
- Wrapping: the angle by which the proximal joint lags its free-motion target is added to the medial joint's target, and the
  medial joint's lag to the distal joint's, so the finger curls around the object once a phalanx is blocked and the distal
  pad turns flat onto the surface it touches (the real linkage does this mechanically).
- Stall: the count stops advancing when the proximal, medial and distal joints are all blocked (lag above
  ``stall_error_rad``, or the wrapping joint at its limit). The finger then reports CONTACT_CLOSING and keeps pressing;
  only when the object is gone (the proximal joint catches up with its target) does it close on, as the real gripper does
  after losing an object.
- The real fingers are non-backdrivable (worm gears), so finger A is not pushed open by B and C pressing together. Torque-
  limited drives are backdrivable; finger A gets ``opposed_finger_torque_ratio`` (2) times the torque of B and C instead, so
  the three fingertip forces balance and the object stays where the fingers met it.
- Not modelled: the linkage's exact force distribution between phalanges, the scissor axis's own contact detection, the
  finger current (``current_raw`` is the proximal joint's drive torque on the 0..255 scale of the largest torque limit),
  glove mode and the 2F gripper.

The free-motion mapping lives in :mod:`hal.gripper_mapping` (the one copy, shared with perception.kinematics).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Any

import numpy as np

from hal.errors import DeviceTimeoutError
from hal.gripper_mapping import PINCH_MAX_COUNT, PINCH_SCISSOR_RAD, finger_angles_deg, scissor_angle_deg
from hal.interfaces import Gripper
from hal.sim.config import SimGripperConfig
from hal.sim.device import SimDeviceLifecycle
from hal.sim.regime import clip_torque
from hal.sim.world import SimWorld
from hal.types import (
    FINGERS_3F,
    NO_FAULT,
    SCISSOR,
    ActivationState,
    FaultInfo,
    FaultSeverity,
    FingerCommand,
    FingerStatus,
    GripperCommand,
    GripperMode,
    GripperStatus,
    MotionState,
    ObjectDetection,
)

log = logging.getLogger(__name__)

MODEL = "3f"  # as the real driver reports it (hal.robotiq.codec)
AUTO_RELEASE_DONE = FaultInfo(0x0F, "automatic release completed", FaultSeverity.MAJOR, "reset and activate the gripper")
_J2_UPPER_RAD = math.radians(90.0)
_J3_UPPER_RAD = 0.0


def _free_motion_tables() -> tuple[list[tuple[float, float, float]], tuple[float, float, float]]:
    """The published free-motion mapping (perception.kinematics) sampled at every integer count, plus its limit just
    above the break at 140 where joint 3 jumps. The mapping is linear between integer counts, so interpolating is exact."""
    grid = np.arange(256, dtype=np.float64)
    j1, j2, j3 = finger_angles_deg(grid)
    table = [(math.radians(a), math.radians(b), math.radians(d)) for a, b, d in zip(j1, j2, j3, strict=True)]
    above = finger_angles_deg(np.array([140.0 + 1e-9]))
    return table, (math.radians(float(above[0][0])), math.radians(float(above[1][0])), math.radians(float(above[2][0])))


_TABLE, _ABOVE_BREAK = _free_motion_tables()
_BREAK = 140
_RESEND_RAD = 1e-3  # a finger joint target is rewritten when it moved by more than this (0.06 degrees)


def free_angles(count: float) -> tuple[float, float, float]:
    """(joint_1, joint_2, joint_3) in radians of the free finger at a (fractional) count."""
    c = min(255.0, max(0.0, count))
    i = int(c)
    if i >= 255:
        return _TABLE[255]
    a = c - i
    lo = _ABOVE_BREAK if (i == _BREAK and a > 0.0) else _TABLE[i]
    if i == _BREAK and a == 0.0:
        return lo
    hi = _TABLE[i + 1]
    return lo[0] + a * (hi[0] - lo[0]), lo[1] + a * (hi[1] - lo[1]), lo[2] + a * (hi[2] - lo[2])


def _wrap(f1: float, f2: float, f3: float, q1: float, q2: float, free_err: float) -> tuple[float, float]:
    """Medial and distal targets of the underactuated finger: each joint takes on what the joint before it is blocked from."""
    theta2 = min(f2 + max(0.0, f1 - q1 - free_err), _J2_UPPER_RAD)
    theta3 = min(f3 + max(0.0, theta2 - q2 - free_err), _J3_UPPER_RAD)
    return theta2, theta3


def _scissor_b_rad(mode: GripperMode, s_count: float) -> float:
    """Finger B's palm joint for a mode (finger C's is its negative), as perception.kinematics.counts_to_joint_angles."""
    if mode == GripperMode.PINCH:
        return -PINCH_SCISSOR_RAD
    if mode == GripperMode.WIDE:
        return PINCH_SCISSOR_RAD
    if mode == GripperMode.BASIC:
        return 0.0
    return math.radians(float(scissor_angle_deg(np.array([s_count]))[0]))


def _scissor_count_for(angle_b_rad: float) -> int:
    """Inverse of the published scissor mapping (for the S position reported in every mode)."""
    deg = math.degrees(angle_b_rad)
    s = 15.0 + (11.0 - deg) * (240.0 - 15.0) / 22.0
    return int(round(min(255.0, max(0.0, s))))


@dataclasses.dataclass
class _Finger:
    count: float = 0.0  # actuator count (gPO)
    requested: int = 0  # echo (gPR)
    speed: int = 255
    force: int = 150
    stalled: int = 0  # +1 stalled while closing, -1 while opening, 0 free
    torque_nm: float = 0.0


class SimGripper(SimDeviceLifecycle, Gripper):
    """A simulated Robotiq 3F on a :class:`~hal.sim.world.SimWorld` (``SimGripper(config, world=world)``)."""

    config_class = SimGripperConfig

    def __init__(self, config: SimGripperConfig | None = None, *, world: SimWorld) -> None:
        self.config = config if config is not None else SimGripperConfig()
        self.world = world
        self._connected = False
        self._fingers = {f: _Finger() for f in FINGERS_3F}
        self._scissor = _Finger(count=float(_scissor_count_for(0.0)))
        self._mode = GripperMode.BASIC
        self._activated = False
        self._activation = ActivationState.RESET
        self._go = False
        self._busy_until_s = 0.0  # activation or mode change completes at this simulated time
        self._scissor_from = 0.0
        self._scissor_to = 0.0
        self._scissor_t0 = 0.0
        self._fault: FaultInfo = NO_FAULT
        self._auto_release = False
        self._bound: tuple[Any, list[tuple[Any, Any, Any, int, int, int]]] | None = None
        self._sent: dict[str, list[tuple[float, float]]] = {f: [(math.nan, math.nan)] * 3 for f in FINGERS_3F}
        self._scissor_sent = math.nan
        self._joint_names: dict[str, tuple[str, str, str]] = {
            f: (f"finger_{f.lower()}_joint_1", f"finger_{f.lower()}_joint_2", f"finger_{f.lower()}_joint_3") for f in FINGERS_3F
        }

    def __str__(self) -> str:
        return f"SimGripper({self.config.name})"

    # --- lifecycle -------------------------------------------------------------------------------------------------------

    def _control_period_steps(self) -> int | None:
        return self.config.control_period_steps

    def _on_connect(self) -> None:
        self._apply_drive_gains()

    def _on_reset(self) -> None:
        """A new scene: the hand is at home, fully open; activation and mode persist, as on a robot between trials."""
        for f in self._fingers.values():
            f.count = 0.0
            f.requested = 0
            f.stalled = 0
        self._busy_until_s = 0.0
        if self._activation in (ActivationState.ACTIVATING, ActivationState.MODE_CHANGING):
            self._activation = ActivationState.READY if self._activated else ActivationState.RESET
        angle = _scissor_b_rad(self._mode, self._scissor.count)
        self._scissor_from = self._scissor_to = angle
        self._scissor_sent = math.nan
        self._apply_drive_gains()
        self._set_open_pose(angle)

    def _set_open_pose(self, scissor_b: float) -> None:
        hand = self.world.hand
        assert hand is not None
        q = hand.qpos()
        j1, j2, j3 = (math.radians(float(a[0])) for a in finger_angles_deg(np.array([0.0])))
        for f in FINGERS_3F:
            for name, a in zip(self._joint_names[f], (j1, j2, j3), strict=True):
                q[hand.qindex[name]] = a
        q[hand.qindex["finger_b_joint_scissor"]] = scissor_b
        q[hand.qindex["finger_c_joint_scissor"]] = -scissor_b
        hand.articulation.set_qpos(q.astype(np.float32))
        hand.articulation.set_qvel(np.zeros_like(q, dtype=np.float32))
        self._control()

    def _apply_drive_gains(self) -> None:
        hand = self.world.hand
        if hand is None:
            return
        sapien = self.world.sapien
        draw = self.world.regime_draw  # the regime's worn pads (hal.sim.regime); None: the config's
        mu = self.config.finger_friction if draw is None or draw.pad_friction is None else draw.pad_friction
        mat = sapien.physx.PhysxMaterial(mu, mu, 0.0)
        for link in hand.links.values():
            for shape in link.get_collision_shapes():
                shape.set_physical_material(mat)
        for f in FINGERS_3F:
            self._set_finger_gains(f)
        c = self.config
        for name in ("finger_b_joint_scissor", "finger_c_joint_scissor"):
            hand.joints[name].set_drive_properties(c.stiffness_nm_per_rad * 4, c.damping_nm_s_per_rad * 4, c.scissor_torque_nm)

    def _torque_limit(self, force: int, finger: str = "B") -> float:
        lo, hi = self.config.proximal_torque_nm
        ratio = self.config.opposed_finger_torque_ratio if finger == "A" else 1.0
        tau = lo + (hi - lo) * force / 255.0
        draw = self.world.regime_draw
        if draw is not None:  # the regime's actuator gain, held within the 3F's force range (hal.sim.regime)
            tau = clip_torque(self.world.regime, tau * draw.force_gain)
        return tau * ratio

    def _set_finger_gains(self, finger: str) -> None:
        hand = self.world.hand
        assert hand is not None
        c = self.config
        tau = self._torque_limit(self._fingers[finger].force, finger)
        for k, name in enumerate(self._joint_names[finger]):
            limit = tau if k == 0 else tau * c.distal_torque_ratio
            hand.joints[name].set_drive_properties(c.stiffness_nm_per_rad, c.damping_nm_s_per_rad, limit)

    # --- the controller (runs between physics steps) ---------------------------------------------------------------------

    def _rate_counts_per_s(self, speed: int) -> float:
        c = self.config
        t = c.full_stroke_slow_s + (c.full_stroke_fast_s - c.full_stroke_slow_s) * speed / 255.0
        draw = self.world.regime_draw
        if draw is not None:  # the regime's speed gain, held within the stroke times (the 3F's 22..110 mm/s)
            t = min(max(t / draw.speed_gain, c.full_stroke_fast_s), c.full_stroke_slow_s)
        return 255.0 / t

    def _goal(self, f: _Finger) -> float:
        if self._auto_release:
            return 0.0
        goal = float(f.requested)
        if self._mode == GripperMode.PINCH:
            goal = min(goal, float(PINCH_MAX_COUNT))
        return goal

    def _bind(self) -> list[tuple[Any, Any, Any, int, int, int]]:
        """(joint handles, qpos indices) per finger for the current scene (cached until the next reset)."""
        hand = self.world.hand
        assert hand is not None
        if self._bound is None or self._bound[0] is not hand:
            rows = []
            for f in FINGERS_3F:
                j1, j2, j3 = self._joint_names[f]
                rows.append((hand.joints[j1], hand.joints[j2], hand.joints[j3], hand.qindex[j1], hand.qindex[j2], hand.qindex[j3]))
            self._bound = (hand, rows)
            self._sent = {f: [(math.nan, math.nan)] * 3 for f in FINGERS_3F}
        return self._bound[1]

    def _control(self) -> None:
        hand = self.world.hand
        if hand is None:
            return
        c = self.config
        dt = c.control_period_steps * self.world.config.timestep_s
        now = self.world.time_s
        q = hand.articulation.get_qpos()
        busy = now < self._busy_until_s - 1e-12
        if not busy and self._activation in (ActivationState.ACTIVATING, ActivationState.MODE_CHANGING):
            self._activation = ActivationState.READY
        activating = self._activation == ActivationState.ACTIVATING
        moving_allowed = activating or (self._activated and self._go and not busy)
        stall_err, free_err = c.stall_error_rad, c.free_error_rad
        for name, (jh1, jh2, jh3, i1, i2, i3) in zip(FINGERS_3F, self._bind(), strict=True):
            f = self._fingers[name]
            goal = 0.0 if activating else self._goal(f)
            q1, q2, q3 = float(q[i1]), float(q[i2]), float(q[i3])
            old = f.count
            f1, f2, f3 = free_angles(old)
            theta2, theta3 = _wrap(f1, f2, f3, q1, q2, free_err)
            f.torque_nm = min(max(0.0, c.stiffness_nm_per_rad * (f1 - q1)), self._torque_limit(f.force, name))
            if not moving_allowed or abs(goal - old) < 1e-9:
                if abs(goal - old) < c.at_target_counts:
                    f.stalled = 0
            else:
                direction = 1.0 if goal > old else -1.0
                if direction > 0:
                    blocked = ((f1 - q1 > stall_err) and (theta2 - q2 > stall_err or theta2 >= _J2_UPPER_RAD - 1e-6)
                               and (theta3 - q3 > stall_err or theta3 >= _J3_UPPER_RAD - 1e-6))
                    if f.stalled > 0 and f1 - q1 > free_err:
                        blocked = True  # the motor stays stalled until the object is gone (the finger catches up with its target)
                else:
                    blocked = q1 - f1 > stall_err
                if blocked:
                    f.stalled = int(direction)
                else:
                    f.stalled = 0
                    step = self._rate_counts_per_s(255 if activating else f.speed) * dt
                    f.count = min(goal, old + step) if direction > 0 else max(goal, old - step)
                    if abs(goal - f.count) < c.at_target_counts:
                        f.count = goal  # the last fraction of a count: at the requested position
            if f.count != old:
                n1, n2, n3 = free_angles(f.count)
                theta2, theta3 = _wrap(n1, n2, n3, q1, q2, free_err)
                v1, v2, v3 = (n1 - f1) / dt, (n2 - f2) / dt, (n3 - f3) / dt
                f1 = n1
            else:
                v1 = v2 = v3 = 0.0
            sent = self._sent[name]
            for k, (joint, target, vel) in enumerate(((jh1, f1, v1), (jh2, theta2, v2), (jh3, theta3, v3))):
                # resend only what changed: every drive write wakes the articulation and costs PhysX a full solve
                if abs(target - sent[k][0]) > _RESEND_RAD or vel != sent[k][1]:
                    joint.set_drive_target(target)
                    joint.set_drive_velocity_target(vel)
                    sent[k] = (target, vel)
        # palm (scissor) joints
        if self._activation == ActivationState.MODE_CHANGING and c.mode_change_time_s > 0:
            a = min(1.0, (now - self._scissor_t0) / c.mode_change_time_s)
        elif activating and c.activation_time_s > 0:
            a = min(1.0, (now - self._scissor_t0) / c.activation_time_s)
        else:
            a = 1.0
        if self._mode == GripperMode.SCISSOR and not busy and self._activated and self._go:
            s = self._scissor
            goal_s = float(s.requested)
            step = self._rate_counts_per_s(s.speed) * dt
            s.count = min(goal_s, s.count + step) if goal_s > s.count else max(goal_s, s.count - step)
            self._scissor_to = _scissor_b_rad(GripperMode.SCISSOR, s.count)
            self._scissor_from = self._scissor_to
        sb = self._scissor_from + (self._scissor_to - self._scissor_from) * a
        if sb != self._scissor_sent:
            hand.joints["finger_b_joint_scissor"].set_drive_target(sb)
            hand.joints["finger_c_joint_scissor"].set_drive_target(-sb)
            self._scissor_sent = sb

    # --- Gripper interface -----------------------------------------------------------------------------------------------

    @property
    def mode(self) -> GripperMode:
        return self._mode

    def activate(self, *, force: bool = False, timeout_s: float = 10.0) -> GripperStatus:
        self._require_connected()
        if self._activated and self._activation == ActivationState.READY and not self._fault.is_fault and not force:
            return self.status()
        self._fault = NO_FAULT
        self._auto_release = False
        self._activated = True
        self._go = False
        self._activation = ActivationState.ACTIVATING
        self._busy_until_s = self.world.time_s + self.config.activation_time_s
        for f in self._fingers.values():
            f.requested = 0
        self._set_mode_now(self.config.activation_mode)
        self._wait(lambda: self._activation == ActivationState.READY and not self._busy(), timeout_s, "activation")
        return self.status()

    def reset(self, *, timeout_s: float = 2.0) -> GripperStatus:
        self._require_connected()
        self._activated = False
        self._go = False
        self._auto_release = False
        self._fault = NO_FAULT
        self._activation = ActivationState.RESET
        self.world.step(self.config.control_period_steps)
        return self.status()

    def set_mode(self, mode: GripperMode, *, timeout_s: float = 5.0) -> GripperStatus:
        self._require_connected()
        mode = GripperMode(mode)
        if mode == self._mode and self._activation == ActivationState.READY:
            return self.status()
        self._start_mode_change(mode)
        self._wait(lambda: self._activation == ActivationState.READY and not self._busy(), timeout_s, "mode change")
        return self.status()

    def _busy(self) -> bool:
        return self.world.time_s < self._busy_until_s - 1e-12

    def _set_mode_now(self, mode: GripperMode) -> None:
        """Take ``mode`` as part of an activation (the palm joints move during the activation time)."""
        hand = self.world.hand
        assert hand is not None
        self._scissor_from = float(hand.qpos()[hand.qindex["finger_b_joint_scissor"]])
        self._scissor_to = _scissor_b_rad(mode, self._scissor.count)
        self._scissor_t0 = self.world.time_s
        self._mode = mode

    def _start_mode_change(self, mode: GripperMode) -> None:
        hand = self.world.hand
        assert hand is not None
        current = float(hand.qpos()[hand.qindex["finger_b_joint_scissor"]])
        self._mode = mode
        self._scissor_from = current
        self._scissor_to = _scissor_b_rad(mode, self._scissor.count)
        self._scissor_t0 = self.world.time_s
        if self._activated:
            self._activation = ActivationState.MODE_CHANGING
            self._busy_until_s = max(self._busy_until_s, self.world.time_s + self.config.mode_change_time_s)

    def command(self, cmd: GripperCommand) -> GripperCommand:
        self._require_connected()
        if not cmd.activate:
            self.reset()
            return cmd
        sent = self._clip(cmd)
        if not self._activated:
            self._activated = True
            self._activation = ActivationState.ACTIVATING
            self._busy_until_s = self.world.time_s + self.config.activation_time_s
        if sent.mode != self._mode:
            self._start_mode_change(sent.mode)
        fingers = {"A": sent.fingers, "B": sent.finger_b or sent.fingers, "C": sent.finger_c or sent.fingers}
        for name, fc in fingers.items():
            f = self._fingers[name]
            if f.force != fc.force:
                f.force = fc.force
                self._set_finger_gains(name)
            f.requested, f.speed = fc.position, fc.speed
            f.stalled = 0
        if sent.scissor is not None:
            self._scissor.requested, self._scissor.speed, self._scissor.force = (sent.scissor.position, sent.scissor.speed,
                                                                                 sent.scissor.force)
        self._go = sent.go
        if sent.auto_release:
            self._auto_release = True
        return sent

    def _clip(self, cmd: GripperCommand) -> GripperCommand:
        c = self.config

        def clip(fc: FingerCommand | None, label: str) -> FingerCommand | None:
            if fc is None:
                return None
            speed, force = min(fc.speed, c.max_speed), min(fc.force, c.max_force)
            if (speed, force) != (fc.speed, fc.force):
                log.info("%s: %s speed/force %d/%d clipped to %d/%d", self, label, fc.speed, fc.force, speed, force)
                return dataclasses.replace(fc, speed=speed, force=force)
            return fc

        fingers = clip(cmd.fingers, "fingers")
        assert fingers is not None
        return dataclasses.replace(cmd, fingers=fingers, finger_b=clip(cmd.finger_b, "finger B"),
                                   finger_c=clip(cmd.finger_c, "finger C"), scissor=clip(cmd.scissor, "scissor"))

    def status(self, *, max_age_s: float | None = None) -> GripperStatus:
        """The state now (sim status is always current, so ``max_age_s`` never raises)."""
        self._require_connected()
        c = self.config
        fingers: dict[str, FingerStatus] = {}
        dets = []
        for name in FINGERS_3F:
            f = self._fingers[name]
            goal = self._goal(f)
            if abs(goal - f.count) < c.at_target_counts:
                det = ObjectDetection.AT_TARGET
            elif f.stalled > 0:
                det = ObjectDetection.CONTACT_CLOSING
            elif f.stalled < 0:
                det = ObjectDetection.CONTACT_OPENING
            else:
                det = ObjectDetection.MOVING
            if not self._activated or self._activation == ActivationState.ACTIVATING:
                det = ObjectDetection.MOVING if self._activation == ActivationState.ACTIVATING else det
            dets.append(det)
            current = int(round(255.0 * f.torque_nm / self._torque_limit(255, name)))
            fingers[name] = FingerStatus(requested=f.requested, position=int(round(f.count)), current_raw=min(255, max(0, current)),
                                         object=det)
        sb = self._scissor_sent if math.isfinite(self._scissor_sent) else self._scissor_to  # the palm joints' drive target
        s_pos = int(round(self._scissor.count)) if self._mode == GripperMode.SCISSOR else _scissor_count_for(sb)
        fingers[SCISSOR] = FingerStatus(requested=self._scissor.requested, position=s_pos, current_raw=0,
                                        object=ObjectDetection.AT_TARGET if not self._busy() else ObjectDetection.MOVING)
        if self._activation != ActivationState.READY or not self._go:
            motion = MotionState.MOVING if self._activation != ActivationState.READY else self._motion(dets)
        else:
            motion = self._motion(dets)
        fault = self._fault
        if self._auto_release and all(f.count <= 0.5 for f in self._fingers.values()):
            fault = self._fault = AUTO_RELEASE_DONE
        return GripperStatus(model=MODEL, activated=self._activated, mode=self._mode, go=self._go, activation=self._activation,
                             motion=motion, fingers=fingers, fault=fault, timestamp_s=self.world.time_s)

    @staticmethod
    def _motion(dets: list[ObjectDetection]) -> MotionState:
        contact = (ObjectDetection.CONTACT_CLOSING, ObjectDetection.CONTACT_OPENING)
        if all(d == ObjectDetection.AT_TARGET for d in dets):
            return MotionState.AT_TARGET
        if all(d in contact for d in dets):
            return MotionState.ALL_STOPPED
        if all(d in contact or d == ObjectDetection.AT_TARGET for d in dets):
            return MotionState.SOME_STOPPED
        return MotionState.MOVING

    def wait_for_motion(self, *, timeout_s: float) -> GripperStatus:
        self._require_connected()

        def done() -> bool:
            if self._activation != ActivationState.READY or self._busy():
                return False
            return not self._go or self._motion(self._detections()) != MotionState.MOVING

        self._wait(done, timeout_s, "finger motion")
        return self.status()

    def _detections(self) -> list[ObjectDetection]:
        out = []
        for name in FINGERS_3F:
            f = self._fingers[name]
            if abs(self._goal(f) - f.count) < self.config.at_target_counts:
                out.append(ObjectDetection.AT_TARGET)
            elif f.stalled:
                out.append(ObjectDetection.CONTACT_CLOSING if f.stalled > 0 else ObjectDetection.CONTACT_OPENING)
            else:
                out.append(ObjectDetection.MOVING)
        return out

    def _wait(self, done: Any, timeout_s: float, what: str) -> None:
        if not self.world.step_until(done, timeout_s=timeout_s, check_every_steps=self.config.control_period_steps):
            raise DeviceTimeoutError(f"{what} did not complete within {timeout_s} s (simulated)", device=str(self))

    def stop(self) -> None:
        self._require_connected()
        self._go = False

    def auto_release(self, *, timeout_s: float = 5.0) -> GripperStatus:
        """Open all fingers at full speed, then report the major fault 0x0F (reset and activation required), as the 3F does."""
        self._require_connected()
        self._auto_release = True
        self._go = True
        for f in self._fingers.values():
            f.speed = 255
        self._wait(lambda: all(f.count <= 0.5 for f in self._fingers.values()), timeout_s, "automatic release")
        return self.status()

    # --- sim extras ------------------------------------------------------------------------------------------------------

    def counts(self) -> tuple[int, int, int, int]:
        """(A, B, C, S) actual counts, as ``status().counts()``."""
        return self.status().counts()


__all__ = ["MODEL", "SimGripper"]
