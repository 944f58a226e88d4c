"""The real I2C transport against the fake TakkStrip bus: transaction order, discovery, faults, errors, wire timing."""

from __future__ import annotations

import errno

import numpy as np
import pytest

from hal.errors import ConfigError, DeviceInitError, DeviceOperationError
from hal.layout import TaxelLayout, load_layout
from hal.takktile import mpl115a2 as m
from hal.takktile.config import TakkTileConfig
from hal.takktile.emulator_i2c import FakeTakkStripBus
from hal.takktile.i2c_transport import I2CTransport, cycle_time_s, transaction_bits


def small_layout(bus_indices: tuple[int, ...] = (1, 2), cells: int = 2) -> TaxelLayout:
    return TaxelLayout.from_dict({
        "layout_id": "test-small", "cell_pitch_m": 0.008,
        "strips": [
            {"name": f"s{b}", "finger": "A", "phalanx": "proximal", "link": "l", "bus_index": b, "cells": cells}
            for b in bus_indices
        ],
    })


def test_cycle_issues_the_takkstrip_sequence() -> None:
    layout = small_layout()
    bus = FakeTakkStripBus(layout, seed=1)
    tr = I2CTransport(layout, bus=bus)
    tr.open()
    bus.clear_log()
    cycle = tr.read_cycle()
    sel = [t.i2c_select_address for t in layout.taxels]
    assert sel == [0x08, 0x09, 0x10, 0x11]
    expected = [("write_quick", 0x06, -1, 0), ("write_byte_data", 0x60, 0x12, 1), ("read_byte", 0x06, -1, 1)]
    for s in sel:
        expected += [("write_quick", s, -1, 0), ("read_i2c_block_data", 0x60, 0x00, 4), ("read_byte", s, -1, 1)]
    assert bus.transactions == expected
    assert cycle.present.all() and bus.contention_reads == 0 and bus.early_reads == 0
    kpa = m.pressure_kpa(cycle.padc, cycle.tadc, m.stack_coefficients(bus.bank.coefficients))
    assert np.all(np.abs(kpa - 101.325) < 1.0)


@pytest.mark.parametrize(("layout_file", "c_distal"), [
    ("takktile_3f_default.json", {25, 26, 27, 28, 29}),  # the 30-cell layout: c_distal is the last strip, bus index 5
    ("takktile_3f_wide.json", {45, 46, 47, 48, 49}),  # the 60-cell layout: c_distal is bus index 9
])
def test_open_reads_each_cells_coefficients_and_finds_dead_ones(layout_file: str, c_distal: set[int]) -> None:
    layout = load_layout(layout_file)
    bus = FakeTakkStripBus(layout, seed=4)
    bus.bank.kill(3, "nack")
    bus.bank.kill(11, "ones")  # answers 0xFF: a floating bus, not a cell
    strip = next(s for s in layout.strips if s.name == "c_distal")
    assert {t.index for t in layout.taxels if t.strip == strip.name} == c_distal
    bus.remove_strip(strip.bus_index)  # c_distal unplugged: its ATtiny does not answer
    tr = I2CTransport(layout, bus=bus)
    coeffs = tr.open()
    absent = {i for i, c in enumerate(coeffs) if c is None}
    assert absent == {3, 11} | c_distal
    for i, c in enumerate(coeffs):
        if c is not None:
            assert c == bus.bank.coefficients[i]
    cycle = tr.read_cycle()
    assert set(np.flatnonzero(~cycle.present)) == absent
    assert tr.stats()["alive_cells"] == layout.n_taxels - 7


def test_a_nack_mid_cycle_is_a_missing_cell_not_zero() -> None:
    layout = small_layout()
    bus = FakeTakkStripBus(layout, seed=1)
    tr = I2CTransport(layout, bus=bus)
    tr.open()
    bus.nack_reads(2, n=1)
    cycle = tr.read_cycle()
    assert cycle.present.tolist() == [True, True, False, True]
    assert tr.stats()["cell_nacks"] == 1
    assert tr.read_cycle().present.all()


def test_bus_errors_are_translated() -> None:
    layout = small_layout()
    bus = FakeTakkStripBus(layout, seed=1)
    tr = I2CTransport(layout, bus=bus)
    tr.open()
    bus.fail_next(1, errno_code=errno.EIO)
    with pytest.raises(DeviceOperationError) as info:
        tr.read_cycle()
    assert isinstance(info.value.__cause__, OSError) and info.value.__cause__.errno == errno.EIO
    assert tr.read_cycle().present.all()  # the next cycle recovers


def test_open_fails_cleanly() -> None:
    layout = small_layout()
    bus = FakeTakkStripBus(layout, seed=1)
    bus.remove_strip(1)
    bus.remove_strip(2)
    with pytest.raises(DeviceInitError):
        I2CTransport(layout, bus=bus).open()
    # the real smbus2 path: a bus that does not exist
    with pytest.raises(DeviceInitError) as info:
        I2CTransport(layout, bus_number=97).open()
    assert "/dev/i2c-97" in str(info.value) and info.value.hint


def test_a_strip_whose_select_addresses_collide_with_the_cells() -> None:
    # strip 12 would be selected at 0x60..0x64, the address of every MPL115A2
    with pytest.raises(ConfigError):
        I2CTransport(small_layout((12,)), bus=FakeTakkStripBus(small_layout((12,))))
    I2CTransport(small_layout((11, 13)), bus=FakeTakkStripBus(small_layout((11, 13))))


def test_conversion_wait_matters() -> None:
    layout = small_layout()
    bus = FakeTakkStripBus(layout, seed=1, conversion_time_s=0.05)
    fast = I2CTransport(layout, bus=bus, conversion_wait_s=0.0)
    fast.open()
    fast.read_cycle()
    assert bus.early_reads == 4  # read before the chip finished: the previous (here: no) result
    slow = I2CTransport(layout, bus=bus, conversion_wait_s=0.05)
    slow.open()
    before = bus.early_reads
    slow.read_cycle()
    assert bus.early_reads == before


def test_cells_that_appear_later_are_found() -> None:
    layout = small_layout()
    clock = [0.0]
    bus = FakeTakkStripBus(layout, seed=1, clock=lambda: clock[0])
    bus.bank.kill(1, "nack")
    tr = I2CTransport(layout, bus=bus, reprobe_interval_s=1.0, clock=lambda: clock[0], sleep=lambda s: None,
                      conversion_wait_s=0.0)
    assert tr.open()[1] is None
    bus.bank.revive(1)
    assert not tr.read_cycle().present[1]  # not yet: reprobing is rate-limited
    clock[0] = 1.5
    cycle = tr.read_cycle()
    assert cycle.coefficient_updates == {1: bus.bank.coefficients[1]}
    assert tr.read_cycle().present[1]


def _one_cycle(layout: TaxelLayout) -> list[tuple[str, int, int, int]]:
    bus = FakeTakkStripBus(layout, seed=2)
    tr = I2CTransport(layout, bus=bus)
    tr.open()
    bus.clear_log()
    tr.read_cycle()
    return list(bus.transactions)


CELL_BITS = 11 + (1 + 9 + 9 + 1 + 9 + 9 * 4 + 1) + 20  # select (quick write), 4-byte block read, deselect (read byte)
FRAME_BITS = 11 + 29 + 20  # all-call enable, start-conversion write, all-call disable


def test_wire_time_of_a_30_cell_cycle() -> None:
    layout = load_layout("takktile_3f_default.json")  # the 30-cell figures of docs/takktile.md and docs/benchmarks.md
    assert layout.n_taxels == 30
    transactions = _one_cycle(layout)
    assert len(transactions) == 3 + 3 * 30
    bits = sum(transaction_bits(k, n) for k, _, _, n in transactions)
    assert bits == FRAME_BITS + 30 * CELL_BITS
    t_1mhz = cycle_time_s(transactions, bus_hz=1e6, conversion_wait_s=0.0016)
    t_400k = cycle_time_s(transactions, bus_hz=4e5, conversion_wait_s=0.0016)
    assert t_1mhz == pytest.approx(bits / 1e6 + 0.0016)
    assert 1.0 / t_1mhz >= 100.0 and t_400k > t_1mhz


def test_wire_time_of_a_cycle_of_the_default_layout() -> None:
    layout = load_layout()
    n = layout.n_taxels
    transactions = _one_cycle(layout)
    assert len(transactions) == 3 + 3 * n
    bits = sum(transaction_bits(k, b) for k, _, _, b in transactions)
    assert bits == FRAME_BITS + n * CELL_BITS
    t_1mhz = cycle_time_s(transactions, bus_hz=1e6, conversion_wait_s=0.0016)
    assert t_1mhz == pytest.approx(bits / 1e6 + 0.0016)
    # at 1 MHz SCL one cycle of the default layout fits the reader's default sample rate (wire time only, no host overhead)
    assert 1.0 / t_1mhz >= TakkTileConfig().rate_hz
