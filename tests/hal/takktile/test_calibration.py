"""Calibration files: round trip, keyed by taxel name, refused for another layout, and the gain fit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.layout import load_layout
from hal.takktile.calibration import Calibration, calibration_from_dict, fit_gains, load_calibration, save_calibration

LAYOUT = load_layout()


def test_round_trip(tmp_path: Path) -> None:
    n = LAYOUT.n_taxels
    cal = Calibration(offset_kpa=np.linspace(-1, 1, n), gain=np.linspace(0.5, 1.5, n),
                      temp_coeff_kpa_per_c=np.linspace(0, 0.1, n), layout_id=LAYOUT.layout_id)
    path = tmp_path / "cal.json"
    save_calibration(path, cal, LAYOUT)
    back = load_calibration(path, LAYOUT)
    for name in ("offset_kpa", "gain", "temp_coeff_kpa_per_c"):
        assert np.allclose(getattr(back, name), getattr(cal, name))


def test_partial_file_is_identity_elsewhere() -> None:
    name = LAYOUT.taxels[7].name
    cal = calibration_from_dict({"layout_id": LAYOUT.layout_id, "taxels": {name: {"gain": 1.3}}}, LAYOUT)
    assert cal.gain[7] == 1.3 and cal.gain[6] == 1.0 and np.all(cal.offset_kpa == 0)


@pytest.mark.parametrize(
    "doc",
    [
        {"layout_id": "another-layout", "taxels": {}},
        {"taxels": {"taxel_nowhere_0": {"gain": 1.0}}},
        {"taxels": {"taxel_a_proximal_0": {"gian": 1.0}}},
        {"taxels": {"taxel_a_proximal_0": {"gain": -1.0}}},
        {"taxels": {"taxel_a_proximal_0": {"gain": "big"}}},
        {"no": "taxels"},
    ],
)
def test_bad_files_are_config_errors(doc: dict) -> None:
    with pytest.raises(ConfigError):
        calibration_from_dict(doc, LAYOUT)


def test_missing_or_broken_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError):
        load_calibration(tmp_path / "nope.json", LAYOUT)
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(ConfigError):
        load_calibration(bad, LAYOUT)
    ok = tmp_path / "ok.json"
    ok.write_text(json.dumps({"layout_id": LAYOUT.layout_id, "taxels": {}}))
    assert load_calibration(ok, LAYOUT).n_taxels == LAYOUT.n_taxels


def test_fit_gains() -> None:
    true_gain = np.array([1.0, 2.0, 0.5])
    reference = np.array([2.0, 4.0, 6.0])
    measured = reference[:, None] / true_gain[None, :]
    measured[1, 2] = np.nan  # a press that missed taxel 2
    gains = fit_gains(measured, reference)
    assert np.allclose(gains, true_gain)
    assert fit_gains(np.full((2, 1), np.nan), [1.0, 2.0])[0] == 1.0
