"""The pressure representation end to end: stored attempts encode their taxels' kPa into the tactile channel."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from policy.inputs import load_training_data
from tests.policy.conftest import SMALL_ENCODER


def test_stored_attempts_encode_their_pressures(pred_dataset: tuple[Path, dict[str, Any]]) -> None:
    path, _ = pred_dataset
    pressure = load_training_data(path, {**SMALL_ENCODER, "representation": "pressure", "blur_sigma_m": 0.0})
    constant = load_training_data(path, {**SMALL_ENCODER, "blur_sigma_m": 0.0})
    assert pressure.channel_names == ("depth", "tactile_pressure") and len(pressure) == len(constant) > 0
    np.testing.assert_array_equal(pressure.X[:, 0], constant.X[:, 0])  # the same depth channel
    touched = constant.X[:, 1] > 0
    # where a contact lands, the pressure channel carries a magnitude (>= 0), and nothing elsewhere
    assert np.all(pressure.X[:, 1][~touched] == 0.0)
    values = pressure.X[:, 1][touched]
    assert values.min() >= 0.0 and np.ptp(values) > 0.0  # contacts differ in how hard they press
