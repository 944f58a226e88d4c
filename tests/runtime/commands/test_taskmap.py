"""`vtgrasp taskmap train | export | evaluate` end to end on a few real sim scenes (SAPIEN renders, torch trains)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hal.tasks import TASKS
from policy.taskmap import read_taskmap_metadata
from runtime.cli import main as cli_main

pytestmark = pytest.mark.sim


def _json(capsys: pytest.CaptureFixture[str]) -> dict:
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


def test_train_export_evaluate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run, model = tmp_path / "run", tmp_path / "tm.onnx"
    assert cli_main(["taskmap", "train", "--out", str(run), "--scenes", "3", "--val-scenes", "1", "--epochs", "1",
                     "--threads", "1"]) == 0
    trained = _json(capsys)
    assert trained["scenes"] == 3 and trained["epochs_run"] == 1 and len(trained["data_sha256"]) == 64
    assert sorted(p.name for p in (run / "data").iterdir()) == ["train-100000-3.npz", "val-200000-1.npz"]

    assert cli_main(["taskmap", "export", "--checkpoint", str(run), "--out", str(model), "--eval-scenes", "1"]) == 0
    exported = _json(capsys)
    meta = read_taskmap_metadata(model)
    assert exported["graph_sha256"] == meta["graph_sha256"] and meta["training"]["data_sha256"] == trained["data_sha256"]
    assert meta["metrics"]["test"]["scenes"] == 1 and meta["training"]["scenes"] == 3
    # trained with the default shape augmentation, and the file says so
    assert meta["training"]["augmentation"] == {"zoom_range": [0.67, 1.25], "relief_range": [0.8, 1.25]}

    pics = tmp_path / "pics"
    assert cli_main(["taskmap", "evaluate", "--model", str(model), "--scenes", "2", "--seed", "300000", "--split", "test",
                     "--json", "--pictures", str(pics), "--n-pictures", "1"]) == 0
    ev = _json(capsys)
    assert ev["scenes"] == 2 and set(ev["tasks"]) == set(TASKS) and ev["threads"] == 1
    for t in TASKS:
        assert ev["tasks"][t]["auc"] is None or 0.0 <= ev["tasks"][t]["auc"] <= 1.0
        # an IoU wherever the scenes hold a compatible pixel, none where they hold none
        assert (ev[f"{t}_iou"] is None) == (ev["tasks"][t]["positive_fraction"] == 0.0)
        assert ev[f"{t}_iou"] is None or 0.0 <= ev[f"{t}_iou"] <= 1.0
    assert ev["ms_median"] > 0 and "mean_auc" in ev
    assert [Path(p).name for p in ev["pictures"]] == ["scene-300000.png"] and (pics / "scene-300000.png").stat().st_size > 1000


def test_bad_model_is_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x08\x07garbage")
    assert cli_main(["taskmap", "evaluate", "--model", str(bad), "--scenes", "1"]) == 2
    err = capsys.readouterr().err
    assert "bad.onnx" in err and "fix:" in err
    assert cli_main(["taskmap", "evaluate", "--model", str(bad), "--families", "teapot"]) == 2
    assert "unknown ['teapot']" in capsys.readouterr().err


def test_train_takes_the_network_width_context_and_augmentation_and_refuses_bad_ones(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert cli_main(["taskmap", "train", "--out", str(run), "--scenes", "2", "--val-scenes", "1", "--epochs", "1",
                     "--threads", "1", "--widths", "8,16", "--dilations", "2,4,8", "--zoom", "0.6,1.4",
                     "--relief", "0.7,1.2", "--height"]) == 0
    capsys.readouterr()
    doc = json.loads((run / "checkpoint.json").read_text())
    assert doc["train_config"]["height"] is True and doc["net_config"]["in_channels"] == 3
    assert doc["net_config"]["widths"] == [8, 16] and doc["net_config"]["dilations"] == [2, 4, 8]
    assert doc["train_config"]["zoom_range"] == [0.6, 1.4] and doc["train_config"]["relief_range"] == [0.7, 1.2]
    for flag, value in (("--widths", "8"), ("--widths", "8,x"), ("--dilations", "0,2"), ("--zoom", "1.4,0.6"),
                        ("--zoom", "0.5"), ("--relief", "0,1")):
        assert cli_main(["taskmap", "train", "--out", str(tmp_path / "bad"), "--scenes", "2", "--epochs", "1",
                         flag, value]) == 2
        assert flag.lstrip("-") in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
