"""Pure codec of the vtgrasp TakkTile CAN bridge protocol (version 1). No I/O; python-can is not imported here.

No public CAN protocol exists for TakkTile, so this project defines one for a small bridge (a microcontroller that runs the
TakkStrip I2C cycle and forwards it on CAN). The full description, with examples, is ``docs/takktile-can.md``; in short:

Classic CAN 2.0A, 11-bit ids, a block of 16 ids from ``base_id`` (default 0x540, configurable, a multiple of 16):

=========  =========  ==============  ===================================================================
id         direction  name            payload
=========  =========  ==============  ===================================================================
base+0x0   bridge     STATUS          version, boot id, state, alive cells, rate (u16 LE), last seq, errors
base+0x1   host       COMMAND         opcode (START rate / STOP / SEND_COEFFICIENTS / SEND_STATUS), rate u16 LE
base+0x2   bridge     ERROR           code, cell address (0x7F: the bridge), seq, boot id, detail u32 LE
base+0x3   bridge     COEFFICIENTS    address | half << 7, 4 raw coefficient bytes, boot id   (2 frames per cell)
base+0x4   bridge     CYCLE_END       seq, data frames sent, cells sent, boot id, bridge time us u32 LE
base+0x8   bridge     DATA            seq, address 0, address 1 (0xFF: none), 2 x (Padc 10 bit, Tadc 10 bit)
=========  =========  ==============  ===================================================================

A cell *address* is the cell's 7-bit I2C select address ``(strip << 3) | cell``. ``seq`` (8 bit) numbers sampling cycles;
a gap between CYCLE_ENDs is a lost cycle. ``boot_id`` (8 bit) changes every time the bridge starts: a change means the
bridge restarted and its coefficients must be learnt again. Coefficients are sent at start-up and on SEND_COEFFICIENTS.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

# ERROR and CYCLE_END share one payload layout: four bytes, then a little-endian u32
_FOUR_BYTES_U32 = struct.Struct("<4BI")

PROTOCOL_VERSION = 1
DEFAULT_BASE_ID = 0x540

OFFSET_STATUS = 0x0
OFFSET_COMMAND = 0x1
OFFSET_ERROR = 0x2
OFFSET_COEFFICIENTS = 0x3
OFFSET_CYCLE_END = 0x4
OFFSET_DATA = 0x8

NO_CELL = 0xFF  # second slot of a DATA frame that carries one cell
BRIDGE_ADDRESS = 0x7F  # ERROR frames about the bridge itself
CELLS_PER_DATA_FRAME = 2
STATUS_PERIOD_S = 1.0  # the bridge sends STATUS at least this often


class ProtocolError(ValueError):
    """A frame that is not a valid message of this protocol (wrong length, unknown opcode)."""


class BridgeState(IntEnum):
    BOOTING = 0
    SENDING_COEFFICIENTS = 1
    STREAMING = 2
    STOPPED = 3
    FAULT = 4


class Opcode(IntEnum):
    START = 0x01  # start streaming at rate_hz (0: keep the current rate)
    STOP = 0x02
    SEND_COEFFICIENTS = 0x03  # send the COEFFICIENTS frames of every alive cell again
    SEND_STATUS = 0x04


class ErrorCode(IntEnum):
    CELL_NACK = 0x01  # a cell stopped answering on I2C (detail: consecutive failures)
    CELL_RECOVERED = 0x02  # it answers again
    STRIP_MISSING = 0x03  # no ATtiny at a strip's select addresses
    I2C_BUS_ERROR = 0x04  # the I2C bus is stuck or lost arbitration (detail: errno)
    CYCLE_OVERRUN = 0x05  # a cycle took longer than the period (detail: cycle time in us)
    TX_OVERFLOW = 0x06  # the bridge dropped CAN frames it could not send (detail: frames dropped)
    BAD_COMMAND = 0x07  # a COMMAND frame the bridge did not understand (detail: opcode)


def ids(base_id: int = DEFAULT_BASE_ID) -> dict[str, int]:
    return {
        "status": base_id + OFFSET_STATUS, "command": base_id + OFFSET_COMMAND, "error": base_id + OFFSET_ERROR,
        "coefficients": base_id + OFFSET_COEFFICIENTS, "cycle_end": base_id + OFFSET_CYCLE_END,
        "data": base_id + OFFSET_DATA,
    }


def cell_address(strip: int, cell: int) -> int:
    if not (0 <= strip <= 15 and 0 <= cell <= 7):
        raise ProtocolError(f"no cell address for strip {strip}, cell {cell}")
    return (strip << 3) | cell


def _need(data: bytes, n: int, what: str) -> None:
    if len(data) < n:
        raise ProtocolError(f"{what} needs {n} bytes, got {len(data)}")


@dataclass(frozen=True)
class Status:
    boot_id: int
    state: BridgeState
    n_alive: int
    rate_hz: int
    last_seq: int
    errors: int = 0  # saturating count of ERROR frames sent since boot
    version: int = PROTOCOL_VERSION

    def encode(self) -> bytes:
        return bytes([self.version, self.boot_id & 0xFF, int(self.state), self.n_alive & 0xFF]) + int(
            self.rate_hz
        ).to_bytes(2, "little") + bytes([self.last_seq & 0xFF, min(self.errors, 255)])

    @classmethod
    def decode(cls, data: bytes) -> Status:
        _need(data, 8, "STATUS")
        try:
            state = BridgeState(data[2])
        except ValueError as exc:
            raise ProtocolError(f"unknown bridge state {data[2]}") from exc
        return cls(
            version=data[0], boot_id=data[1], state=state, n_alive=data[3],
            rate_hz=int.from_bytes(data[4:6], "little"), last_seq=data[6], errors=data[7],
        )


@dataclass(frozen=True)
class Command:
    opcode: Opcode
    rate_hz: int = 0

    def encode(self) -> bytes:
        return bytes([int(self.opcode)]) + int(self.rate_hz).to_bytes(2, "little")

    @classmethod
    def decode(cls, data: bytes) -> Command:
        _need(data, 1, "COMMAND")
        try:
            op = Opcode(data[0])
        except ValueError as exc:
            raise ProtocolError(f"unknown opcode 0x{data[0]:02X}") from exc
        rate = int.from_bytes(data[1:3], "little") if len(data) >= 3 else 0
        return cls(opcode=op, rate_hz=rate)


@dataclass(frozen=True)
class ErrorReport:
    code: int  # an ErrorCode value (unknown codes are kept, not rejected: newer bridges may add some)
    address: int
    seq: int
    boot_id: int
    detail: int = 0

    def encode(self) -> bytes:
        return _FOUR_BYTES_U32.pack(self.code & 0xFF, self.address & 0xFF, self.seq & 0xFF, self.boot_id & 0xFF,
                                    int(self.detail) & 0xFFFFFFFF)

    @classmethod
    def decode(cls, data: bytes) -> ErrorReport:
        _need(data, 8, "ERROR")
        code, address, seq, boot_id, detail = _FOUR_BYTES_U32.unpack_from(data)
        return cls(code=code, address=address, seq=seq, boot_id=boot_id, detail=detail)

    @property
    def meaning(self) -> str:
        try:
            return ErrorCode(self.code).name.lower()
        except ValueError:
            return f"unknown error 0x{self.code:02X}"


@dataclass(frozen=True)
class CoefficientFrame:
    address: int
    half: int  # 0: bytes 0..3 of registers 0x04..0x0B (a0, b1); 1: bytes 4..7 (b2, c12)
    raw: bytes  # 4 bytes exactly as read from the cell
    boot_id: int

    def encode(self) -> bytes:
        if len(self.raw) != 4 or self.half not in (0, 1):
            raise ProtocolError("a COEFFICIENTS frame carries half 0 or 1 and 4 bytes")
        return bytes([(self.address & 0x7F) | (self.half << 7)]) + bytes(self.raw) + bytes([self.boot_id & 0xFF])

    @classmethod
    def decode(cls, data: bytes) -> CoefficientFrame:
        _need(data, 6, "COEFFICIENTS")
        return cls(address=data[0] & 0x7F, half=data[0] >> 7, raw=bytes(data[1:5]), boot_id=data[5])


def coefficient_frames(address: int, raw8: bytes, boot_id: int) -> list[CoefficientFrame]:
    if len(raw8) != 8:
        raise ProtocolError("coefficients are 8 bytes")
    return [CoefficientFrame(address, 0, raw8[:4], boot_id), CoefficientFrame(address, 1, raw8[4:], boot_id)]


@dataclass(frozen=True)
class DataFrame:
    seq: int
    cells: tuple[tuple[int, int, int], ...]  # (address, padc, tadc), one or two

    def encode(self) -> bytes:
        if not 1 <= len(self.cells) <= CELLS_PER_DATA_FRAME:
            raise ProtocolError("a DATA frame carries one or two cells")
        (a0, p0, t0) = self.cells[0]
        (a1, p1, t1) = self.cells[1] if len(self.cells) == 2 else (NO_CELL, 0, 0)
        for v in (p0, t0, p1, t1):
            if not 0 <= v <= 1023:
                raise ProtocolError(f"{v} is not a 10-bit count")
        packed = (p0 << 30) | (t0 << 20) | (p1 << 10) | t1
        return bytes([self.seq & 0xFF, a0 & 0xFF, a1 & 0xFF]) + packed.to_bytes(5, "big")

    @classmethod
    def decode(cls, data: bytes) -> DataFrame:
        _need(data, 8, "DATA")
        packed = int.from_bytes(data[3:8], "big")
        p0, t0 = (packed >> 30) & 0x3FF, (packed >> 20) & 0x3FF
        p1, t1 = (packed >> 10) & 0x3FF, packed & 0x3FF
        cells = [(data[1], p0, t0)]
        if data[2] != NO_CELL:
            cells.append((data[2], p1, t1))
        return cls(seq=data[0], cells=tuple(cells))


def data_frames(seq: int, cells: list[tuple[int, int, int]]) -> list[DataFrame]:
    """Pack a cycle's cells two per frame, in the order given."""
    return [DataFrame(seq, tuple(cells[i: i + CELLS_PER_DATA_FRAME])) for i in range(0, len(cells), CELLS_PER_DATA_FRAME)]


@dataclass(frozen=True)
class CycleEnd:
    seq: int
    n_frames: int  # DATA frames the bridge sent for this cycle
    n_cells: int
    boot_id: int
    bridge_time_us: int  # the bridge's clock at the sample (wraps at 2**32)

    def encode(self) -> bytes:
        return _FOUR_BYTES_U32.pack(self.seq & 0xFF, self.n_frames & 0xFF, self.n_cells & 0xFF, self.boot_id & 0xFF,
                                    int(self.bridge_time_us) & 0xFFFFFFFF)

    @classmethod
    def decode(cls, data: bytes) -> CycleEnd:
        _need(data, 8, "CYCLE_END")
        seq, n_frames, n_cells, boot_id, bridge_time_us = _FOUR_BYTES_U32.unpack_from(data)
        return cls(seq=seq, n_frames=n_frames, n_cells=n_cells, boot_id=boot_id, bridge_time_us=bridge_time_us)


Message = Status | Command | ErrorReport | CoefficientFrame | DataFrame | CycleEnd


def decode(arbitration_id: int, data: bytes, *, base_id: int = DEFAULT_BASE_ID) -> Message | None:
    """Decode a frame of this protocol; None for ids outside the bridge's block (or unused ids in it)."""
    offset = arbitration_id - base_id
    if not 0 <= offset < 16:
        return None
    data = bytes(data)
    if offset == OFFSET_DATA:
        return DataFrame.decode(data)
    if offset == OFFSET_CYCLE_END:
        return CycleEnd.decode(data)
    if offset == OFFSET_COEFFICIENTS:
        return CoefficientFrame.decode(data)
    if offset == OFFSET_STATUS:
        return Status.decode(data)
    if offset == OFFSET_ERROR:
        return ErrorReport.decode(data)
    if offset == OFFSET_COMMAND:
        return Command.decode(data)
    return None


def encode(message: Message, *, base_id: int = DEFAULT_BASE_ID) -> tuple[int, bytes]:
    """(arbitration id, payload) of a message."""
    offset = {
        Status: OFFSET_STATUS, Command: OFFSET_COMMAND, ErrorReport: OFFSET_ERROR, CoefficientFrame: OFFSET_COEFFICIENTS,
        DataFrame: OFFSET_DATA, CycleEnd: OFFSET_CYCLE_END,
    }[type(message)]
    return base_id + offset, message.encode()


def seq_gap(previous: int, current: int) -> int:
    """Cycles lost between two 8-bit sequence numbers (0 when consecutive)."""
    return (current - previous - 1) % 256


def frame_bits(n_data_bytes: int) -> int:
    """Worst-case bits of a classic 11-bit CAN data frame on the wire (with bit stuffing and the 3-bit interframe space)."""
    return 47 + 8 * n_data_bytes + (34 + 8 * n_data_bytes - 1) // 4
