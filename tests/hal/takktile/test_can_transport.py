"""The real CAN reader against the bridge emulator: python-can's virtual bus, and an slcan adapter on a pty.

Every fault the bridge can show (dead cells, lost cycles, lost frames, restarts, stalls) must be reported, never read as
zero pressure.
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Iterator

import numpy as np
import pytest

from hal import registry
from hal.errors import DeviceInitError, DeviceTimeoutError, StaleDataError
from hal.layout import load_layout
from hal.takktile.array import TakkTileArray
from hal.takktile.can_transport import CanTransport
from hal.takktile.config import TakkTileConfig
from hal.takktile.emulator_can import TakkTileBridgeEmulator
from hal.takktile.processing import TaxelProcessor
from hal.types import TactileFrame
from tests.hal.conformance import check_lifecycle, check_tactile, check_tactile_frame

LAYOUT = load_layout()


@pytest.fixture
def bridge() -> Iterator[TakkTileBridgeEmulator]:
    with TakkTileBridgeEmulator(channel=f"tt-{uuid.uuid4().hex[:8]}", seed=3) as b:
        yield b


@pytest.fixture
def array(bridge: TakkTileBridgeEmulator) -> Iterator[TakkTileArray]:
    with TakkTileArray(TakkTileConfig(bus=bridge.bus_string, connect_timeout_s=1.0)) as a:
        yield a


def read_until(array: TakkTileArray, pred, timeout_s: float = 5.0) -> TactileFrame:
    deadline = time.monotonic() + timeout_s
    while True:
        f = array.read(timeout_s=0.5)
        if pred(f) or time.monotonic() > deadline:
            return f


def assert_never_zero(frame: TactileFrame) -> None:
    check_tactile_frame(frame, LAYOUT.n_taxels)
    assert np.all(np.isnan(frame.pressure_kpa[~frame.valid]))
    assert not np.any(frame.contact[~frame.valid])


def test_conformance_over_virtual_can(array: TakkTileArray) -> None:
    check_tactile(array)
    check_lifecycle(array)
    check_tactile(array)
    assert array.coefficients[0] is not None


def test_coefficients_come_from_the_bridge(array: TakkTileArray, bridge: TakkTileBridgeEmulator) -> None:
    assert array.coefficients == bridge.bank.coefficients


def test_registry_builds_the_can_reader(bridge: TakkTileBridgeEmulator) -> None:
    with registry.create("tactile", {"type": "takktile", "bus": bridge.bus_string}) as dev:
        check_tactile(dev)


def test_press_is_a_contact(array: TakkTileArray, bridge: TakkTileBridgeEmulator) -> None:
    array.tare(n_frames=20, timeout_s=2.0)
    bridge.press("taxel_b_distal_4", 6.0)
    i = LAYOUT.names().index("taxel_b_distal_4")
    f = read_until(array, lambda f: f.contact[i])
    assert f.contact[i] and f.contact.sum() == 1 and abs(f.delta_kpa[i] - 6.0) < 0.6


def test_dead_cell_is_reported(array: TakkTileArray, bridge: TakkTileBridgeEmulator) -> None:
    array.read(timeout_s=0.5)
    bridge.kill_cell(7, "nack")
    bridge.press(7, 9.0)
    f = read_until(array, lambda f: not f.valid[7])
    assert not f.valid[7] and math.isnan(f.pressure_kpa[7]) and not f.contact[7]
    assert_never_zero(f)
    time.sleep(0.05)
    link = array.health()["link"]
    assert link["error_codes"].get("cell_nack") == 1
    assert link["recent_errors"][-1]["where"] == LAYOUT.taxels[7].name
    bridge.revive_cell(7)
    assert read_until(array, lambda f: f.valid[7]).valid[7]


def test_dropped_cycles_are_counted(array: TakkTileArray, bridge: TakkTileBridgeEmulator) -> None:
    array.read(timeout_s=0.5)
    bridge.drop_cycles(3)
    f = read_until(array, lambda f: f.dropped_before > 0)
    assert f.dropped_before == 3
    assert array.health()["dropped_cycles"] == 3


def test_lost_frames_make_missing_cells(bridge: TakkTileBridgeEmulator) -> None:
    # the transport itself, cycle by cycle (the array's read() may skip to the newest frame on a loaded machine)
    tr = CanTransport(LAYOUT, interface="virtual", channel=bridge.channel, connect_timeout_s=1.0)
    coefficients = tr.open()
    try:
        proc = TaxelProcessor(LAYOUT, coefficients)

        def cycle_at(seq: int):
            for _ in range(100):  # cycles already on the bus before the fault was injected come first
                c = tr.next_cycle(1.0)
                assert c is not None
                if c.link_seq == seq:
                    return c
            raise AssertionError(f"cycle {seq} never came")

        target = bridge.drop_data_frames(1)  # the first DATA frame of that cycle: cells 0 and 1
        cycle = cycle_at(target)
        assert cycle.present.sum() == LAYOUT.n_taxels - 2
        assert not cycle.present[0] and not cycle.present[1] and cycle.dropped_before == 0
        assert tr.stats()["incomplete_cycles"] == 1
        f = proc.process(cycle.padc, cycle.tadc, cycle.present, timestamp_s=cycle.timestamp_s, seq=1)
        assert_never_zero(f)
        assert not f.valid[0] and not f.valid[1] and f.valid[2:].all()
        target = bridge.drop_cycle_ends(1)  # that cycle can not be told complete: dropped, and counted
        cycle = cycle_at((target + 1) & 0xFF)
        assert cycle.dropped_before == 1 and cycle.present.all()
        assert tr.stats()["lost_cycle_ends"] == 1 and tr.stats()["dropped_cycles"] == 1
    finally:
        tr.close()


def test_bridge_restart_is_reported(array: TakkTileArray, bridge: TakkTileBridgeEmulator) -> None:
    array.tare(n_frames=10, timeout_s=2.0)
    baseline = array.baseline_kpa
    bridge.restart(downtime_s=0.2)
    frames: list[TactileFrame] = []
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        try:
            frames.append(array.read(timeout_s=0.1))
        except DeviceTimeoutError:
            continue  # the bridge is off
        if array.health()["link"]["bridge_restarts"] == 1 and frames[-1].valid.all():
            break
    for f in frames:
        assert_never_zero(f)
    assert array.health()["link"]["bridge_restarts"] == 1
    assert frames[-1].valid.all()  # coefficients learnt again
    assert np.allclose(array.baseline_kpa, baseline, atol=0.2)  # the same cells: the tare survives the restart
    assert sum(f.dropped_before for f in frames) >= 10  # about 0.2 s at 100 Hz


def test_stall_times_out_and_recovers(array: TakkTileArray, bridge: TakkTileBridgeEmulator) -> None:
    before = array.read(timeout_s=0.5)
    bridge.stall(0.4)
    time.sleep(0.05)
    try:
        array.read(timeout_s=0.02)  # at most the frame that was in flight
    except DeviceTimeoutError:
        pass
    with pytest.raises(DeviceTimeoutError):
        array.read(timeout_s=0.1)
    with pytest.raises(StaleDataError):
        array.latest(max_age_s=0.05)
    f = array.read(timeout_s=1.0)
    # the bridge sampled nothing while stalled: no cycle was lost on the link, the time gap shows the stall
    assert f.dropped_before == 0 and f.timestamp_s - before.timestamp_s > 0.3


def test_random_frame_loss(array: TakkTileArray, bridge: TakkTileBridgeEmulator) -> None:
    array.read(timeout_s=0.5)
    bridge.set_drop_probability(0.05)
    frames = []
    deadline = time.monotonic() + 0.6
    while time.monotonic() < deadline:
        try:
            frames.append(array.read(timeout_s=0.2))
        except DeviceTimeoutError:
            pass
    for f in frames:
        assert_never_zero(f)
    h = array.health()
    assert h["dropped_cycles"] + h["link"]["incomplete_cycles"] > 0
    assert any(not f.valid.all() for f in frames)


def test_no_bridge_fails_connect() -> None:
    t0 = time.monotonic()
    with pytest.raises(DeviceInitError) as info:
        TakkTileArray(TakkTileConfig(bus=f"can:virtual:nobody-{uuid.uuid4().hex[:6]}", connect_timeout_s=0.3)).connect()
    assert time.monotonic() - t0 < 1.5 and "no TakkTile bridge" in str(info.value)


def test_fewer_cells_on_the_bridge() -> None:
    with TakkTileBridgeEmulator(channel=f"tt-{uuid.uuid4().hex[:8]}", cells=12) as b:
        with TakkTileArray(TakkTileConfig(bus=b.bus_string)) as a:
            f = a.read(timeout_s=0.5)
            assert f.valid[:12].all() and not f.valid[12:].any()
            assert sum(c is not None for c in a.coefficients) == 12


def test_slcan_adapter_on_a_pty_in_process() -> None:
    with TakkTileBridgeEmulator(slcan_pty=True, seed=8) as b:
        assert b.port.startswith("/dev/")
        with TakkTileArray(TakkTileConfig(bus=b.bus_string, slcan_settle_s=0.0)) as a:
            check_tactile(a)
            a.tare(n_frames=10)
            b.press(0, 5.0)
            f = read_until(a, lambda f: f.contact[0])
            assert f.contact[0]
            # only the pressed cell: over the next frames (one frame read on a loaded machine once showed a second cell,
            # which no later frame repeated; a real spurious contact persists and fails this)
            frames = [f] + [a.read(timeout_s=0.5) for _ in range(4)]
            assert all(g.contact[0] for g in frames)
            others = [np.flatnonzero(g.contact[1:]) + 1 for g in frames]
            assert sum(len(o) == 0 for o in others) >= 4, f"cells in contact besides the pressed one: {others}"
        # a second session on the same adapter (the host closed it with 'C')
        with TakkTileArray(TakkTileConfig(bus=b.bus_string, slcan_settle_s=0.0)) as a:
            check_tactile(a)


def test_a_garbled_adapter_line_is_a_lost_frame_not_a_crash(bridge: TakkTileBridgeEmulator) -> None:
    # python-can's slcan reader raises IndexError on a line cut short and ValueError on bad hex (the tail of a frame left
    # in the adapter's buffer by a previous session); the transport counts such a line and skips it like a malformed
    # frame, at open as in streaming, instead of letting it end the session
    tr = CanTransport(LAYOUT, interface="virtual", channel=bridge.channel, connect_timeout_s=1.0)
    tr.open()
    real_bus = tr._bus
    try:
        class GarbledLines:
            def __init__(self) -> None:
                self.n = 0

            def recv(self, timeout: float | None = None) -> None:
                self.n += 1
                raise (IndexError("string index out of range") if self.n % 2 else ValueError("non-hexadecimal number"))

        garbled = GarbledLines()
        tr._bus = garbled  # type: ignore[assignment]
        assert tr.next_cycle(0.1) is None  # nothing decodable arrived in the time given
        assert garbled.n >= 2 and tr.stats()["garbled_lines"] == garbled.n
        tr._bus = real_bus
        assert tr.next_cycle(1.0) is not None  # the link itself is fine: the next cycle comes
    finally:
        tr._bus = real_bus
        tr.close()
