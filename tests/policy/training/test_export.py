from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from policy.predictor import GraspPredictor, parse_metadata, read_metadata
from policy.training.export import build_metadata, export_onnx, extend_lineage, parity_max_abs_diff, to_onnx_bytes
from policy.training.model import GraspCNN, ModelConfig, ProbabilityWrapper
from tests.policy.conftest import ENCODER_CONFIG


@pytest.mark.parametrize("task_head", [False, True])
@pytest.mark.parametrize("seed", [11, 12])
def test_onnxruntime_matches_torch_within_1e5_on_fresh_inputs(tmp_path, task_head: bool, seed: int) -> None:
    torch.manual_seed(seed)
    model = GraspCNN(ModelConfig(in_channels=3, height_px=40, width_px=48, task_head=task_head))
    model.set_normalisation([0.6, 0.1, 0.5], [0.05, 0.3, 0.5])
    # make batch norm non-trivial, as after training
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    path = tmp_path / "m.onnx"
    export_onnx(model, path, build_metadata(model, encoder_config=ENCODER_CONFIG))
    assert parity_max_abs_diff(model, path, batch=8, seed=seed) < 1e-5
    # dynamic batch: 1 and an odd size give the same per-sample values as torch
    pred = GraspPredictor(path, warmup_runs=0)
    x = np.random.default_rng(seed + 100).standard_normal((5, 3, 40, 48)).astype(np.float32)
    with torch.inference_mode():
        ref = ProbabilityWrapper(model.eval())(torch.from_numpy(x))
    ref_grasp = (ref[0] if task_head else ref).numpy()
    np.testing.assert_allclose(pred.predict(x[:1]).grasp_success, ref_grasp[:1], atol=1e-5)
    np.testing.assert_allclose(pred.predict(x).grasp_success, ref_grasp, atol=1e-5)


def test_trained_model_parity(pred_trained) -> None:
    assert parity_max_abs_diff(pred_trained.model, pred_trained.onnx_path, batch=16, seed=5) < 1e-5


def test_metadata_inside_the_file(pred_trained) -> None:
    meta = read_metadata(pred_trained.onnx_path)
    assert meta["encoder_config"] == {**ENCODER_CONFIG, "task_channel": False}
    assert meta["inputs"] == [{"name": "x", "shape": ["batch", 2, 32, 32], "dtype": "float32", "layout": "NCHW"}]
    assert [o["name"] for o in meta["outputs"]] == ["grasp_success"]
    assert "probability" in meta["outputs"][0]["meaning"]
    assert meta["channel_names"] == ["depth", "tactile_constant"]
    norm = meta["normalisation"]["model"]
    assert norm["channel_mean"] == pytest.approx(pred_trained.model.normalisation()["channel_mean"])
    training = meta["training"]
    assert training["data"]["n"] == 400 and training["data"]["source"] == {"kind": "synthetic", "seed": 3}
    assert training["history"] and all("val_error_rate" in h for h in training["history"])
    assert {"vtgrasp", "torch", "onnx", "opset"} <= set(meta["versions"])
    kinds = [e["kind"] for e in meta["lineage"]]
    assert kinds == ["train", "export"]
    weights = (pred_trained.run_dir / "weights.pt").read_bytes()
    assert meta["lineage"][-1]["weights_sha256"] == hashlib.sha256(weights).hexdigest()


def test_extend_lineage_appends_without_touching_the_original(pred_trained) -> None:
    meta = read_metadata(pred_trained.onnx_path)
    out = extend_lineage(meta, {"kind": "finetune", "data": {"n": 12, "source": "robot"}})
    assert [e["kind"] for e in out["lineage"]] == ["train", "export", "finetune"]
    assert "created_utc" in out["lineage"][-1]
    assert len(meta["lineage"]) == 2
    with pytest.raises(ValueError):
        extend_lineage(meta, {"data": {}})


def test_graph_without_metadata_is_not_a_vtgrasp_model() -> None:
    model = GraspCNN(ModelConfig(in_channels=1, height_px=16, width_px=16))
    from policy.predictor import ModelMetadataError

    with pytest.raises(ModelMetadataError, match="no 'vtgrasp.metadata'"):
        parse_metadata(to_onnx_bytes(model))
