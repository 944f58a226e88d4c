"""URArm against the UR controller stand-in (hal.ur.emulator) in a child process, over real sockets.

Exercised for real: ur_rtde's RTDEReceiveInterface (protocol negotiation, output recipe, data stream, its reconnect),
ur_rtde's DashboardClient (unlock protective stop), the URScript motion client, the arm's frames, tool offset, workspace
and speed limits, arrival check, timeouts, safety-stop and link-loss errors.
Not exercised: ur_rtde's RTDEControlInterface (control="rtde"): it uploads a control script and talks to it through RTDE
registers, which the stand-in does not run. Nor real dynamics, joint limits, singularities or the 5 s unlock rule.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hal.errors import (
    ConfigError,
    DeviceFaultError,
    DeviceInitError,
    DeviceTimeoutError,
    StaleDataError,
    WorkspaceError,
)
from hal.geometry import invert
from hal.registry import create
from hal.ur.arm import URArm
from hal.ur.config import URConfig
from hal.ur.emulator import EmulatorProcess
from tests.hal.conformance import check_arm, check_lifecycle

_counter = iter(range(1, 250))


def _host() -> str:  # one loopback address per emulator: parallel test runs never share the fixed UR ports
    return f"127.{100 + os.getpid() % 100}.{os.getpid() // 100 % 250}.{next(_counter)}"


@pytest.fixture
def emu() -> Iterator[EmulatorProcess]:
    with EmulatorProcess(_host()) as e:
        yield e


def _arm(emu: EmulatorProcess, **kw: object) -> URArm:
    kw.setdefault("acceleration_m_s2", 3.0)  # short tests
    cfg = URConfig(host=emu.host, control="urscript", **kw)  # type: ignore[arg-type]
    arm = URArm(cfg)
    arm.connect()
    return arm


def test_conformance_through_the_registry(emu: EmulatorProcess) -> None:
    arm = create("arm", {"type": "ur", "host": emu.host, "control": "urscript", "acceleration_m_s2": 3.0})
    assert isinstance(arm, URArm)
    arm.connect()
    try:
        check_lifecycle(arm)
        check_arm(arm, timeout_s=10.0)
        assert emu.host in str(arm)
        assert arm.state().to_dict()["safety_mode"] == "normal"
    finally:
        arm.close()


def test_tool_offset_and_base_frame(emu: EmulatorProcess) -> None:
    flange = _arm(emu)
    wrist = _arm(emu, tool_offset_xyz_m=(0.0, 0.0, 0.12), base_xyz_m=(0.4, 0.0, 0.0))
    try:
        T_flange = flange.wrist_pose()
        T_wrist = wrist.wrist_pose()
        # the emulator's flange starts tool-down at (0.3, -0.1, 0.4): 12 cm along the tool z is 12 cm lower
        assert np.allclose(T_flange[:3, 3], [0.3, -0.1, 0.4], atol=1e-6)
        assert np.allclose(T_wrist[:3, 3], [0.7, -0.1, 0.28], atol=1e-6)
        goal = T_wrist.copy()
        goal[:3, 3] += [0.0, 0.05, 0.02]
        reached = wrist.move_to(goal, speed_m_s=0.2, timeout_s=10.0)
        assert np.linalg.norm(reached[:3, 3] - goal[:3, 3]) <= 0.002
        T_world_base, T_flange_wrist = np.eye(4), np.eye(4)
        T_world_base[0, 3], T_flange_wrist[2, 3] = 0.4, 0.12
        expected = invert(T_world_base) @ goal @ invert(T_flange_wrist)  # what the controller must have been sent
        assert np.allclose(flange.wrist_pose(), expected, atol=0.002)
    finally:
        flange.close()
        wrist.close()


def test_workspace_clip_logs_and_reject_raises(emu: EmulatorProcess, caplog: pytest.LogCaptureFixture) -> None:
    arm = _arm(emu, workspace_min_m=(-0.8, -0.8, 0.30), max_speed_m_s=0.2)
    try:
        goal = arm.wrist_pose()
        goal[2, 3] = 0.10  # below the table-top limit
        with caplog.at_level(logging.WARNING, logger="hal.ur.arm"):
            reached = arm.move_to(goal, speed_m_s=1.5, timeout_s=10.0)
        assert reached[2, 3] == pytest.approx(0.30, abs=0.002)
        assert "clipped to the workspace" in caplog.text and "clipped to max_speed_m_s" in caplog.text
    finally:
        arm.close()
    strict = _arm(emu, workspace_min_m=(-0.8, -0.8, 0.30), workspace_policy="reject")
    try:
        before = emu.dashboard("emulator moves")
        with pytest.raises(WorkspaceError, match="outside the workspace"):
            strict.move_to(goal)
        assert emu.dashboard("emulator moves") == before, "a rejected goal sends nothing"
    finally:
        strict.close()


def test_protective_stop_mid_move_then_unlock(emu: EmulatorProcess) -> None:
    arm = _arm(emu)
    try:
        start = arm.wrist_pose()
        emu.dashboard("emulator obstacle 0.3")  # something on the table at 30 cm
        goal = start.copy()
        goal[2, 3] = 0.2
        with pytest.raises(DeviceFaultError) as info:
            arm.move_to(goal, speed_m_s=0.2, timeout_s=10.0)
        assert info.value.code == 3 and "protective stop" in str(info.value)
        stopped = arm.wrist_pose()
        assert 0.29 < stopped[2, 3] < 0.31
        with pytest.raises(DeviceFaultError):  # still stopped: refused before anything is sent
            arm.lift(0.05)
        emu.dashboard("emulator obstacle none")
        assert arm.unlock_protective_stop(timeout_s=5.0).can_move
        lifted = arm.lift(0.05, timeout_s=10.0)
        assert lifted[2, 3] == pytest.approx(stopped[2, 3] + 0.05, abs=0.003)
    finally:
        arm.close()


def test_emergency_stop_is_a_fault_and_nothing_is_sent(emu: EmulatorProcess) -> None:
    arm = _arm(emu)
    try:
        emu.dashboard("emulator estop")
        before = emu.dashboard("emulator moves")
        with pytest.raises(DeviceFaultError) as info:
            _wait_fault(arm)
        assert info.value.code == 7 and "emergency" in str(info.value)
        assert emu.dashboard("emulator moves") == before
    finally:
        arm.close()


def _wait_fault(arm: URArm) -> None:
    # the injection lands within one RTDE period; move_to re-reads the state before it sends anything
    for _ in range(100):
        arm.move_to(arm.wrist_pose(), timeout_s=1.0)
    raise AssertionError("no fault seen")


def test_link_drop_reconnects_and_a_stalled_stream_is_stale(emu: EmulatorProcess) -> None:
    arm = _arm(emu, stale_after_s=0.3)
    try:
        before = arm.wrist_pose()
        emu.dashboard("emulator drop")
        for _ in range(200):  # ur_rtde notices the closed socket on its next read
            if not arm._receive.isConnected():
                break
            subprocess.run(["sleep", "0.01"], check=True)
        after = arm.wrist_pose()  # reconnects under the hood
        assert np.allclose(after, before, atol=1e-6)
        emu.dashboard("emulator freeze")
        with pytest.raises(StaleDataError, match="clock stuck"):
            for _ in range(200):
                arm.wrist_pose()
                subprocess.run(["sleep", "0.01"], check=True)
        emu.dashboard("emulator thaw")
    finally:
        arm.close()


def test_move_timeout_stops_the_arm(emu: EmulatorProcess) -> None:
    arm = _arm(emu)
    try:
        goal = arm.wrist_pose()
        goal[0, 3] += 0.3
        with pytest.raises(DeviceTimeoutError, match="arm stopped"):
            arm.move_to(goal, speed_m_s=0.05, timeout_s=0.3)
        for _ in range(100):
            if arm.state().tcp_speed_m_s == 0.0:
                break
            subprocess.run(["sleep", "0.01"], check=True)
        a = arm.wrist_pose()
        subprocess.run(["sleep", "0.1"], check=True)
        assert np.allclose(arm.wrist_pose(), a, atol=1e-6), "stopped means not moving any more"
        assert a[0, 3] < goal[0, 3] - 0.2
    finally:
        arm.close()


def test_unreachable_controller_is_an_init_error() -> None:
    arm = URArm(URConfig(host=_host(), control="urscript", connect_timeout_s=0.5))  # nothing listens there
    with pytest.raises(DeviceInitError, match="does not answer on port 30004"):
        arm.connect()
    assert not arm.is_connected
    arm.close()


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="control"):
        URConfig(host="x", control="modbus")
    with pytest.raises(ConfigError, match="workspace_max_m"):
        URConfig(host="x", workspace_min_m=(0.0, 0.0, 0.5), workspace_max_m=(1.0, 1.0, 0.4))
    with pytest.raises(ConfigError, match="arm.max_speed_m_s"):
        create("arm", {"type": "ur", "host": "x", "max_speed_m_s": 10})
    with pytest.raises(ConfigError, match="arm.host.*required"):
        create("arm", {"type": "ur"})


def test_missing_package_is_backend_unavailable_with_the_install_hint() -> None:
    code = (
        "import sys; sys.modules['rtde_receive'] = None\n"
        "from hal.errors import BackendUnavailableError\n"
        "from hal.ur.arm import URArm\nfrom hal.ur.config import URConfig\n"
        "try:\n    URArm(URConfig(host='127.0.0.1')).connect()\n"
        "except BackendUnavailableError as exc:\n    print(exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parents[3])
    assert "vtgrasp[ur]" in out.stdout, out.stdout + out.stderr
