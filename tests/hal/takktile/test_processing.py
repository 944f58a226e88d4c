"""The shared array logic: validity, tare, hysteresis, drift tracking, calibration, and contact precision/recall."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.layout import load_layout
from hal.takktile import mpl115a2 as m
from hal.takktile.calibration import Calibration
from hal.takktile.emulator_cells import CellBank
from hal.takktile.processing import CellStatus, ProcessingConfig, TaxelProcessor

LAYOUT = load_layout()
N = LAYOUT.n_taxels
COEFFS = m.make_cell_coefficients(N, seed=11)
STACK = m.stack_coefficients(COEFFS)
T25 = m.tadc_for_temperature(25.0)


def counts(kpa: np.ndarray | float, temp_c: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    tadc = np.full(N, m.tadc_for_temperature(temp_c), dtype=np.uint16)
    return m.padc_for_pressure(np.broadcast_to(kpa, (N,)), tadc, STACK), tadc


def all_present() -> np.ndarray:
    return np.ones(N, dtype=bool)


def test_config_validation() -> None:
    with pytest.raises(ConfigError):
        ProcessingConfig(contact_on_kpa=0.5, contact_off_kpa=1.0)
    with pytest.raises(ConfigError):
        ProcessingConfig(implementation="gpu")
    with pytest.raises(ConfigError):
        ProcessingConfig(tare_frames=0)
    with pytest.raises(ConfigError):
        TaxelProcessor(LAYOUT, COEFFS[:-1])


def test_frame_types_and_layout_order() -> None:
    p = TaxelProcessor(LAYOUT, COEFFS)
    # distinct per cell, at least 2x the tolerance below apart, so the order must survive; all inside the rated range
    # (101 + 0.25 per cell would pass 115 kPa from cell 57 on, where the chip's output is clipped)
    kpa = np.linspace(90.0, m.PRESSURE_MAX_KPA - 2.0, N)
    assert N > 1 and np.diff(kpa).min() >= 0.2
    padc, tadc = counts(kpa)
    f = p.process(padc, tadc, all_present(), timestamp_s=1.0, seq=7, dropped_before=2)
    assert (f.seq, f.timestamp_s, f.dropped_before, f.layout_id) == (7, 1.0, 2, LAYOUT.layout_id)
    assert f.padc.dtype == np.uint16 and f.pressure_kpa.dtype == np.float32 and f.contact.dtype == np.bool_
    assert np.all(f.valid)
    assert np.allclose(f.pressure_kpa, kpa, atol=0.1)  # within one count
    assert np.allclose(f.temperature_c, 25.0, atol=0.2)
    assert np.allclose(f.delta_kpa, 0.0)  # the first sample starts the baseline


def test_missing_cells_are_nan_never_zero_never_contact() -> None:
    p = TaxelProcessor(LAYOUT, COEFFS)
    padc, tadc = counts(101.3)
    p.process(padc, tadc, all_present(), timestamp_s=0.0, seq=1)
    present = all_present()
    present[[2, 17]] = False
    padc2, tadc2 = counts(110.0)  # a big press everywhere
    padc2[[2, 17]] = 0  # what an absent cell leaves in the buffer
    f = p.process(padc2, tadc2, present, timestamp_s=0.01, seq=2)
    for i in (2, 17):
        assert not f.valid[i] and not f.contact[i]
        assert math.isnan(f.pressure_kpa[i]) and math.isnan(f.delta_kpa[i]) and math.isnan(f.temperature_c[i])
        assert p.status[i] == CellStatus.MISSING
    assert f.contact[present].all()


def test_dead_cells_detected() -> None:
    p = TaxelProcessor(LAYOUT, COEFFS, ProcessingConfig(stuck_frames=5))
    rng = np.random.default_rng(0)
    for k in range(8):
        padc, tadc = counts(101.3 + rng.normal(0, 0.3, N))
        padc[0], tadc[0] = 1023, 1023  # 0xFFFF: a floating bus
        padc[1], tadc[1] = 0, 0  # 0x0000: a shorted line
        padc[2], tadc[2] = 400, 498  # stuck converter
        f = p.process(padc, tadc, all_present(), timestamp_s=k * 0.01, seq=k)
    assert p.status[0] == CellStatus.DEAD and p.status[1] == CellStatus.DEAD and p.status[2] == CellStatus.DEAD
    assert not f.valid[:3].any() and np.isnan(f.pressure_kpa[:3]).all()
    # the stuck cell comes back as soon as its counts move
    padc, tadc = counts(101.3)
    padc[2] = 401
    f = p.process(padc, tadc, all_present(), timestamp_s=1.0, seq=9)
    assert f.valid[2]


@pytest.mark.parametrize("implementation", ["vectorised", "per_cell"])
def test_low_saturation_is_invalid_and_an_overload_is_a_clipped_contact(implementation: str) -> None:
    p = TaxelProcessor(LAYOUT, COEFFS, ProcessingConfig(implementation=implementation))
    padc, tadc = counts(101.3)
    p.process(padc, tadc, all_present(), timestamp_s=0.0, seq=1)
    padc, tadc = counts(101.3)
    # with these (datasheet-like) coefficients b1 < 0: the compensation falls as Padc rises, so Padc 0 reads far above
    # 115 kPa (an overload) and the top rail far below 50 kPa (a fault)
    assert m.pressure_kpa(0, int(tadc[6]), COEFFS[6]) > 115.0 > 50.0 > m.pressure_kpa(m.ADC_MAX, int(tadc[5]), COEFFS[5])
    padc[4] = m.padc_for_pressure(118.0, int(tadc[4]), COEFFS[4])  # beyond the rated 115 kPa: pressed hard
    padc[5] = m.ADC_MAX  # the rail that reads below the range: a fault
    padc[6] = 0  # the rail that reads above it: pressed harder still
    f = p.process(padc, tadc, all_present(), timestamp_s=0.01, seq=2)
    assert p.status[5] == CellStatus.SATURATED and not f.valid[5] and not f.contact[5] and math.isnan(f.pressure_kpa[5])
    assert math.isfinite(f.temperature_c[5])  # the die temperature is still good
    for i in (4, 6):
        assert p.status[i] == CellStatus.OVERLOADED and f.valid[i] and f.contact[i]
        assert f.pressure_kpa[i] == pytest.approx(ProcessingConfig().saturation_high_kpa, abs=1e-3)  # a lower bound
        assert f.delta_kpa[i] == pytest.approx(115.0 - 101.3, abs=0.3)
    assert f.contact.sum() == 2


def test_a_cell_held_at_the_top_rail_is_not_taken_for_stuck() -> None:
    p = TaxelProcessor(LAYOUT, COEFFS, ProcessingConfig(stuck_frames=5))
    padc, tadc = counts(101.3)
    p.process(padc, tadc, all_present(), timestamp_s=0.0, seq=0)
    padc[2] = 0  # the overload rail (see above)
    for k in range(1, 20):  # the same counts every frame while the object is held
        f = p.process(padc, tadc, all_present(), timestamp_s=0.01 * k, seq=k)
    assert p.status[2] == CellStatus.OVERLOADED and f.contact[2]
    assert p.status[3] == CellStatus.DEAD  # a free cell repeating its counts exactly is still stuck


def test_a_tare_ignores_overloaded_samples() -> None:
    p = TaxelProcessor(LAYOUT, COEFFS)
    padc, tadc = counts(101.3)
    over = padc.copy()
    over[1] = 0  # the overload rail
    base = p.tare_raw(np.stack([over, over, padc]), np.stack([tadc] * 3), np.ones((3, N), dtype=bool))
    assert base[1] == pytest.approx(101.3, abs=0.2)  # the one free sample, not the rail


def test_stale_cells() -> None:
    p = TaxelProcessor(LAYOUT, COEFFS, ProcessingConfig(stale_after_s=0.05))
    padc, tadc = counts(101.3)
    ct = np.full(N, 1.0)
    ct[3] = 0.9
    f = p.process(padc, tadc, all_present(), timestamp_s=1.0, seq=1, cell_timestamp_s=ct)
    assert p.status[3] == CellStatus.STALE and not f.valid[3] and f.valid.sum() == N - 1


def test_no_coefficients_until_given() -> None:
    coeffs: list[m.Coefficients | None] = list(COEFFS)
    coeffs[6] = None
    p = TaxelProcessor(LAYOUT, coeffs)
    padc, tadc = counts(101.3)
    f = p.process(padc, tadc, all_present(), timestamp_s=0.0, seq=1)
    assert p.status[6] == CellStatus.NO_COEFFICIENTS and not f.valid[6]
    p.set_coefficients(6, COEFFS[6])
    f = p.process(padc, tadc, all_present(), timestamp_s=0.01, seq=2)
    assert f.valid[6] and abs(f.pressure_kpa[6] - 101.3) < 0.1


def test_withdrawn_coefficients_keep_the_tare() -> None:
    p = TaxelProcessor(LAYOUT, COEFFS)
    padc, tadc = counts(101.3)
    frames = [p.process(padc, tadc, all_present(), timestamp_s=k * 0.01, seq=k) for k in range(10)]
    base = p.tare(frames).copy()
    p.set_coefficients(4, None)  # a bridge restarted: coefficients withdrawn until it sends them again
    f = p.process(padc, tadc, all_present(), timestamp_s=0.2, seq=20)
    assert not f.valid[4] and not math.isnan(p.baseline_kpa[4])
    p.set_coefficients(4, COEFFS[4])  # the same cell again: same baseline
    assert p.baseline_kpa[4] == base[4]
    p.set_coefficients(4, COEFFS[5])  # another cell on that address: its baseline restarts
    assert math.isnan(p.baseline_kpa[4])


def test_tare_is_the_median() -> None:
    p = TaxelProcessor(LAYOUT, COEFFS)
    frames = []
    levels = [101.0, 101.2, 101.4, 104.0, 101.1]  # one outlier frame (a bump) does not move a median
    for k, kpa in enumerate(levels):
        padc, tadc = counts(kpa)
        frames.append(p.process(padc, tadc, all_present(), timestamp_s=k * 0.01, seq=k))
    base = p.tare(frames)
    expected = np.median(np.stack([m.pressure_kpa(f.padc, f.tadc, STACK) for f in frames]), axis=0)
    assert np.allclose(base, expected)
    assert np.all(np.abs(base - 101.2) < 0.1)
    assert p.tared


def test_contact_hysteresis() -> None:
    cfg = ProcessingConfig(contact_on_kpa=1.0, contact_off_kpa=0.5, drift_kpa_per_sqrt_s=0.0)
    p = TaxelProcessor(LAYOUT, COEFFS, cfg)
    base_padc, tadc = counts(101.3)
    frames = [p.process(base_padc, tadc, all_present(), timestamp_s=k * 0.01, seq=k) for k in range(20)]
    p.tare(frames)
    # Padc falls as pressure rises (negative slope of these cells): one count is about 0.125 kPa
    steps = [6, 12, 6, 2, 6]  # about 0.75 (below on), 1.5 (on), 0.75 (stays on), 0.25 (off), 0.75 (stays off)
    expected = [False, True, True, False, False]
    got = []
    for k, s in enumerate(steps):
        padc = (base_padc.astype(int) - s).astype(np.uint16)
        f = p.process(padc, tadc, all_present(), timestamp_s=1 + k * 0.01, seq=100 + k)
        got.append(bool(f.contact[0]))
        assert f.contact.all() == got[-1]
    assert got == expected


def test_calibration_offset_gain_and_temperature() -> None:
    cal = Calibration(
        offset_kpa=np.full(N, -1.0), gain=np.full(N, 2.0), temp_coeff_kpa_per_c=np.full(N, 0.1), layout_id=LAYOUT.layout_id
    )

    def fresh() -> TaxelProcessor:
        return TaxelProcessor(LAYOUT, COEFFS, ProcessingConfig(drift_kpa_per_sqrt_s=0.0), calibration=cal)

    padc, tadc = counts(101.3)
    cell_kpa = m.pressure_kpa(padc, tadc, STACK)
    p = fresh()
    f0 = p.process(padc, tadc, all_present(), timestamp_s=0.0, seq=1)
    assert np.allclose(f0.pressure_kpa, cell_kpa - 1.0, atol=1e-4)  # offset applied
    # gain applies to the delta
    padc2 = m.padc_for_pressure(np.full(N, 101.8), tadc, STACK)
    f1 = p.process(padc2, tadc, all_present(), timestamp_s=0.01, seq=2)
    assert np.allclose(f1.delta_kpa, 2.0 * (m.pressure_kpa(padc2, tadc, STACK) - cell_kpa), atol=1e-4)
    # a residual temperature dependence of +0.1 kPa/C is removed: 5 C warmer reads 0.5 kPa higher, delta stays ~0
    p = fresh()
    p.process(padc, tadc, all_present(), timestamp_s=0.0, seq=1)
    tadc_hot = np.full(N, m.tadc_for_temperature(30.0), dtype=np.uint16)
    dt_c = m.temperature_c(tadc_hot) - m.temperature_c(tadc)
    padc_hot = m.padc_for_pressure(cell_kpa + 0.1 * dt_c, tadc_hot, STACK)
    f2 = p.process(padc_hot, tadc_hot, all_present(), timestamp_s=0.01, seq=2)
    assert np.all(np.abs(f2.delta_kpa) < 2.0 * 0.1)  # under one count (0.125 kPa, x2 gain), not the 1.0 uncompensated
    uncompensated = TaxelProcessor(LAYOUT, COEFFS, ProcessingConfig(drift_kpa_per_sqrt_s=0.0))
    uncompensated.process(padc, tadc, all_present(), timestamp_s=0.0, seq=1)
    f3 = uncompensated.process(padc_hot, tadc_hot, all_present(), timestamp_s=0.01, seq=2)
    assert np.all(f3.delta_kpa > 0.3)


def _random_stream(p_list: list[TaxelProcessor], n_frames: int, seed: int) -> list[list]:
    rng = np.random.default_rng(seed)
    out: list[list] = [[] for _ in p_list]
    press = np.zeros(N)
    for k in range(n_frames):
        if k % 25 == 0:
            press = np.where(rng.random(N) < 0.3, rng.uniform(0.5, 12.0, N), 0.0)
        kpa = 101.3 + 0.002 * k + press + rng.normal(0, 0.2, N)
        temp = 25.0 + 3.0 * math.sin(k / 50)
        padc, tadc = counts(kpa, temp)
        present = rng.random(N) > 0.05
        if k % 40 == 7:
            padc[3], tadc[3] = 1023, 1023
        if k % 60 == 13:
            padc[8] = 0
        ct = np.full(N, k * 0.01)
        ct[rng.random(N) < 0.03] -= 1.0
        for j, p in enumerate(p_list):
            if k == 120:
                frames = out[j][100:120]
                p.tare(frames)
            if k == 150:
                p.set_coefficients(5, None)
            if k == 170:
                p.set_coefficients(5, COEFFS[5])
            out[j].append(p.process(padc, tadc, present, timestamp_s=k * 0.01, seq=k, cell_timestamp_s=ct))
    return out


def test_vectorised_and_per_cell_implementations_agree() -> None:
    cal = Calibration(
        offset_kpa=np.linspace(-0.5, 0.5, N), gain=np.linspace(0.8, 1.2, N), temp_coeff_kpa_per_c=np.linspace(0, 0.05, N),
    )
    procs = [
        TaxelProcessor(LAYOUT, COEFFS, ProcessingConfig(implementation=impl, stuck_frames=3), calibration=cal)
        for impl in ("vectorised", "per_cell")
    ]
    vec, loop = _random_stream(procs, 260, seed=4)
    n_contact = 0
    for a, b in zip(vec, loop, strict=True):
        assert np.array_equal(a.valid, b.valid)
        assert np.array_equal(a.contact, b.contact)
        assert np.allclose(a.pressure_kpa, b.pressure_kpa, equal_nan=True, atol=1e-4)
        assert np.allclose(a.delta_kpa, b.delta_kpa, equal_nan=True, atol=1e-4)
        assert np.allclose(a.temperature_c, b.temperature_c, equal_nan=True, atol=1e-4)
        n_contact += int(a.contact.sum())
    assert np.array_equal(procs[0].status, procs[1].status)
    assert np.allclose(procs[0].baseline_kpa, procs[1].baseline_kpa, equal_nan=True, atol=1e-6)
    assert n_contact > 100  # the stream exercised contacts, not just idle cells


def _precision_recall(drift_tracking: bool, *, seconds: float = 60.0, seed: int = 3) -> dict[str, float]:
    """Emulated presses on drifting, noisy cells, processed at 100 Hz; per-frame and per-press scores.

    Each press ramps up over 30..80 ms to 1.5..10 kPa, holds 0.2..2 s and ramps down over 30..80 ms; rests are 0.3..3 s.
    Every cell's baseline drifts linearly (up to +-0.05 kPa/s, so up to 3 kPa over the run) plus a random walk, with
    0.15 kPa of white noise. Ground truth "pressed" is a press above 0.75 kPa, the middle of the contact hysteresis.
    """
    rate = 100.0
    bank = CellBank(LAYOUT, coefficients=COEFFS, seed=seed, noise_kpa=0.15)
    rng = np.random.default_rng(seed)
    bank.set_drift(rng.uniform(-0.05, 0.05, N), walk_kpa_per_sqrt_s=0.01)
    cfg = ProcessingConfig(drift_kpa_per_sqrt_s=0.02 if drift_tracking else 0.0)
    proc = TaxelProcessor(LAYOUT, bank.coefficients, cfg)
    t0 = 1.0 + rng.uniform(0.3, 3.0, N)  # the first second: pads free, for the tare
    r_on, hold, r_off, amp = (rng.uniform(0.03, 0.08, N), rng.uniform(0.2, 2.0, N), rng.uniform(0.03, 0.08, N),
                              rng.uniform(1.5, 10.0, N))
    tp = fp = fn = 0
    presses = detected = false_onsets = 0
    in_press = np.zeros(N, dtype=bool)
    hit = np.zeros(N, dtype=bool)
    prev_contact = np.zeros(N, dtype=bool)
    tare_frames = []
    for k in range(int(seconds * rate)):
        t = k / rate
        u = t - t0
        rise = np.clip(u / r_on, 0.0, 1.0)
        fall = np.clip(1.0 - (u - r_on - hold) / r_off, 0.0, 1.0)
        press = np.where(u < 0, 0.0, amp * np.minimum(rise, fall))
        done = u > r_on + hold + r_off
        if np.any(done):  # schedule each finished cell's next press
            t0[done] = t + rng.uniform(0.3, 3.0, int(done.sum()))
            r_on[done], hold[done], r_off[done] = (rng.uniform(0.03, 0.08, int(done.sum())),
                                                   rng.uniform(0.2, 2.0, int(done.sum())),
                                                   rng.uniform(0.03, 0.08, int(done.sum())))
            amp[done] = rng.uniform(1.5, 10.0, int(done.sum()))
        bank.press_all(press)
        padc, tadc, answers = bank.sample(t)
        f = proc.process(padc, tadc, answers, timestamp_s=t, seq=k)
        if k < 100:
            tare_frames.append(f)
            if k == 99:
                proc.tare(tare_frames)
            continue
        truth = press > 0.75
        c = f.contact
        tp += int(np.sum(c & truth))
        fp += int(np.sum(c & ~truth))
        fn += int(np.sum(~c & truth))
        started = truth & ~in_press
        ended = ~truth & in_press
        presses += int(started.sum())
        detected += int(np.sum(ended & hit))
        hit[started | ended] = False
        hit |= truth & c
        in_press = truth
        false_onsets += int(np.sum(c & ~prev_contact & (press == 0.0)))
        prev_contact = c
    detected += int(np.sum(in_press & hit))
    return {
        "precision": tp / max(1, tp + fp), "recall": tp / max(1, tp + fn), "presses": presses,
        "press_recall": detected / max(1, presses), "false_onsets": false_onsets,
    }


@pytest.mark.slow
def test_contact_precision_recall_with_drift_and_noise(capsys: pytest.CaptureFixture[str]) -> None:
    tracked = _precision_recall(True)
    frozen = _precision_recall(False)
    with capsys.disabled():  # shown in the normal test output, not only on failure
        print(
            f"\ncontact detection, {N} taxels x 60 s at 100 Hz, ramped presses 1.5..10 kPa, noise 0.15 kPa, "
            "drift up to 0.05 kPa/s:\n"
            f"  Kalman drift tracking: precision {tracked['precision']:.4f} recall {tracked['recall']:.4f} "
            f"press recall {tracked['press_recall']:.4f} ({tracked['presses']} presses) "
            f"false onsets {tracked['false_onsets']}\n"
            f"  frozen baseline:       precision {frozen['precision']:.4f} recall {frozen['recall']:.4f} "
            f"press recall {frozen['press_recall']:.4f} false onsets {frozen['false_onsets']}"
        )
    assert tracked["presses"] > 300
    assert tracked["precision"] > 0.97 and tracked["recall"] > 0.95 and tracked["press_recall"] > 0.99
    assert tracked["false_onsets"] <= 0.01 * tracked["presses"]
    # drift tracking is what keeps a drifting baseline from reading as contact (or hiding contacts)
    assert frozen["precision"] < tracked["precision"] - 0.05 or frozen["recall"] < tracked["recall"] - 0.05
