"""The emulated cells: counts that decode back to the pressure pressed, drift, noise and the dead-cell modes."""

from __future__ import annotations

import numpy as np
import pytest

from hal.layout import load_layout
from hal.takktile import mpl115a2 as m
from hal.takktile.emulator_cells import AMBIENT_KPA, CellBank

LAYOUT = load_layout()


def decoded(bank: CellBank, padc: np.ndarray, tadc: np.ndarray) -> np.ndarray:
    return m.pressure_kpa(padc, tadc, m.stack_coefficients(bank.coefficients))


def test_counts_decode_to_the_pressure() -> None:
    bank = CellBank(LAYOUT, seed=1, noise_kpa=0.0)
    bank.press("taxel_c_distal_2", 7.5)
    padc, tadc, answers = bank.sample(0.0)
    kpa = decoded(bank, padc, tadc)
    i = LAYOUT.names().index("taxel_c_distal_2")
    assert answers.all() and abs(kpa[i] - AMBIENT_KPA - 7.5) < 0.1
    assert np.all(np.abs(np.delete(kpa, i) - AMBIENT_KPA) < 0.1)
    assert bank.pressed().tolist() == [j == i for j in range(LAYOUT.n_taxels)]
    assert np.all(np.abs(m.temperature_c(tadc) - 25.0) < 0.5)


def test_noise_and_drift() -> None:
    bank = CellBank(LAYOUT, seed=2, noise_kpa=0.5)
    samples = np.stack([decoded(bank, *bank.sample(k * 0.01)[:2]) for k in range(200)])
    assert 0.3 < samples.std(axis=0).mean() < 0.7
    bank.set_noise(0.0)
    bank.set_drift(0.1)
    start = decoded(bank, *bank.sample(10.0)[:2])
    later = decoded(bank, *bank.sample(20.0)[:2])
    assert np.allclose(later - start, 1.0, atol=0.15)


def test_dead_modes() -> None:
    bank = CellBank(LAYOUT, seed=3)
    bank.sample(0.0)
    bank.kill(0, "nack")
    bank.kill(1, "zeros")
    bank.kill(2, "ones")
    bank.kill(3, "stuck")
    a = bank.sample(0.01)
    b = bank.sample(0.02)
    assert not a[2][0] and a[2][1:].all()
    assert (a[0][1], a[1][1]) == (0, 0) and (a[0][2], a[1][2]) == (1023, 1023)
    assert (a[0][3], a[1][3]) == (b[0][3], b[1][3])
    bank.revive(0)
    assert bank.sample(0.03)[2][0]
    with pytest.raises(ValueError):
        bank.kill(4, "melted")
    with pytest.raises(KeyError):
        bank.press("no_such_taxel", 1.0)
