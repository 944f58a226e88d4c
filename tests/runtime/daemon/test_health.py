"""Health classification, staleness, dropped-frame accounting and recovery (a fake clock: the monitor itself is real)."""

from __future__ import annotations

import pytest

from hal.errors import (
    DeviceFaultError,
    DeviceInitError,
    DeviceOperationError,
    DeviceTimeoutError,
    FaultInfo,
    FaultSeverity,
    NotConnectedError,
    StaleDataError,
)
from runtime.daemon.health import HealthMonitor, Level, Watchdog, classify

MAJOR = FaultInfo(0x0E, "scissor interference", FaultSeverity.MAJOR, "reset and activate")
MINOR = FaultInfo(0x09, "comm chip not ready", FaultSeverity.MINOR, "wait")


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.mark.parametrize("exc,level,words", [
    (DeviceTimeoutError("no reply", device="g"), Level.FAULT, "timeout"),
    (StaleDataError("old", device="t"), Level.FAULT, "stale"),
    (NotConnectedError("gone", device="g"), Level.FAULT, "not connected"),
    (DeviceInitError("no port", device="g"), Level.FAULT, "not connected"),
    (DeviceOperationError("crc", device="g"), Level.FAULT, "operation failed"),
    (DeviceFaultError(MAJOR, device="g"), Level.FAULT, "0x0E"),
    (DeviceFaultError(MINOR, device="g"), Level.DEGRADED, "0x09"),
])
def test_classify(exc: Exception, level: Level, words: str) -> None:
    got, reason = classify(exc)
    assert got == level and words in reason


def monitor(clock: Clock, **kw: float) -> HealthMonitor:
    return HealthMonitor(("gripper", "tactile"), stale_after_s=2.0, clock=clock, **kw)  # type: ignore[arg-type]


def test_devices_start_in_fault_until_they_report_and_recover_after_errors() -> None:
    clock = Clock()
    h = monitor(clock)
    assert h.overall()[0] == Level.FAULT
    h.report_ok("gripper")
    h.report_ok("tactile")
    assert h.overall() == (Level.OK, [])
    h.report_error("gripper", DeviceTimeoutError("no reply within 0.05 s", device="robotiq"))
    level, reasons = h.overall()
    assert level == Level.FAULT and reasons == ["gripper: timeout: robotiq: no reply within 0.05 s"]
    assert h.get("gripper").errors == 1
    h.report_ok("gripper")
    assert h.overall() == (Level.OK, [])


def test_fault_codes_in_a_status_set_the_level_by_severity() -> None:
    h = monitor(Clock())
    h.report_ok("tactile")
    h.report_ok("gripper", fault=MINOR)
    assert h.overall()[0] == Level.DEGRADED and h.get("gripper").fault_code == 0x09
    h.report_ok("gripper", fault=MAJOR)
    assert h.overall()[0] == Level.FAULT and "reset and activate" in h.get("gripper").reason
    h.report_ok("gripper")
    assert h.overall()[0] == Level.OK and h.get("gripper").fault_code is None


def test_the_watchdog_marks_silent_devices_stale_but_not_suspended_ones() -> None:
    clock = Clock()
    h = monitor(clock)
    h.report_ok("gripper")
    h.report_ok("tactile")
    clock.t += 1.5
    h.check_staleness()
    assert h.overall()[0] == Level.OK
    h.suspended.add("tactile")
    clock.t += 1.0
    h.check_staleness()
    g = h.get("gripper")
    assert g.level == Level.DEGRADED and g.stale and "no fresh data for 2.5 s" in g.reason
    assert h.get("tactile").level == Level.OK
    assert h.staleness()["gripper"] == pytest.approx(2.5)
    h.report_ok("gripper")
    assert not h.get("gripper").stale and h.overall()[0] == Level.OK


def test_dropped_tactile_frames_count_against_the_published_sequence() -> None:
    h = monitor(Clock(), max_dropped_fraction=0.05, drop_window_frames=100)
    h.report_ok("gripper")
    seq = 0
    for _ in range(10):  # 10 frames published per read, none lost
        seq += 10
        h.record_tactile_frame(seq, 0)
    h.report_ok("tactile")
    assert h.dropped_fraction() == 0.0 and h.get("tactile").level == Level.OK
    for _ in range(5):  # 3 of every 10 frames lost on the link
        seq += 7
        h.record_tactile_frame(seq, 3)
    h.report_ok("tactile")
    assert h.dropped_fraction() == pytest.approx(15 / (35 + 15 + 50), abs=0.02)
    assert h.get("tactile").level == Level.DEGRADED and "drops frames" in h.get("tactile").reason
    for _ in range(12):  # a clean window flushes the losses
        seq += 10
        h.record_tactile_frame(seq, 0)
    h.report_ok("tactile")
    assert h.dropped_fraction() == 0.0 and h.get("tactile").level == Level.OK


def test_watchdog_thread_runs_checks_and_ticks() -> None:
    import threading

    ticks = threading.Event()
    h = HealthMonitor(("gripper",), stale_after_s=0.01)
    h.report_ok("gripper")
    dog = Watchdog(h, period_s=0.01, tick=ticks.set).start()
    try:
        assert ticks.wait(5.0)
        for _ in range(500):
            if h.get("gripper").stale:
                break
            ticks.clear()
            ticks.wait(0.05)
        assert h.get("gripper").stale
    finally:
        dog.stop()
    d = h.to_dict()
    assert d["level"] == "degraded" and d["devices"]["gripper"]["stale"] is True
