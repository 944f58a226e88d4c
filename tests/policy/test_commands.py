"""The CLI commands of the predictor: vtgrasp train / export / evaluate / experiment, end to end on small real data.

(They live here, beside the code they drive, because tests/policy/ is this component's test folder.)
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from runtime.cli import main
from tests.policy.conftest import REPO_ROOT, write_grasp_dataset

TINY = '{"widths": [8, 16], "hidden": 16, "dropout": 0.0}'
COMMON = ["--size", "24x32", "--epochs", "3", "--lr", "0.003", "--model", TINY]


def _json(capsys: pytest.CaptureFixture[str]) -> dict:
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory: pytest.TempPathFactory, pred_dataset) -> dict:
    data, _ = pred_dataset
    tmp = tmp_path_factory.mktemp("cli")
    run, model = tmp / "run", tmp / "model.onnx"
    code = main(["train", "--data", str(data), "--representation", "constant", "--out", str(run), "--export", str(model),
                 *COMMON])
    assert code == 0
    return {"data": data, "run": run, "model": model, "tmp": tmp}


def test_train_writes_a_checkpoint_and_reports_json(trained_run, capsys) -> None:
    assert (trained_run["run"] / "checkpoint.json").is_file() and (trained_run["run"] / "weights.pt").is_file()
    meta = json.loads((trained_run["run"] / "checkpoint.json").read_text())
    assert meta["training"]["data"]["source"]["cli"]["representation"] == "constant"
    assert meta["encoder_config"]["output_height_px"] == 24 and meta["channel_names"] == ["depth", "tactile_constant"]
    split = meta["training"]["split"]
    assert split["test"]["group_ids"] and all(g.startswith("object:") for g in split["test"]["group_ids"])
    assert split["train"]["n"] + split["val"]["n"] + split["test"]["n"] == 96
    assert trained_run["model"].is_file()


def test_evaluate_prints_the_contract_keys_and_a_plot(trained_run, capsys, tmp_path) -> None:
    plot = tmp_path / "fig6.svg"
    code = main(["evaluate", "--model", str(trained_run["model"]), "--data", str(trained_run["data"]), "--plot", str(plot)])
    assert code == 0
    out = _json(capsys)
    for key in ("error_rate", "balanced_accuracy", "roc_auc", "n", "calibration_error", "per_task"):
        assert key in out
    assert out["n"] == 96 and 0.0 <= out["error_rate"] <= 1.0
    assert set(out["per_task"]) <= {"carry", "pour", "handover", "open"}
    assert ET.parse(plot).getroot().tag.endswith("svg") and out["plot"] == str(plot)
    # only the held-out objects of the training run
    code = main(["evaluate", "--model", str(trained_run["model"]), "--data", str(trained_run["data"]), "--split", "test",
                 "--plot", str(plot)])
    test = _json(capsys)
    meta = json.loads((trained_run["run"] / "checkpoint.json").read_text())
    assert code == 0 and test["n"] == meta["training"]["split"]["test"]["n"] < out["n"]


def test_evaluate_runs_without_torch(trained_run, tmp_path) -> None:
    code = textwrap.dedent(
        f"""
        import sys
        from runtime.cli import main
        rc = main(["evaluate", "--model", {str(trained_run['model'])!r}, "--data", {str(trained_run['data'])!r},
                   "--plot", {str(tmp_path / 'p.svg')!r}])
        assert rc == 0, rc
        assert not [m for m in sys.modules if m.split('.')[0] == 'torch'], 'torch was imported'
        """
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert '"error_rate"' in res.stdout


def test_export_checks_parity(trained_run, capsys, tmp_path) -> None:
    out = tmp_path / "again.onnx"
    assert main(["export", "--checkpoint", str(trained_run["run"]), "--out", str(out)]) == 0
    res = _json(capsys)
    assert res["parity_ok"] and res["parity_max_abs_diff"] < 1e-5 and res["lineage"] == ["train", "export"]
    assert res["input"]["shape"] == ["batch", 2, 24, 32]


def test_bad_inputs_exit_2_with_a_message(trained_run, capsys, tmp_path) -> None:
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(trained_run["model"].read_bytes()[:5000])
    assert main(["evaluate", "--model", str(broken), "--data", str(trained_run["data"])]) == 2
    assert "truncated" in capsys.readouterr().err
    assert main(["export", "--checkpoint", str(tmp_path / "nothing"), "--out", str(tmp_path / "x.onnx")]) == 2
    assert "checkpoint file missing" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path / "no-dataset"), "--representation", "z", "--out", str(tmp_path / "r")]) == 2
    assert main(["train", "--data", str(trained_run["data"]), "--representation", "z", "--out", str(tmp_path / "r"),
                 "--size", "big"]) == 2
    assert "HxW" in capsys.readouterr().err


@pytest.mark.slow
def test_experiment_representations_report(tmp_path, capsys) -> None:
    data = tmp_path / "ds"
    write_grasp_dataset(data, scenes=24, seed=1)
    report = tmp_path / "docs" / "results.md"
    from tests.policy.training.helpers import export_small_model

    taskmap = export_small_model(tmp_path / "taskmap.onnx", epochs=1)
    code = main(["experiment", "representations", "--data", str(data), "--out", str(report), "--runs", str(tmp_path / "runs"),
                 "--representations", "none,constant", "--views", "full", "--task-channel", "off,on,predicted",
                 "--task-map-model", str(taskmap), *COMMON])
    assert code == 0
    summary = _json(capsys)
    assert summary["rows"] == 6 and len(summary["verdicts"]) == 3
    results = json.loads(report.with_suffix(".json").read_text())
    test_sets = {(r["n_test"]) for r in results["rows"]}
    assert len(test_sets) == 1  # every run is measured on the same held-out families
    assert all(g.startswith("family:") for g in results["test_groups"])
    maps = {r["task_setting"]: r["task_maps"] for r in results["rows"]}
    assert maps["off"] is None and maps["on"] == "ground_truth" and maps["predicted"].startswith("model:taskmap.onnx:")
    text = report.read_text()
    assert "vtgrasp experiment representations" in text and "| full | on | constant |" in text
    assert "| full | predicted | constant |" in text
    for line in text.splitlines():
        if line.startswith("!["):
            assert (report.parent / line.split("(")[1].rstrip(")")).is_file()


@pytest.mark.slow
def test_experiment_dexnet_report(tmp_path, capsys) -> None:
    from tests.policy.training.test_dexnet import write_dexnet

    write_dexnet(tmp_path / "dn", files=3, per_file=50, object_labels=True)
    report = tmp_path / "dexnet.md"
    code = main(["experiment", "dexnet", "--data", str(tmp_path / "dn"), "--out", str(report), "--runs", str(tmp_path / "runs"),
                 "--epochs", "2", "--batch-size", "32", "--evals-per-epoch", "1", "--model", TINY])
    assert code == 0
    res = _json(capsys)
    assert res["depth"] is not None and res["depth+touch"] is not None
    text = report.read_text()
    assert "| depth+touch |" in text and (report.parent / text.split("![error vs steps](")[1].split(")")[0]).is_file()
    assert Path(json.loads(report.with_suffix(".json").read_text())["plot"]).is_file()


def test_train_fills_the_task_channel_from_a_task_map_model_and_records_it(trained_run, capsys, tmp_path) -> None:
    from policy.taskmap import read_taskmap_metadata
    from tests.policy.training.helpers import export_small_model

    taskmap = export_small_model(tmp_path / "taskmap.onnx", epochs=1)
    run = tmp_path / "run"
    code = main(["train", "--data", str(trained_run["data"]), "--representation", "constant", "--task", "--task-maps",
                 "predicted", "--task-map-model", str(taskmap), "--out", str(run), *COMMON])
    assert code == 0
    capsys.readouterr()
    meta = json.loads((run / "checkpoint.json").read_text())
    digest = read_taskmap_metadata(taskmap)["graph_sha256"]
    assert meta["training"]["data"]["source"]["task_maps"] == f"model:taskmap.onnx:{digest}"
    assert meta["channel_names"] == ["depth", "tactile_constant", "task"]
    # a task-map file that is not one: refused before any encoding, with what is wrong and what to do
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx file")
    assert main(["train", "--data", str(trained_run["data"]), "--representation", "constant", "--task", "--task-maps",
                 "predicted", "--task-map-model", str(bad), "--out", str(tmp_path / "r2"), *COMMON]) == 2
    err = capsys.readouterr().err
    assert "bad.onnx" in err and "ONNX" in err
    assert not (tmp_path / "r2").exists()
    # predicted maps for a model without a task channel: nothing to fill, refused rather than ignored
    assert main(["train", "--data", str(trained_run["data"]), "--representation", "constant", "--task-maps", "predicted",
                 "--out", str(tmp_path / "r3"), *COMMON]) == 2
    assert "--task" in capsys.readouterr().err and not (tmp_path / "r3").exists()
