"""`--test-data`: a second dataset (held-out object families) as the whole test split of `vtgrasp train` / `experiment`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hal.errors import ConfigError
from policy.inputs import TrainingData, concat_training_data
from runtime.cli import main
from tests.policy.conftest import write_grasp_dataset

TINY = '{"widths": [8, 16], "hidden": 16, "dropout": 0.0}'
COMMON = ["--size", "24x32", "--epochs", "2", "--lr", "0.003", "--model", TINY]
HELD_OUT = [("bowl", i) for i in range(3)] + [("composite", i) for i in range(3)]


@pytest.fixture(scope="module")
def two_datasets(tmp_path_factory: pytest.TempPathFactory) -> dict:
    tmp = tmp_path_factory.mktemp("heldout")
    train, held = tmp / "train", tmp / "held"
    write_grasp_dataset(train, scenes=24, seed=11)
    truth = write_grasp_dataset(held, scenes=12, attempts_per_scene=3, seed=12, objects=HELD_OUT)
    return {"train": train, "held": held, "held_n": len(truth["success"]), "tmp": tmp}


def _json(capsys: pytest.CaptureFixture[str]) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _td(n: int, groups: list[str], channels: tuple[str, ...] = ("depth",), **kw) -> TrainingData:
    return TrainingData(X=np.full((n, len(channels), 8, 8), float(n), np.float32), y=np.arange(n) % 2,
                        groups=np.asarray(groups), channel_names=channels, encoder_config={"representation": "none"},
                        source={"path": f"ds{n}"}, **kw)


def test_concat_keeps_order_and_fills_missing_task_labels() -> None:
    a = _td(3, ["a", "a", "b"], tasks=np.array(["carry", "", "pour"]), task_y=np.array([1.0, np.nan, 0.0]))
    b = _td(2, ["c", "d"])
    ab = concat_training_data(a, b)
    assert len(ab) == 5 and ab.groups.tolist() == ["a", "a", "b", "c", "d"]
    assert ab.X[:3].max() == 3.0 and ab.X[3:].min() == 2.0
    assert ab.tasks is not None and ab.tasks.tolist() == ["carry", "", "pour", "", ""]
    assert ab.task_y is not None and np.isnan(ab.task_y[[1, 3, 4]]).all() and ab.task_y[0] == 1.0
    assert ab.source == {"path": "ds3", "test_data": {"path": "ds2"}}
    with pytest.raises(ConfigError, match="channels"):
        concat_training_data(a, _td(2, ["c", "d"], channels=("depth", "tactile_z")))


def test_train_tests_on_every_attempt_of_the_second_dataset(two_datasets, capsys, tmp_path) -> None:
    run = tmp_path / "run"
    code = main(["train", "--data", str(two_datasets["train"]), "--test-data", str(two_datasets["held"]),
                 "--representation", "constant", "--out", str(run), *COMMON])
    assert code == 0
    out = _json(capsys)
    assert out["test"]["n"] == two_datasets["held_n"] == out["split"]["test"]["n"]
    meta = json.loads((run / "checkpoint.json").read_text())
    held_ids = meta["training"]["split"]["test"]["group_ids"]
    assert held_ids and all(g.split(":")[1].split("-")[0] in ("bowl", "composite") for g in held_ids)
    assert meta["training"]["source"]["test_data"]["path"] == str(two_datasets["held"])


def test_a_group_in_both_datasets_is_refused(two_datasets, capsys, tmp_path) -> None:
    code = main(["train", "--data", str(two_datasets["train"]), "--test-data", str(two_datasets["train"]),
                 "--representation", "none", "--out", str(tmp_path / "r"), *COMMON])
    assert code == 2
    assert "in both --data and --test-data" in capsys.readouterr().err
    code = main(["train", "--data", str(two_datasets["train"]), "--test-data", str(two_datasets["held"]),
                 "--test-groups", "object:mug-0", "--representation", "none", "--out", str(tmp_path / "r"), *COMMON])
    assert code == 2


@pytest.mark.slow
def test_experiment_with_held_out_dataset(two_datasets, capsys, tmp_path) -> None:
    report = tmp_path / "results.md"
    code = main(["experiment", "representations", "--data", str(two_datasets["train"]), "--test-data",
                 str(two_datasets["held"]), "--group-by", "object", "--out", str(report), "--runs", str(tmp_path / "runs"),
                 "--representations", "none,constant", "--views", "full", "--task-channel", "off", *COMMON])
    assert code == 0
    _json(capsys)
    results = json.loads(report.with_suffix(".json").read_text())
    assert {r["n_test"] for r in results["rows"]} == {two_datasets["held_n"]}
    assert results["test_families"] == ["bowl", "composite"]
    text = report.read_text()
    assert "--test-data" in text and "object families bowl, composite" in text


def test_the_report_section_replaces_only_itself() -> None:
    from runtime.commands.experiment import SECTION_BEGIN, SECTION_END, merge_section

    new = merge_section(None, "## Tactile representations\n\nv1\n", title="Results")
    assert new.startswith("# Results\n") and "v1" in new and new.count(SECTION_BEGIN) == 1
    shared = new + "\n## Fine-tuning on a shifted domain\n\ntheirs\n"
    again = merge_section(shared, "## Tactile representations\n\nv2\n", title="Results")
    assert "v2" in again and "v1" not in again and again.endswith("## Fine-tuning on a shifted domain\n\ntheirs\n")
    assert again.count(SECTION_BEGIN) == again.count(SECTION_END) == 1
    other = "# Results\n\n## Fine-tuning on a shifted domain\n\ntheirs\n"
    appended = merge_section(other, "## Tactile representations\n\nv3\n", title="Results")
    assert appended.startswith(other.rstrip()) and appended.rstrip().endswith(SECTION_END) and "v3" in appended


@pytest.mark.slow
def test_experiment_with_seeds_keeps_other_sections(two_datasets, capsys, tmp_path) -> None:
    report = tmp_path / "results.md"
    report.write_text("# Results\n\n## Fine-tuning on a shifted domain\n\nkeep me\n")
    code = main(["experiment", "representations", "--data", str(two_datasets["train"]), "--test-data",
                 str(two_datasets["held"]), "--group-by", "object", "--out", str(report), "--runs", str(tmp_path / "runs"),
                 "--representations", "none,z", "--views", "full", "--task-channel", "off", "--seeds", "0,1", *COMMON])
    assert code == 0
    summary = _json(capsys)
    results = json.loads(report.with_suffix(".json").read_text())
    assert results["seeds"] == [0, 1] and all(len(r["seeds"]) == 2 for r in results["rows"])
    for r in results["rows"]:
        errs = [s["error_rate"] for s in r["seeds"]]
        assert r["error_rate"] == pytest.approx(sum(errs) / 2)
        assert (tmp_path / "runs" / r["run"] / "seed-1" / "checkpoint.json").is_file()
    assert len(summary["overall"]) == 1 and summary["overall"][0]["seeds"] == 2
    text = report.read_text()
    assert "keep me" in text and "## Tactile representations" in text and "--seeds 0,1" in text
