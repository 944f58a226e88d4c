"""The host side of the TakkTile CAN bridge protocol (:mod:`hal.takktile.can_protocol`) on any python-can interface.

``interface``/``channel`` go to ``can.Bus`` unchanged: ``slcan`` + a serial port (CANable, USBtin, ...), ``socketcan`` +
``can0``, ``pcan``, ``kvaser``, ``virtual`` + a channel name (in-process tests). The bitrate is passed only to interfaces
that take one (for socketcan it is set with ``ip link``).

At open the reader asks the bridge for its status and coefficients and to start streaming at ``rate_hz``; it fails with
:class:`~hal.errors.DeviceInitError` when no bridge answers within ``connect_timeout_s``. Then ``next_cycle`` assembles the
DATA frames of one sequence number into a :class:`~hal.takktile.transport.RawCycle` when that sequence's CYCLE_END arrives:

- a sequence gap (or, for long silences, the time gap) is reported as ``dropped_before``; a cycle whose CYCLE_END was lost
  is dropped and counted; a cycle with fewer cells than its CYCLE_END announces is delivered with the missing cells absent;
- a new ``boot_id`` means the bridge restarted: every coefficient is withdrawn (cells invalid, never zero) until the
  bridge sends them again, and the restart is counted and logged;
- ERROR frames are logged and counted by code; CAN error frames reported by the adapter are counted.

python-can's exceptions are translated here, once: at open into DeviceInitError, later into DeviceOperationError.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from hal.errors import BackendUnavailableError, DeviceInitError, DeviceOperationError
from hal.layout import TaxelLayout
from hal.takktile import can_protocol as proto
from hal.takktile import mpl115a2
from hal.takktile.config import CAN_INTERFACES_WITHOUT_BITRATE
from hal.takktile.i2c_transport import looks_floating
from hal.takktile.mpl115a2 import Coefficients
from hal.takktile.transport import RawCycle

log = logging.getLogger(__name__)


class CanTransport:
    """Reads a TakkTile CAN bridge over python-can."""

    def __init__(
        self,
        layout: TaxelLayout,
        *,
        interface: str,
        channel: str,
        bitrate: int | None = 1_000_000,
        base_id: int = proto.DEFAULT_BASE_ID,
        rate_hz: float = 100.0,
        connect_timeout_s: float = 2.0,
        coefficient_timeout_s: float = 1.0,
        slcan_settle_s: float = 0.1,
        bus: Any = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.layout = layout
        self.interface, self.channel, self.bitrate = interface, channel, bitrate
        self.base_id = base_id
        self.rate_hz = float(rate_hz)
        self.connect_timeout_s = connect_timeout_s
        self.coefficient_timeout_s = coefficient_timeout_s
        self.slcan_settle_s = slcan_settle_s
        self.clock = clock
        self._bus = bus
        self._owns_bus = bus is None
        self._can: Any = None
        self._index = {t.i2c_select_address: t.index for t in layout.taxels}
        n = layout.n_taxels
        self._coefficients: list[Coefficients | None] = [None] * n
        self._halves: dict[int, dict[int, bytes]] = {}
        self._updates: dict[int, Coefficients | None] = {}
        self._boot_id: int | None = None
        self._bridge_rate = float(rate_hz)
        self._bridge_alive = -1
        self._bridge_state: proto.BridgeState | None = None
        self._heard = False
        # the cycle being assembled
        self._seq: int | None = None
        self._padc = np.zeros(n, dtype=np.uint16)
        self._tadc = np.zeros(n, dtype=np.uint16)
        self._present = np.zeros(n, dtype=bool)
        self._frames_in_cycle = 0
        # the last delivered cycle
        self._last_seq: int | None = None
        self._last_t: float | None = None
        self._restarted = False
        self._last_coeff_request = -1e9
        self._last_start_request = -1e9
        self._warned: set[int] = set()
        self.recent_errors: deque[dict[str, Any]] = deque(maxlen=20)
        self._stats: dict[str, Any] = {
            "cycles": 0, "dropped_cycles": 0, "incomplete_cycles": 0, "lost_cycle_ends": 0, "bridge_restarts": 0,
            "bridge_errors": 0, "can_error_frames": 0, "unknown_cells": 0, "malformed_frames": 0, "garbled_lines": 0, "error_codes": {},
        }

    def __str__(self) -> str:
        return f"takktile-can:{self.interface}:{self.channel}@0x{self.base_id:03X}"

    # --- lifecycle --------------------------------------------------------------------------------------------------
    def _open_bus(self) -> None:
        try:
            import can
        except ImportError as exc:
            raise BackendUnavailableError(
                "the TakkTile CAN reader needs python-can", hint="pip install vtgrasp (python-can is a core dependency)"
            ) from exc
        self._can = can
        if self._bus is not None:
            return
        kwargs: dict[str, Any] = {
            "interface": self.interface, "channel": self.channel,
            "can_filters": [{"can_id": self.base_id, "can_mask": 0x7F0, "extended": False}],
        }
        if self.bitrate is not None and self.interface not in CAN_INTERFACES_WITHOUT_BITRATE:
            kwargs["bitrate"] = self.bitrate
        if self.interface == "slcan":
            kwargs["sleep_after_open"] = self.slcan_settle_s
        if self.interface == "virtual":
            kwargs["receive_own_messages"] = False
        try:
            self._bus = can.Bus(**kwargs)
        except can.CanInterfaceNotImplementedError as exc:
            raise BackendUnavailableError(f"python-can interface {self.interface!r} is not available: {exc}",
                                          device=str(self), hint="install the interface's driver or package") from exc
        except (can.CanError, OSError, ValueError) as exc:
            hint = "check the port path and permissions (dialout group)" if self.interface == "slcan" else None
            if self.interface == "socketcan":
                hint = f"bring the interface up: sudo ip link set {self.channel} up type can bitrate {self.bitrate}"
            raise DeviceInitError(f"cannot open CAN {self.interface}:{self.channel}: {exc}", device=str(self),
                                  hint=hint) from exc

    def open(self) -> list[Coefficients | None]:
        self._open_bus()
        try:
            self._command(proto.Command(proto.Opcode.SEND_STATUS))
            self._command(proto.Command(proto.Opcode.SEND_COEFFICIENTS))
            self._command(proto.Command(proto.Opcode.START, int(round(self.rate_hz))))
            t0 = self.clock()
            deadline = t0 + self.connect_timeout_s
            while not self._heard and self.clock() < deadline:
                self._poll(min(0.05, max(0.0, deadline - self.clock())))
            if not self._heard:
                raise DeviceInitError(
                    f"no TakkTile bridge answered within {self.connect_timeout_s} s", device=str(self),
                    hint="check the bridge's power, the CAN bitrate (can_bitrate), base id (can_base_id) and termination",
                )
            deadline = self.clock() + self.coefficient_timeout_s
            while self.clock() < deadline and not self._coefficients_complete():
                self._poll(min(0.05, max(0.0, deadline - self.clock())))
            if not self._coefficients_complete():
                log.warning("%s: coefficients of %d cells arrived, the bridge reports %d alive", self,
                            self._n_coefficients(), self._bridge_alive)
        except BaseException:
            self.close()
            raise
        self._updates.clear()
        return list(self._coefficients)

    def close(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None and self._owns_bus:
            errors: tuple[type[BaseException], ...] = (OSError, ValueError)
            if self._can is not None:
                errors = (*errors, self._can.CanError)
            try:
                bus.shutdown()
            except errors as exc:
                log.warning("%s: closing the CAN bus failed: %s", self, exc)

    def stop_streaming(self) -> None:
        if self._bus is not None:
            self._command(proto.Command(proto.Opcode.STOP))

    def stats(self) -> dict[str, Any]:
        return dict(
            self._stats, error_codes=dict(self._stats["error_codes"]), boot_id=self._boot_id,
            bridge_rate_hz=self._bridge_rate, bridge_alive=self._bridge_alive,
            bridge_state=None if self._bridge_state is None else self._bridge_state.name.lower(),
            cells_with_coefficients=self._n_coefficients(), recent_errors=list(self.recent_errors),
        )

    # --- internals --------------------------------------------------------------------------------------------------
    def _n_coefficients(self) -> int:
        return sum(c is not None for c in self._coefficients)

    def _coefficients_complete(self) -> bool:
        return self._bridge_alive >= 0 and self._n_coefficients() >= self._bridge_alive

    def _command(self, cmd: proto.Command) -> None:
        assert self._bus is not None
        arb, data = proto.encode(cmd, base_id=self.base_id)
        msg = self._can.Message(arbitration_id=arb, data=data, is_extended_id=False)
        try:
            self._bus.send(msg, timeout=0.1)
        except self._can.CanError as exc:
            raise DeviceOperationError(f"sending {cmd.opcode.name} failed: {exc}", device=str(self)) from exc

    def _request_coefficients(self) -> None:
        now = self.clock()
        if now - self._last_coeff_request > 0.5:
            self._last_coeff_request = now
            self._command(proto.Command(proto.Opcode.SEND_COEFFICIENTS))

    def _poll(self, timeout_s: float) -> RawCycle | None:
        """Receive and handle one frame (at most ``timeout_s``); a completed cycle if that frame completed one."""
        if self._bus is None:
            raise DeviceOperationError("the CAN bus is not open", device=str(self))
        try:
            msg = self._bus.recv(timeout=timeout_s)
        except self._can.CanError as exc:
            raise DeviceOperationError(f"CAN receive failed: {exc}", device=str(self)) from exc
        except (ValueError, IndexError) as exc:
            # a garbled slcan line (python-can 4.6 raises ValueError on bad hex, IndexError on a line cut short, e.g. the
            # tail of a frame left in the adapter's buffer by a previous session): one frame lost, like a malformed one;
            # the cycle it belonged to comes out incomplete and is counted there
            self._stats["garbled_lines"] += 1
            log.debug("%s: garbled adapter line skipped: %r", self, exc)
            return None
        except OSError as exc:  # the serial port itself failed (unplugged, closed)
            raise DeviceOperationError(f"CAN receive failed: {exc}", device=str(self)) from exc
        if msg is None:
            return None
        if msg.is_error_frame:
            self._stats["can_error_frames"] += 1
            return None
        if msg.is_extended_id or msg.is_remote_frame:
            return None
        try:
            m = proto.decode(msg.arbitration_id, bytes(msg.data), base_id=self.base_id)
        except proto.ProtocolError as exc:
            self._stats["malformed_frames"] += 1
            log.debug("%s: malformed frame 0x%03X: %s", self, msg.arbitration_id, exc)
            return None
        if m is None or isinstance(m, proto.Command):
            return None
        self._heard = True
        return self._handle(m)

    def _saw_boot_id(self, boot_id: int) -> None:
        if self._boot_id is None:
            self._boot_id = boot_id
            return
        if boot_id == self._boot_id:
            return
        log.warning("%s: the bridge restarted (boot id %d -> %d); waiting for its coefficients", self,
                    self._boot_id, boot_id)
        self._boot_id = boot_id
        self._stats["bridge_restarts"] += 1
        self._restarted = True
        self._halves.clear()
        for i, c in enumerate(self._coefficients):
            if c is not None:
                self._coefficients[i] = None
                self._updates[i] = None
        self._seq = None
        self._present[:] = False
        self._frames_in_cycle = 0
        self._command(proto.Command(proto.Opcode.START, int(round(self.rate_hz))))

    def _handle(self, m: proto.Message) -> RawCycle | None:
        if isinstance(m, proto.Status):
            self._saw_boot_id(m.boot_id)
            self._bridge_state = m.state
            if m.state != proto.BridgeState.SENDING_COEFFICIENTS:
                self._bridge_alive = m.n_alive
            if m.rate_hz > 0:
                self._bridge_rate = float(m.rate_hz)
            if m.state == proto.BridgeState.STOPPED and self.clock() - self._last_start_request > 0.5:
                self._last_start_request = self.clock()
                self._command(proto.Command(proto.Opcode.START, int(round(self.rate_hz))))
            return None
        if isinstance(m, proto.CoefficientFrame):
            self._saw_boot_id(m.boot_id)
            self._halves.setdefault(m.address, {})[m.half] = m.raw
            halves = self._halves[m.address]
            if 0 in halves and 1 in halves:
                raw = halves[0] + halves[1]
                del self._halves[m.address]
                i = self._index.get(m.address)
                if i is None:
                    self._unknown(m.address)
                    return None
                c = None if looks_floating(raw) else mpl115a2.decode_coefficients(raw)
                if c != self._coefficients[i]:
                    self._coefficients[i] = c
                    self._updates[i] = c
            return None
        if isinstance(m, proto.ErrorReport):
            self._stats["bridge_errors"] += 1
            codes = self._stats["error_codes"]
            codes[m.meaning] = codes.get(m.meaning, 0) + 1
            i = self._index.get(m.address)
            where = self.layout.taxels[i].name if i is not None else f"address 0x{m.address:02X}"
            self.recent_errors.append({"code": m.code, "meaning": m.meaning, "where": where, "detail": m.detail})
            level = logging.INFO if m.code == proto.ErrorCode.CELL_RECOVERED else logging.WARNING
            log.log(level, "%s: bridge reports %s at %s (detail %d)", self, m.meaning, where, m.detail)
            return None
        if isinstance(m, proto.DataFrame):
            if self._seq is not None and m.seq != self._seq:
                if self._frames_in_cycle:
                    self._stats["lost_cycle_ends"] += 1
                self._present[:] = False
                self._frames_in_cycle = 0
            self._seq = m.seq
            self._frames_in_cycle += 1
            for address, padc, tadc in m.cells:
                i = self._index.get(address)
                if i is None:
                    self._unknown(address)
                    continue
                self._padc[i], self._tadc[i], self._present[i] = padc, tadc, True
                if self._coefficients[i] is None:
                    self._request_coefficients()
            return None
        if isinstance(m, proto.CycleEnd):
            self._saw_boot_id(m.boot_id)
            return self._finish(m)
        return None

    def _unknown(self, address: int) -> None:
        self._stats["unknown_cells"] += 1
        if address not in self._warned:
            self._warned.add(address)
            log.warning("%s: the bridge sends cell address 0x%02X, which the layout does not have", self, address)

    def _finish(self, end: proto.CycleEnd) -> RawCycle | None:
        now = self.clock()
        if self._seq is not None and self._seq != end.seq:
            # the DATA frames we hold belong to another cycle (this one's were all lost): drop them
            self._present[:] = False
            self._frames_in_cycle = 0
        got = int(self._present.sum())
        if got < end.n_cells or self._frames_in_cycle < end.n_frames:
            self._stats["incomplete_cycles"] += 1
        dropped = 0
        if self._last_seq is not None and self._last_t is not None:
            by_time = max(0, int(round((now - self._last_t) * self._bridge_rate)) - 1)
            if self._restarted:
                dropped = by_time
            else:
                by_seq = proto.seq_gap(self._last_seq, end.seq)
                dropped = by_time if by_time >= 200 else by_seq  # an 8-bit sequence aliases after 256 lost cycles
        self._restarted = False
        self._stats["dropped_cycles"] += dropped
        self._stats["cycles"] += 1
        self._last_seq, self._last_t = end.seq, now
        cycle = RawCycle(padc=self._padc.copy(), tadc=self._tadc.copy(), present=self._present.copy(), timestamp_s=now,
                         dropped_before=dropped, link_seq=end.seq, coefficient_updates=self._updates)
        self._updates = {}
        self._present[:] = False
        self._frames_in_cycle = 0
        self._seq = None
        return cycle

    def next_cycle(self, timeout_s: float) -> RawCycle | None:
        deadline = self.clock() + timeout_s
        while True:
            left = deadline - self.clock()
            if left <= 0:
                return None
            cycle = self._poll(min(left, 0.05))
            if cycle is not None:
                return cycle
