"""The pure codec: golden frames of the manual, hand-built status blocks, and property-based round trips over all fields."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hal.errors import ConfigError, DeviceOperationError, FaultSeverity
from hal.robotiq import codec, rtu
from hal.robotiq.registers import COMMAND_ADDRESS, bytes_to_words, words_to_bytes
from hal.types import (
    ActivationState,
    FingerCommand,
    GripperCommand,
    GripperMode,
    MotionState,
    ObjectDetection,
)
from tests.hal.robotiq.manual_frames import ACTIVATE, CLOSE_BASIC


def test_activation_command_is_the_manual_frame() -> None:
    cmd = GripperCommand(fingers=FingerCommand(position=0, speed=0, force=0), activate=True, go=False)
    assert rtu.write_multiple_request(9, COMMAND_ADDRESS, codec.command_words(cmd, "3f")) == ACTIVATE


def test_close_basic_full_speed_force_is_the_manual_frame() -> None:
    cmd = GripperCommand(fingers=FingerCommand(position=255, speed=255, force=255))
    assert rtu.write_multiple_request(9, COMMAND_ADDRESS, codec.command_words(cmd, "3f")) == CLOSE_BASIC


def test_pinch_go_is_action_byte_0x0b() -> None:
    raw = codec.command_to_raw(GripperCommand(fingers=FingerCommand(position=200), mode=GripperMode.PINCH), "3f")
    assert raw.to_bytes()[0] == 0x0B


def test_command_words_grow_with_individual_control() -> None:
    f = FingerCommand(position=10)
    assert len(codec.command_words(GripperCommand(fingers=f), "3f")) == 3
    assert len(codec.command_words(GripperCommand(fingers=f, finger_b=f, finger_c=f), "3f")) == 6
    assert len(codec.command_words(GripperCommand(fingers=f, scissor=f), "3f")) == 8
    assert len(codec.command_words(GripperCommand(fingers=f), "3f", full=True)) == 8
    assert len(codec.command_words(GripperCommand(fingers=f), "2f")) == 3


def test_individual_control_bytes_land_where_the_manual_says() -> None:
    cmd = GripperCommand(fingers=FingerCommand(position=1, speed=2, force=3), finger_b=FingerCommand(position=4, speed=5, force=6),
                         finger_c=FingerCommand(position=7, speed=8, force=9), scissor=FingerCommand(position=10, speed=11, force=12))
    b = codec.command_to_raw(cmd, "3f").to_bytes()
    assert b[1] == 0b1100  # rICF (bit 2) and rICS (bit 3)
    assert list(b[3:15]) == list(range(1, 13)) and b[15] == 0 and b[2] == 0


def test_hand_built_3f_status_decodes_every_field() -> None:
    # gACT=1, gMOD=1 (pinch), gGTO=1, gIMC=3, gSTA=2; gDTA=2 gDTB=2 gDTC=1 gDTS=3; fault 0x0A
    block = bytes([0b10_11_1_01_1, 0b11_01_10_10, 0x0A, 120, 118, 40, 121, 119, 41, 122, 117, 42, 240, 239, 3, 0])
    s = codec.decode_status("3f", bytes_to_words(block), timestamp_s=12.5)
    assert s.activated and s.go and s.mode == GripperMode.PINCH and s.activation == ActivationState.READY and s.ready
    assert s.motion == MotionState.ALL_STOPPED and s.object_detected and s.timestamp_s == 12.5
    assert [s.fingers[k].object for k in "ABCS"] == [ObjectDetection.CONTACT_CLOSING, ObjectDetection.CONTACT_CLOSING,
                                                    ObjectDetection.CONTACT_OPENING, ObjectDetection.AT_TARGET]
    assert (s.fingers["A"].requested, s.fingers["A"].position, s.fingers["A"].current_raw) == (120, 118, 40)
    assert s.counts() == (118, 119, 117, 239)
    assert s.fault.code == 0x0A and s.fault.severity == FaultSeverity.MINOR and "scissor" in s.fault.meaning


def test_hand_built_2f_status_decodes_every_field() -> None:
    # gACT=1, gGTO=1, gSTA=3, gOBJ=2; kFLT=0, gFLT=0x0E; gPR=255 gPO=140 gCU=30
    block = bytes([0b10_11_1_00_1, 0, 0x0E, 255, 140, 30])
    s = codec.decode_status("2f", bytes_to_words(block))
    assert set(s.fingers) == {"A"} and s.model == "2f" and s.mode == GripperMode.BASIC
    assert s.ready and s.go and s.object_detected and s.motion == MotionState.ALL_STOPPED
    assert (s.fingers["A"].requested, s.fingers["A"].position, s.fingers["A"].current_raw) == (255, 140, 30)
    assert s.fault.code == 0x0E and "overcurrent" in s.fault.meaning and s.fault.severity == FaultSeverity.MAJOR
    assert s.counts() == (140, 140, 140, 0)


def test_2f_rejects_what_it_cannot_do() -> None:
    f = FingerCommand(position=10)
    with pytest.raises(ConfigError, match="modes"):
        codec.command_to_raw(GripperCommand(fingers=f, mode=GripperMode.PINCH), "2f")
    with pytest.raises(ConfigError, match="individual"):
        codec.command_to_raw(GripperCommand(fingers=f, finger_b=f, finger_c=f), "2f")
    with pytest.raises(ConfigError, match="model"):
        codec.command_to_raw(GripperCommand(fingers=f), "3x")


def test_raw_fields_are_validated() -> None:
    with pytest.raises(ConfigError, match="r_mod"):
        codec.Command3F(r_mod=4)
    with pytest.raises(ConfigError, match="r_pra"):
        codec.Command3F(r_pra=256)
    with pytest.raises(ConfigError, match="g_flt"):
        codec.Status2F(g_flt=16)
    with pytest.raises(ConfigError, match="r_act"):
        codec.Command2F(r_act=1)  # type: ignore[arg-type]
    with pytest.raises(DeviceOperationError, match="needs 15 bytes"):
        codec.Status3F.from_bytes(b"\x00" * 12)


# --- property-based round trips over all fields ----------------------------------------------------------------------

byte = st.integers(0, 255)
two = st.integers(0, 3)


def _builds(cls: type, **special: st.SearchStrategy) -> st.SearchStrategy:
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in special:
            kwargs[f.name] = special[f.name]
        elif f.type in ("bool", bool):
            kwargs[f.name] = st.booleans()
        else:
            kwargs[f.name] = byte
    return st.builds(cls, **kwargs)


commands_3f = _builds(codec.Command3F, r_mod=two)
statuses_3f = _builds(codec.Status3F, g_mod=two, g_imc=two, g_sta=two, g_dta=two, g_dtb=two, g_dtc=two, g_dts=two)
commands_2f = _builds(codec.Command2F)
statuses_2f = _builds(codec.Status2F, g_sta=two, g_obj=two, k_flt=st.integers(0, 15), g_flt=st.integers(0, 15))


@given(st.one_of(commands_3f, statuses_3f, commands_2f, statuses_2f))
def test_raw_round_trip_bytes_and_words(raw: object) -> None:
    cls = type(raw)
    assert cls.from_bytes(raw.to_bytes()) == raw  # type: ignore[attr-defined]
    assert cls.from_words(raw.to_words()) == raw  # type: ignore[attr-defined]
    assert words_to_bytes(raw.to_words()) == raw.to_bytes()  # type: ignore[attr-defined]


@given(st.binary(min_size=15, max_size=15))
def test_every_3f_status_block_round_trips(data: bytes) -> None:
    block = data + b"\x00"  # byte 15 is reserved
    assert codec.Status3F.from_bytes(block).to_bytes() == block


@given(st.binary(min_size=6, max_size=6))
def test_every_2f_status_block_round_trips(data: bytes) -> None:
    block = bytes([data[0] & 0b1111_1001, 0]) + data[2:]  # byte 0 bits 1-2 and byte 1 are reserved
    assert codec.Status2F.from_bytes(block).to_bytes() == block


@given(statuses_3f)
def test_typed_3f_status_round_trip(raw: codec.Status3F) -> None:
    typed = codec.status_from_raw(raw, timestamp_s=1.0)
    assert codec.status_to_raw(typed) == raw
    assert codec.decode_status("3f", raw.to_words()).to_dict()["fingers"] == typed.to_dict()["fingers"]


@given(statuses_2f)
def test_typed_2f_status_round_trip(raw: codec.Status2F) -> None:
    assert codec.status_to_raw(codec.status_from_raw(raw)) == raw


fingers = st.builds(FingerCommand, position=byte, speed=byte, force=byte)


@given(fingers, st.sampled_from(list(GripperMode)), st.booleans(), st.booleans(), st.booleans(),
       st.one_of(st.none(), st.tuples(fingers, fingers)), st.one_of(st.none(), fingers))
def test_typed_3f_command_round_trip(f: FingerCommand, mode: GripperMode, act: bool, go: bool, atr: bool,
                                     bc: tuple[FingerCommand, FingerCommand] | None, s: FingerCommand | None) -> None:
    cmd = GripperCommand(fingers=f, mode=mode, activate=act, go=go, auto_release=atr,
                         finger_b=bc[0] if bc else None, finger_c=bc[1] if bc else None, scissor=s)
    raw = codec.command_to_raw(cmd, "3f")
    assert codec.raw_to_command(codec.Command3F.from_bytes(raw.to_bytes())) == cmd


@given(fingers, st.booleans(), st.booleans(), st.booleans())
def test_typed_2f_command_round_trip(f: FingerCommand, act: bool, go: bool, atr: bool) -> None:
    cmd = GripperCommand(fingers=f, activate=act, go=go, auto_release=atr)
    raw = codec.command_to_raw(cmd, "2f", auto_release_open=False)
    assert raw.to_bytes()[0] >> 5 & 1 == 0  # rARD
    assert codec.raw_to_command(codec.Command2F.from_words(raw.to_words())) == cmd
