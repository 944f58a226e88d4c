"""Device health: what every device last did, the daemon's resulting state, and the watchdog thread that notices silence.

The devices are owned by one worker thread (the simulator and the dataset writer are not thread-safe, and a Modbus bus
must not be shared mid-transaction), so health is *reported* to a :class:`HealthMonitor` by that worker, after every probe
and every operation, and read by the API thread. The :class:`Watchdog` thread only reads the clock: a device that has not
reported success for ``stale_after_s`` is marked stale, which also catches a worker stuck inside a device call.

Levels, per device and overall (the worst device):

- ``ok``;
- ``degraded``: the device works but something is off (tactile frames dropped on the link above the allowed fraction,
  a minor or priority fault code, no fresh report for ``stale_after_s``). Grasps are still accepted;
- ``fault``: the device cannot be used (not connected, Modbus or camera timeouts, no tactile frame within the timeout, a
  major fault code). Grasps are refused until it recovers; recovery is automatic when a probe succeeds again.

Errors are classified from the HAL's hierarchy (:mod:`hal.errors`), so every backend, sim or real, maps the same way.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hal.errors import (
    DeviceFaultError,
    DeviceInitError,
    DeviceOperationError,
    DeviceTimeoutError,
    FaultInfo,
    FaultSeverity,
    HalError,
    NotConnectedError,
    StaleDataError,
)

log = logging.getLogger(__name__)


class Level(enum.IntEnum):
    OK = 0
    DEGRADED = 1
    FAULT = 2

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass
class DeviceHealth:
    name: str  # "gripper", "tactile", "camera", "arm"
    level: Level = Level.FAULT
    reason: str = "not connected yet"
    identity: str = ""  # the device's str(): port, slave id, bus
    since_s: float = 0.0  # monotonic time the level was entered
    last_ok_s: float | None = None  # monotonic time of the last successful probe or operation
    errors: int = 0
    fault_code: int | None = None
    stale: bool = False
    details: dict[str, Any] = field(default_factory=dict)

    def staleness_s(self, now: float) -> float | None:
        return None if self.last_ok_s is None else max(0.0, now - self.last_ok_s)

    def to_dict(self, now: float) -> dict[str, Any]:
        st = self.staleness_s(now)
        return {
            "level": self.level.label, "reason": self.reason, "device": self.identity, "errors": self.errors,
            "fault_code": self.fault_code, "stale": self.stale, "staleness_s": None if st is None else round(st, 3),
            "since_s": round(max(0.0, now - self.since_s), 3), "details": dict(self.details),
        }


def classify(exc: BaseException) -> tuple[Level, str]:
    """The health level an error puts its device in, with a short reason."""
    if isinstance(exc, DeviceFaultError):
        sev = exc.fault.severity
        level = Level.FAULT if sev == FaultSeverity.MAJOR else Level.DEGRADED
        return level, f"fault 0x{exc.code:02X} ({sev.value}): {exc.fault.meaning}"
    if isinstance(exc, StaleDataError):
        return Level.FAULT, f"stale data: {exc}"
    if isinstance(exc, DeviceTimeoutError):
        return Level.FAULT, f"timeout: {exc}"
    if isinstance(exc, NotConnectedError | DeviceInitError):
        return Level.FAULT, f"not connected: {exc}"
    if isinstance(exc, DeviceOperationError):
        return Level.FAULT, f"operation failed: {exc}"
    if isinstance(exc, HalError):
        return Level.FAULT, str(exc)
    return Level.FAULT, f"{type(exc).__name__}: {exc}"


class HealthMonitor:
    """Thread-safe store of every device's health. Writers: the worker (reports) and the watchdog (staleness)."""

    def __init__(self, devices: tuple[str, ...], *, stale_after_s: float | dict[str, float], max_dropped_fraction: float = 0.05,
                 drop_window_frames: int = 200, clock: Callable[[], float] = time.monotonic,
                 on_change: Callable[[str, DeviceHealth], None] | None = None) -> None:
        self._clock = clock
        now = clock()
        self._devices = {d: DeviceHealth(name=d, since_s=now) for d in devices}
        self._lock = threading.Lock()
        limits = stale_after_s if isinstance(stale_after_s, dict) else {}
        default = float(stale_after_s) if not isinstance(stale_after_s, dict) else max(limits.values(), default=10.0)
        self.stale_after_s = {d: float(limits.get(d, default)) for d in devices}  # per device
        self.max_dropped_fraction = float(max_dropped_fraction)
        self._drops: deque[tuple[int, int]] = deque()  # (frames published, frames lost on the link) per tactile read
        self._drop_window = max(1, int(drop_window_frames))
        self._last_tactile_seq: int | None = None
        self._on_change = on_change
        self.suspended: set[str] = set()  # devices whose staleness is not checked (e.g. not probed while a job runs)

    @property
    def devices(self) -> tuple[str, ...]:
        return tuple(self._devices)

    def _set(self, name: str, level: Level, reason: str, **changes: Any) -> None:
        with self._lock:
            d = self._devices[name]
            changed = d.level != level or d.reason != reason
            if d.level != level:
                d.since_s = self._clock()
            d.level, d.reason = level, reason
            for k, v in changes.items():
                setattr(d, k, v)
            snapshot = DeviceHealth(**{**d.__dict__, "details": dict(d.details)})
        if changed:
            (log.warning if level != Level.OK else log.info)("health: %s %s (%s)", name, level.label, reason)
            if self._on_change is not None:
                self._on_change(name, snapshot)

    def set_identity(self, name: str, identity: str) -> None:
        with self._lock:
            self._devices[name].identity = identity

    def report_ok(self, name: str, *, fault: FaultInfo | None = None, **details: Any) -> None:
        """A successful probe or operation. ``fault``: the fault code the device reports in its status, if any."""
        now = self._clock()
        level, reason, code = Level.OK, "ok", None
        if fault is not None and fault.is_fault:
            code = fault.code
            level = Level.FAULT if fault.severity == FaultSeverity.MAJOR else Level.DEGRADED
            reason = f"fault 0x{fault.code:02X} ({fault.severity.value}): {fault.meaning}; {fault.action}"
        if name == "tactile" and level == Level.OK:
            frac = self.dropped_fraction()
            if frac > self.max_dropped_fraction:
                level, reason = Level.DEGRADED, f"tactile link drops frames: {100 * frac:.1f}% of the recent frames lost"
        with self._lock:
            self._devices[name].details.update(details)
        self._set(name, level, reason, last_ok_s=now, stale=False, fault_code=code)

    def report_error(self, name: str, exc: BaseException) -> Level:
        level, reason = classify(exc)
        with self._lock:
            errors = self._devices[name].errors + 1
        code = exc.code if isinstance(exc, DeviceFaultError) else None
        self._set(name, level, reason, errors=errors, fault_code=code)
        return level

    def report_disconnected(self, name: str, reason: str) -> None:
        self._set(name, Level.FAULT, f"not connected: {reason}", fault_code=None)

    def record_tactile_frame(self, seq: int, dropped_before: int) -> None:
        """A tactile frame read: its sequence number (frames the reader published since the last one read count as
        received, read or not) and the frames lost on the link before it (TactileFrame.dropped_before)."""
        with self._lock:
            last = self._last_tactile_seq
            published = int(seq) - last if last is not None and int(seq) > last else 1
            self._last_tactile_seq = int(seq)
            self._drops.append((published, int(dropped_before)))
            total = sum(f + d for f, d in self._drops)
            while len(self._drops) > 1 and total - sum(self._drops[0]) >= self._drop_window:
                total -= sum(self._drops.popleft())

    def reset_tactile_sequence(self) -> None:
        """The tactile stream restarted (reconnect, new sim scene): the next frame starts a new sequence."""
        with self._lock:
            self._last_tactile_seq = None

    def dropped_fraction(self) -> float:
        with self._lock:
            got = sum(f for f, _ in self._drops)
            lost = sum(d for _, d in self._drops)
        return lost / (got + lost) if got + lost else 0.0

    def check_staleness(self) -> None:
        """Mark devices without a successful report for ``stale_after_s`` as stale (degraded; a fault stays a fault)."""
        now = self._clock()
        for name in self.devices:
            with self._lock:
                d = self._devices[name]
                if name in self.suspended or d.last_ok_s is None or d.level == Level.FAULT:
                    continue
                age = now - d.last_ok_s
                if age <= self.stale_after_s[name] or d.stale:
                    continue
            self._set(name, Level.DEGRADED, f"no fresh data for {age:.1f} s (watchdog)", stale=True)

    def get(self, name: str) -> DeviceHealth:
        with self._lock:
            d = self._devices[name]
            return DeviceHealth(**{**d.__dict__, "details": dict(d.details)})

    def overall(self) -> tuple[Level, list[str]]:
        """The worst level and the reasons of the devices at that level."""
        with self._lock:
            worst = max((d.level for d in self._devices.values()), default=Level.OK)
            reasons = [f"{d.name}: {d.reason}" for d in self._devices.values() if d.level == worst and worst != Level.OK]
        return worst, reasons

    def staleness(self) -> dict[str, float | None]:
        now = self._clock()
        with self._lock:
            return {n: d.staleness_s(now) for n, d in self._devices.items()}

    def to_dict(self) -> dict[str, Any]:
        now = self._clock()
        level, reasons = self.overall()
        with self._lock:
            devices = {n: d.to_dict(now) for n, d in self._devices.items()}
        return {"level": level.label, "reasons": reasons, "devices": devices,
                "tactile_dropped_fraction": round(self.dropped_fraction(), 4)}


class Watchdog:
    """A thread that checks staleness every ``period_s`` and calls ``tick`` (metrics refresh)."""

    def __init__(self, monitor: HealthMonitor, *, period_s: float, tick: Callable[[], None] | None = None) -> None:
        self.monitor = monitor
        self.period_s = float(period_s)
        self.tick = tick
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> Watchdog:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="vtgrasp-watchdog", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.monitor.check_staleness()
                if self.tick is not None:
                    self.tick()
            except Exception:  # the watchdog must outlive any bug in a callback; it is logged with its traceback
                log.exception("watchdog tick failed")

    def stop(self, *, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
            self._thread = None


__all__ = ["DeviceHealth", "HealthMonitor", "Level", "Watchdog", "classify"]
