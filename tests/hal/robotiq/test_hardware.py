"""The same interface checks on a real gripper, opt-in: VTGRASP_HARDWARE=1 VTGRASP_ROBOTIQ_PORT=/dev/... (and
VTGRASP_ROBOTIQ_MODEL=2f for a 2F). This activates the gripper and closes and opens the fingers: keep them clear."""

from __future__ import annotations

import os

import pytest

from hal.robotiq.config import RobotiqConfig
from hal.robotiq.driver import RobotiqGripper
from tests.hal.conformance import check_gripper, check_gripper_status, check_lifecycle

pytestmark = [
    pytest.mark.hardware,
    pytest.mark.skipif(os.environ.get("VTGRASP_HARDWARE") != "1" or not os.environ.get("VTGRASP_ROBOTIQ_PORT"),
                       reason="real gripper: set VTGRASP_HARDWARE=1 and VTGRASP_ROBOTIQ_PORT"),
]


def test_real_gripper_conformance() -> None:
    model = os.environ.get("VTGRASP_ROBOTIQ_MODEL", "3f")
    config = RobotiqConfig(port=os.environ["VTGRASP_ROBOTIQ_PORT"], model=model, poll_hz=100)
    with RobotiqGripper(config) as gripper:
        check_gripper_status(gripper.status(max_age_s=0.5), model=model)
        check_lifecycle(gripper)
        check_gripper(gripper, timeout_s=30.0)  # a real 3F activation takes seconds
        assert gripper.transport_stats.failures == 0
