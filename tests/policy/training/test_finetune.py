"""Fine-tuning on logged grasps (policy.training.finetune, vtgrasp finetune), end to end on small generated logs.

The base model is trained on a sim-style dataset where a grasp holds when at least 6 taxels touch; the "real" logs are
daemon-style (one observation per request, gripper-detection labels, sessions) from a shifted domain where it takes 9.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from policy.training.finetune import FinetuneConfig, FinetuneError, finetune, load_base, load_logs, model_from_onnx
from runtime.cli import main
from tests.policy.conftest import SMALL_ENCODER, write_grasp_dataset
from tests.policy.dataset.helpers import column, execute, flip_byte_of

TINY = {"widths": [8, 16], "hidden": 16, "dropout": 0.0}
OBJECTS = [f"{fam}-{i}" for fam in ("mug", "box", "bottle", "bowl") for i in range(4)]


def write_log(path: Path, *, requests: int = 48, per_request: int = 3, min_contacts: int = 9, seed: int = 7,
              unlabelled_every: int = 0) -> dict[str, Any]:
    """A daemon-style log: per request one observation ("real", one object, a session in its meta) and ``per_request``
    attempts labelled by gripper detection (held iff at least ``min_contacts`` taxels touch); every ``unlabelled_every``-th
    attempt is unlabelled (a grasp the model rejected)."""
    from hal.geometry import make_pose
    from policy.dataset import DatasetWriter, Labels, LabelSource, ObjectInfo
    from policy.dataset import synthetic as syn

    rng = np.random.default_rng(seed)
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # wrist +y (approach) = world -z
    out: dict[str, Any] = {"ids": [], "unlabelled": [], "success": []}
    k = 0
    with DatasetWriter(path) as w:
        for r in range(requests):
            name = OBJECTS[r % len(OBJECTS)]
            obs = syn.observation(rng, scene_id=f"real-s{r % 3}-{r:03d}", height=48, width=64, source="real")
            obs = dataclasses.replace(obs, objects=(ObjectInfo(object_id=name, family=name.split("-")[0],
                                                               T_world_object=np.eye(4)),),
                                      meta={"session": f"s{r % 3}", "job": f"j{r}"})
            oid = w.add_observation(obs)
            for _ in range(per_request):
                k += 1
                a = syn.attempt(rng, oid, with_prediction=False)
                T = make_pose(R, [rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08), 0.2])
                ok = int(a.tactile.contact.sum()) >= min_contacts
                task = str(rng.choice(syn.TASKS))
                if unlabelled_every and k % unlabelled_every == 0:
                    labels = Labels.unlabelled(task=task)
                else:
                    labels = Labels(grasp_success=ok, source=LabelSource.GRIPPER_DETECTION, task=task)
                a = dataclasses.replace(a, T_world_wrist=T, T_world_wrist_actual=T, labels=labels,
                                        meta={"session": f"s{r % 3}", "object_id": name})
                aid = w.add_attempt(a)
                out["ids"].append(aid)
                out["success"].append(ok)
                if labels.grasp_success is None:
                    out["unlabelled"].append(aid)
    return out


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from policy.inputs import load_training_data
    from policy.training.export import export_checkpoint
    from policy.training.train import TrainConfig, train_model

    tmp = tmp_path_factory.mktemp("ft_base")
    write_grasp_dataset(tmp / "sim", scenes=24, seed=0)
    data = load_training_data(tmp / "sim", SMALL_ENCODER)
    train_model(data, config=TrainConfig(max_epochs=8, learning_rate=3e-3, model=TINY), out_dir=tmp / "run")
    export_checkpoint(tmp / "run", tmp / "base.onnx")
    return {"run": tmp / "run", "onnx": tmp / "base.onnx", "sim": tmp / "sim", "tmp": tmp}


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    path = tmp_path_factory.mktemp("ft_logs") / "log"
    return path, write_log(path, unlabelled_every=10)


def _json(capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_an_onnx_base_is_rebuilt_exactly(base: dict[str, Path]) -> None:
    from policy.predictor import GraspPredictor
    from policy.training.train import load_checkpoint

    rebuilt, meta = model_from_onnx(base["onnx"])
    trained, _ = load_checkpoint(base["run"])
    x = np.random.default_rng(1).standard_normal((16, *rebuilt.config.input_shape)).astype(np.float32)
    with torch.inference_mode():
        a = torch.sigmoid(rebuilt(torch.from_numpy(x))[0]).numpy()
        b = torch.sigmoid(trained(torch.from_numpy(x))[0]).numpy()
    assert np.max(np.abs(a - b)) < 1e-5
    assert np.max(np.abs(a - GraspPredictor(base["onnx"], warmup_runs=0).score(x))) < 1e-5
    assert meta["encoder_config"]["output_height_px"] == SMALL_ENCODER["output_height_px"]
    assert [e["kind"] for e in meta["lineage"]] == ["train", "export"]


def test_an_onnx_file_that_is_not_this_network_is_refused(base: dict[str, Path], tmp_path: Path) -> None:
    import onnx

    proto = onnx.load(str(base["onnx"]))
    meta = json.loads(next(p.value for p in proto.metadata_props if p.key == "vtgrasp.metadata"))
    meta["model_config"]["widths"] = [8, 16, 32]  # one convolution stage more than the graph has
    next(p for p in proto.metadata_props if p.key == "vtgrasp.metadata").value = json.dumps(meta)
    bad = tmp_path / "bad.onnx"
    onnx.save(proto, str(bad))
    with pytest.raises(FinetuneError, match="convolutions"):
        model_from_onnx(bad)


def test_corrupt_and_unlabelled_attempts_are_skipped_and_counted(base: dict[str, Path], tmp_path: Path) -> None:
    truth = write_log(tmp_path / "log", requests=12, unlabelled_every=5)
    db = tmp_path / "log" / "dataset.sqlite"
    execute(db, "PRAGMA wal_checkpoint(TRUNCATE)")
    victim = next(i for i in truth["ids"] if i not in truth["unlabelled"])
    flip_byte_of(db, column(db, "SELECT joint_positions_rad FROM attempts WHERE id = ?", (victim,)))  # bit rot in an attempt
    obs_victim = 4  # the depth image of one request: its 3 attempts are lost with it
    lost_with_obs = [i for i in truth["ids"][9:12] if i not in truth["unlabelled"]]
    flip_byte_of(db, column(db, "SELECT depth_m FROM observations WHERE id = ?", (obs_victim,)))
    got = load_logs([tmp_path / "log"], load_base(base["run"]).encoder_config)
    c = got.counts()
    assert c["attempts"] == 36
    assert c["unlabelled"] == len(truth["unlabelled"]) == 7
    assert c["corrupt"] == 1 + len(lost_with_obs)
    assert c["used"] == 36 - 7 - 1 - len(lost_with_obs) == len(got)
    assert c["skipped"] == 36 - c["used"]
    assert c["label_sources"] == {"gripper_detection": c["used"]}
    assert victim not in got.attempt_ids and not set(lost_with_obs) & set(got.attempt_ids)
    assert {r["table"] for r in got.logs[0]["corrupt_records"]} == {"attempts", "observations"}
    want = [int(s) for i, s in zip(truth["ids"], truth["success"], strict=True) if i in set(got.attempt_ids)]
    assert got.data.y.tolist() == want


def test_finetune_cli_end_to_end(base: dict[str, Path], logs: tuple[Path, dict[str, Any]], tmp_path: Path, capsys) -> None:
    from hal.digest import file_sha256
    from policy.predictor import GraspPredictor, read_metadata
    from policy.training.export import parity_max_abs_diff
    from policy.training.train import load_checkpoint

    log_dir, truth = logs
    out = tmp_path / "ft"
    code = main(["finetune", "--logs", str(log_dir), "--base", str(base["onnx"]), "--out", str(out), "--epochs", "12",
                 "--lr", "3e-3", "--seed", "1"])
    assert code == 0
    res = _json(capsys)
    assert res["counts"]["unlabelled"] == len(truth["unlabelled"]) and res["counts"]["corrupt"] == 0
    assert res["counts"]["used"] == len(truth["ids"]) - len(truth["unlabelled"])
    split = res["split"]
    assert split["train"]["n"] + split["val"]["n"] + split["held_out"]["n"] == res["counts"]["used"]
    for name in ("weights.pt", "checkpoint.json", "history.json", "model.onnx", "report.json"):
        assert (out / name).is_file(), name
    # the exported model passes the parity test and opens on the robot side with the base's encoder config
    model, ckpt = load_checkpoint(out)
    assert parity_max_abs_diff(model, out / "model.onnx", batch=8, seed=3) <= 1e-5
    pred = GraspPredictor(out / "model.onnx", encoder_config=read_metadata(base["onnx"])["encoder_config"])
    # the lineage: the base model's, then the fine-tuning (base and logs used), then the export
    meta = read_metadata(out / "model.onnx")
    assert [e["kind"] for e in meta["lineage"]] == ["train", "export", "finetune", "export"]
    ft = meta["lineage"][2]
    assert ft["base"]["path"] == str(base["onnx"]) and ft["base"]["sha256"] == file_sha256(base["onnx"])
    assert ft["base"]["kind"] == "onnx"
    assert [(lg["path"], lg["used"], lg["unlabelled"]) for lg in ft["logs"]] == [
        (str(log_dir), res["counts"]["used"], len(truth["unlabelled"]))]
    assert ft["attempts_used"] == res["counts"]["used"] and len(ft["attempt_uids_sha256"]) == 64
    assert ft["attempts_trained_on"] == split["train"]["n"] + split["val"]["n"]
    assert meta["lineage"][3]["weights_sha256"] == file_sha256(out / "weights.pt")
    assert ckpt["lineage"] == meta["lineage"][:3]
    assert pred.metadata["training"]["finetune"]["held_out"] == res["held_out"]
    # the held-out report: base and fine-tuned model on the same held-out logged attempts, none of them trained on
    report = json.loads((out / "report.json").read_text())
    held = set(report["split"]["held_out"]["group_ids"])
    assert held and all(g.startswith("object:") for g in held)
    assert report["held_out"]["before"]["n"] == report["held_out"]["after"]["n"] == split["held_out"]["n"]
    # the shift (9 contacts instead of 6) is learnt: the held-out error rate drops
    assert res["held_out"]["after"]["error_rate"] < res["held_out"]["before"]["error_rate"]


def test_sim_data_joins_training_only_and_frozen_parts_stay(base: dict[str, Path], logs: tuple[Path, dict[str, Any]],
                                                            tmp_path: Path) -> None:
    from policy.inputs import load_training_data

    b = load_base(base["run"])
    got = load_logs([logs[0]], b.encoder_config, group_by="session")
    sim = load_training_data(base["sim"], b.encoder_config)
    cfg = FinetuneConfig(max_epochs=2, freeze=("features",), group_by="session", held_out_groups=("session:s2",),
                         val_fraction=0.3, sim_weight=0.25)
    r = finetune(b, got, config=cfg, sim=sim, out_dir=None)
    assert r.report["split"]["sim_train"] == len(sim)
    assert r.report["split"]["held_out"]["group_ids"] == ["session:s2"]
    held = got.data.groups[r.split.test]
    assert set(held.tolist()) == {"session:s2"} and r.split.test.size == int(np.sum(got.data.groups == "session:s2"))
    assert r.report["held_out"]["before"]["n"] == r.split.test.size  # sim samples are never scored
    before, after = b.model.state_dict(), r.model.state_dict()
    for name in before:
        same = torch.equal(before[name], after[name])
        if name.startswith("features.") or "running" in name or "num_batches" in name:
            assert same, f"{name} is frozen (or a batch-norm statistic) and changed"
    assert not torch.equal(before["trunk.1.weight"], after["trunk.1.weight"])
    assert r.report["frozen_parameters"] and all(n.startswith("features.") for n in r.report["frozen_parameters"])


def test_a_whole_log_can_be_the_held_out_part(base: dict[str, Path], logs: tuple[Path, dict[str, Any]], tmp_path: Path,
                                              capsys) -> None:
    other = tmp_path / "day2"
    truth = write_log(other, requests=12, seed=11)  # another session: only scored, never trained on
    code = main(["finetune", "--logs", str(logs[0]), "--held-out-logs", str(other), "--base", str(base["run"]),
                 "--out", str(tmp_path / "o"), "--epochs", "2"])
    assert code == 0
    res = _json(capsys)
    assert res["split"]["held_out"]["n"] == len(truth["ids"]) == 36
    assert res["split"]["train"]["n"] + res["split"]["val"]["n"] == res["counts"]["used"] - 36
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert report["config"]["held_out_logs"] == [str(other)]
    assert [e["path"] for e in report["logs"]] == [str(logs[0]), str(other)]


def test_nothing_to_finetune_on_exits_2(base: dict[str, Path], tmp_path: Path, capsys) -> None:
    write_log(tmp_path / "unlabelled", requests=4, unlabelled_every=1)
    code = main(["finetune", "--logs", str(tmp_path / "unlabelled"), "--base", str(base["run"]), "--out", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err
    assert "no logged attempt could be used" in err and '"unlabelled": 12' in err
    write_log(tmp_path / "one_object", requests=2)  # 2 objects: too few for train, validation and held-out groups
    code = main(["finetune", "--logs", str(tmp_path / "one_object"), "--base", str(base["run"]), "--out", str(tmp_path / "o")])
    assert code == 2 and "cannot hold out part of the logs" in capsys.readouterr().err
    code = main(["finetune", "--logs", str(tmp_path / "missing"), "--base", str(base["run"]), "--out", str(tmp_path / "o")])
    assert code == 2 and "error:" in capsys.readouterr().err
    assert not (tmp_path / "o" / "model.onnx").exists()


def test_the_daemon_swaps_to_a_finetuned_model_only_if_it_validates_and_keeps_the_old_one(
        base: dict[str, Path], logs: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    from policy.predictor import PredictorError
    from runtime.daemon.config import sim_config
    from runtime.daemon.service import DaemonService, ModelNotFound, ModelRejected

    out = tmp_path / "ft"
    b = load_base(base["onnx"])
    finetune(b, load_logs([logs[0]], b.encoder_config), config=FinetuneConfig(max_epochs=1), out_dir=out)
    svc = DaemonService(sim_config({"model": {"path": str(base["onnx"])}, "log": {"dir": str(tmp_path / "dlog")}}))
    with pytest.raises(ModelNotFound):
        svc.rollback_model()  # nothing to fall back to yet
    info = svc.swap_model(str(out / "model.onnx"))
    assert info["path"] == str((out / "model.onnx").resolve()) and info["fallback"]["path"] == str(base["onnx"].resolve())
    assert [e["kind"] for e in info["lineage"]] == ["train", "export", "finetune", "export"]
    broken = tmp_path / "broken.onnx"
    broken.write_bytes((out / "model.onnx").read_bytes()[:-100])  # truncated: does not validate
    with pytest.raises(ModelRejected):
        svc.swap_model(str(broken))
    assert svc.model_info()["path"] == info["path"]  # refused: the fine-tuned model stays, with its fallback
    assert svc.rollback_model()["path"] == str(base["onnx"].resolve())
    assert svc.rollback_model()["path"] == info["path"]  # and forward again
    fine = svc.model
    svc._model_failed(fine, PredictorError("inference failed on a batch of (1, 2, 24, 32)"))  # what the worker does
    assert svc.model_info()["path"] == str(base["onnx"].resolve()) and svc.previous_model is fine
