"""The fake TakkStrip bus at the transaction level: ATtiny select semantics, NACKs, the all-call, bus contention."""

from __future__ import annotations

import errno

import pytest

from hal.layout import load_layout
from hal.takktile import mpl115a2 as m
from hal.takktile.emulator_i2c import FakeTakkStripBus

LAYOUT = load_layout()


def test_select_semantics() -> None:
    bus = FakeTakkStripBus(LAYOUT, seed=1)
    with pytest.raises(OSError) as info:
        bus.read_i2c_block_data(0x60, 0x04, 8)  # nothing enabled: nobody answers at 0x60
    assert info.value.errno == errno.EREMOTEIO
    with pytest.raises(OSError):
        bus.write_quick(0x37)  # strip 6 does not exist
    bus.write_quick(0x09)  # strip 1, cell 1
    assert bytes(bus.read_i2c_block_data(0x60, 0x04, 8)) == m.encode_coefficients(bus.bank.coefficients[6])
    bus.read_byte(0x09)  # disabled again
    with pytest.raises(OSError):
        bus.read_i2c_block_data(0x60, 0x00, 4)


def test_all_call_conversion_and_contention() -> None:
    bus = FakeTakkStripBus(LAYOUT, seed=1, conversion_time_s=0.0)
    bus.write_quick(0x06)
    bus.write_byte_data(0x60, 0x12, 0x01)  # every cell converts
    bus.read_byte(0x06)
    bus.write_quick(0x00)
    one = bytes(bus.read_i2c_block_data(0x60, 0x00, 4))
    bus.write_quick(0x01)  # two cells enabled at once: the bus is the wired-AND of both
    both = bytes(bus.read_i2c_block_data(0x60, 0x00, 4))
    bus.read_byte(0x00)
    other = bytes(bus.read_i2c_block_data(0x60, 0x00, 4))
    assert both == bytes(a & b for a, b in zip(one, other, strict=True))
    assert bus.contention_reads == 1
    assert 0 < m.decode_data(one)[0] < 1023


def test_fault_injection() -> None:
    bus = FakeTakkStripBus(LAYOUT, seed=1)
    bus.fail_next(1, errno_code=errno.EIO)
    with pytest.raises(OSError) as info:
        bus.write_quick(0x06)
    assert info.value.errno == errno.EIO
    bus.write_quick(0x06)
    bus.remove_strip(0)
    with pytest.raises(OSError):
        bus.write_quick(0x02)
    bus.restore_strip(0)
    bus.write_quick(0x02)
    bus.close()
    with pytest.raises(OSError):
        bus.write_quick(0x02)
