"""Modbus RTU framing, pure (bytes in, bytes out): CRC16, the request and reply frames the Robotiq grippers use, and the
wire-time arithmetic for the link budget. The driver's wire traffic is built by pymodbus; this module is what the emulator
speaks and what the golden-byte tests check both against (the frames of the Robotiq manuals).

Frame layout: ``slave | function | data | crc_lo crc_hi`` (CRC16/Modbus: reflected polynomial 0xA001, initial 0xFFFF,
transmitted low byte first).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Final

from hal.robotiq.registers import (
    BITS_PER_CHAR,
    FC_READ_HOLDING,
    FC_READ_INPUT,
    FC_READ_WRITE_MULTIPLE,
    FC_WRITE_MULTIPLE,
    FC_WRITE_SINGLE,
)

# Modbus exception codes (Modbus application protocol v1.1b3, section 7).
ILLEGAL_FUNCTION: Final = 0x01
ILLEGAL_DATA_ADDRESS: Final = 0x02
ILLEGAL_DATA_VALUE: Final = 0x03
DEVICE_FAILURE: Final = 0x04
ACKNOWLEDGE: Final = 0x05
DEVICE_BUSY: Final = 0x06

EXCEPTION_NAMES: Final[dict[int, str]] = {
    ILLEGAL_FUNCTION: "illegal function",
    ILLEGAL_DATA_ADDRESS: "illegal data address",
    ILLEGAL_DATA_VALUE: "illegal data value",
    DEVICE_FAILURE: "server device failure",
    ACKNOWLEDGE: "acknowledge (busy with a long command)",
    DEVICE_BUSY: "server device busy",
}

BROADCAST: Final = 0
MAX_READ_REGISTERS: Final = 125
MAX_WRITE_REGISTERS: Final = 123


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_CRC_TABLE: Final = _make_table()


def crc16(data: bytes) -> int:
    """CRC16/Modbus of ``data`` as an integer (append it low byte first)."""
    crc = 0xFFFF
    for b in data:
        crc = (crc >> 8) ^ _CRC_TABLE[(crc ^ b) & 0xFF]
    return crc


def with_crc(body: bytes) -> bytes:
    """``body`` (slave, function, data) with its CRC appended, low byte first."""
    return body + struct.pack("<H", crc16(body))


def check_crc(frame: bytes) -> bool:
    """True when the last two bytes of ``frame`` are the CRC of the rest."""
    return len(frame) >= 4 and struct.unpack("<H", frame[-2:])[0] == crc16(frame[:-2])


def _check_words(words: list[int] | tuple[int, ...], limit: int) -> None:
    if not 1 <= len(words) <= limit:
        raise ValueError(f"need 1..{limit} registers, got {len(words)}")
    for w in words:
        if not 0 <= int(w) <= 0xFFFF:
            raise ValueError(f"register value out of range: {w!r}")


# --- requests (what a master sends) -------------------------------------------------------------------------------------

def read_request(slave: int, address: int, count: int, *, function: int = FC_READ_HOLDING) -> bytes:
    """FC03 / FC04 read of ``count`` registers from ``address``."""
    if function not in (FC_READ_HOLDING, FC_READ_INPUT):
        raise ValueError(f"not a read function code: {function}")
    if not 1 <= count <= MAX_READ_REGISTERS:
        raise ValueError(f"need 1..{MAX_READ_REGISTERS} registers, got {count}")
    return with_crc(struct.pack(">BBHH", slave, function, address, count))


def write_single_request(slave: int, address: int, value: int) -> bytes:
    """FC06 write of one register."""
    _check_words([value], 1)
    return with_crc(struct.pack(">BBHH", slave, FC_WRITE_SINGLE, address, value))


def write_multiple_request(slave: int, address: int, words: list[int] | tuple[int, ...]) -> bytes:
    """FC16 write of ``words`` from ``address``."""
    _check_words(words, MAX_WRITE_REGISTERS)
    n = len(words)
    return with_crc(struct.pack(f">BBHHB{n}H", slave, FC_WRITE_MULTIPLE, address, n, 2 * n, *words))


def read_write_request(
    slave: int, read_address: int, read_count: int, write_address: int, words: list[int] | tuple[int, ...]
) -> bytes:
    """FC23: write ``words`` at ``write_address``, then read ``read_count`` registers at ``read_address``."""
    _check_words(words, 121)
    if not 1 <= read_count <= MAX_READ_REGISTERS:
        raise ValueError(f"need 1..{MAX_READ_REGISTERS} registers to read, got {read_count}")
    n = len(words)
    return with_crc(struct.pack(f">BBHHHHB{n}H", slave, FC_READ_WRITE_MULTIPLE, read_address, read_count,
                                write_address, n, 2 * n, *words))


# --- replies (what the gripper sends) -----------------------------------------------------------------------------------

def read_response(slave: int, words: list[int] | tuple[int, ...], *, function: int = FC_READ_HOLDING) -> bytes:
    """Reply to FC03 / FC04 / FC23: byte count, then the registers."""
    _check_words(words, MAX_READ_REGISTERS)
    n = len(words)
    return with_crc(struct.pack(f">BBB{n}H", slave, function, 2 * n, *words))


def write_single_response(slave: int, address: int, value: int) -> bytes:
    """Reply to FC06: an echo of the request."""
    return write_single_request(slave, address, value)


def write_multiple_response(slave: int, address: int, count: int) -> bytes:
    """Reply to FC16: address and register count."""
    return with_crc(struct.pack(">BBHH", slave, FC_WRITE_MULTIPLE, address, count))


def exception_response(slave: int, function: int, code: int) -> bytes:
    """Exception reply: the function code with its high bit set, then the exception code."""
    return with_crc(struct.pack(">BBB", slave, function | 0x80, code))


# --- parsing ------------------------------------------------------------------------------------------------------------

UNKNOWN_LENGTH: Final = -1


def request_length(buf: bytes) -> int | None:
    """Total length of the request frame at the start of ``buf``: None if more bytes are needed to tell, UNKNOWN_LENGTH
    for a function code this map does not know (the receiver then waits for the inter-frame silence)."""
    if len(buf) < 2:
        return None
    fc = buf[1]
    if fc in (FC_READ_HOLDING, FC_READ_INPUT, FC_WRITE_SINGLE):
        return 8
    if fc == FC_WRITE_MULTIPLE:
        return None if len(buf) < 7 else 9 + buf[6]
    if fc == FC_READ_WRITE_MULTIPLE:
        return None if len(buf) < 11 else 13 + buf[10]
    return UNKNOWN_LENGTH


def response_length(buf: bytes) -> int | None:
    """Total length of the reply frame at the start of ``buf`` (None: more bytes needed; UNKNOWN_LENGTH: unknown code)."""
    if len(buf) < 2:
        return None
    fc = buf[1]
    if fc & 0x80:
        return 5
    if fc in (FC_READ_HOLDING, FC_READ_INPUT, FC_READ_WRITE_MULTIPLE):
        return None if len(buf) < 3 else 5 + buf[2]
    if fc in (FC_WRITE_SINGLE, FC_WRITE_MULTIPLE):
        return 8
    return UNKNOWN_LENGTH


class FrameError(ValueError):
    """A frame that cannot be parsed (bad CRC, wrong length, inconsistent byte count)."""


@dataclass(frozen=True)
class Request:
    """A parsed request. ``address``/``count`` is the read (FC03/04/23) or write (FC06/16) range; FC23 also has a write."""

    slave: int
    function: int
    address: int = 0
    count: int = 0
    words: tuple[int, ...] = field(default=())  # values written (FC06, FC16, FC23)
    write_address: int = 0  # FC06 / FC16 / FC23 write start


def parse_request(frame: bytes) -> Request:
    """Parse one complete request frame (CRC checked). Unknown function codes parse with only slave and function."""
    if not check_crc(frame):
        raise FrameError(f"bad CRC in request {frame.hex(' ')}")
    slave, fc = frame[0], frame[1]
    body = frame[2:-2]
    try:
        if fc in (FC_READ_HOLDING, FC_READ_INPUT):
            address, count = struct.unpack(">HH", body)
            return Request(slave, fc, address, count)
        if fc == FC_WRITE_SINGLE:
            address, value = struct.unpack(">HH", body)
            return Request(slave, fc, address, 1, (value,), address)
        if fc == FC_WRITE_MULTIPLE:
            address, count, nbytes = struct.unpack(">HHB", body[:5])
            if nbytes != 2 * count or len(body) != 5 + nbytes:
                raise FrameError(f"FC16 byte count {nbytes} does not match {count} registers")
            words = struct.unpack(f">{count}H", body[5:])
            return Request(slave, fc, address, count, tuple(words), address)
        if fc == FC_READ_WRITE_MULTIPLE:
            raddr, rcount, waddr, wcount, nbytes = struct.unpack(">HHHHB", body[:9])
            if nbytes != 2 * wcount or len(body) != 9 + nbytes:
                raise FrameError(f"FC23 byte count {nbytes} does not match {wcount} registers")
            words = struct.unpack(f">{wcount}H", body[9:])
            return Request(slave, fc, raddr, rcount, tuple(words), waddr)
    except struct.error as exc:
        raise FrameError(f"malformed function {fc} request {frame.hex(' ')}: {exc}") from exc
    return Request(slave, fc)


@dataclass(frozen=True)
class Response:
    """A parsed reply: registers read, or the echo of a write, or an exception code."""

    slave: int
    function: int
    words: tuple[int, ...] = ()
    address: int = 0
    count: int = 0
    exception_code: int | None = None


def parse_response(frame: bytes) -> Response:
    """Parse one complete reply frame (CRC checked)."""
    if not check_crc(frame):
        raise FrameError(f"bad CRC in reply {frame.hex(' ')}")
    slave, fc = frame[0], frame[1]
    body = frame[2:-2]
    try:
        if fc & 0x80:
            return Response(slave, fc & 0x7F, exception_code=body[0])
        if fc in (FC_READ_HOLDING, FC_READ_INPUT, FC_READ_WRITE_MULTIPLE):
            nbytes = body[0]
            if len(body) != 1 + nbytes or nbytes % 2:
                raise FrameError(f"reply byte count {nbytes} does not match its length {len(body) - 1}")
            return Response(slave, fc, struct.unpack(f">{nbytes // 2}H", body[1:]))
        if fc in (FC_WRITE_SINGLE, FC_WRITE_MULTIPLE):
            address, count = struct.unpack(">HH", body)
            return Response(slave, fc, address=address, count=count)
    except (struct.error, IndexError) as exc:
        raise FrameError(f"malformed function {fc} reply {frame.hex(' ')}: {exc}") from exc
    raise FrameError(f"unknown function code {fc} in reply {frame.hex(' ')}")


# --- link budget --------------------------------------------------------------------------------------------------------

def char_time_s(baudrate: int) -> float:
    """Time of one character on the wire (8N1: 10 bits)."""
    return BITS_PER_CHAR / float(baudrate)


def frame_time_s(n_bytes: int, baudrate: int) -> float:
    """Time ``n_bytes`` take on the wire."""
    return n_bytes * char_time_s(baudrate)


def silent_interval_s(baudrate: int, *, spec_fixed_above_19200: bool = False) -> float:
    """The 3.5-character silence that ends an RTU frame. The Modbus serial-line spec recommends a fixed 1.75 ms above
    19200 baud; many devices use the true 3.5 characters (0.30 ms at 115200). Both are offered for the link budget."""
    if spec_fixed_above_19200 and baudrate > 19200:
        return 0.00175
    return 3.5 * char_time_s(baudrate)


def read_frame_sizes(count: int) -> tuple[int, int]:
    """(request bytes, reply bytes) of an FC03 read of ``count`` registers."""
    return 8, 5 + 2 * count


def write_frame_sizes(count: int) -> tuple[int, int]:
    """(request bytes, reply bytes) of an FC16 write of ``count`` registers."""
    return 9 + 2 * count, 8
