"""Parity between the sim backends and the hardware drivers on their emulators: the same keys, dtypes, shapes and units,
so nothing above the HAL can tell sim from robot by the form of what it reads. (The camera's parity with the RealSense
backend is tests/hal/realsense/test_parity_sim.py.)"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from hal.layout import load_layout
from hal.robotiq.config import RobotiqConfig
from hal.robotiq.driver import RobotiqGripper
from hal.robotiq.emulator import EmulatorConfig, EmulatorProcess
from hal.sim.trial import SimRig
from hal.takktile.array import TakkTileArray
from hal.takktile.config import TakkTileConfig
from hal.takktile.emulator_i2c import FakeTakkStripBus
from hal.types import GripperMode, GripperStatus, TactileFrame
from tests.hal.conformance import check_gripper_status, check_tactile_frame

pytestmark = pytest.mark.sim


def _form(value: Any) -> Any:
    """The shape of a plain value: dict keys and the types of the leaves (bool, int, float, str kept apart)."""
    if isinstance(value, dict):
        return {k: _form(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_form(v) for v in value[:1]]
    return type(value).__name__


def _frame_form(f: TactileFrame) -> dict[str, Any]:
    return {name: (getattr(f, name).dtype.str, getattr(f, name).shape)
            for name in ("padc", "tadc", "pressure_kpa", "delta_kpa", "temperature_c", "contact", "valid")} | {
        "fields": sorted(vars(f)), "layout_id": f.layout_id, "dict": _form(f.to_dict()),
    }


@pytest.fixture(scope="module")
def robotiq() -> Iterator[RobotiqGripper]:
    with EmulatorProcess("3f", config=EmulatorConfig.fast()) as emu:
        assert emu.port is not None
        g = RobotiqGripper(RobotiqConfig(port=emu.port, model="3f", timeout_s=0.05, retries=2))
        g.connect()
        try:
            yield g
        finally:
            g.close()


def _statuses(g: Any) -> list[GripperStatus]:
    out = [g.activate(force=True, timeout_s=10.0), g.set_mode(GripperMode.PINCH, timeout_s=10.0)]
    out.append(g.grasp(speed=255, force=100, timeout_s=10.0))
    out.append(g.open(timeout_s=10.0))
    return out


def test_gripper_status_has_the_form_of_the_real_3f(rig: SimRig, robotiq: RobotiqGripper) -> None:
    rig.world.reset(0)
    sim, real = _statuses(rig.gripper), _statuses(robotiq)
    for s, r in zip(sim, real, strict=True):
        check_gripper_status(s, model="3f")
        check_gripper_status(r, model="3f")
        assert _form(s.to_dict()) == _form(r.to_dict())
        assert (s.mode, s.activation, s.ready) == (r.mode, r.activation, r.ready)
    # the same free pinch closes to the same counts and reports the same motion state on both
    assert sim[2].motion == real[2].motion and sim[2].counts()[:3] == real[2].counts()[:3]
    assert sim[3].counts()[:3] == real[3].counts()[:3] == (0, 0, 0)


def test_tactile_frames_have_the_form_of_the_real_array(rig: SimRig) -> None:
    rig.world.reset(0)
    real = TakkTileArray(TakkTileConfig(bus="i2c:1", rate_hz=200.0), i2c_bus=FakeTakkStripBus(load_layout(), seed=5))
    real.connect()
    try:
        r = real.read(timeout_s=1.0)
    finally:
        real.close()
    s = rig.tactile.read(timeout_s=0.1)
    n = load_layout().n_taxels  # the shipped default layout on both sides
    assert rig.tactile.layout.n_taxels == n
    check_tactile_frame(r, n)
    check_tactile_frame(s, n)
    assert _frame_form(s) == _frame_form(r)
    # the same units: absolute kPa near ambient, degrees C near room temperature, deltas near zero with the pads free
    for f in (s, r):
        assert 95.0 < float(np.nanmedian(f.pressure_kpa)) < 110.0
        assert 15.0 < float(np.nanmedian(f.temperature_c)) < 35.0
        assert float(np.nanmax(np.abs(f.delta_kpa))) < 1.0


def test_wrist_poses_have_the_form_of_the_ur_arm(rig: SimRig) -> None:
    import os

    from hal.ur.arm import URArm
    from hal.ur.config import URConfig
    from hal.ur.emulator import EmulatorProcess as UREmulator

    host = f"127.{100 + os.getpid() % 100}.{os.getpid() // 100 % 250}.251"  # a loopback address of its own
    rig.world.reset(0)
    sim = rig.arm
    with UREmulator(host) as emu:
        real = URArm(URConfig(host=emu.host, control="urscript", acceleration_m_s2=3.0))
        real.connect()
        try:
            results = []
            for arm in (sim, real):
                T0 = arm.wrist_pose()
                goal = T0.copy()
                goal[:3, 3] += [0.02, 0.0, -0.02]
                T1 = arm.move_to(goal, speed_m_s=0.1, timeout_s=5.0)
                T2 = arm.lift(0.03, speed_m_s=0.1, timeout_s=5.0)
                results.append((T0, T1, T2, goal))
        finally:
            real.close()
    for T0, T1, T2, goal in results:
        for T in (T0, T1, T2):
            assert isinstance(T, np.ndarray) and T.dtype == np.float64 and T.shape == (4, 4)
            assert np.allclose(T[3], [0, 0, 0, 1]) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
        assert np.linalg.norm(T1[:3, 3] - goal[:3, 3]) < 0.01  # metres, not millimetres
        assert T2[2, 3] - T1[2, 3] == pytest.approx(0.03, abs=0.005)
