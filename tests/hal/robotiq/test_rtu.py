"""Modbus RTU framing: golden frames from the Robotiq 3F manual (hardware-facts.md), CRC against pymodbus's own, parsing."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymodbus.framer.rtu import FramerRTU

from hal.robotiq import rtu

ACTIVATE = bytes.fromhex("09 10 03 E8 00 03 06 01 00 00 00 00 00 72 E1")
CLOSE_BASIC = bytes.fromhex("09 10 03 E8 00 03 06 09 00 00 FF FF FF 42 29")
WRITE_REPLY = bytes.fromhex("09 10 03 E8 00 03 01 30")


@pytest.mark.parametrize("frame", [ACTIVATE, CLOSE_BASIC, WRITE_REPLY])
def test_manual_frames_carry_valid_crc_low_byte_first(frame: bytes) -> None:
    assert rtu.check_crc(frame)
    crc = rtu.crc16(frame[:-2])
    assert frame[-2] == crc & 0xFF and frame[-1] == crc >> 8


def test_builders_reproduce_the_manual_frames() -> None:
    assert rtu.write_multiple_request(9, 0x03E8, [0x0100, 0x0000, 0x0000]) == ACTIVATE
    assert rtu.write_multiple_request(9, 0x03E8, [0x0900, 0x00FF, 0xFFFF]) == CLOSE_BASIC
    assert rtu.write_multiple_response(9, 0x03E8, 3) == WRITE_REPLY


@given(st.binary(min_size=1, max_size=64))
def test_crc_matches_pymodbus(data: bytes) -> None:
    # pymodbus returns the CRC byte-swapped (high byte = first transmitted byte)
    ours = rtu.crc16(data)
    assert FramerRTU.compute_CRC(data) == ((ours & 0xFF) << 8) | (ours >> 8)


@given(st.binary(min_size=2, max_size=40), st.integers(0, 255), st.integers(0, 7))
def test_any_single_bit_flip_breaks_the_crc(body: bytes, index: int, bit: int) -> None:
    frame = bytearray(rtu.with_crc(body))
    frame[index % len(frame)] ^= 1 << bit
    assert not rtu.check_crc(bytes(frame))


def test_status_read_request_and_reply_sizes() -> None:
    req = rtu.read_request(9, 0x07D0, 8)
    assert req[:6] == bytes.fromhex("09 03 07 D0 00 08") and len(req) == 8
    reply = rtu.read_response(9, list(range(8)))
    assert len(reply) == 21 and rtu.read_frame_sizes(8) == (8, 21)
    assert rtu.write_frame_sizes(3) == (15, 8) == (len(ACTIVATE), len(WRITE_REPLY))


@given(st.integers(1, 247), st.integers(0, 0xFFFF), st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=8))
def test_request_parse_round_trip(slave: int, address: int, words: list[int]) -> None:
    w = rtu.parse_request(rtu.write_multiple_request(slave, address, words))
    assert (w.slave, w.function, w.address, w.words) == (slave, 0x10, address, tuple(words))
    r = rtu.parse_request(rtu.read_request(slave, address, len(words), function=4))
    assert (r.function, r.address, r.count) == (4, address, len(words))
    rw = rtu.parse_request(rtu.read_write_request(slave, 0x07D0, 8, address, words))
    assert (rw.function, rw.address, rw.count, rw.write_address, rw.words) == (23, 0x07D0, 8, address, tuple(words))
    one = rtu.parse_request(rtu.write_single_request(slave, address, words[0]))
    assert (one.function, one.address, one.words) == (6, address, (words[0],))


@given(st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=8))
def test_lengths_from_headers(words: list[int]) -> None:
    for frame in (rtu.write_multiple_request(9, 1000, words), rtu.read_request(9, 2000, 3),
                  rtu.read_write_request(9, 2000, 8, 1000, words)):
        assert rtu.request_length(frame[:1]) is None
        assert rtu.request_length(frame) == len(frame)
    for frame in (rtu.read_response(9, words), rtu.write_multiple_response(9, 1000, 3), rtu.exception_response(9, 3, 2)):
        assert rtu.response_length(frame) == len(frame)
    assert rtu.request_length(bytes([9, 0x2B])) == rtu.UNKNOWN_LENGTH


def test_response_parse_and_errors() -> None:
    assert rtu.parse_response(WRITE_REPLY) == rtu.Response(9, 0x10, address=0x03E8, count=3)
    assert rtu.parse_response(rtu.read_response(9, [1, 2])).words == (1, 2)
    exc = rtu.parse_response(rtu.exception_response(9, 3, rtu.ILLEGAL_DATA_ADDRESS))
    assert exc.function == 3 and exc.exception_code == 2
    with pytest.raises(rtu.FrameError, match="CRC"):
        rtu.parse_response(WRITE_REPLY[:-1] + b"\x00")
    with pytest.raises(rtu.FrameError, match="byte count"):
        rtu.parse_request(rtu.with_crc(bytes.fromhex("09 10 03 E8 00 03 04 00 00 00 00")))
    with pytest.raises(ValueError):
        rtu.write_multiple_request(9, 1000, [0x10000])


def test_link_budget_arithmetic() -> None:
    assert rtu.char_time_s(115200) == pytest.approx(10 / 115200)
    assert rtu.frame_time_s(29, 115200) == pytest.approx(29 * 10 / 115200)  # one 3F status transaction: 2.52 ms
    assert rtu.silent_interval_s(115200) == pytest.approx(3.5 * 10 / 115200)
    assert rtu.silent_interval_s(115200, spec_fixed_above_19200=True) == 0.00175
    assert rtu.silent_interval_s(9600, spec_fixed_above_19200=True) == pytest.approx(3.5 * 10 / 9600)
