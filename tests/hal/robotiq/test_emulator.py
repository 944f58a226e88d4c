"""The emulator on the wire: raw Modbus RTU frames over its pty (no pymodbus), the manual's frames, fault injection."""

from __future__ import annotations

import dataclasses
import os
import select
import struct
import time
import tty
from collections.abc import Iterator

import pytest

from hal.errors import DeviceOperationError
from hal.robotiq import rtu
from hal.robotiq.codec import Status2F, Status3F
from hal.robotiq.emulator import EmulatorConfig, EmulatorProcess, RobotiqEmulator
from hal.robotiq.registers import words_to_bytes
from tests.hal.robotiq.manual_frames import ACTIVATE

WRITE_REPLY = bytes.fromhex("09 10 03 E8 00 03 01 30")
READ_STATUS = rtu.read_request(9, 0x07D0, 8)


class Wire:
    """The master's end of the pty, raw."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)

    def request(self, frame: bytes, *, timeout_s: float = 0.5, chunks: int = 1) -> bytes | None:
        step = max(1, len(frame) // chunks)
        for i in range(0, len(frame), step):
            os.write(self.fd, frame[i:i + step])
            if chunks > 1:
                time.sleep(0.002)
        buf = b""
        deadline = time.monotonic() + timeout_s
        while True:
            n = rtu.response_length(buf)
            if n is not None and n != rtu.UNKNOWN_LENGTH and len(buf) >= n:
                return buf
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return buf or None
            if select.select([self.fd], [], [], remaining)[0]:
                buf += os.read(self.fd, 256)

    def status(self, model: str = "3f") -> Status3F | Status2F:
        reply = self.request(rtu.read_request(9, 0x07D0, 8))
        assert reply is not None
        data = words_to_bytes(list(rtu.parse_response(reply).words))
        return Status3F.from_bytes(data) if model == "3f" else Status2F.from_bytes(data)

    def close(self) -> None:
        os.close(self.fd)


@pytest.fixture
def emu() -> Iterator[RobotiqEmulator]:
    e = RobotiqEmulator("3f", config=EmulatorConfig.fast())
    e.serve_pty()
    yield e
    e.close()


@pytest.fixture
def wire(emu: RobotiqEmulator) -> Iterator[Wire]:
    assert emu.port is not None
    w = Wire(emu.port)
    yield w
    w.close()


def test_manual_activation_frame_gets_the_manual_reply(emu: RobotiqEmulator, wire: Wire) -> None:
    assert wire.request(ACTIVATE) == WRITE_REPLY
    time.sleep(0.01)
    st = wire.status()
    assert isinstance(st, Status3F) and st.g_act and st.g_imc == 1
    time.sleep(EmulatorConfig.fast().activation_time_s + 0.02)
    assert wire.status().g_imc == 3  # type: ignore[union-attr]
    assert emu.request_log()[0] == ACTIVATE and emu.activation_count() == 1


def test_status_read_reply_layout(wire: Wire) -> None:
    reply = wire.request(READ_STATUS)
    assert reply is not None and len(reply) == 21 and reply[:3] == bytes([9, 3, 16]) and rtu.check_crc(reply)


def test_exceptions_for_bad_requests(wire: Wire) -> None:
    for frame, code in (
        (rtu.read_request(9, 0x0100, 2), rtu.ILLEGAL_DATA_ADDRESS),
        (rtu.read_request(9, 0x07D0, 9), rtu.ILLEGAL_DATA_ADDRESS),
        (rtu.read_request(9, 0x07D0, 8, function=4), rtu.ILLEGAL_FUNCTION),  # FC04: 2F only
        (rtu.write_multiple_request(9, 0x07D0, [1]), rtu.ILLEGAL_DATA_ADDRESS),  # the status block is read-only
        (rtu.with_crc(struct.pack(">BBHH", 9, 3, 0x07D0, 0)), rtu.ILLEGAL_DATA_VALUE),
        (rtu.with_crc(bytes([9, 0x2B, 0x0E, 0x01, 0x00])), rtu.ILLEGAL_FUNCTION),  # unknown code: ends at the silence
    ):
        reply = wire.request(frame)
        assert reply is not None
        resp = rtu.parse_response(reply)
        assert (resp.function, resp.exception_code) == (frame[1], code), frame.hex(" ")


def test_bad_crc_other_slaves_and_broadcast_get_no_reply(emu: RobotiqEmulator, wire: Wire) -> None:
    assert wire.request(READ_STATUS[:-1] + bytes([READ_STATUS[-1] ^ 1]), timeout_s=0.1) is None
    assert wire.request(rtu.read_request(10, 0x07D0, 8), timeout_s=0.1) is None
    assert wire.request(rtu.write_multiple_request(0, 0x03E8, [0x0100, 0, 0]), timeout_s=0.1) is None  # broadcast
    c = emu.counters()
    assert c["crc_errors"] == 1 and c["other_slave"] == 1
    time.sleep(0.01)
    assert wire.status().g_act  # the broadcast write was applied  # type: ignore[union-attr]


def test_fragmented_request_and_other_function_codes() -> None:
    emu = RobotiqEmulator("3f", config=dataclasses.replace(EmulatorConfig.fast(), frame_timeout_s=2.0))
    wire = Wire(emu.serve_pty())
    try:
        _fragmented_request_and_other_function_codes(wire)
    finally:
        wire.close()
        emu.close()


def _fragmented_request_and_other_function_codes(wire: Wire) -> None:
    assert wire.request(ACTIVATE, chunks=3) == WRITE_REPLY  # three writes with pauses: reassembled
    reply = wire.request(rtu.write_single_request(9, 0x03E8, 0x0900))
    assert reply == rtu.write_single_request(9, 0x03E8, 0x0900)  # FC06 replies with an echo
    reply = wire.request(rtu.read_write_request(9, 0x03E8, 3, 0x03E9, [0x00C8, 0xFF00]))
    assert reply is not None and rtu.parse_response(reply).words == (0x0900, 0x00C8, 0xFF00)  # FC23 writes, then reads


def test_reply_fault_injection(emu: RobotiqEmulator, wire: Wire) -> None:
    emu.corrupt_next_replies(1)
    bad = wire.request(READ_STATUS)
    assert bad is not None and len(bad) == 21 and not rtu.check_crc(bad)
    emu.truncate_next_replies(1)
    short = wire.request(READ_STATUS, timeout_s=0.1)
    assert short is not None and len(short) < 21
    emu.exception_next_replies(2, rtu.DEVICE_BUSY)
    for _ in range(2):
        reply = wire.request(READ_STATUS)
        assert reply is not None and rtu.parse_response(reply).exception_code == rtu.DEVICE_BUSY
    emu.go_silent()
    assert wire.request(READ_STATUS, timeout_s=0.1) is None
    emu.come_back()
    good = wire.request(READ_STATUS)
    assert good is not None and rtu.check_crc(good)


def test_unplug_removes_the_path_and_replug_brings_it_back(emu: RobotiqEmulator, wire: Wire) -> None:
    port = emu.port
    assert port is not None and os.path.islink(port)
    assert wire.request(ACTIVATE) == WRITE_REPLY
    time.sleep(0.01)  # a write takes effect at the next 5 ms tick
    emu.unplug()
    assert not os.path.exists(port)
    with pytest.raises(OSError):  # the old pty is hung up: EIO, as an unplugged USB adapter
        os.write(wire.fd, READ_STATUS)
        os.read(wire.fd, 1)
    emu.replug()
    assert emu.port == port and os.path.islink(port)
    w2 = Wire(port)
    try:
        st = w2.status()
        assert st.g_act and emu.activation_count() == 1  # the gripper kept its state  # type: ignore[union-attr]
    finally:
        w2.close()


def test_power_cycle_and_close() -> None:
    emu = RobotiqEmulator("2f", config=EmulatorConfig.fast())
    port = emu.serve_pty()
    w = Wire(port)
    try:
        w.request(rtu.write_multiple_request(9, 0x03E8, [0x0100, 0, 0]))
        time.sleep(0.12)
        st = w.status("2f")
        assert isinstance(st, Status2F) and st.g_sta == 3
        reply = w.request(rtu.read_request(9, 0x07D0, 3, function=4))  # FC04 works on the 2F
        assert reply is not None and rtu.parse_response(reply).function == 4
        emu.unplug()
        emu.power_cycle()  # back to power-on, and plugged in again
        w.close()
        w = Wire(port)
        assert w.status("2f").g_sta == 0 and emu.activation_count() == 0  # type: ignore[union-attr]
        with pytest.raises(DeviceOperationError, match="already serving"):
            emu.serve_pty()
    finally:
        w.close()
        emu.close()
        emu.close()  # idempotent
    assert not os.path.exists(port)


def test_emulator_process_serves_and_forwards_controls() -> None:
    with EmulatorProcess("3f", config=EmulatorConfig.fast()) as emu:
        assert emu.port is not None
        w = Wire(emu.port)
        try:
            assert w.request(ACTIVATE) == WRITE_REPLY
            time.sleep(0.01)
            emu.place_object(50)
            emu.corrupt_next_replies(1)
            bad = w.request(READ_STATUS)
            assert bad is not None and not rtu.check_crc(bad)
            snap = emu.snapshot()
            assert snap["activations"] == 1 and snap["counters"]["injected"] == 1
            assert emu.request_log()[0] == ACTIVATE
            with pytest.raises(DeviceOperationError, match="no finger"):
                emu.stick_finger("D")
        finally:
            w.close()
        port = emu.port
    assert not os.path.exists(port)
