from __future__ import annotations

import hashlib
import json
import pathlib

import numpy as np
import pytest
import torch

from hal.errors import ConfigError
from policy.training.train import (
    CheckpointError,
    TrainConfig,
    TrainingData,
    load_checkpoint,
    predict_proba,
    split_by_group,
    train_model,
)
from tests.policy.conftest import TINY_MODEL, synthetic

FAST = {"seed": 0, "learning_rate": 3e-3, "model": TINY_MODEL}


@pytest.mark.parametrize("seed", range(4))
def test_split_never_puts_one_group_in_two_splits(seed: int) -> None:
    groups = np.random.default_rng(seed).integers(0, 25, 1000)
    s = split_by_group(groups, val_fraction=0.15, test_fraction=0.2, seed=seed)
    g = groups.astype(str)
    parts = [set(g[s.train]), set(g[s.val]), set(g[s.test])]
    assert all(parts) and not (parts[0] & parts[1]) and not (parts[0] & parts[2]) and not (parts[1] & parts[2])
    assert s.train.size + s.val.size + s.test.size == 1000
    assert s.test.size >= 0.2 * 1000 and s.val.size >= 0.15 * 1000
    again = split_by_group(groups, val_fraction=0.15, test_fraction=0.2, seed=seed)
    assert np.array_equal(s.test, again.test)


def test_split_seed_and_explicit_held_out_groups() -> None:
    groups = np.repeat([f"fam{i}" for i in range(10)], 10)
    a = split_by_group(groups, val_fraction=0.2, test_fraction=0.2, seed=0)
    b = split_by_group(groups, val_fraction=0.2, test_fraction=0.2, seed=1)
    assert a.test_groups != b.test_groups
    held = split_by_group(groups, val_fraction=0.2, test_fraction=0.2, seed=0, test_groups=["fam3", "fam7"])
    assert held.test_groups == ("fam3", "fam7") and "fam3" not in held.train_groups + held.val_groups
    with pytest.raises(ConfigError, match="at least 3"):
        split_by_group(["a", "b"] * 5, val_fraction=0.2, test_fraction=0.2, seed=0)
    with pytest.raises(ConfigError, match="not in the data"):
        split_by_group(groups, val_fraction=0.2, test_fraction=0.2, seed=0, test_groups=["nope"])


def test_learns_a_label_that_depends_on_the_input(tmp_path) -> None:
    data = TrainingData(**synthetic(600, seed=1))
    result = train_model(data, config=TrainConfig(max_epochs=8, **FAST), out_dir=tmp_path / "run")
    test = result.test_metrics
    assert test is not None and test["n"] > 50
    assert test["error_rate"] < 0.1 and test["roc_auc"] > 0.95
    # the same network on shuffled labels cannot beat chance on held-out objects
    shuffled = synthetic(600, seed=1)
    shuffled["y"] = np.random.default_rng(9).permutation(shuffled["y"])
    chance = train_model(TrainingData(**shuffled), config=TrainConfig(max_epochs=4, patience_epochs=2, **FAST))
    assert chance.test_metrics is not None and chance.test_metrics["error_rate"] > 0.3


def test_same_seed_same_weights_and_history() -> None:
    data = TrainingData(**synthetic(200, seed=2))
    a = train_model(data, config=TrainConfig(max_epochs=2, **FAST))
    b = train_model(data, config=TrainConfig(max_epochs=2, **FAST))
    for (ka, va), (kb, vb) in zip(a.model.state_dict().items(), b.model.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb)
    assert [h["val_loss"] for h in a.history] == [h["val_loss"] for h in b.history]


def test_early_stopping_and_validation_each_epoch(tmp_path) -> None:
    d = synthetic(300, seed=4)
    d["y"] = np.random.default_rng(0).integers(0, 2, 300)  # no signal: validation stops improving quickly
    progress: list[dict] = []
    res = train_model(TrainingData(**d), config=TrainConfig(max_epochs=30, patience_epochs=2, evals_per_epoch=2, **FAST),
                      out_dir=tmp_path / "run", progress=progress.append)
    t = res.metadata["training"]
    assert t["stopped_early"] and t["epochs_run"] < 30
    assert t["best_epoch"] <= t["epochs_run"] - 2
    epoch_ends = [h for h in res.history if float(h["epoch"]).is_integer()]
    assert len(epoch_ends) == t["epochs_run"]
    assert len(res.history) > len(epoch_ends)  # mid-epoch points for the error-vs-steps curve
    assert progress == res.history
    assert json.loads((tmp_path / "run" / "history.json").read_text())[-1]["step"] == res.history[-1]["step"]


def test_checkpoint_round_trip(tmp_path) -> None:
    data = TrainingData(**synthetic(200, seed=5), channel_names=("depth", "t"), encoder_config={"representation": "constant"},
                        source={"dataset": "synthetic"})
    res = train_model(data, config=TrainConfig(max_epochs=2, **FAST), out_dir=tmp_path / "run")
    model, meta = load_checkpoint(tmp_path / "run")
    p1, _ = predict_proba(res.model, data.X[:20])
    p2, _ = predict_proba(model, data.X[:20])
    np.testing.assert_array_equal(p1, p2)
    assert meta["encoder_config"] == {"representation": "constant"} and meta["channel_names"] == ["depth", "t"]
    assert meta["train_config"]["seed"] == 0 and meta["lineage"][0]["kind"] == "train"
    split = meta["training"]["split"]
    assert split["train"]["n"] + split["val"]["n"] + split["test"]["n"] == 200
    # the checkpoint file and the weights file both work as paths
    load_checkpoint(tmp_path / "run" / "checkpoint.json")
    load_checkpoint(tmp_path / "run" / "weights.pt")


def test_tampered_and_missing_checkpoints(tmp_path) -> None:
    res = train_model(TrainingData(**synthetic(150, seed=6)), config=TrainConfig(max_epochs=1, **FAST), out_dir=tmp_path / "r")
    assert res.checkpoint_dir is not None
    weights = tmp_path / "r" / "weights.pt"
    state = torch.load(weights, weights_only=True)
    state["grasp_head.bias"] += 1.0
    torch.save(state, weights)
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_checkpoint(tmp_path / "r")
    with pytest.raises(CheckpointError, match="missing"):
        load_checkpoint(tmp_path / "elsewhere")
    (tmp_path / "r" / "checkpoint.json").write_text("{")
    with pytest.raises(CheckpointError, match="JSON"):
        load_checkpoint(tmp_path / "r")


def test_pickled_code_in_a_checkpoint_is_never_run(tmp_path) -> None:
    res = train_model(TrainingData(**synthetic(150, seed=7)), config=TrainConfig(max_epochs=1, **FAST), out_dir=tmp_path / "r")
    assert res.checkpoint_dir is not None
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (pathlib.Path.touch, (marker,))

    weights = tmp_path / "r" / "weights.pt"
    state = dict(torch.load(weights, weights_only=True))
    state["payload"] = Payload()  # type: ignore[assignment]
    torch.save(state, weights)
    doc_path = tmp_path / "r" / "checkpoint.json"
    doc = json.loads(doc_path.read_text())
    doc["weights_sha256"] = hashlib.sha256(weights.read_bytes()).hexdigest()  # an attacker would fix the hash too
    doc_path.write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="weights_only"):
        load_checkpoint(tmp_path / "r")
    assert not marker.exists()


def test_task_head_is_trained_when_task_labels_exist() -> None:
    data = TrainingData(**synthetic(400, seed=8, tasks=True), channel_names=("depth", "tactile_constant", "task"))
    res = train_model(data, config=TrainConfig(max_epochs=6, **FAST))
    assert res.model.task_head is not None
    test = res.test_metrics
    assert test is not None and set(test["per_task"]) == {"carry", "pour"}
    assert test["task_success"]["n"] == test["n"]
    assert test["task_success"]["error_rate"] < 0.25  # the task label depends on the input too


def test_bad_training_inputs() -> None:
    d = synthetic(50, seed=0)
    with pytest.raises(ValueError, match="float32"):
        TrainingData(X=d["X"].astype(np.float64), y=d["y"], groups=d["groups"])
    with pytest.raises(ValueError, match="labels"):
        TrainingData(X=d["X"], y=d["y"] + 1, groups=d["groups"])
    with pytest.raises(ValueError, match="groups"):
        TrainingData(X=d["X"], y=d["y"], groups=d["groups"][:10])
    bad = d["X"].copy()
    bad[0, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        TrainingData(X=bad, y=d["y"], groups=d["groups"])
    with pytest.raises(ConfigError, match="model.depth"):
        TrainConfig(model={"depth": 3})
    with pytest.raises(ConfigError):
        TrainConfig(batch_size=0)


def test_task_head_needs_a_task_channel() -> None:
    d = synthetic(120, seed=8, tasks=True)
    no_channel = TrainingData(X=d["X"][:, :2].copy(), y=d["y"], groups=d["groups"], tasks=d["tasks"], task_y=d["task_y"])
    assert train_model(no_channel, config=TrainConfig(max_epochs=1, **FAST)).model.task_head is None
    forced = train_model(no_channel, config=TrainConfig(max_epochs=1, task_head=True, **FAST))
    assert forced.model.task_head is not None
    with pytest.raises(ConfigError, match="task-success labels"):
        train_model(TrainingData(X=d["X"], y=d["y"], groups=d["groups"]), config=TrainConfig(max_epochs=1, task_head=True, **FAST))
