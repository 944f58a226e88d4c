"""A fake Linux I2C bus with TakkStrips on it, at the SMBus transaction level, so the real I2C transport runs unchanged.

:class:`FakeTakkStripBus` has the methods (names, arguments, return types) of ``smbus2.SMBus`` that
:mod:`hal.takktile.i2c_transport` calls, and fails the way the kernel's i2c-dev does: a NACK is ``OSError(EREMOTEIO)``,
a bus fault ``OSError(EIO)``. Behind it:

- one ATtiny per strip of the layout, which answers at its select addresses ``(strip << 3) + cell``: an SMBus quick write
  enables that cell, a read disables it; every ATtiny also answers the all-call ``0x06`` (enable / disable every cell);
- one MPL115A2 per cell at ``0x60``, visible only while enabled: ``write_byte_data(0x60, 0x12, x)`` starts a conversion on
  every enabled cell (the emulator samples the :class:`~hal.takktile.emulator_cells.CellBank` then), registers 0x00..0x03
  return the result once the conversion time has passed (the previous result before that, as the chip does), registers
  0x04..0x0B the coefficients. With several cells enabled a read returns the wired-AND of their bytes (bus contention).

Every transaction is appended to :attr:`FakeTakkStripBus.transactions` as ``(kind, address, register, n_data_bytes)``,
from which :func:`hal.takktile.i2c_transport.cycle_time_s` computes the wire time of a read cycle.

Fault injection: :meth:`FakeTakkStripBus.nack_reads` (drop the next reads of a cell), :meth:`fail_next` (bus errors),
:meth:`remove_strip` / :meth:`restore_strip` (unplugged strip), and the bank's ``press``, ``set_noise``, ``set_drift``, ``kill``.
"""

from __future__ import annotations

import errno
import os
import threading
import time
from collections.abc import Callable

from hal.layout import TaxelLayout
from hal.takktile import mpl115a2
from hal.takktile.emulator_cells import CellBank

ALL_CALL_ADDRESS = 0x06


def _nack(addr: int) -> OSError:
    return OSError(errno.EREMOTEIO, f"{os.strerror(errno.EREMOTEIO)} (NACK at 0x{addr:02X})")


class FakeTakkStripBus:
    """``smbus2.SMBus`` stand-in: TakkStrips (ATtiny select + MPL115A2 cells) of ``layout`` on one I2C bus."""

    def __init__(
        self,
        layout: TaxelLayout,
        *,
        bank: CellBank | None = None,
        seed: int = 0,
        conversion_time_s: float = mpl115a2.CONVERSION_TIME_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.layout = layout
        self.bank = bank if bank is not None else CellBank(layout, seed=seed)
        self.conversion_time_s = conversion_time_s
        self.clock = clock
        self._lock = threading.Lock()
        self._cells = {(t.bus_index, t.cell): t.index for t in layout.taxels}
        self._strips = {s.bus_index for s in layout.strips}
        self._removed: set[int] = set()
        self._enabled: set[int] = set()  # taxel indices whose ATtiny switch is on
        self._result: dict[int, tuple[int, int]] = {}  # last converted Padc/Tadc per taxel
        self._prev_result: dict[int, tuple[int, int]] = {}  # the one before (what an early read returns)
        self._conversion_started: dict[int, float] = {}
        self._nack_reads: dict[int, int] = {}
        self._fail_next = 0
        self._fail_errno = errno.EIO
        self.transactions: list[tuple[str, int, int, int]] = []
        self.early_reads = 0  # data reads before the conversion had finished
        self.contention_reads = 0  # reads while more than one cell was enabled
        self.closed = False

    # --- fault injection --------------------------------------------------------------------------------------------
    def nack_reads(self, cell: int | str, n: int = 1) -> None:
        """The next ``n`` register reads of this cell NACK (a dropped sample)."""
        with self._lock:
            i = self.bank.index(cell)
            self._nack_reads[i] = self._nack_reads.get(i, 0) + n

    def fail_next(self, n: int = 1, *, errno_code: int = errno.EIO) -> None:
        """The next ``n`` transactions of any kind fail with ``OSError(errno_code)`` (bus fault, arbitration lost)."""
        with self._lock:
            self._fail_next += n
            self._fail_errno = errno_code

    def remove_strip(self, bus_index: int) -> None:
        with self._lock:
            self._removed.add(bus_index)
            self._enabled = {i for i in self._enabled if self.layout.taxels[i].bus_index != bus_index}

    def restore_strip(self, bus_index: int) -> None:
        with self._lock:
            self._removed.discard(bus_index)

    def clear_log(self) -> None:
        with self._lock:
            self.transactions.clear()

    # --- helpers ----------------------------------------------------------------------------------------------------
    def _begin(self, kind: str, addr: int, register: int, n: int) -> None:
        if self.closed:
            raise OSError(errno.EBADF, "bus is closed")
        self.transactions.append((kind, addr, register, n))
        if self._fail_next > 0:
            self._fail_next -= 1
            raise OSError(self._fail_errno, os.strerror(self._fail_errno))

    def _live_strips(self) -> set[int]:
        return self._strips - self._removed

    def _select(self, addr: int) -> int | None:
        """The taxel index a select address names, or None when no ATtiny answers it."""
        strip, cell = addr >> 3, addr & 0x07
        if strip not in self._live_strips():
            return None
        return self._cells.get((strip, cell))

    def _answering_cells(self) -> list[int]:
        return [i for i in sorted(self._enabled) if self.bank.dead_mode(i) != "nack"]

    # --- the smbus2.SMBus methods the transport uses -----------------------------------------------------------------
    def write_quick(self, i2c_addr: int, force: bool | None = None) -> None:
        with self._lock:
            self._begin("write_quick", i2c_addr, -1, 0)
            if i2c_addr == ALL_CALL_ADDRESS:
                if not self._live_strips():
                    raise _nack(i2c_addr)
                self._enabled = {t.index for t in self.layout.taxels if t.bus_index in self._live_strips()}
                return
            i = self._select(i2c_addr)
            if i is None:
                raise _nack(i2c_addr)
            self._enabled.add(i)

    def read_byte(self, i2c_addr: int, force: bool | None = None) -> int:
        with self._lock:
            self._begin("read_byte", i2c_addr, -1, 1)
            if i2c_addr == ALL_CALL_ADDRESS:
                if not self._live_strips():
                    raise _nack(i2c_addr)
                self._enabled.clear()
                return 0x00
            i = self._select(i2c_addr)
            if i is None:
                raise _nack(i2c_addr)
            self._enabled.discard(i)
            return 0x00

    def write_byte_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None:
        with self._lock:
            self._begin("write_byte_data", i2c_addr, register, 1)
            cells = self._answering_cells() if i2c_addr == mpl115a2.I2C_ADDRESS else []
            if not cells:
                raise _nack(i2c_addr)
            if register == mpl115a2.REG_CONVERT:
                now = self.clock()
                padc, tadc, _ = self.bank.sample(now)
                for i in cells:
                    prev = self._result.get(i)
                    self._result[i] = (int(padc[i]), int(tadc[i]))
                    self._conversion_started[i] = now
                    if prev is not None:
                        self._prev_result[i] = prev

    def _register_bytes(self, i: int, register: int, length: int) -> bytes:
        regs = bytearray(0x0C)
        started = self._conversion_started.get(i)
        result = self._result.get(i)
        if result is not None and started is not None and self.clock() - started < self.conversion_time_s:
            self.early_reads += 1
            result = self._prev_result.get(i, (0, 0))
        if result is not None:
            regs[0:4] = mpl115a2.encode_data(*result)
        mode = self.bank.dead_mode(i)
        if mode == "zeros":
            regs[:] = bytes(0x0C)
        elif mode == "ones":
            regs[:] = b"\xff" * 0x0C
        else:
            regs[4:12] = mpl115a2.encode_coefficients(self.bank.coefficients[i])
        out = bytearray()
        for k in range(length):
            r = register + k
            out.append(regs[r] if r < len(regs) else 0x00)
        return bytes(out)

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int, force: bool | None = None) -> list[int]:
        with self._lock:
            self._begin("read_i2c_block_data", i2c_addr, register, length)
            cells = self._answering_cells() if i2c_addr == mpl115a2.I2C_ADDRESS else []
            for i in list(cells):
                if self._nack_reads.get(i, 0) > 0:
                    self._nack_reads[i] -= 1
                    cells.remove(i)
            if not cells:
                raise _nack(i2c_addr)
            if len(cells) > 1:
                self.contention_reads += 1
            data = bytearray(b"\xff" * length)
            for i in cells:  # open-drain bus: the wired-AND of everyone driving it
                data = bytearray(a & b for a, b in zip(data, self._register_bytes(i, register, length), strict=True))
            return list(data)

    def close(self) -> None:
        self.closed = True

    def __enter__(self) -> FakeTakkStripBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
