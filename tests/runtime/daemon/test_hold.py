"""The hold state: what the daemon believes the fingers hold, and the rules that turn on it (runtime/daemon/hold.py)."""

from __future__ import annotations

import dataclasses

from hal.types import ActivationState, FingerStatus, GripperMode, GripperStatus, MotionState, ObjectDetection
from runtime.daemon.hold import HoldState


def _status(*, detected: bool, activated: bool = True) -> GripperStatus:
    obj = ObjectDetection.CONTACT_CLOSING if detected else ObjectDetection.AT_TARGET
    fingers = {k: FingerStatus(requested=255, position=120, current_raw=10, object=obj) for k in "ABC"}
    fingers["S"] = FingerStatus(requested=0, position=0, current_raw=0, object=ObjectDetection.AT_TARGET)
    return GripperStatus(model="3f", activated=activated, mode=GripperMode.PINCH, go=True, activation=ActivationState.READY,
                         motion=MotionState.ALL_STOPPED, fingers=fingers)


def test_a_real_gripper_never_drops_what_it_may_hold() -> None:
    h = HoldState(real_gripper=True)
    h.at_start(_status(detected=True))  # a restarted daemon finds an object in the hand
    assert h.value is True and "POST /release" in (h.refusal() or "")
    h.released()
    assert h.value is False and h.refusal() is None
    h.after_grasp(True)
    h.lost_track()  # a device failed: unknown, and treated as held
    assert h.value is None and "may hold" in (h.refusal() or "")
    h.observed(_status(detected=True))  # the gripper still detects it: held
    assert h.value is True
    h.observed(_status(detected=False))  # the object is gone
    assert h.value is False
    h.lost_track()
    h.observed(_status(detected=True, activated=False))  # a gripper that is not activated says nothing
    assert h.value is None
    h.at_start(None)  # the status could not be read at start
    assert h.value is None


def test_a_simulated_gripper_holds_nothing_across_scenes() -> None:
    h = HoldState(real_gripper=False)
    h.after_grasp(True)
    assert h.value is True and h.refusal() is None  # every sim grasp builds a fresh scene
    h.lost_track()
    assert h.value is True  # the sim hand's load is known: an error does not make it unknown
    h.new_scene()
    assert h.value is False
    h.at_start(dataclasses.replace(_status(detected=True)))
    assert h.value is False
