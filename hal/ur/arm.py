"""An :class:`~hal.interfaces.Arm` on Universal Robots controllers through ur_rtde.

Differs from the interface docstrings only where said here:

- State (TCP pose, safety mode, robot mode, controller clock) comes from ur_rtde's ``RTDEReceiveInterface``; motion goes
  through ``RTDEControlInterface`` (``control="rtde"``) or :class:`hal.ur.urscript.URScriptControl` (``control="urscript"``).
  Both start the move asynchronously; :meth:`URArm.move_to` then watches the pose until it is within the configured
  tolerance, a safety stop appears, the link drops, or ``timeout_s`` passes (then the arm is stopped).
- ``T_world_wrist = T_world_base @ T_base_flange @ T_flange_wrist``: the tool offset is applied here, so the controller's
  TCP must be the flange (zero TCP offset).
- Goals whose wrist origin leaves ``workspace_min_m..workspace_max_m`` are clipped into it (logged) or rejected with
  WorkspaceError (``workspace_policy``). Speeds above ``max_speed_m_s`` are clipped (logged).
- Safety stops are :class:`~hal.errors.DeviceFaultError` whose ``code`` is the RTDE ``safety_mode`` (3 protective stop,
  5 safeguard stop, 6/7 emergency stop, ...); a lost link is :class:`~hal.errors.DeviceOperationError`; a controller
  clock that stops advancing is :class:`~hal.errors.StaleDataError`.

ur_rtde raises ``RuntimeError`` for its failures; they are translated here, once.
"""

from __future__ import annotations

import importlib
import logging
import math
import socket
import time
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from hal.errors import (
    BackendUnavailableError,
    ConfigError,
    DeviceFaultError,
    DeviceInitError,
    DeviceOperationError,
    DeviceTimeoutError,
    StaleDataError,
    WorkspaceError,
)
from hal.geometry import Pose, as_pose, invert, matrix_to_rotvec
from hal.interfaces import Arm
from hal.lifecycle import DeviceLifecycle
from hal.registry import INSTALL_HINTS
from hal.ur.config import URConfig
from hal.ur.rtde import (
    PORT_DASHBOARD,
    PORT_RTDE,
    RobotMode,
    RuntimeState,
    SafetyMode,
    matrix_to_pose,
    pose_to_matrix,
    safety_fault,
)
from hal.ur.urscript import URScriptControl

log = logging.getLogger(__name__)

RECEIVE_VARIABLES = ["timestamp", "actual_TCP_pose", "actual_TCP_speed", "robot_mode", "safety_mode", "runtime_state"]
SETTLED_SPEED_M_S = 0.002  # a move has finished when the TCP is within tolerance and slower than this


def import_ur_module(name: str) -> ModuleType:
    """Import one of ur_rtde's modules (rtde_receive, rtde_control, dashboard_client) or raise BackendUnavailableError."""
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        raise BackendUnavailableError(f"the ur arm backend cannot import {name}: {exc}",
                                      hint=INSTALL_HINTS.get(name, "pip install 'vtgrasp[ur]'")) from exc


@dataclass(frozen=True)
class URState:
    """One reading of the controller."""

    T_world_wrist: Pose
    safety_mode: int
    robot_mode: int
    runtime_state: int
    controller_time_s: float
    tcp_speed_m_s: float = 0.0

    @property
    def can_move(self) -> bool:
        return safety_fault(self.safety_mode) is None and self.robot_mode == RobotMode.RUNNING

    def to_dict(self) -> dict[str, Any]:
        def name(enum: Any, v: int) -> str:
            try:
                return str(enum(v).name.lower())
            except ValueError:
                return str(v)

        return {
            "T_world_wrist": self.T_world_wrist.tolist(),
            "safety_mode": name(SafetyMode, self.safety_mode),
            "robot_mode": name(RobotMode, self.robot_mode),
            "runtime_state": name(RuntimeState, self.runtime_state),
            "controller_time_s": self.controller_time_s,
            "tcp_speed_m_s": self.tcp_speed_m_s,
        }


class URArm(DeviceLifecycle, Arm):
    """A UR arm; the gripper's root frame ("wrist") is the flange plus the configured tool offset."""

    config_class = URConfig

    def __init__(self, config: URConfig) -> None:
        self.config = config
        self._T_flange_wrist = config.T_flange_wrist()
        self._T_wrist_flange = invert(self._T_flange_wrist)
        self._T_world_base = config.T_world_base()
        self._T_base_world = invert(self._T_world_base)
        self._receive: Any = None
        self._control: Any = None
        self._last_ts = math.nan
        self._last_ts_change_s = 0.0

    def __str__(self) -> str:
        return f"ur({self.config.host}, control={self.config.control})"

    # ------------------------------------------------------------------ lifecycle

    @property
    def is_connected(self) -> bool:
        return self._receive is not None and self._control is not None

    def _open(self) -> None:
        receive_mod = import_ur_module("rtde_receive")
        control_mod = import_ur_module("rtde_control") if self.config.control == "rtde" else None
        # ur_rtde's own connect has no timeout we can set: check that the controller answers first
        self._probe(PORT_RTDE)
        try:
            self._receive = receive_mod.RTDEReceiveInterface(self.config.host, self.config.rtde_frequency_hz, RECEIVE_VARIABLES)
        except RuntimeError as exc:
            raise DeviceInitError(f"RTDE receive interface failed: {exc}", device=str(self),
                                  hint="is another client using every RTDE recipe slot?") from exc
        if control_mod is not None:
            try:
                self._control = control_mod.RTDEControlInterface(self.config.host)
            except RuntimeError as exc:
                raise DeviceInitError(
                    f"RTDE control interface failed: {exc}", device=str(self),
                    hint="e-Series: put the controller in remote control; stop programs running on the pendant",
                ) from exc
        else:
            self._control = URScriptControl(self.config.host, timeout_s=self.config.connect_timeout_s)
        self._last_ts = math.nan
        self._wait_first_state()
        st = self.state()
        log.info("%s connected: safety %s, robot %s", self, st.to_dict()["safety_mode"], st.to_dict()["robot_mode"])
        fault = safety_fault(st.safety_mode)
        if fault is not None:
            log.warning("%s: connected in a safety stop: %s (%s)", self, fault.meaning, fault.action)

    def _release(self) -> None:
        control, self._control = self._control, None
        receive, self._receive = self._receive, None
        if control is not None:
            try:
                if hasattr(control, "stopScript"):  # ur_rtde: end the uploaded control script
                    control.stopScript()
                control.disconnect()
            except RuntimeError as exc:  # the link is already gone: nothing left to release
                log.debug("%s: disconnect: %s", self, exc)
        # ur_rtde's RTDEReceiveInterface disconnects in its destructor, which runs here as the last reference goes;
        # calling disconnect() first would only double its ~0.5 s teardown.
        del receive

    def _probe(self, port: int) -> None:
        try:
            with socket.create_connection((self.config.host, port), timeout=self.config.connect_timeout_s):
                pass
        except OSError as exc:
            raise DeviceInitError(f"controller does not answer on port {port}: {exc}", device=str(self),
                                  hint="check the address, the network cable and that the controller has booted") from exc

    def _wait_first_state(self) -> None:
        deadline = time.monotonic() + self.config.connect_timeout_s
        while time.monotonic() < deadline:
            if self._receive.isConnected() and self._receive.getTimestamp() > 0:
                return
            time.sleep(0.01)
        raise DeviceInitError(f"no RTDE state within {self.config.connect_timeout_s} s", device=str(self))

    # ------------------------------------------------------------------ state

    def state(self) -> URState:
        """Read the controller: pose, safety and robot mode. Reconnects the RTDE link once if it dropped."""
        self._require_connected()
        if not self._receive.isConnected():
            self._reconnect_receive()
        try:
            ts = float(self._receive.getTimestamp())
            pose = list(self._receive.getActualTCPPose())
            safety = int(self._receive.getSafetyMode())
            robot = int(self._receive.getRobotMode())
            runtime = int(self._receive.getRuntimeState())
            speed = float(np.linalg.norm(list(self._receive.getActualTCPSpeed())[:3]))
        except RuntimeError as exc:
            raise DeviceOperationError(f"reading RTDE state failed: {exc}", device=str(self)) from exc
        now = time.monotonic()
        if ts != self._last_ts:
            self._last_ts, self._last_ts_change_s = ts, now
        elif now - self._last_ts_change_s > self.config.stale_after_s:
            raise StaleDataError(
                f"controller clock stuck at {ts:.3f} s for {now - self._last_ts_change_s:.2f} s", device=str(self),
                hint="the RTDE stream stalled: network, or the controller is overloaded")
        T = self._T_world_base @ pose_to_matrix(pose) @ self._T_flange_wrist
        return URState(T_world_wrist=T, safety_mode=safety, robot_mode=robot, runtime_state=runtime,
                       controller_time_s=ts, tcp_speed_m_s=speed)

    def _reconnect_receive(self) -> None:
        log.warning("%s: RTDE link lost; reconnecting", self)
        try:
            self._probe(PORT_RTDE)
            self._receive.reconnect()
        except (RuntimeError, DeviceInitError) as exc:
            raise DeviceOperationError(f"RTDE link lost and reconnect failed: {exc}", device=str(self),
                                       hint="check the network; then connect() again") from exc
        if not self._receive.isConnected():
            raise DeviceOperationError("RTDE link lost and did not come back", device=str(self))
        self._last_ts = math.nan

    def _raise_if_fault(self, st: URState) -> None:
        fault = safety_fault(st.safety_mode)
        if fault is not None:
            raise DeviceFaultError(fault, device=str(self))
        if st.robot_mode != RobotMode.RUNNING:
            try:
                mode = RobotMode(st.robot_mode).name.lower()
            except ValueError:
                mode = str(st.robot_mode)
            raise DeviceOperationError(f"robot mode is {mode}, not running", device=str(self),
                                       hint="power on and release the brakes on the pendant")

    # ------------------------------------------------------------------ Arm

    def wrist_pose(self) -> Pose:
        return self.state().T_world_wrist

    def limit_goal(self, T_world_wrist: Pose) -> Pose:
        """Apply the workspace box to a goal (clip and log, or WorkspaceError); returns the goal actually used."""
        goal = as_pose(T_world_wrist, name="T_world_wrist")
        lo, hi = np.asarray(self.config.workspace_min_m), np.asarray(self.config.workspace_max_m)
        p = goal[:3, 3]
        clipped = np.clip(p, lo, hi)
        if not np.allclose(clipped, p):
            if self.config.workspace_policy == "reject":
                raise WorkspaceError(f"goal {np.round(p, 4).tolist()} is outside the workspace {lo.tolist()}..{hi.tolist()}",
                                     device=str(self), hint="choose a reachable goal, or widen workspace_min_m/workspace_max_m")
            log.warning("%s: goal %s clipped to the workspace: %s", self, np.round(p, 4).tolist(),
                        np.round(clipped, 4).tolist())
            goal = goal.copy()
            goal[:3, 3] = clipped
        return goal

    def move_to(self, T_world_wrist: Pose, *, speed_m_s: float = 0.25, timeout_s: float = 10.0) -> Pose:
        self._require_connected()
        goal = self.limit_goal(T_world_wrist)
        speed = float(speed_m_s)
        if not speed > 0:
            raise ConfigError("speed_m_s", f"must be > 0, got {speed_m_s!r}")
        if speed > self.config.max_speed_m_s:
            log.warning("%s: speed %.3f m/s clipped to max_speed_m_s=%.3f", self, speed, self.config.max_speed_m_s)
            speed = self.config.max_speed_m_s
        self._raise_if_fault(self.state())
        target = matrix_to_pose(self._T_base_world @ goal @ self._T_wrist_flange)
        try:
            accepted = self._control.moveL(target, speed, self.config.acceleration_m_s2, True)
        except RuntimeError as exc:
            raise DeviceOperationError(f"moveL failed: {exc}", device=str(self)) from exc
        if not accepted:
            self._raise_if_fault(self.state())
            raise DeviceOperationError("the controller refused the move", device=str(self))
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.state()
            self._raise_if_fault(st)
            if self._arrived(st.T_world_wrist, goal) and st.tcp_speed_m_s < SETTLED_SPEED_M_S:
                return st.T_world_wrist
            if time.monotonic() > deadline:
                self.stop()
                err = float(np.linalg.norm(st.T_world_wrist[:3, 3] - goal[:3, 3]))
                raise DeviceTimeoutError(f"move not finished within {timeout_s} s ({err * 1000:.1f} mm to go); "
                                         "arm stopped", device=str(self))
            time.sleep(self.config.poll_period_s)

    def _arrived(self, T: Pose, goal: Pose) -> bool:
        dp = float(np.linalg.norm(T[:3, 3] - goal[:3, 3]))
        dr = float(np.linalg.norm(matrix_to_rotvec(T[:3, :3].T @ goal[:3, :3])))
        return dp <= self.config.position_tolerance_m and dr <= self.config.orientation_tolerance_rad

    def stop(self) -> None:
        self._require_connected()
        try:
            self._control.stopL(self.config.stop_deceleration_m_s2)
        except RuntimeError as exc:
            raise DeviceOperationError(f"stopL failed: {exc}", device=str(self)) from exc

    # ------------------------------------------------------------------ recovery

    def unlock_protective_stop(self, *, timeout_s: float = 5.0) -> URState:
        """Clear a protective stop through the dashboard server (after the cause was removed), and wait until the
        safety mode is normal again. UR refuses this within 5 s of the stop."""
        self._require_connected()
        dashboard = import_ur_module("dashboard_client")
        self._probe(PORT_DASHBOARD)
        client = dashboard.DashboardClient(self.config.host)
        try:
            client.connect(int(timeout_s * 1000))
            client.unlockProtectiveStop()
        except RuntimeError as exc:
            raise DeviceOperationError(f"unlocking the protective stop failed: {exc}", device=str(self),
                                       hint="wait 5 s after the stop, remove its cause, or unlock on the pendant") from exc
        finally:
            try:
                client.disconnect()
            except RuntimeError as exc:
                log.debug("%s: dashboard disconnect: %s", self, exc)
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.state()
            if st.safety_mode in (SafetyMode.NORMAL, SafetyMode.REDUCED):
                return st
            if time.monotonic() > deadline:
                raise DeviceTimeoutError(f"safety mode still {st.safety_mode} after unlocking", device=str(self))
            time.sleep(0.01)
