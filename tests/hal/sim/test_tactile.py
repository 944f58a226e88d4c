"""Simulated TakkTile taxels: conformance, the raw-count chain through the real array logic, dead and saturated cells."""

from __future__ import annotations

import numpy as np
import pytest

from hal.errors import ConfigError, DeviceTimeoutError
from hal.layout import load_layout
from hal.registry import create
from hal.sim.config import SimTactileConfig
from hal.sim.tactile import SimTactileArray
from hal.sim.trial import SimRig
from hal.takktile import mpl115a2
from hal.takktile.processing import CellStatus
from tests.hal.conformance import check_lifecycle, check_tactile, check_tactile_frame

pytestmark = pytest.mark.sim


def _array(rig: SimRig, **cfg: object) -> SimTactileArray:
    a = create("tactile", {"type": "sim", **cfg}, world=rig.world)
    assert isinstance(a, SimTactileArray)
    a.connect()
    return a


def test_conformance_and_the_layout_of_the_real_array(rig: SimRig) -> None:
    rig.world.reset(0)
    a = _array(rig)
    try:
        check_lifecycle(a)
        check_tactile(a, timeout_s=0.1)
        default = load_layout()  # the real reader's layout when its config names none (TakkTileConfig.layout = None)
        assert a.layout.layout_id == default.layout_id and a.layout.names() == default.names()
        assert a.layout.n_taxels == sum(s.cells for s in default.strips) and a.read(timeout_s=0.1).n_taxels == default.n_taxels
    finally:
        a.close()
    old = load_layout("takktile_3f_default.json")  # a config that names another shipped layout gets that one, here 30 cells
    a = _array(rig, layout="takktile_3f_default.json")
    try:
        check_tactile(a, timeout_s=0.1)
        assert a.layout.layout_id == old.layout_id != default.layout_id and a.layout.names() == old.names()
        assert a.read(timeout_s=0.1).n_taxels == old.n_taxels == 30
    finally:
        a.close()


def test_free_pads_read_their_baseline_at_the_sample_rate(rig: SimRig) -> None:
    w, a = rig.world, rig.tactile
    w.reset(4)
    frames = [a.read(timeout_s=0.1) for _ in range(20)]
    for f in frames:
        check_tactile_frame(f, a.layout.n_taxels)
        assert f.valid.all() and not f.contact.any()
        assert np.all(np.abs(f.delta_kpa) < 0.6)  # tared at reset: noise only
    dts = np.diff([f.timestamp_s for f in frames])
    assert np.allclose(dts, 1.0 / a.config.sample_rate_hz, atol=w.dt)
    assert [f.seq for f in frames] == list(range(frames[0].seq, frames[0].seq + 20))
    with pytest.raises(DeviceTimeoutError):
        a.read(timeout_s=0.001)  # the next sample is 10 ms of simulated time away


def test_counts_are_what_a_real_cell_would_convert(rig: SimRig) -> None:
    rig.world.reset(0)
    a = rig.tactile
    f = a.read(timeout_s=0.1)
    assert f.padc.dtype == np.uint16 and int(f.padc.max()) < 1024 and int(f.padc.min()) > 0
    coeff = mpl115a2.stack_coefficients(a.coefficients)
    kpa = mpl115a2.pressure_kpa(f.padc, f.tadc, coeff)
    assert np.allclose(kpa, f.pressure_kpa, atol=1e-3)  # the frame's kPa is the datasheet's compensation of its counts
    c = a.config
    assert np.all((f.pressure_kpa > c.ambient_kpa + c.preload_kpa[0] - 0.7) & (f.pressure_kpa < c.ambient_kpa + c.preload_kpa[1] + 0.7))
    assert np.allclose(f.temperature_c, c.temperature_c, atol=4 * c.temperature_spread_c + 0.5)


def test_force_on_a_patch_to_delta_contact_and_saturation(rig: SimRig) -> None:
    rig.world.reset(0)
    a = rig.tactile
    c = a.config
    per_newton = c.transmission / (c.patch_length_m * c.patch_width_m) / 1000.0  # kPa per N on one cell
    forces = np.zeros(a.layout.n_taxels)
    forces[3], forces[7], forces[12] = 0.1, 2.0, 30.0
    f = a.sample_forces(forces)
    f = a.sample_forces(forces)
    assert not f.contact[3]  # 0.1 N is below the 1 kPa threshold
    assert f.contact[7] and f.delta_kpa[7] == pytest.approx(2.0 * per_newton, abs=0.4)
    assert f.valid[12] and f.contact[12] and f.pressure_kpa[12] == pytest.approx(115.0, abs=1e-3)  # overloaded: clipped
    assert a.processor.status[12] == CellStatus.OVERLOADED
    assert f.contact.sum() == 2
    f = a.sample_forces(np.zeros(a.layout.n_taxels))
    assert not f.contact.any() and f.valid.all()
    with pytest.raises(ConfigError, match="forces_n"):
        a.sample_forces(np.zeros(5))


def test_dead_cells_are_missing_not_zero(rig: SimRig) -> None:
    rig.world.reset(0)
    a = _array(rig, dead_cells=["taxel_b_distal_2"])
    try:
        i = a.layout.names().index("taxel_b_distal_2")
        forces = np.zeros(a.layout.n_taxels)
        forces[i] = 3.0
        f = a.sample_forces(forces)
        assert not f.valid[i] and not f.contact[i] and np.isnan(f.delta_kpa[i]) and f.padc[i] == 0
        assert f.valid.sum() == a.layout.n_taxels - 1
        assert a.processor.status[i] == CellStatus.MISSING
    finally:
        a.close()
    with pytest.raises(ConfigError, match="dead_cells"):
        SimTactileArray(SimTactileConfig(dead_cells=("taxel_z_9",)), world=rig.world)


def test_tare_removes_drift(rig: SimRig) -> None:
    rig.world.reset(0)
    a = _array(rig, drift_kpa_per_sqrt_s=0.3)
    try:
        f0 = a.read(timeout_s=0.1)
        rig.world.step_for(4.0)  # drift accumulates while nobody reads
        f = a.read(timeout_s=5.0)
        assert np.max(np.abs(f.pressure_kpa - f0.pressure_kpa)) > 0.5  # sigma 0.6 kPa over 4 s
        a.tare(n_frames=20, timeout_s=1.0)
        g = a.read(timeout_s=0.1)
        assert np.nanmax(np.abs(g.delta_kpa)) < 0.6
        assert f.seq < g.seq
        with pytest.raises(DeviceTimeoutError):
            a.tare(n_frames=200, timeout_s=0.5)  # 2 s of frames at 100 Hz
    finally:
        a.close()


def test_registry_passes_the_array_logic_config(rig: SimRig) -> None:
    a = create("tactile", {"type": "sim", "processing": {"contact_on_kpa": 2.0, "contact_off_kpa": 1.0}, "noise_kpa": 0.05},
               world=rig.world)
    assert a.config.processing.contact_on_kpa == 2.0 and a.processor.config.contact_on_kpa == 2.0 and a.config.noise_kpa == 0.05
    with pytest.raises(ConfigError, match="tactile.transmision"):
        create("tactile", {"type": "sim", "transmision": 0.1}, world=rig.world)
