"""MPL115A2 codec: the datasheet example, sign handling of the coefficients, unsigned Padc/Tadc, inverses, vectorisation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hal.takktile import mpl115a2 as m


def test_datasheet_example_coefficients() -> None:
    c = m.decode_coefficients(bytes.fromhex("3ECEB3F9C51733C8"))
    assert c.a0 == pytest.approx(2009.75, abs=1e-9)
    assert c.b1 == pytest.approx(-2.37585, abs=1e-5)
    assert c.b2 == pytest.approx(-0.92047, abs=1e-5)
    assert c.c12 == pytest.approx(0.000790, abs=1e-6)
    assert m.DATASHEET_COEFFICIENTS == c


def test_datasheet_example_pressure() -> None:
    padc, tadc = m.decode_data(bytes.fromhex("66807EC0"))
    assert (padc, tadc) == (410, 507)
    # the datasheet's integer arithmetic gives 733.19; the float formula agrees to a few hundredths
    assert m.pcomp(padc, tadc, m.DATASHEET_COEFFICIENTS) == pytest.approx(733.19, abs=0.05)
    assert m.pressure_kpa(padc, tadc, m.DATASHEET_COEFFICIENTS) == pytest.approx(96.59, abs=0.01)
    assert m.temperature_c(498) == pytest.approx(25.0)
    assert m.temperature_c(507) == pytest.approx(25.0 - 9 / 5.35)


def test_coefficient_signs() -> None:
    # every field negative and positive: two's complement, not magnitude
    raw = bytes.fromhex("8000" "7FFF" "FFFF" "FFFC")
    c = m.decode_coefficients(raw)
    assert c.a0 == -4096.0
    assert c.b1 == pytest.approx(32767 / 8192)
    assert c.b2 == -1 / 16384
    assert c.c12 == -1 / 4194304  # 0xFFFC >> 2 as a signed 14-bit value is -1
    pos = m.decode_coefficients(bytes.fromhex("0008" "2000" "4000" "0004"))
    assert (pos.a0, pos.b1, pos.b2, pos.c12) == (1.0, 1.0, 1.0, 1 / 4194304)
    # the low 2 bits of the c12 word are padding and must not change the value
    assert m.decode_coefficients(bytes.fromhex("0008200040000007")).c12 == pos.c12


def test_padc_tadc_are_unsigned() -> None:
    # 0xFFC0 is 1023, not -1 (signed) and not 1 (abs of signed)
    assert m.decode_data(bytes.fromhex("FFC0FFC0")) == (1023, 1023)
    assert m.decode_data(bytes.fromhex("8000" "8040")) == (512, 513)
    # the 6 low bits are ignored
    assert m.decode_data(bytes.fromhex("803F" "007F")) == (512, 1)
    padc, tadc = m.decode_data_many(bytes.fromhex("FFC08000" "66807EC0"), 2)
    assert padc.dtype == np.uint16 and padc.tolist() == [1023, 410] and tadc.tolist() == [512, 507]


def test_wrong_lengths_raise() -> None:
    with pytest.raises(m.CodecError):
        m.decode_coefficients(b"\x00" * 7)
    with pytest.raises(m.CodecError):
        m.decode_data(b"\x00" * 5)
    with pytest.raises(m.CodecError):
        m.encode_data(1024, 0)


def test_vectorised_equals_scalar() -> None:
    cells = m.make_cell_coefficients(12, seed=5)
    stacked = m.stack_coefficients(cells)
    rng = np.random.default_rng(1)
    padc = rng.integers(200, 800, 12)
    tadc = rng.integers(400, 600, 12)
    vec = m.pressure_kpa(padc, tadc, stacked)
    assert vec.shape == (12,)
    for i, c in enumerate(cells):
        assert vec[i] == pytest.approx(m.pressure_kpa(int(padc[i]), int(tadc[i]), c), abs=1e-12)
    assert stacked.cell(3) == cells[3]


@given(st.integers(0, 1023), st.integers(0, 1023))
def test_data_round_trip(padc: int, tadc: int) -> None:
    assert m.decode_data(m.encode_data(padc, tadc)) == (padc, tadc)


@given(st.binary(min_size=8, max_size=8))
def test_coefficient_round_trip(raw: bytes) -> None:
    # every register content decodes and re-encodes to itself (c12's 2 padding bits come back as zero)
    expected = raw[:7] + bytes([raw[7] & 0xFC])
    assert m.encode_coefficients(m.decode_coefficients(raw)) == expected


def test_inverse_functions() -> None:
    cells = m.make_cell_coefficients(30, seed=2)
    c = m.stack_coefficients(cells)
    tadc = m.tadc_for_temperature(np.full(30, 31.0))
    assert tadc.dtype == np.uint16
    assert np.all(np.abs(m.temperature_c(tadc) - 31.0) < 0.5 / 5.35 + 1e-9)
    for kpa in (60.0, 101.325, 112.0):
        padc = m.padc_for_pressure(np.full(30, kpa), tadc, c)
        assert padc.dtype == np.uint16
        # one count is about 0.125 kPa: the round trip is within half a count
        assert np.all(np.abs(m.pressure_kpa(padc, tadc, c) - kpa) < 0.1)
    # beyond the converter: clipped at the rails, as a real cell
    assert m.padc_for_pressure(200.0, 498, m.DATASHEET_COEFFICIENTS) == 0
    assert m.padc_for_pressure(0.0, 498, m.DATASHEET_COEFFICIENTS) == 1023
    assert isinstance(m.padc_for_pressure(101.3, 498, m.DATASHEET_COEFFICIENTS), int)


def test_made_coefficients_are_realistic_and_reproducible() -> None:
    a = m.make_cell_coefficients(40, seed=9)
    assert a == m.make_cell_coefficients(40, seed=9)
    assert a != m.make_cell_coefficients(40, seed=10)
    for c in a:
        assert m.quantize_coefficients(c) == c  # a real register could hold it
        assert 1900 < c.a0 < 2120 and c.b1 < 0 and c.b2 < 0 and c.c12 > 0
        padc = m.padc_for_pressure(101.325, m.tadc_for_temperature(25.0), c)
        assert 100 < padc < 900
