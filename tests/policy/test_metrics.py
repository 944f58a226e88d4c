from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from policy.metrics import (
    balanced_accuracy,
    calibration_error,
    classification_metrics,
    error_plot_svg,
    error_rate,
    evaluate_predictions,
    json_safe,
    roc_auc,
    write_error_plot,
)


def _auc_by_pairs(y: np.ndarray, p: np.ndarray) -> float:
    pos, neg = p[y == 1], p[y == 0]
    wins = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    return float(wins / (pos.size * neg.size))


def test_hand_computed_example() -> None:
    y = np.array([1, 1, 1, 0, 0, 0, 0, 0])
    p = np.array([0.9, 0.6, 0.4, 0.7, 0.2, 0.1, 0.3, 0.0])
    # predictions at 0.5: 1 1 0 1 0 0 0 0 -> one false negative, one false positive
    assert error_rate(y, p) == pytest.approx(2 / 8)
    assert balanced_accuracy(y, p) == pytest.approx((2 / 3 + 4 / 5) / 2)
    # pairs (pos > neg): 0.9 beats all 5 negatives, 0.6 beats 4 (not 0.7), 0.4 beats 4 -> 13 of 15
    assert roc_auc(y, p) == pytest.approx(13 / 15)


@pytest.mark.parametrize("seed", range(5))
def test_auc_equals_pair_counting_with_ties(seed: int) -> None:
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 2, 200)
    p = np.round(rng.random(200), 1)  # many ties
    assert roc_auc(y, p) == pytest.approx(_auc_by_pairs(y, p))


def test_undefined_metrics_are_nan_and_print_as_null() -> None:
    assert math.isnan(roc_auc([1, 1], [0.2, 0.9]))
    assert math.isnan(error_rate([], []))
    m = classification_metrics([1, 1, 1], [0.9, 0.8, 0.1])
    assert math.isnan(m["roc_auc"]) and m["balanced_accuracy"] == pytest.approx(2 / 3)
    text = json.dumps(json_safe(m))
    assert '"roc_auc": null' in text


def test_calibration() -> None:
    rng = np.random.default_rng(0)
    p = rng.random(20000)
    y = (rng.random(20000) < p).astype(int)  # calibrated by construction
    assert calibration_error(y, p) < 0.02
    assert calibration_error(y, np.clip(p * 0.3, 0, 1)) > 0.2  # systematically under-confident


def test_invalid_inputs() -> None:
    with pytest.raises(ValueError):
        error_rate([0, 1], [0.5])
    with pytest.raises(ValueError):
        error_rate([0, 2], [0.5, 0.5])
    with pytest.raises(ValueError):
        error_rate([0, 1], [0.5, 1.5])


def test_per_task_breakdown() -> None:
    y = np.array([1, 0, 1, 0])
    p = np.array([0.9, 0.1, 0.2, 0.8])
    tasks = ["pour", "pour", "carry", "carry"]
    task_y = np.array([1.0, 0.0, np.nan, 1.0])
    task_p = np.array([0.8, 0.4, 0.5, 0.1])
    out = evaluate_predictions(y, p, tasks=tasks, task_y=task_y, task_p=task_p)
    assert out["error_rate"] == pytest.approx(0.5)
    assert out["per_task"]["pour"]["grasp_success"]["error_rate"] == 0.0
    assert out["per_task"]["carry"]["grasp_success"]["error_rate"] == 1.0
    assert out["task_success"]["n"] == 3  # the NaN label is left out
    assert out["per_task"]["carry"]["task_success"]["n"] == 1


def test_plot_is_valid_svg_with_one_line_per_curve(tmp_path) -> None:
    curves = {"depth": [(0, 0.5), (100, 0.3), (200, 0.25)], "depth+touch": [(0, 0.5), (100, 0.2), (200, float("nan"))]}
    root = ET.fromstring(error_plot_svg(curves))
    polylines = root.findall("{http://www.w3.org/2000/svg}polyline")
    assert len(polylines) == 2
    assert len(polylines[1].get("points", "").split()) == 2  # the NaN point is dropped
    out = write_error_plot(tmp_path / "fig6.svg", curves)
    assert "depth+touch" in out.read_text()
    with pytest.raises(ValueError):
        error_plot_svg({"empty": []})
