"""The TakkTile reader as a HAL :class:`~hal.interfaces.TactileArray` (registry type ``"takktile"``).

``TakkTileArray(config)`` opens the link named by ``config.bus`` (``i2c:N`` or ``can:INTERFACE:CHANNEL``), learns every
cell's coefficients, and runs one reader thread that turns raw cycles into :class:`~hal.types.TactileFrame` s with the
shared array logic (:class:`hal.takktile.processing.TaxelProcessor`). Where it differs from the interface's documentation:

- ``read()`` returns the newest frame not yet returned; frames produced while nobody called ``read`` are skipped (so are
  their sequence numbers), and ``frame.dropped_before`` counts the cycles lost on the link since the frame ``read()``
  returned before (losses carried by skipped frames are added to it, never lost).
- ``tare()`` reads ``n_frames`` frames and takes the per-taxel median of their valid samples as the baseline.
- ``latest()`` is implemented.
- ``health()`` adds link counters (dropped and incomplete cycles, bridge restarts, error frames, NACKs) and the reason
  (:class:`~hal.takktile.processing.CellStatus`) each cell of the last frame is invalid.

Dependencies for tests and emulators (``**deps``): ``i2c_bus=`` an smbus2-like object (e.g.
:class:`hal.takktile.emulator_i2c.FakeTakkStripBus`) used instead of opening /dev/i2c-N; ``can_bus=`` an open python-can bus.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from typing import Any

import numpy as np

from hal.errors import (
    DeviceInitError,
    DeviceOperationError,
    DeviceTimeoutError,
    NotConnectedError,
    StaleDataError,
)
from hal.interfaces import TactileArray
from hal.layout import TaxelLayout, load_layout
from hal.lifecycle import DeviceLifecycle
from hal.takktile.calibration import Calibration, load_calibration
from hal.takktile.can_transport import CanTransport
from hal.takktile.config import TakkTileConfig
from hal.takktile.i2c_transport import I2CTransport
from hal.takktile.processing import CellStatus, TaxelProcessor
from hal.takktile.transport import RawCycle, Transport
from hal.types import TactileFrame

log = logging.getLogger(__name__)


class TakkTileArray(DeviceLifecycle, TactileArray):
    """TakkTile taxels over Linux I2C or a CAN bridge."""

    config_class = TakkTileConfig

    def __init__(self, config: TakkTileConfig, *, i2c_bus: Any = None, can_bus: Any = None, **deps: Any) -> None:
        self.config = config
        self._spec = config.bus_spec
        self._layout = load_layout(config.layout)
        self._calibration: Calibration | None = (
            load_calibration(config.calibration, self._layout) if config.calibration else None
        )
        self._i2c_bus = i2c_bus
        self._can_bus = can_bus
        self._transport: Transport | None = None
        self._processor: TaxelProcessor | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._proc_lock = threading.Lock()
        self._latest: TactileFrame | None = None
        self._returned_seq = 0
        self._seq = 0
        self._last_error: BaseException | None = None
        self._consecutive_errors = 0
        self._fatal: BaseException | None = None
        self._counts = {"frames": 0, "dropped_cycles": 0, "cycle_errors": 0}
        self._pending_dropped = 0  # link drops since the frame read() last returned
        self._status: np.ndarray[Any, np.dtype[np.uint8]] | None = None

    def __str__(self) -> str:
        return f"TakkTileArray({self._spec})"

    @property
    def layout(self) -> TaxelLayout:
        return self._layout

    @property
    def is_connected(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # --- lifecycle --------------------------------------------------------------------------------------------------
    def _make_transport(self) -> Transport:
        cfg = self.config
        if self._spec.kind == "i2c":
            return I2CTransport(
                self._layout, bus_number=self._spec.i2c_bus, bus=self._i2c_bus, rate_hz=cfg.rate_hz,
                conversion_wait_s=cfg.i2c_conversion_wait_s, force=cfg.i2c_force,
                reprobe_interval_s=cfg.i2c_reprobe_interval_s,
            )
        return CanTransport(
            self._layout, interface=self._spec.interface, channel=self._spec.channel, bitrate=cfg.can_bitrate,
            base_id=cfg.can_base_id, rate_hz=cfg.rate_hz, connect_timeout_s=cfg.connect_timeout_s,
            coefficient_timeout_s=cfg.coefficient_timeout_s, slcan_settle_s=cfg.slcan_settle_s, bus=self._can_bus,
        )

    def _open(self) -> None:
        transport = self._transport = self._make_transport()  # set first: a failure below is released by _release
        coefficients = transport.open()
        alive = sum(c is not None for c in coefficients)
        if alive < self.config.min_alive_cells:
            raise DeviceInitError(
                f"only {alive} of {self._layout.n_taxels} cells answer (min_alive_cells={self.config.min_alive_cells})",
                device=str(self), hint="check the strips' connectors, the bus string and the layout file",
            )
        self._processor = TaxelProcessor(self._layout, coefficients, self.config.processing, calibration=self._calibration)
        self._stop.clear()
        self._latest = None
        self._fatal = None
        self._last_error = None
        self._consecutive_errors = 0
        self._thread = threading.Thread(target=self._run, name=f"takktile-reader-{self._spec}", daemon=True)
        self._thread.start()
        log.info("%s: connected, %d of %d cells", self, alive, self._layout.n_taxels)

    def _release(self) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=2.0)
            if thread.is_alive():
                log.warning("%s: the reader thread did not stop within 2 s", self)
        transport, self._transport = self._transport, None
        if transport is not None:
            # no STOP to a CAN bridge: another host (the daemon, while someone runs the CLI) may be reading it
            transport.close()
        with self._cond:
            self._cond.notify_all()

    # --- reader thread ----------------------------------------------------------------------------------------------
    def _run(self) -> None:
        transport = self._transport
        processor = self._processor
        assert transport is not None and processor is not None
        poll_s = max(0.02, 2.0 / self.config.rate_hz)
        while not self._stop.is_set():
            try:
                cycle = transport.next_cycle(poll_s)
            except DeviceOperationError as exc:
                self._counts["cycle_errors"] += 1
                self._consecutive_errors += 1
                self._last_error = exc
                if self._consecutive_errors in (1, self.config.max_consecutive_errors):
                    log.warning("%s: read cycle failed (%d in a row): %s", self, self._consecutive_errors, exc)
                self._stop.wait(min(0.1, 1.0 / self.config.rate_hz))
                continue
            except BaseException as exc:  # an unexpected failure: read() must report it, not wait forever
                self._fatal = exc
                with self._cond:
                    self._cond.notify_all()
                raise
            if cycle is None:
                continue
            self._consecutive_errors = 0
            self._publish(processor, cycle)

    def _publish(self, processor: TaxelProcessor, cycle: RawCycle) -> None:
        with self._proc_lock:
            for index, coefficients in cycle.coefficient_updates.items():
                processor.set_coefficients(index, coefficients)
            frame = processor.process(
                cycle.padc, cycle.tadc, cycle.present, timestamp_s=cycle.timestamp_s, seq=self._seq + 1,
                dropped_before=cycle.dropped_before,
            )
            self._status = processor.status.copy()
        self._seq += 1
        self._counts["frames"] += 1
        self._counts["dropped_cycles"] += cycle.dropped_before
        with self._cond:
            self._latest = frame
            self._pending_dropped += cycle.dropped_before
            self._cond.notify_all()

    # --- the interface ----------------------------------------------------------------------------------------------
    def _require_connected(self) -> None:
        if self._fatal is not None:  # the reader thread died: say why, before "not connected"
            raise DeviceOperationError(f"the reader stopped: {self._fatal!r}", device=str(self)) from self._fatal
        super()._require_connected()

    def read(self, *, timeout_s: float = 0.1) -> TactileFrame:
        self._require_connected()
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._latest is None or self._latest.seq <= self._returned_seq:
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set() or self._fatal is not None:
                    break
                self._cond.wait(left)
            frame = self._latest
            dropped = self._pending_dropped
            if frame is not None and frame.seq > self._returned_seq:
                self._pending_dropped = 0
        if frame is None or frame.seq <= self._returned_seq:
            self._require_connected()
            detail = f"; last error: {self._last_error}" if self._last_error is not None else ""
            if self._consecutive_errors >= self.config.max_consecutive_errors:
                raise DeviceOperationError(
                    f"{self._consecutive_errors} read cycles in a row failed{detail}", device=str(self)
                ) from self._last_error
            raise DeviceTimeoutError(f"no new frame within {timeout_s} s{detail}", device=str(self))
        self._returned_seq = frame.seq
        if dropped != frame.dropped_before:
            # frames skipped since the last read() may have carried link losses: report them all on this one
            frame = dataclasses.replace(frame, dropped_before=dropped)
        return frame

    def latest(self, *, max_age_s: float = 0.05) -> TactileFrame:
        self._require_connected()
        frame = self._latest
        if frame is None:
            raise StaleDataError("no frame yet", device=str(self))
        age = time.monotonic() - frame.timestamp_s
        if age > max_age_s:
            raise StaleDataError(f"newest frame is {age:.3f} s old (max {max_age_s} s)", device=str(self))
        return frame

    def tare(self, *, n_frames: int | None = None, timeout_s: float = 5.0) -> None:
        """Baseline = per-taxel median of the next ``n_frames`` frames (default ``processing.tare_frames``)."""
        n = self.config.processing.tare_frames if n_frames is None else int(n_frames)
        if n < 1:
            raise ValueError("n_frames must be >= 1")
        deadline = time.monotonic() + timeout_s
        frames: list[TactileFrame] = []
        while len(frames) < n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceTimeoutError(f"tare got {len(frames)} of {n} frames within {timeout_s} s", device=str(self))
            frames.append(self.read(timeout_s=left))
        assert self._processor is not None
        with self._proc_lock:
            baseline = self._processor.tare(frames)
        log.info("%s: tared over %d frames, %d taxels have a baseline", self, n, int(np.isfinite(baseline).sum()))

    # --- extras -----------------------------------------------------------------------------------------------------
    @property
    def baseline_kpa(self) -> np.ndarray[Any, np.dtype[np.float64]]:
        if self._processor is None:
            raise NotConnectedError("not connected", device=str(self))
        with self._proc_lock:
            return self._processor.baseline_kpa

    @property
    def coefficients(self) -> list[Any]:
        if self._processor is None:
            raise NotConnectedError("not connected", device=str(self))
        with self._proc_lock:
            return self._processor.coefficients

    def health(self) -> dict[str, Any]:
        """Counters of the link, the reason each cell of the last frame is invalid, and the overloaded ones (by taxel name)."""
        transport = self._transport
        status = self._status
        invalid: dict[str, str] = {}
        overloaded: list[str] = []
        if status is not None:
            for t in self._layout.taxels:
                if status[t.index] == CellStatus.OVERLOADED:
                    overloaded.append(t.name)  # valid and in contact, its pressure a lower bound
                elif status[t.index] != CellStatus.OK:
                    invalid[t.name] = CellStatus(int(status[t.index])).name.lower()
        return {
            "bus": str(self._spec),
            "connected": self.is_connected,
            **self._counts,
            "consecutive_errors": self._consecutive_errors,
            "last_error": None if self._last_error is None else str(self._last_error),
            "link": transport.stats() if transport is not None else {},
            "invalid_cells": invalid,
            "overloaded_cells": overloaded,
        }
