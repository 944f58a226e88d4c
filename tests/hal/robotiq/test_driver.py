"""The real driver against the emulator in another process, over a pty: activation, pinch grasps, faults, corrupted replies,
unplug/replug, polling, clipping. Conformance checks from tests/hal/conformance.py run on both models."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import pytest

from hal.errors import (
    ConfigError,
    DeviceFaultError,
    DeviceInitError,
    DeviceOperationError,
    DeviceTimeoutError,
    FaultSeverity,
    NotConnectedError,
    StaleDataError,
)
from hal.registry import create
from hal.robotiq.codec import Command3F
from hal.robotiq.driver import RobotiqGripper
from hal.robotiq.emulator import EmulatorProcess, RobotiqEmulator
from hal.robotiq.mechanics import PINCH_MAX_COUNT, SCISSOR_BY_MODE
from hal.types import (
    ActivationState,
    FingerCommand,
    GripperCommand,
    GripperMode,
    MotionState,
    ObjectDetection,
)
from tests.hal.conformance import check_gripper, check_gripper_status, check_lifecycle
from tests.hal.robotiq.manual_frames import ACTIVATE, CLOSE_BASIC

Make = Callable[..., RobotiqGripper]


def writes(emu: EmulatorProcess) -> list[bytes]:
    return [f for f in emu.request_log() if f[1] == 0x10]


def eventually(predicate: Callable[[], bool], *, timeout_s: float = 5.0) -> None:
    """Wait for a condition that depends on a background thread (a safety bound, not a timing assertion)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.01)


# --- conformance ------------------------------------------------------------------------------------------------------

def test_conformance_3f(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    check_lifecycle(g)
    check_gripper(g, timeout_s=2.0)
    assert str(g) == f"robotiq-3f({emu3f.port}, slave 9)"


def test_conformance_2f(emu2f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu2f)
    check_lifecycle(g)
    check_gripper(g, timeout_s=2.0)
    assert set(g.status().fingers) == {"A"}


def test_conformance_with_polling(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f, poll_hz=200)
    check_gripper(g, timeout_s=2.0)
    assert g.poller is not None and g.poller.samples > 0


def test_registry_builds_the_driver(emu3f: EmulatorProcess) -> None:
    g = create("gripper", {"type": "robotiq", "port": emu3f.port, "timeout_s": 0.05})
    assert isinstance(g, RobotiqGripper)
    with g:
        check_gripper_status(g.status(), model="3f")


# --- activation -------------------------------------------------------------------------------------------------------

def test_activation_sends_the_manual_frame_once(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    assert writes(emu3f) == []  # connect() only reads
    st = g.activate(timeout_s=2.0)
    assert st.ready and st.activation == ActivationState.READY and st.mode == GripperMode.BASIC
    assert writes(emu3f) == [ACTIVATE] and emu3f.activation_count() == 1 and g.activations_sent == 1
    again = g.activate(timeout_s=2.0)
    assert again.ready and writes(emu3f) == [ACTIVATE] and emu3f.activation_count() == 1
    g.command(GripperCommand(fingers=FingerCommand(position=255, speed=255, force=255)))
    assert writes(emu3f)[-1] == CLOSE_BASIC  # what pymodbus put on the wire is the manual's frame


def test_restarted_driver_never_reactivates_a_holding_gripper(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    first = make_gripper(emu3f)
    first.activate(timeout_s=2.0)
    first.set_mode(GripperMode.PINCH, timeout_s=2.0)
    emu3f.place_object(100)
    held = first.grasp(timeout_s=2.0)
    assert held.object_detected
    first.close()
    n_writes = len(writes(emu3f))
    for poll_hz in (0.0, 100.0):  # a restart, with and without the polling thread
        second = make_gripper(emu3f, poll_hz=poll_hz)
        st = second.activate(timeout_s=2.0)
        assert st.ready and st.object_detected and st.mode == GripperMode.PINCH
        assert second.activations_sent == 0
        second.close()
    assert emu3f.activation_count() == 1 and len(writes(emu3f)) == n_writes
    assert emu3f.snapshot()["positions"]["A"] == 100  # still holding


def test_activation_in_progress_is_waited_for_not_restarted(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    starter = make_gripper(emu3f)
    starter.command(GripperCommand(fingers=FingerCommand(position=0, speed=0, force=0), activate=True, go=False))
    starter.close()  # the port is locked exclusively: one driver at a time
    time.sleep(0.01)  # the gripper picks the activation up at its next cycle
    other = make_gripper(emu3f)
    assert other.status().activation == ActivationState.ACTIVATING
    st = other.activate(timeout_s=2.0)
    assert st.ready and other.activations_sent == 0 and emu3f.activation_count() == 1


def test_activation_timeout_is_bounded(slow_emu: RobotiqEmulator, make_gripper: Make) -> None:
    g = make_gripper(slow_emu)
    with pytest.raises(DeviceTimeoutError, match="activation did not complete within 0.02 s"):
        g.activate(timeout_s=0.02)  # the emulator needs 0.3 s
    assert g.activate(timeout_s=2.0).ready and slow_emu.activation_count() == 1  # waited for, not restarted


def test_reset_and_forced_activation(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    g.activate(timeout_s=2.0)
    st = g.reset(timeout_s=2.0)
    assert not st.activated and st.activation == ActivationState.RESET
    g.activate(timeout_s=2.0)
    st = g.activate(force=True, timeout_s=2.0)  # active, but asked: reset + activate
    assert st.ready and emu3f.activation_count() == 3


# --- grasping ---------------------------------------------------------------------------------------------------------

def test_pinch_close_on_an_object(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    g.activate(timeout_s=2.0)
    st = g.set_mode(GripperMode.PINCH, timeout_s=2.0)
    assert st.mode == GripperMode.PINCH and st.ready and g.mode == GripperMode.PINCH
    emu3f.place_object(110)
    st = g.grasp(force=200, timeout_s=2.0)
    assert st.object_detected and st.motion == MotionState.ALL_STOPPED and not st.moving
    assert st.counts() == (110, 110, 110, SCISSOR_BY_MODE[1])
    assert all(st.fingers[k].object == ObjectDetection.CONTACT_CLOSING for k in "ABC")
    assert all(st.fingers[k].requested == 255 and st.fingers[k].current_raw > 100 for k in "ABC")
    assert Command3F.from_bytes(bytes.fromhex(emu3f.snapshot()["command"])).r_mod == 1  # the grasp kept pinch mode
    st = g.open(timeout_s=2.0)
    assert st.motion == MotionState.AT_TARGET and st.counts()[:3] == (0, 0, 0) and not st.object_detected


def test_pinch_without_object_stops_at_the_pinch_limit(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    g.activate(timeout_s=2.0)
    g.set_mode(GripperMode.PINCH, timeout_s=2.0)
    st = g.grasp(timeout_s=2.0)
    assert not st.object_detected and st.counts()[:3] == (PINCH_MAX_COUNT,) * 3


def test_individual_fingers_and_scissor(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    g.activate(timeout_s=2.0)
    sent = g.command(GripperCommand(fingers=FingerCommand(position=20), finger_b=FingerCommand(position=120),
                                    finger_c=FingerCommand(position=200), scissor=FingerCommand(position=60)))
    assert sent.individual_fingers and sent.individual_scissor
    st = g.wait_for_motion(timeout_s=2.0)
    assert st.counts() == (20, 120, 200, 60) and st.motion == MotionState.AT_TARGET
    assert writes(emu3f)[-1][4:6] == b"\x00\x08"  # rICS needs the whole block: 8 registers


def test_wait_for_motion_ignores_the_previous_goal(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    g.activate(timeout_s=2.0)
    g.move(40, timeout_s=2.0)
    st = g.move(200, speed=0, timeout_s=2.0)  # a slow move right after one that finished: must wait for this one
    assert st.counts()[0] == 200 and st.motion == MotionState.AT_TARGET


def test_stop_holds_the_fingers_where_they_are(slow_emu: RobotiqEmulator, make_gripper: Make) -> None:
    emu3f = slow_emu
    g = make_gripper(emu3f)
    g.activate(timeout_s=2.0)
    g.move(255, speed=230, wait=False)  # a full stroke takes about 2 s here
    eventually(lambda: g.status().counts()[0] > 30)
    g.stop()
    time.sleep(0.02)
    a = g.status()
    time.sleep(0.05)
    b = g.status()
    assert not a.go and a.counts() == b.counts() and 30 < b.counts()[0] < 255
    g.reset(timeout_s=2.0)
    g.stop()  # stopping a reset gripper must not activate it
    time.sleep(0.02)
    assert not g.status().activated and emu3f.activation_count() == 1


def test_commands_are_clipped_and_the_clip_is_logged(emu3f: EmulatorProcess, make_gripper: Make,
                                                     caplog: pytest.LogCaptureFixture) -> None:
    g = make_gripper(emu3f, position_max=180, force_max=100, speed_min=50)
    g.activate(timeout_s=2.0)
    with caplog.at_level(logging.WARNING, logger="hal.robotiq.driver"):
        sent = g.command(GripperCommand(fingers=FingerCommand(position=255, speed=10, force=255)))
    assert (sent.fingers.position, sent.fingers.speed, sent.fingers.force) == (180, 50, 100)
    assert "clipped" in caplog.text
    assert writes(emu3f)[-1][7:13] == bytes([0x09, 0x00, 0x00, 180, 50, 100])
    assert g.wait_for_motion(timeout_s=2.0).counts()[0] == 180


def test_2f_specifics(emu2f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu2f, status_read="input")  # FC04, as in the 2F manual's example
    g.activate(timeout_s=2.0)
    assert emu2f.request_log()[0][1] == 0x04
    assert g.set_mode(GripperMode.BASIC).ready
    with pytest.raises(ConfigError, match="basic"):
        g.set_mode(GripperMode.PINCH)
    with pytest.raises(ConfigError, match="individual"):
        f = FingerCommand(position=1)
        g.command(GripperCommand(fingers=f, finger_b=f, finger_c=f))
    emu2f.place_object(120)
    st = g.grasp(timeout_s=2.0)
    assert st.object_detected and st.counts()[0] == 120 and st.motion == MotionState.ALL_STOPPED


# --- faults -----------------------------------------------------------------------------------------------------------

def test_major_fault_blocks_activation_until_asked(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    g.activate(timeout_s=2.0)
    emu3f.set_fault(0x0D)
    with pytest.raises(DeviceFaultError) as info:
        g.activate(timeout_s=2.0)
    err = info.value
    assert err.code == 0x0D and err.fault.severity == FaultSeverity.MAJOR and "activation fault" in str(err)
    assert "reset" in (err.hint or "") and emu3f.activation_count() == 1
    st = g.activate(force=True, timeout_s=2.0)
    assert st.ready and not st.fault.is_fault and emu3f.activation_count() == 2


@pytest.mark.parametrize("model, meaning", [("3f", "scissor"), ("2f", "overcurrent")])
def test_major_fault_during_motion_names_the_model_meaning(emu3f: EmulatorProcess, emu2f: EmulatorProcess,
                                                           make_gripper: Make, model: str, meaning: str) -> None:
    emu = emu3f if model == "3f" else emu2f
    g = make_gripper(emu)
    g.activate(timeout_s=2.0)
    g.move(255, speed=0, wait=False)
    emu.set_fault(0x0E)
    with pytest.raises(DeviceFaultError, match=meaning) as info:
        g.wait_for_motion(timeout_s=2.0)
    assert info.value.code == 0x0E


def test_motion_never_activates_implicitly(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    for action in (g.grasp, lambda: g.set_mode(GripperMode.PINCH), g.auto_release):
        with pytest.raises(DeviceFaultError, match="not activated") as info:
            action()
        assert info.value.code == 0x07 and "activate" in (info.value.hint or "")
    assert writes(emu3f) == [] and emu3f.activation_count() == 0


def test_action_delayed_by_activation_is_waited_out(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    g.command(GripperCommand(fingers=FingerCommand(position=0, speed=0, force=0), activate=True, go=False))  # activation
    g.command(GripperCommand(fingers=FingerCommand(position=90), activate=True, go=True))  # and a goal right after
    eventually(lambda: g.status().fault.code == 0x05, timeout_s=1.0)  # priority: action delayed by the activation
    st = g.wait_for_motion(timeout_s=2.0)
    assert st.ready and st.counts()[0] == 90 and not st.fault.is_fault


def test_action_without_activation_raises_at_once(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    g.command(GripperCommand(fingers=FingerCommand(position=90), activate=False, go=True))
    with pytest.raises(DeviceFaultError, match="activation bit") as info:
        g.wait_for_motion(timeout_s=5.0)
    assert info.value.code == 0x07 and info.value.fault.severity == FaultSeverity.PRIORITY
    assert "activate" in (info.value.hint or "")


def test_minor_fault_still_present_at_the_timeout_raises_the_fault(slow_emu: RobotiqEmulator, make_gripper: Make) -> None:
    emu3f = slow_emu
    g = make_gripper(emu3f)
    g.activate(timeout_s=2.0)
    emu3f.set_fault(0x0A)  # minor: the gripper goes on
    g.move(255, speed=0, wait=False)  # 20 s stroke
    with pytest.raises(DeviceFaultError, match="scissor") as info:
        g.wait_for_motion(timeout_s=0.05)
    assert info.value.fault.severity == FaultSeverity.MINOR
    emu3f.set_fault(0)
    with pytest.raises(DeviceTimeoutError, match="motion did not complete"):
        g.move(0, speed=0, timeout_s=0.03)


def test_stuck_finger_reports_contact(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    g.activate(timeout_s=2.0)
    emu3f.stick_finger("B")
    st = g.move(150, timeout_s=2.0)
    assert st.motion == MotionState.SOME_STOPPED and st.fingers["B"].object == ObjectDetection.CONTACT_CLOSING
    assert st.counts()[0] == 150 and st.counts()[1] < 150


def test_auto_release_then_forced_reactivation(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    g.activate(timeout_s=2.0)
    emu3f.place_object(100)
    assert g.grasp(timeout_s=2.0).object_detected
    st = g.auto_release(timeout_s=3.0)
    assert st.fault.code == 0x0F and st.counts()[:3] == (0, 0, 0)
    with pytest.raises(DeviceFaultError, match="automatic release completed"):
        g.activate(timeout_s=2.0)
    assert g.activate(force=True, timeout_s=2.0).ready


# --- the link ---------------------------------------------------------------------------------------------------------

def test_corrupted_replies_are_retried_then_reported(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    emu3f.corrupt_next_replies(2)
    check_gripper_status(g.status())
    assert g.transport_stats.retries == 2
    emu3f.corrupt_next_replies(3)
    with pytest.raises(DeviceTimeoutError, match="no valid reply frame") as info:
        g.status()
    assert emu3f.port in str(info.value)
    emu3f.truncate_next_replies(1)
    emu3f.exception_next_replies(1)
    assert g.activate(timeout_s=2.0).ready


def test_silence_never_hangs_and_never_succeeds(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    g.activate(timeout_s=2.0)
    emu3f.go_silent()
    for call in (g.status, lambda: g.activate(timeout_s=5.0), lambda: g.grasp(timeout_s=5.0), g.stop, g.reset):
        with pytest.raises(DeviceTimeoutError, match="no reply within"):
            call()
    emu3f.come_back()
    assert g.activate(timeout_s=2.0).ready and emu3f.activation_count() == 1


def test_connect_fails_cleanly_when_nothing_answers(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    emu3f.go_silent()
    g = make_gripper(emu3f, connect=False)
    with pytest.raises(DeviceInitError, match="no 3F gripper answered as slave 9"):
        g.connect()
    assert not g.is_connected
    emu3f.come_back()
    g.connect()  # the failed connect released the port (exclusive lock)
    assert g.is_connected
    with pytest.raises(NotConnectedError):
        make_gripper(emu3f, connect=False).status()


def test_unplug_and_replug_without_restart(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f)
    g.activate(timeout_s=2.0)
    emu3f.place_object(90)
    g.grasp(timeout_s=2.0)
    emu3f.unplug()
    with pytest.raises(DeviceOperationError, match="link lost|port unavailable"):
        g.status()
    emu3f.replug()
    st = g.status()
    assert st.object_detected and st.counts()[0] == 90
    assert g.activate(timeout_s=2.0).ready and emu3f.activation_count() == 1
    assert g.transport_stats.reconnects == 1 and g.is_connected


def test_polling_keeps_status_fresh_and_shows_staleness(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f, poll_hz=100)
    assert g.poller is not None
    g.activate(timeout_s=2.0)
    first = g.status(max_age_s=0.5)
    eventually(lambda: g.status().timestamp_s > first.timestamp_s)
    emu3f.unplug()
    eventually(lambda: g.poller is not None and g.poller.consecutive_errors > 0)
    with pytest.raises(StaleDataError, match="poll"):
        g.status()
    with pytest.raises(StaleDataError):
        g.status(max_age_s=10.0)  # the link is known down: an old sample does not pass for the present
    emu3f.replug()
    eventually(lambda: g.poller is not None and g.poller.consecutive_errors == 0)
    st = g.status(max_age_s=0.5)
    assert st.ready and g.poller.errors > 0 and emu3f.activation_count() == 1
    poller = g.poller
    g.close()
    assert g.poller is None and not poller.running and not g.is_connected


def test_status_age_limit_with_polling(emu3f: EmulatorProcess, make_gripper: Make) -> None:
    g = make_gripper(emu3f, poll_hz=2)  # slow on purpose: samples are up to 0.5 s old
    time.sleep(0.05)
    with pytest.raises(StaleDataError, match="allowed 1 ms"):
        g.status(max_age_s=0.001)
    assert g.status(max_age_s=5.0).model == "3f"



def test_two_grippers_on_one_bus() -> None:
    from hal.robotiq.config import RobotiqConfig
    from hal.robotiq.emulator import EmulatorConfig

    left = RobotiqEmulator("3f", slave_id=9, config=EmulatorConfig.fast())
    right = RobotiqEmulator("2f", slave_id=10, config=EmulatorConfig.fast())
    port = left.serve_pty()
    left.share_bus(right)  # one RS-485 adapter, two grippers
    a = RobotiqGripper(RobotiqConfig(port=port, model="3f", slave_id=9, poll_hz=100, timeout_s=0.1, name="left"))
    b = RobotiqGripper(RobotiqConfig(port=port, model="2f", slave_id=10, poll_hz=100, timeout_s=0.1, name="right"))
    try:
        with a, b:
            assert str(a) == f"robotiq-3f(left: {port}, slave 9)" and str(b) == f"robotiq-2f(right: {port}, slave 10)"
            a.activate(timeout_s=2.0)
            b.activate(timeout_s=2.0)
            right.place_object(150)
            sa = a.move(60, timeout_s=2.0)
            sb = b.grasp(timeout_s=2.0)
            assert sa.model == "3f" and sa.counts()[:3] == (60, 60, 60) and not sa.object_detected
            assert sb.model == "2f" and sb.object_detected and sb.counts()[0] == 150
            assert left.activation_count() == right.activation_count() == 1
            assert a.poller is not None and b.poller is not None and a.poller.errors == b.poller.errors == 0
    finally:
        left.close()
