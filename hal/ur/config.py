"""Configuration of the Universal Robots arm backend."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hal.config import check_choice, check_positive, check_range
from hal.errors import ConfigError
from hal.geometry import Pose, make_pose, rpy_to_matrix

CONTROL_CHOICES = ("rtde", "urscript")
WORKSPACE_POLICIES = ("clip", "reject")


def _vec3(name: str, value: tuple[float, ...]) -> None:
    if len(value) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in value):
        raise ConfigError(name, f"must be three finite numbers, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class URConfig:
    """A UR3/UR5/UR10/UR16 (CB3 or e-Series) driven over RTDE; the world frame is the robot base unless ``base_*`` say not."""

    # Controller address (the robot's network settings on the pendant). RTDE (30004), dashboard (29999) and the script
    # port (30003) are fixed by the controller.
    host: str
    # "rtde": ur_rtde's RTDEControlInterface (uploads its control script; the controller must be in remote control on
    # e-Series). "urscript": send movel/stopl as URScript text to the script port and watch the pose over RTDE: no
    # script upload, coarser feedback; this is what the emulator implements (see docs/hardware.md).
    control: str = "rtde"
    # RTDE output rate; -1 lets ur_rtde choose (500 Hz e-Series, 125 Hz CB3).
    rtde_frequency_hz: float = -1.0
    # Upper bound of every TCP speed sent, whatever a caller asks (the gripper carries taxels and a camera cable).
    max_speed_m_s: float = 0.25
    # Tool acceleration of moves, and deceleration of stop() (ur_rtde's stopL default is 10 m/s^2: abrupt).
    acceleration_m_s2: float = 0.5
    stop_deceleration_m_s2: float = 2.0
    # The gripper's root frame ("wrist") in the flange frame: the tool-frame offset of the adapter plate. The
    # controller's own TCP must stay at the flange (zero), or the offset would count twice.
    tool_offset_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tool_offset_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # The robot base in the world frame (identity: the world is the base).
    base_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # Box, in the world frame, that the wrist origin must stay in (table top, no reaching behind the robot).
    workspace_min_m: tuple[float, float, float] = (-0.8, -0.8, 0.02)
    workspace_max_m: tuple[float, float, float] = (0.8, 0.8, 0.9)
    # Goals outside the box: "clip" moves to the nearest point inside and logs it; "reject" raises ConfigError.
    workspace_policy: str = "clip"
    # A move has arrived when the measured wrist is this close to the goal.
    position_tolerance_m: float = 0.002
    orientation_tolerance_rad: float = 0.01
    # TCP reachability check and ur_rtde connection: fail connect() after this long.
    connect_timeout_s: float = 5.0
    # wrist_pose() raises StaleDataError when the controller timestamp has not advanced for this long.
    stale_after_s: float = 0.5
    # Poll period while waiting for a move to finish.
    poll_period_s: float = 0.004

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host:
            raise ConfigError("host", "must be the controller's address")
        check_choice("control", self.control, CONTROL_CHOICES)
        check_choice("workspace_policy", self.workspace_policy, WORKSPACE_POLICIES)
        if self.rtde_frequency_hz != -1.0:
            check_range("rtde_frequency_hz", self.rtde_frequency_hz, 1.0, 500.0)
        check_range("max_speed_m_s", self.max_speed_m_s, 1e-4, 3.0)  # 3 m/s: UR's tool speed limit range
        check_range("acceleration_m_s2", self.acceleration_m_s2, 1e-3, 15.0)
        check_range("stop_deceleration_m_s2", self.stop_deceleration_m_s2, 1e-3, 15.0)
        for name in ("tool_offset_xyz_m", "tool_offset_rpy_rad", "base_xyz_m", "base_rpy_rad", "workspace_min_m",
                     "workspace_max_m"):
            _vec3(name, getattr(self, name))
        if np.any(np.asarray(self.workspace_min_m) >= np.asarray(self.workspace_max_m)):
            raise ConfigError("workspace_max_m", f"must exceed workspace_min_m on every axis: {self.workspace_min_m} "
                              f"vs {self.workspace_max_m}")
        for name in ("position_tolerance_m", "orientation_tolerance_rad", "connect_timeout_s", "stale_after_s",
                     "poll_period_s"):
            check_positive(name, getattr(self, name))

    def T_flange_wrist(self) -> Pose:
        return make_pose(rpy_to_matrix(*self.tool_offset_rpy_rad), self.tool_offset_xyz_m)

    def T_world_base(self) -> Pose:
        return make_pose(rpy_to_matrix(*self.base_rpy_rad), self.base_xyz_m)
