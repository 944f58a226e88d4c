"""Device supervision of the daemon's worker, between jobs: probe the idle devices, reconnect the ones that fail.

Every ``health.probe_period_s`` the worker probes each connected device (the gripper's status with its fault code, one
tactile frame and its sequence gaps, the arm's pose, a camera frame every ``camera_probe_period_s``) and reports the
result to the health monitor. A device that is not connected, or failed five probes in a row, is closed and reconnected,
at most every ``health.reconnect_period_s``. The gripper's probe also follows what it holds: an object gone, or (after
an error) an object detected. :class:`DeviceProbes` is a part of :class:`~runtime.daemon.service.DaemonService` and
runs on its worker thread only.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from hal.errors import DeviceInitError, HalError, NotConnectedError
from hal.interfaces import Arm, DepthCamera, Gripper, TactileArray
from runtime.daemon.config import CATEGORIES, DaemonConfig
from runtime.daemon.devices import DaemonHal
from runtime.daemon.health import HealthMonitor
from runtime.daemon.hold import HoldState

log = logging.getLogger("runtime.daemon.service")  # the worker's log, as before the move


class DeviceProbes:
    """The probing half of the service's worker (see the module docstring); the service provides these attributes."""

    config: DaemonConfig
    hal: DaemonHal
    health: HealthMonitor
    _lock: Any  # threading.RLock
    hold: HoldState
    _last_probe: dict[str, float]
    _last_reconnect: dict[str, float]
    _failures: dict[str, int]

    def _make_executor(self) -> None:  # the service's: builds the attempt executor once every device is connected
        raise NotImplementedError

    def _refresh_metrics(self) -> None:  # the service's: health and state into the Prometheus gauges
        raise NotImplementedError

    def _connect(self, name: str) -> bool:
        self._last_reconnect[name] = time.monotonic()
        try:
            self.hal.connect(name)
        except (HalError, OSError) as exc:
            self.health.report_error(name, exc)
            return False
        self._failures[name] = 0
        self.health.report_ok(name)
        self._make_executor()
        return True

    def _idle(self) -> None:
        h = self.config.health
        now = time.monotonic()
        for name in CATEGORIES:
            if not self.hal.devices:
                return
            if not self.hal.is_connected(name):
                if now - self._last_reconnect.get(name, 0.0) >= h.reconnect_period_s:
                    self._connect(name)
                continue
            if name == "camera" and now - self._last_probe.get("camera", 0.0) < h.camera_probe_period_s:
                continue
            self._last_probe[name] = now
            try:
                self._probe(name)
                self._failures[name] = 0
            except (HalError, OSError) as exc:
                self.health.report_error(name, exc)
                self._failures[name] += 1
                if isinstance(exc, NotConnectedError | DeviceInitError) or self._failures[name] >= 5:
                    if now - self._last_reconnect.get(name, 0.0) >= h.reconnect_period_s:
                        self._reconnect(name)
        self._refresh_metrics()

    def _reconnect(self, name: str) -> None:
        self._last_reconnect[name] = time.monotonic()
        if name == "tactile":
            self.health.reset_tactile_sequence()
        try:
            self.hal.reconnect(name)
        except (HalError, OSError) as exc:
            self.health.report_error(name, exc)
            return
        self._failures[name] = 0
        self.health.report_ok(name)

    def _probe(self, name: str) -> None:
        dev = self.hal.devices[name]
        h = self.config.health
        if name == "gripper":
            assert isinstance(dev, Gripper)
            st = dev.status()
            self.hold.observed(st)
            self.health.report_ok(name, fault=st.fault if st.fault.is_fault else None, activated=st.activated,
                                  object_detected=st.object_detected)
        elif name == "tactile":
            assert isinstance(dev, TactileArray)
            frame = dev.read(timeout_s=h.tactile_timeout_s)
            self.health.record_tactile_frame(frame.seq, frame.dropped_before)
            self.health.report_ok(name, valid_cells=int(frame.valid.sum()), contacts=int(frame.contact.sum()), seq=frame.seq)
        elif name == "camera":
            assert isinstance(dev, DepthCamera)
            depth = dev.capture(timeout_s=h.camera_timeout_s)
            self.health.report_ok(name, seq=depth.seq, valid_fraction=round(float(depth.valid.mean()), 4))
        elif name == "arm":
            assert isinstance(dev, Arm)
            dev.wrist_pose()
            self.health.report_ok(name)


__all__ = ["DeviceProbes"]
