"""Emulators in child processes, shared per module and power-cycled before each test, and a driver factory."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from hal.robotiq.config import RobotiqConfig
from hal.robotiq.driver import RobotiqGripper
from hal.robotiq.emulator import EmulatorConfig, EmulatorProcess, RobotiqEmulator

FAST = EmulatorConfig.fast()


@pytest.fixture(scope="module")
def _emu3f_process() -> Iterator[EmulatorProcess]:
    with EmulatorProcess("3f", config=FAST) as emu:
        yield emu


@pytest.fixture(scope="module")
def _emu2f_process() -> Iterator[EmulatorProcess]:
    with EmulatorProcess("2f", config=FAST) as emu:
        yield emu


@pytest.fixture
def emu3f(_emu3f_process: EmulatorProcess) -> EmulatorProcess:
    _emu3f_process.power_cycle()
    return _emu3f_process


@pytest.fixture
def emu2f(_emu2f_process: EmulatorProcess) -> EmulatorProcess:
    _emu2f_process.power_cycle()
    return _emu2f_process


# Motion that reliably outlasts short timeouts on a loaded machine: activation 0.3 s, full stroke 0.05 s (rSP 255) to 20 s
# (rSP 0; rSP 230 gives about 2 s).
SLOW = EmulatorConfig(activation_time_s=0.3, mode_change_time_s=0.05, stroke_time_fast_s=0.05, stroke_time_slow_s=20.0,
                      stall_time_s=0.015)


@pytest.fixture
def slow_emu() -> Iterator[RobotiqEmulator]:
    """An in-process 3F emulator (background thread) with SLOW timings."""
    emu = RobotiqEmulator("3f", config=SLOW)
    emu.serve_pty()
    yield emu
    emu.close()


@pytest.fixture
def make_gripper() -> Iterator[Callable[..., RobotiqGripper]]:
    """make_gripper(emu, **config) -> a connected RobotiqGripper on the emulator's port; closed after the test."""
    made: list[RobotiqGripper] = []

    def factory(emu: EmulatorProcess | RobotiqEmulator, *, connect: bool = True, **kw: object) -> RobotiqGripper:
        assert emu.port is not None
        # 0.1 s per attempt: replies take < 1 ms, the margin is for a shared, loaded test machine
        args: dict = {"timeout_s": 0.1, "retries": 2} | kw
        g = RobotiqGripper(RobotiqConfig(port=emu.port, model=emu.model, **args))
        made.append(g)
        if connect:
            g.connect()
        return g

    yield factory
    for g in made:
        g.close()
