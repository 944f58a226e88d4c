"""The TakkTile CAN bridge protocol codec: golden bytes (the examples in docs/takktile-can.md), round trips, errors."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hal.takktile import can_protocol as p


def test_ids() -> None:
    assert p.ids() == {"status": 0x540, "command": 0x541, "error": 0x542, "coefficients": 0x543, "cycle_end": 0x544,
                       "data": 0x548}
    assert p.ids(0x100)["data"] == 0x108


def test_golden_data_frame() -> None:
    # cells 0x01 (strip 0, cell 1: Padc 400, Tadc 498) and 0x0A (strip 1, cell 2: Padc 1023, Tadc 0), cycle 7
    f = p.DataFrame(7, ((0x01, 400, 498), (0x0A, 1023, 0)))
    assert p.encode(f) == (0x548, bytes.fromhex("07010A641F2FFC00"))
    assert p.decode(0x548, bytes.fromhex("07010A641F2FFC00")) == f
    one = p.DataFrame(8, ((0x21, 1, 2),))
    raw = one.encode()
    assert raw[2] == p.NO_CELL and p.DataFrame.decode(raw) == one


def test_golden_other_frames() -> None:
    st_ = p.Status(boot_id=0x2A, state=p.BridgeState.STREAMING, n_alive=30, rate_hz=100, last_seq=0xFE, errors=3)
    assert p.encode(st_) == (0x540, bytes.fromhex("012A021E6400FE03"))
    assert p.decode(0x540, bytes.fromhex("012A021E6400FE03")) == st_
    assert p.encode(p.Command(p.Opcode.START, 250)) == (0x541, bytes.fromhex("01FA00"))
    assert p.decode(0x541, bytes.fromhex("03")) == p.Command(p.Opcode.SEND_COEFFICIENTS, 0)
    end = p.CycleEnd(seq=7, n_frames=15, n_cells=30, boot_id=0x2A, bridge_time_us=1_000_000)
    assert p.encode(end) == (0x544, bytes.fromhex("070F1E2A40420F00"))
    err = p.ErrorReport(code=p.ErrorCode.CELL_NACK, address=0x0B, seq=7, boot_id=0x2A, detail=5)
    assert p.encode(err) == (0x542, bytes.fromhex("010B072A05000000"))
    assert p.decode(0x542, err.encode()).meaning == "cell_nack"
    assert p.ErrorReport(code=0x99, address=0, seq=0, boot_id=0).meaning == "unknown error 0x99"


def test_coefficient_frames() -> None:
    raw = bytes.fromhex("3ECEB3F9C51733C8")  # the datasheet example
    frames = p.coefficient_frames(0x0B, raw, boot_id=9)
    assert [p.encode(f) for f in frames] == [(0x543, bytes.fromhex("0B3ECEB3F909")), (0x543, bytes.fromhex("8BC51733C809"))]
    back = [p.CoefficientFrame.decode(f.encode()) for f in frames]
    assert back[0].half == 0 and back[1].half == 1 and back[0].raw + back[1].raw == raw and back[1].address == 0x0B


def test_decode_rejects_and_ignores() -> None:
    assert p.decode(0x123, b"\x00" * 8) is None  # not the bridge's block
    assert p.decode(0x54F, b"\x00" * 8) is None  # an unused id of the block
    with pytest.raises(p.ProtocolError):
        p.decode(0x548, b"\x00" * 7)
    with pytest.raises(p.ProtocolError):
        p.decode(0x541, b"\x77")
    with pytest.raises(p.ProtocolError):
        p.decode(0x540, bytes.fromhex("0100091E6400FE03"))  # bridge state 9
    with pytest.raises(p.ProtocolError):
        p.DataFrame(1, ((1, 1024, 0),)).encode()
    with pytest.raises(p.ProtocolError):
        p.cell_address(16, 0)


def test_seq_gap_wraps() -> None:
    assert p.seq_gap(5, 6) == 0
    assert p.seq_gap(255, 0) == 0
    assert p.seq_gap(250, 3) == 8
    assert p.seq_gap(9, 9) == 255


def test_data_frames_pack_two_per_frame() -> None:
    cells = [(i, i, 1023 - i) for i in range(5)]
    frames = p.data_frames(3, cells)
    assert [len(f.cells) for f in frames] == [2, 2, 1]
    assert [c for f in frames for c in p.DataFrame.decode(f.encode()).cells] == cells


def test_frame_bits() -> None:
    # an 8-byte classic frame is 111 bits before stuffing (+3 interframe) and at most 135 with worst-case stuffing
    assert 111 <= p.frame_bits(8) <= 135


@given(st.integers(0, 255), st.lists(st.tuples(st.integers(0, 127), st.integers(0, 1023), st.integers(0, 1023)),
                                    min_size=1, max_size=2))
def test_data_round_trip(seq: int, cells: list[tuple[int, int, int]]) -> None:
    f = p.DataFrame(seq, tuple(cells))
    assert p.DataFrame.decode(f.encode()) == f
