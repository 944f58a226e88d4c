"""TakkTileArray over the fake I2C bus: the HAL conformance checks, tare, presses, dead cells, registry, config."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from hal import registry
from hal.errors import ConfigError, DeviceInitError, NotConnectedError, StaleDataError
from hal.layout import load_layout
from hal.takktile.array import TakkTileArray
from hal.takktile.config import TakkTileConfig, parse_bus
from hal.takktile.emulator_i2c import FakeTakkStripBus
from hal.takktile.processing import ProcessingConfig
from tests.hal.conformance import check_lifecycle, check_tactile, check_tactile_frame

LAYOUT = load_layout()


@pytest.fixture
def fake_bus() -> FakeTakkStripBus:
    return FakeTakkStripBus(LAYOUT, seed=5)


@pytest.fixture
def array(fake_bus: FakeTakkStripBus):
    a = TakkTileArray(TakkTileConfig(bus="i2c:1", rate_hz=200.0), i2c_bus=fake_bus)
    a.connect()
    yield a
    a.close()


def test_bus_strings() -> None:
    assert parse_bus("i2c:1").i2c_bus == 1
    s = parse_bus("can:slcan:/dev/ttyACM0@115200")
    assert (s.kind, s.interface, s.channel) == ("can", "slcan", "/dev/ttyACM0@115200")
    assert str(parse_bus("can:socketcan:can0")) == "can:socketcan:can0"
    for bad in ("i2c:x", "can:slcan", "usb:1", "can::x"):
        with pytest.raises(ConfigError):
            parse_bus(bad)
    with pytest.raises(ConfigError):
        TakkTileConfig(bus="can:virtual:x", can_base_id=0x541)
    with pytest.raises(ConfigError):
        TakkTileConfig(rate_hz=0.0)


def test_conformance_over_i2c(array: TakkTileArray) -> None:
    check_tactile(array)
    check_lifecycle(array)
    check_tactile(array)
    assert str(array) == "TakkTileArray(i2c:1)"


def test_registry_builds_the_i2c_reader(fake_bus: FakeTakkStripBus) -> None:
    dev = registry.create("tactile", {"type": "takktile", "bus": "i2c:1", "processing": {"contact_on_kpa": 2.0}},
                          i2c_bus=fake_bus)
    assert isinstance(dev, TakkTileArray) and dev.config.processing.contact_on_kpa == 2.0
    with dev:
        check_tactile(dev)


def test_press_tare_and_contact(array: TakkTileArray, fake_bus: FakeTakkStripBus) -> None:
    array.tare(n_frames=20, timeout_s=2.0)
    assert np.all(np.abs(array.baseline_kpa - 101.325) < 0.3)
    name = LAYOUT.taxels[12].name
    fake_bus.bank.press(name, 4.0)
    deadline = time.monotonic() + 1.0
    frame = array.read(timeout_s=0.5)
    while not frame.contact[12] and time.monotonic() < deadline:
        frame = array.read(timeout_s=0.5)
    assert frame.contact[12] and frame.contact.sum() == 1
    assert abs(frame.delta_kpa[12] - 4.0) < 0.5
    fake_bus.bank.release()
    for _ in range(3):
        frame = array.read(timeout_s=0.5)
    assert not frame.contact.any()


def test_dead_cells_are_reported_never_zero(array: TakkTileArray, fake_bus: FakeTakkStripBus) -> None:
    array.read(timeout_s=0.5)
    fake_bus.bank.kill(2, "nack")
    fake_bus.bank.kill(3, "zeros")
    fake_bus.bank.kill(4, "ones")
    fake_bus.bank.press(2, 8.0)
    for _ in range(3):
        frame = array.read(timeout_s=0.5)
    check_tactile_frame(frame, LAYOUT.n_taxels)
    for i in (2, 3, 4):
        assert not frame.valid[i] and not frame.contact[i] and math.isnan(frame.pressure_kpa[i])
    invalid = array.health()["invalid_cells"]
    assert invalid == {LAYOUT.taxels[2].name: "missing", LAYOUT.taxels[3].name: "dead", LAYOUT.taxels[4].name: "dead"}
    assert frame.to_dict()["pressure_kpa"][2] is None


def test_latest_and_staleness(fake_bus: FakeTakkStripBus) -> None:
    a = TakkTileArray(TakkTileConfig(bus="i2c:1", rate_hz=100.0), i2c_bus=fake_bus)
    with pytest.raises(NotConnectedError):
        a.read()
    with a:
        f = a.read(timeout_s=0.5)
        assert a.latest(max_age_s=1.0).seq >= f.seq
        for s in LAYOUT.strips:
            fake_bus.remove_strip(s.bus_index)  # every strip of the layout: the bus goes silent, every cycle fails
        time.sleep(0.3)
        with pytest.raises(StaleDataError):
            a.latest(max_age_s=0.1)
        assert a.health()["cycle_errors"] > 0 and "all-call" in a.health()["last_error"]


def test_too_few_cells_fail_connect(fake_bus: FakeTakkStripBus) -> None:
    for i in range(LAYOUT.n_taxels):
        fake_bus.bank.kill(i, "nack")
    a = TakkTileArray(TakkTileConfig(bus="i2c:1"), i2c_bus=fake_bus)
    with pytest.raises(DeviceInitError):
        a.connect()
    assert not a.is_connected


def test_processing_config_reaches_the_processor(fake_bus: FakeTakkStripBus) -> None:
    cfg = TakkTileConfig(bus="i2c:1", processing=ProcessingConfig(implementation="per_cell", contact_on_kpa=3.0))
    with TakkTileArray(cfg, i2c_bus=fake_bus) as a:
        a.tare(n_frames=20)
        fake_bus.bank.press(0, 2.0)  # below this config's 3 kPa threshold
        frames = [a.read(timeout_s=0.5) for _ in range(4)]
        assert not any(f.contact[0] for f in frames)
        assert max(f.delta_kpa[0] for f in frames) > 1.5
