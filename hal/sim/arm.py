"""The wrist in SAPIEN: the hand's root link pulled along straight-line paths by a 6-DoF PD drive (:class:`hal.interfaces.Arm`).

The hand is a free-floating articulation with gravity switched off (the arm carries it); a PD drive between the world and the
palm follows a moving target: position interpolated linearly at the commanded speed, orientation slerped at
``angular_speed_rad_s``, with the path velocity as the drive's velocity target so the palm tracks without lag. A held
object's weight and the contact forces act on the drive, so a grasp that slips shows up in the physics, not in a script.
No arm links or joint limits are simulated: reachability is the configured workspace box. ``move_to`` blocks for the
simulated duration of the path and returns the measured wrist pose.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError, DeviceTimeoutError, WorkspaceError
from hal.geometry import (
    Pose,
    as_pose,
    make_pose,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    rotation_angle,
    rotation_axis_between,
    slerp_quat_wxyz,
)
from hal.interfaces import Arm
from hal.sim.config import SimArmConfig
from hal.sim.device import SimDeviceLifecycle
from hal.sim.world import SimWorld, matrix_to_pose

log = logging.getLogger(__name__)


_ZERO3 = np.zeros(3)


@dataclass(frozen=True)
class _Path:
    t0: float
    duration: float
    p0: NDArray[np.float64]
    p1: NDArray[np.float64]
    q0: NDArray[np.float64]
    q1: NDArray[np.float64]
    angle: float
    v: NDArray[np.float64]
    w: NDArray[np.float64]


class SimArm(SimDeviceLifecycle, Arm):
    """A simulated wrist on a :class:`~hal.sim.world.SimWorld` (``SimArm(config, world=world)``)."""

    config_class = SimArmConfig

    def __init__(self, config: SimArmConfig | None = None, *, world: SimWorld) -> None:
        self.config = config if config is not None else SimArmConfig()
        self.world = world
        self._connected = False
        self._path: _Path | None = None
        self._target_pq: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    def __str__(self) -> str:
        return f"SimArm({self.config.name})"

    def _control_period_steps(self) -> int | None:
        return self.config.control_period_steps

    def _on_connect(self) -> None:
        self._on_reset()

    def _on_reset(self) -> None:
        hand = self.world.hand
        assert hand is not None
        c = self.config
        for ax in ("x", "y", "z"):
            getattr(hand.drive, f"set_drive_property_{ax}")(c.linear_stiffness_n_per_m, c.linear_damping_n_s_per_m, c.linear_force_limit_n)
        hand.drive.set_drive_property_slerp(c.angular_stiffness_nm_per_rad, c.angular_damping_nm_s_per_rad, c.angular_force_limit_nm)
        self._path = None
        self._set_target(hand.wrist_pose(), np.zeros(3), np.zeros(3))

    def _set_target(self, T: Pose, v: NDArray[np.float64], w: NDArray[np.float64]) -> None:
        self._send(T[:3, 3], matrix_to_quat_wxyz(T[:3, :3]), v, w)

    def _send(self, p: NDArray[np.float64], q_wxyz: NDArray[np.float64], v: NDArray[np.float64], w: NDArray[np.float64]) -> None:
        hand = self.world.hand
        assert hand is not None
        sapien = self.world.sapien
        self._target_pq = (np.array(p, dtype=np.float64), np.array(q_wxyz, dtype=np.float64))
        hand.drive.set_drive_target(sapien.Pose(np.asarray(p, dtype=np.float32), np.asarray(q_wxyz, dtype=np.float32)))
        hand.drive.set_drive_velocity_target(np.asarray(v, dtype=np.float32), np.asarray(w, dtype=np.float32))

    def _control(self) -> None:
        path = self._path
        if path is None or self.world.hand is None:
            return
        t = self.world.time_s + self.config.control_period_steps * self.world.config.timestep_s - path.t0  # end of this tick
        a = 1.0 if path.duration <= 0 else min(1.0, max(0.0, t / path.duration))
        p = path.p0 + a * (path.p1 - path.p0)
        q = path.q1 if path.angle == 0.0 else slerp_quat_wxyz(path.q0, path.q1, a)
        if a < 1.0:
            self._send(p, q, path.v, path.w)
        else:
            self._path = None
            self._send(p, q, _ZERO3, _ZERO3)

    # --- Arm interface ---------------------------------------------------------------------------------------------------

    def wrist_pose(self) -> Pose:
        self._require_connected()
        hand = self.world.hand
        assert hand is not None
        return hand.wrist_pose()

    def _check_goal(self, T: Pose) -> None:
        lo, hi = np.asarray(self.config.workspace_min_m), np.asarray(self.config.workspace_max_m)
        p = T[:3, 3]
        if np.any(p < lo) or np.any(p > hi):
            raise WorkspaceError(f"goal {np.round(p, 3).tolist()} m is outside the workspace {lo.tolist()}..{hi.tolist()}",
                                 device=str(self), hint="choose a reachable goal or widen workspace_min_m/workspace_max_m")

    def move_to(self, T_world_wrist: Pose, *, speed_m_s: float = 0.25, timeout_s: float = 10.0) -> Pose:
        self._require_connected()
        goal = as_pose(T_world_wrist, name="T_world_wrist")
        self._check_goal(goal)
        c = self.config
        if speed_m_s <= 0:
            raise ConfigError("speed_m_s", f"must be > 0, got {speed_m_s}")
        if speed_m_s > c.max_speed_m_s:
            log.info("%s: speed %.3f m/s clipped to %.3f m/s", self, speed_m_s, c.max_speed_m_s)
            speed_m_s = c.max_speed_m_s
        start = self.target if self._target_pq is not None else self.wrist_pose()
        assert start is not None
        dist = float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
        ang = rotation_angle(start[:3, :3], goal[:3, :3])
        duration = max(dist / speed_m_s, ang / c.angular_speed_rad_s)
        q0, q1 = matrix_to_quat_wxyz(start[:3, :3]), matrix_to_quat_wxyz(goal[:3, :3])
        v = (goal[:3, 3] - start[:3, 3]) / duration if duration > 0 else np.zeros(3)
        w = rotation_axis_between(start[:3, :3], goal[:3, :3]) * ang / duration if duration > 0 else np.zeros(3)
        self._path = _Path(t0=self.world.time_s, duration=duration, p0=start[:3, 3].copy(), p1=goal[:3, 3].copy(), q0=q0, q1=q1,
                           angle=ang if ang > 1e-9 else 0.0, v=v, w=w)
        end = self.world.time_s + timeout_s
        self.world.step_until(lambda: self._path is None, timeout_s=min(timeout_s, duration + 1e-9) + self.world.dt,
                              check_every_steps=c.control_period_steps)
        if self._path is not None:
            self.stop()
            raise DeviceTimeoutError(f"the path takes {duration:.2f} s, longer than the timeout {timeout_s} s (simulated)",
                                     device=str(self))

        def arrived() -> bool:
            T = self.wrist_pose()
            return (float(np.linalg.norm(T[:3, 3] - goal[:3, 3])) < c.position_tolerance_m
                    and rotation_angle(T[:3, :3], goal[:3, :3]) < c.angle_tolerance_rad)

        remaining = max(0.0, end - self.world.time_s)
        if not self.world.step_until(arrived, timeout_s=min(remaining, c.settle_timeout_s), check_every_steps=c.control_period_steps):
            T = self.wrist_pose()
            raise DeviceTimeoutError(
                f"the wrist stopped {1000 * np.linalg.norm(T[:3, 3] - goal[:3, 3]):.1f} mm and "
                f"{np.degrees(rotation_angle(T[:3, :3], goal[:3, :3])):.2f} deg from the goal (blocked by contact?)",
                device=str(self))
        return self.wrist_pose()

    def stop(self) -> None:
        self._require_connected()
        self._path = None
        self._set_target(self.wrist_pose(), np.zeros(3), np.zeros(3))

    # --- sim extras ------------------------------------------------------------------------------------------------------

    def teleport(self, T_world_wrist: Pose) -> Pose:
        """Put the wrist at a pose instantly (free-space moves between trials). Only for a hand that holds nothing."""
        self._require_connected()
        goal = as_pose(T_world_wrist, name="T_world_wrist")
        self._check_goal(goal)
        hand = self.world.hand
        assert hand is not None
        hand.articulation.set_root_pose(matrix_to_pose(self.world.sapien, goal))
        hand.articulation.set_root_linear_velocity(np.zeros(3, dtype=np.float32))
        hand.articulation.set_root_angular_velocity(np.zeros(3, dtype=np.float32))
        self._path = None
        self._set_target(goal, np.zeros(3), np.zeros(3))
        return goal

    @property
    def target(self) -> Pose | None:
        """The drive target now (the commanded path point)."""
        if self._target_pq is None:
            return None
        return make_pose(quat_wxyz_to_matrix(self._target_pq[1]), self._target_pq[0])


__all__ = ["SimArm"]
