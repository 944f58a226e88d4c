"""The simulated wrist: interface conformance, straight-line paths in simulated time, rotations, workspace, timeouts."""

from __future__ import annotations

import numpy as np
import pytest

from hal.errors import ConfigError, DeviceTimeoutError, NotConnectedError, WorkspaceError
from hal.geometry import make_pose, rot_z, rotation_angle
from hal.registry import create
from hal.sim.arm import SimArm
from hal.sim.trial import SimRig
from hal.sim.world import R_APPROACH_DOWN
from tests.hal.conformance import check_arm, check_lifecycle

pytestmark = pytest.mark.sim


def test_conformance_through_the_registry(rig: SimRig) -> None:
    rig.world.reset(0)
    arm = create("arm", {"type": "sim", "name": "second-arm"}, world=rig.world)
    assert isinstance(arm, SimArm)
    arm.connect()
    try:
        check_lifecycle(arm)
        check_arm(arm, timeout_s=5.0)
    finally:
        arm.close()


def test_move_takes_the_path_time_and_reaches_rotated_goals(rig: SimRig) -> None:
    w, arm = rig.world, rig.arm
    w.reset(0)
    T0 = arm.wrist_pose()
    assert np.allclose(T0, w.home_pose(), atol=1e-3)
    goal = make_pose(rot_z(0.6) @ R_APPROACH_DOWN, T0[:3, 3] + [0.1, 0.05, -0.1])
    t0 = w.time_s
    reached = arm.move_to(goal, speed_m_s=0.2, timeout_s=5.0)
    dist = float(np.linalg.norm(goal[:3, 3] - T0[:3, 3]))
    assert w.time_s - t0 >= dist / 0.2 - 1e-6  # the path takes its time at the commanded speed...
    assert w.time_s - t0 < dist / 0.2 + arm.config.settle_timeout_s  # ...plus at most the settling
    assert np.linalg.norm(reached[:3, 3] - goal[:3, 3]) < arm.config.position_tolerance_m
    assert rotation_angle(reached[:3, :3], goal[:3, :3]) < arm.config.angle_tolerance_rad
    lifted = arm.lift(0.1, speed_m_s=0.25, timeout_s=5.0)
    assert lifted[2, 3] - reached[2, 3] == pytest.approx(0.1, abs=0.003)


def test_workspace_bad_poses_and_timeouts(rig: SimRig) -> None:
    w, arm = rig.world, rig.arm
    w.reset(0)
    far = arm.wrist_pose()
    far[0, 3] = 3.0
    with pytest.raises(WorkspaceError, match="workspace"):
        arm.move_to(far)
    bad = arm.wrist_pose()
    bad[1, 3] = np.nan
    with pytest.raises(ConfigError, match="NaN"):
        arm.move_to(bad)
    with pytest.raises(ConfigError, match="speed"):
        arm.move_to(arm.wrist_pose(), speed_m_s=0.0)
    goal = arm.wrist_pose()
    goal[2, 3] -= 0.3
    t0 = w.time_s
    with pytest.raises(DeviceTimeoutError, match="timeout"):
        arm.move_to(goal, speed_m_s=0.1, timeout_s=0.5)
    assert w.time_s - t0 == pytest.approx(0.5, abs=0.02)  # gave up after the timeout, in simulated seconds
    here = arm.wrist_pose()
    w.step(100)
    assert np.linalg.norm(arm.wrist_pose()[:3, 3] - here[:3, 3]) < 0.01  # stopped where it was


def test_teleport_and_not_connected(rig: SimRig) -> None:
    w, arm = rig.world, rig.arm
    w.reset(0)
    T = make_pose(R_APPROACH_DOWN, (0.4, 0.1, 0.4))
    arm.teleport(T)
    w.step(50)
    assert np.allclose(arm.wrist_pose()[:3, 3], T[:3, 3], atol=2e-3)
    spare = SimArm(world=w)
    with pytest.raises(NotConnectedError):
        spare.wrist_pose()
