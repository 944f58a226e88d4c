"""The simulated 3F: the interface conformance suite, timing semantics, modes, clipping and the free-motion mapping."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from hal.errors import DeviceTimeoutError, NotConnectedError
from hal.registry import create
from hal.sim.config import SimGripperConfig, SimWorldConfig
from hal.sim.gripper import SimGripper, free_angles
from hal.sim.trial import SimRig
from hal.sim.world import SimWorld
from hal.types import ActivationState, FingerCommand, GripperCommand, GripperMode, MotionState, ObjectDetection
from perception.kinematics import JOINT_NAMES, counts_to_joint_angles, finger_angles_deg
from tests.hal.conformance import check_gripper, check_gripper_status, check_lifecycle

pytestmark = pytest.mark.sim


def _fresh(**cfg: object) -> tuple[SimWorld, SimGripper]:
    w = SimWorld(SimWorldConfig(render=False, n_objects=(1, 1), spawn_center_xy_m=(0.2, -0.4), spawn_half_extent_xy_m=(0.02, 0.02)))
    w.reset(0)  # one object far from the hand's path
    g = create("gripper", {"type": "sim", **cfg}, world=w)
    assert isinstance(g, SimGripper)
    g.connect()
    return w, g


def test_conformance() -> None:
    w, g = _fresh()
    check_lifecycle(g)
    check_gripper(g, timeout_s=5.0)
    assert str(g) == "SimGripper(sim-3f)"
    g.close()


def test_activation_takes_simulated_time_and_is_not_repeated() -> None:
    w, g = _fresh()
    assert g.status().activation == ActivationState.RESET and not g.status().ready
    t0 = w.time_s
    st = g.activate(timeout_s=5.0)
    assert st.ready and w.time_s - t0 == pytest.approx(g.config.activation_time_s, abs=0.02)
    t1 = w.time_s
    assert g.activate(timeout_s=5.0).ready and w.time_s == t1  # already active: nothing sent, no time passes
    g.activate(force=True, timeout_s=5.0)
    assert w.time_s > t1
    with pytest.raises(DeviceTimeoutError, match="simulated"):
        g.activate(force=True, timeout_s=0.1)


def test_pinch_free_close_follows_the_published_mapping() -> None:
    w, g = _fresh()
    g.activate(timeout_s=5.0)
    st = g.set_mode(GripperMode.PINCH, timeout_s=5.0)
    assert st.mode == GripperMode.PINCH and st.ready
    st = g.move(255, speed=255, force=100, timeout_s=3.0)
    check_gripper_status(st, model="3f")
    assert st.motion == MotionState.AT_TARGET and not st.object_detected
    assert [st.fingers[f].position for f in "ABC"] == [177, 177, 177]  # pinch stops at 177
    assert all(st.fingers[f].requested == 255 for f in "ABC")
    hand = w.hand
    assert hand is not None
    w.step(100)
    q = hand.qpos()
    expected = counts_to_joint_angles(list(st.counts()), GripperMode.PINCH)[0]
    got = np.array([q[hand.qindex[n]] for n in JOINT_NAMES])
    assert np.allclose(got, expected, atol=0.03), np.round(got - expected, 3)


def test_close_time_follows_speed() -> None:
    w, g = _fresh()
    g.activate(timeout_s=5.0)
    t0 = w.time_s
    g.move(128, speed=255, timeout_s=5.0)
    fast = w.time_s - t0
    g.move(0, speed=255, timeout_s=5.0)
    t0 = w.time_s
    g.move(128, speed=0, timeout_s=5.0)
    slow = w.time_s - t0
    stroke = 128 / 255
    assert fast == pytest.approx(stroke * g.config.full_stroke_fast_s, rel=0.1)
    assert slow == pytest.approx(stroke * g.config.full_stroke_slow_s, rel=0.1)
    g.command(GripperCommand(fingers=FingerCommand(position=255, speed=0)))
    with pytest.raises(DeviceTimeoutError):
        g.wait_for_motion(timeout_s=0.2)
    assert g.status().moving


def test_stop_holds_and_individual_fingers() -> None:
    w, g = _fresh()
    g.activate(timeout_s=5.0)
    g.command(GripperCommand(fingers=FingerCommand(position=200, speed=100)))
    w.step(150)
    g.stop()
    before = g.status().counts()
    w.step(100)
    assert g.status().counts() == before and not g.status().go
    g.command(GripperCommand(fingers=FingerCommand(position=20), finger_b=FingerCommand(position=90),
                             finger_c=FingerCommand(position=150)))
    st = g.wait_for_motion(timeout_s=3.0)
    assert [st.fingers[f].position for f in "ABC"] == [20, 90, 150]
    assert all(st.fingers[f].object == ObjectDetection.AT_TARGET for f in "ABC")


def test_commands_are_clipped_and_the_clip_logged(caplog: pytest.LogCaptureFixture) -> None:
    w, g = _fresh(max_force=80)
    g.activate(timeout_s=5.0)
    with caplog.at_level(logging.INFO, logger="hal.sim.gripper"):
        sent = g.command(GripperCommand(fingers=FingerCommand(position=100, force=200)))
    assert sent.fingers.force == 80 and sent.fingers.position == 100
    assert "clipped" in caplog.text


def test_reset_auto_release_and_not_connected() -> None:
    w, g = _fresh()
    g.activate(timeout_s=5.0)
    g.move(120, timeout_s=3.0)
    st = g.auto_release(timeout_s=3.0)
    assert st.fault.code == 0x0F and all(st.fingers[f].position == 0 for f in "ABC")
    st = g.reset()
    assert not st.activated and st.activation == ActivationState.RESET
    g.close()
    with pytest.raises(NotConnectedError):
        g.status()


def test_a_world_reset_opens_the_hand_and_keeps_activation_and_mode(rig: SimRig) -> None:
    g = rig.gripper
    rig.world.reset(1)
    g.activate(timeout_s=5.0)
    g.set_mode(GripperMode.PINCH, timeout_s=5.0)
    g.move(150, timeout_s=3.0)
    rig.world.reset(2)
    st = g.status()
    assert st.ready and st.mode == GripperMode.PINCH and st.counts()[:3] == (0, 0, 0)


def test_free_motion_table_equals_the_published_mapping() -> None:
    for c in np.linspace(0.0, 255.0, 1021):
        ref = np.deg2rad([a[0] for a in finger_angles_deg(np.array([c]))])
        assert np.allclose(free_angles(float(c)), ref, atol=1e-12), c


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="free_error_rad"):
        SimGripperConfig(free_error_rad=0.2, stall_error_rad=0.1)
    with pytest.raises(ValueError, match="max_force"):
        SimGripperConfig(max_force=300)
