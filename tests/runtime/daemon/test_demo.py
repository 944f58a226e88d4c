"""run_sim_demo: what `make demo` will call once the default model exists (here with a small exported model)."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from policy.dataset import DatasetReader
from runtime.daemon.demo import run_sim_demo

pytestmark = pytest.mark.sim


def test_the_demo_grasps_through_the_service_and_writes_pictures(daemon_models: dict[str, Path], tmp_path: Path) -> None:
    summary = run_sim_demo(scenes=2, seed=103, model_path=daemon_models["commit"], out_dir=tmp_path)
    assert summary["scenes"] == 2 and summary["model"].startswith("commit.onnx@")
    assert [g["seed"] for g in summary["grasps"]] == [103, 104] and [g["task"] for g in summary["grasps"]] == ["carry", "pour"]
    assert all(g["outcome"] in ("success", "failure") for g in summary["grasps"])
    closed = sum(g["attempts"] for g in summary["grasps"])
    assert closed >= 1 and summary["attempts"] == closed and summary["decision_ms_p50"] > 0
    inputs = [p for p in summary["pictures"] if p.endswith("-input.png")]
    tactile = [p for p in summary["pictures"] if p.endswith("-tactile.png")]
    assert len(inputs) == closed and len(tactile) == closed
    for p in summary["pictures"]:
        img = cv2.imread(p)
        assert img is not None and img.ndim == 3 and img.shape[0] > 10
    with DatasetReader(summary["log_dir"]) as r:
        assert len(r.attempt_ids()) == closed


def test_the_demo_refuses_a_missing_model(tmp_path: Path) -> None:
    from hal.errors import ConfigError

    with pytest.raises(ConfigError, match="model.path"):
        run_sim_demo(scenes=1, model_path=tmp_path / "vtgrasp-default.onnx", out_dir=tmp_path)
