"""TakkStrips on a Linux I2C bus (i2c-dev through smbus2): cell select, discovery, coefficients, read cycles.

TakkStrip scheme (hardware-facts.md): one ATtiny per strip switches its 5 cells, which all sit at the fixed MPL115A2
address 0x60. In 7-bit smbus terms cell ``c`` of strip ``s`` is selected at ``(s << 3) + c``: an SMBus quick write enables
it, a read disables it. The all-call ``0x06`` enables (or disables) every cell of every strip at once.

One read cycle issues, in this order (:meth:`I2CTransport.read_cycle`):

1. ``write_quick(0x06)``                     all-call: enable every cell
2. ``write_byte_data(0x60, 0x12, 0x01)``     every cell starts its conversion at the same instant
3. ``read_byte(0x06)``                       all-call: disable every cell
4. wait ``conversion_wait_s``                 (1 to 1.6 ms typical)
5. per alive cell: ``write_quick(sel)``, ``read_i2c_block_data(0x60, 0x00, 4)``, ``read_byte(sel)``

At connect every cell of the layout is probed the same way and its 8 coefficient bytes (registers 0x04..0x0B) are read once.
Cells that do not answer, or answer a floating bus (all 0xFF or all 0x00), are absent; they are probed again every
``reprobe_interval_s``. A cell that NACKs during a cycle is reported absent for that cycle (never as zero pressure).

Errors: ``OSError`` from smbus2 is translated once, here: at open into :class:`~hal.errors.DeviceInitError` (missing
/dev/i2c-N, permissions), during a cycle into :class:`~hal.errors.DeviceOperationError`. The kernel bounds each transaction
with the adapter's own timeout; smbus2 offers no per-call timeout, so the cycle has no other blocking call.

:func:`cycle_time_s` computes the wire time of a cycle from the transactions it issued (bits on the bus at a clock rate).
"""

from __future__ import annotations

import errno
import logging
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from hal.errors import BackendUnavailableError, ConfigError, DeviceInitError, DeviceOperationError
from hal.layout import TaxelLayout
from hal.takktile import mpl115a2
from hal.takktile.mpl115a2 import Coefficients
from hal.takktile.transport import RawCycle

log = logging.getLogger(__name__)

ALL_CALL_ADDRESS = 0x06  # cell index 6 of strip 0: every ATtiny answers it
NACK_ERRNOS = (errno.EREMOTEIO, errno.ENXIO, errno.EAGAIN)  # adapters report a NACK as one of these


class SMBusLike(Protocol):
    """The subset of ``smbus2.SMBus`` the transport uses (the emulator implements the same)."""

    def write_quick(self, i2c_addr: int, force: bool | None = None) -> None: ...

    def read_byte(self, i2c_addr: int, force: bool | None = None) -> int: ...

    def write_byte_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None: ...

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int, force: bool | None = None) -> list[int]: ...

    def close(self) -> None: ...


def _is_nack(exc: OSError) -> bool:
    return exc.errno in NACK_ERRNOS


def looks_floating(raw: bytes) -> bool:
    """All 0xFF (nobody drives the bus) or all 0x00 (a shorted line): not a real cell's answer."""
    return raw == b"\xff" * len(raw) or raw == b"\x00" * len(raw)


class I2CTransport:
    """The TakkStrip read cycle over ``bus`` (an open ``smbus2.SMBus`` or the emulator), or over /dev/i2c-``bus_number``."""

    def __init__(
        self,
        layout: TaxelLayout,
        *,
        bus_number: int | None = None,
        bus: SMBusLike | None = None,
        rate_hz: float = 100.0,
        conversion_wait_s: float = mpl115a2.CONVERSION_TIME_S,
        force: bool = False,
        reprobe_interval_s: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if bus is None and bus_number is None:
            raise ConfigError("bus", "give an I2C bus number or a bus object")
        for s in layout.strips:
            sel = {(s.bus_index << 3) + c for c in range(s.cells)}
            if mpl115a2.I2C_ADDRESS in sel or ALL_CALL_ADDRESS in sel:
                raise ConfigError(
                    f"layout.strips.{s.name}.bus_index",
                    f"strip {s.bus_index}'s select addresses collide with 0x60 (the cells) or 0x06 (the all-call)",
                )
        self.layout = layout
        self._bus_number = bus_number
        self._bus: SMBusLike | None = bus
        self._owns_bus = bus is None
        self.period_s = 1.0 / rate_hz
        self.conversion_wait_s = conversion_wait_s
        self.force = force
        self.reprobe_interval_s = reprobe_interval_s
        self.clock = clock
        self.sleep = sleep
        n = layout.n_taxels
        self._alive = np.zeros(n, dtype=bool)
        self._coefficients: list[Coefficients | None] = [None] * n
        self._next_deadline: float | None = None
        self._next_reprobe = 0.0
        self._pending_updates: dict[int, Coefficients | None] = {}
        self._stats = {"cycles": 0, "cell_nacks": 0, "bus_errors": 0, "reprobes": 0, "cells_found_late": 0}

    def __str__(self) -> str:
        return f"takktile-i2c:{self._bus_number if self._bus_number is not None else 'external'}"

    # --- lifecycle --------------------------------------------------------------------------------------------------
    def open(self) -> list[Coefficients | None]:
        if self._bus is None:
            try:
                import smbus2
            except ImportError as exc:
                raise BackendUnavailableError(
                    "the TakkTile I2C reader needs smbus2", hint="pip install vtgrasp (smbus2 is a core dependency)"
                ) from exc
            path = f"/dev/i2c-{self._bus_number}"
            try:
                self._bus = smbus2.SMBus(self._bus_number)
            except FileNotFoundError as exc:
                raise DeviceInitError(
                    f"{path} does not exist", device=str(self),
                    hint="enable I2C (raspi-config / dtparam=i2c_arm=on) and `sudo modprobe i2c-dev`; check the bus number",
                ) from exc
            except PermissionError as exc:
                raise DeviceInitError(
                    f"no permission to open {path}", device=str(self),
                    hint="add the user to the 'i2c' group (sudo usermod -aG i2c $USER) and log in again",
                ) from exc
            except OSError as exc:
                raise DeviceInitError(f"cannot open {path}: {exc}", device=str(self)) from exc
        try:
            self._all_call(enable=False)  # a previous run may have left cells enabled
            for t in self.layout.taxels:
                c = self._probe(t.i2c_select_address)
                self._coefficients[t.index] = c
                self._alive[t.index] = c is not None
        except DeviceOperationError as exc:
            self.close()
            raise DeviceInitError(f"probing the TakkStrips failed: {exc}", device=str(self)) from exc
        except BaseException:
            self.close()
            raise
        self._next_reprobe = self.clock() + self.reprobe_interval_s
        log.info("%s: %d of %d cells answer", self, int(self._alive.sum()), self.layout.n_taxels)
        return list(self._coefficients)

    def close(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None and self._owns_bus:
            try:
                bus.close()
            except OSError as exc:
                log.warning("%s: closing the bus failed: %s", self, exc)

    @property
    def alive(self) -> np.ndarray[Any, np.dtype[np.bool_]]:
        return self._alive.copy()

    def stats(self) -> dict[str, Any]:
        return dict(self._stats, alive_cells=int(self._alive.sum()))

    # --- transactions -----------------------------------------------------------------------------------------------
    def _require_bus(self) -> SMBusLike:
        if self._bus is None:
            raise DeviceOperationError("the I2C bus is not open", device=str(self))
        return self._bus

    def _all_call(self, *, enable: bool) -> None:
        bus = self._require_bus()
        try:
            if enable:
                bus.write_quick(ALL_CALL_ADDRESS, force=self.force)
            else:
                bus.read_byte(ALL_CALL_ADDRESS, force=self.force)
        except OSError as exc:
            self._stats["bus_errors"] += 1
            what = "no TakkStrip answers the all-call 0x06" if _is_nack(exc) else f"I2C error: {exc}"
            raise DeviceOperationError(what, device=str(self), hint="check power, SDA/SCL wiring and pull-ups") from exc

    def _read_cell(self, select: int, register: int, length: int) -> bytes | None:
        """Enable one cell, read ``length`` bytes from ``register`` of 0x60, disable it. None if the cell NACKs."""
        bus = self._require_bus()
        try:
            bus.write_quick(select, force=self.force)
        except OSError as exc:
            if _is_nack(exc):
                return None
            raise DeviceOperationError(f"I2C error selecting 0x{select:02X}: {exc}", device=str(self)) from exc
        data: bytes | None = None
        failure: OSError | None = None
        try:
            data = bytes(bus.read_i2c_block_data(mpl115a2.I2C_ADDRESS, register, length, force=self.force))
        except OSError as exc:
            failure = exc
        try:
            bus.read_byte(select, force=self.force)
        except OSError as exc:
            # the cell may still be enabled and would corrupt the next cell's read: disable everything
            log.debug("%s: disabling 0x%02X failed (%s); all-call disable", self, select, exc)
            self._all_call(enable=False)
        if failure is not None:
            if _is_nack(failure):
                return None
            raise DeviceOperationError(f"I2C error reading cell 0x{select:02X}: {failure}", device=str(self)) from failure
        return data

    def _probe(self, select: int) -> Coefficients | None:
        raw = self._read_cell(select, mpl115a2.REG_A0, mpl115a2.COEFFICIENT_LENGTH)
        if raw is None or looks_floating(raw):
            return None
        return mpl115a2.decode_coefficients(raw)

    # --- cycles -----------------------------------------------------------------------------------------------------
    def read_cycle(self) -> RawCycle:
        """One cycle now (no pacing): start every conversion, wait, read every alive cell."""
        n = self.layout.n_taxels
        bus = self._require_bus()
        self._all_call(enable=True)
        t_sample = self.clock()
        try:
            bus.write_byte_data(mpl115a2.I2C_ADDRESS, mpl115a2.REG_CONVERT, mpl115a2.CONVERT_VALUE, force=self.force)
        except OSError as exc:
            self._stats["bus_errors"] += 1
            self._all_call(enable=False)
            raise DeviceOperationError(f"starting the conversions failed: {exc}", device=str(self)) from exc
        self._all_call(enable=False)
        if self.conversion_wait_s > 0:
            self.sleep(self.conversion_wait_s)
        cycle = RawCycle.empty(n, t_sample)
        raw = bytearray(4 * n)
        for t in self.layout.taxels:
            if not self._alive[t.index]:
                continue
            data = self._read_cell(t.i2c_select_address, mpl115a2.REG_PADC, mpl115a2.DATA_LENGTH)
            if data is None:
                self._stats["cell_nacks"] += 1
                continue
            raw[4 * t.index: 4 * t.index + 4] = data
            cycle.present[t.index] = True
        cycle.padc, cycle.tadc = mpl115a2.decode_data_many(bytes(raw), n)
        self._stats["cycles"] += 1
        self._maybe_reprobe()
        cycle.coefficient_updates, self._pending_updates = self._pending_updates, {}
        return cycle

    def _maybe_reprobe(self) -> None:
        """Probe one absent cell, at most every ``reprobe_interval_s`` (bounded extra time per cycle)."""
        if self.reprobe_interval_s <= 0 or self.clock() < self._next_reprobe:
            return
        absent = [t for t in self.layout.taxels if not self._alive[t.index]]
        if absent:
            t = absent[self._stats["reprobes"] % len(absent)]
            self._stats["reprobes"] += 1
            c = self._probe(t.i2c_select_address)
            if c is not None:
                log.info("%s: cell %s appeared", self, t.name)
                self._alive[t.index] = True
                self._coefficients[t.index] = c
                self._pending_updates[t.index] = c
                self._stats["cells_found_late"] += 1
        self._next_reprobe = self.clock() + self.reprobe_interval_s

    def next_cycle(self, timeout_s: float) -> RawCycle | None:
        """The next cycle at the configured rate (sleeps until its start time, at most ``timeout_s``)."""
        now = self.clock()
        if self._next_deadline is None or self._next_deadline < now - self.period_s:
            self._next_deadline = now  # first cycle, or we fell behind: do not try to catch up in a burst
        wait = self._next_deadline - now
        if wait > timeout_s:
            self.sleep(timeout_s)
            return None
        if wait > 0:
            self.sleep(wait)
        self._next_deadline += self.period_s
        return self.read_cycle()


# --- wire timing ------------------------------------------------------------------------------------------------------
def transaction_bits(kind: str, n_data_bytes: int) -> int:
    """SCL clocks of one SMBus transaction: START 1, each byte 8 + ACK, repeated START 1, STOP 1."""
    if kind == "write_quick":
        return 1 + 9 + 1
    if kind == "read_byte":
        return 1 + 9 + 9 + 1
    if kind == "write_byte_data":
        return 1 + 9 + 9 + 9 + 1
    if kind == "read_i2c_block_data":
        return 1 + 9 + 9 + 1 + 9 + 9 * n_data_bytes + 1
    raise ValueError(f"unknown transaction kind {kind!r}")


def cycle_time_s(
    transactions: Sequence[tuple[str, int, int, int]],
    *,
    bus_hz: float,
    conversion_wait_s: float = 0.0,
    per_transaction_overhead_s: float = 0.0,
) -> float:
    """Time of a read cycle from its transactions: wire bits at ``bus_hz``, plus the conversion wait and any host
    overhead per transaction (ioctl, driver; about 20 to 100 us on Linux single-board computers)."""
    bits = sum(transaction_bits(kind, n) for kind, _, _, n in transactions)
    return bits / bus_hz + conversion_wait_s + per_transaction_overhead_s * len(transactions)
