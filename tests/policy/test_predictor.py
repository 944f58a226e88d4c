from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import pytest

from hal.errors import ConfigError, VtgraspError
from policy.predictor import (
    METADATA_KEY,
    GraspPredictor,
    InputShapeError,
    ModelFileError,
    ModelMetadataError,
    ModelMismatchError,
    PredictorConfig,
    PredictorError,
    read_metadata,
)
from tests.policy.conftest import ENCODER_CONFIG

REPO = Path(__file__).resolve().parents[2]


def test_scores_batches_as_probabilities(pred_trained) -> None:
    pred = GraspPredictor(pred_trained.onnx_path, encoder_config={**ENCODER_CONFIG, "task_channel": False})
    x = pred_trained.data["X"][:50]
    out = pred.predict(x)
    assert out.grasp_success.shape == (50,) and out.grasp_success.dtype == np.float32
    assert out.task_success is None and len(out) == 50
    assert np.all((out.grasp_success >= 0) & (out.grasp_success <= 1))
    # it learned: the synthetic label depends on the tactile channel
    assert np.mean((out.grasp_success >= 0.5) == pred_trained.data["y"][:50]) > 0.8
    # one sample without the batch axis, float64 input, empty batch
    assert pred.predict(x[0]).grasp_success.shape == (1,)
    np.testing.assert_allclose(pred.predict(x[:3].astype(np.float64)).grasp_success, out.grasp_success[:3], atol=1e-6)
    assert pred.predict(np.zeros((0, 2, 32, 32), np.float32)).grasp_success.shape == (0,)
    assert pred.input_shape == (2, 32, 32) and not pred.has_task_head and pred.threshold == 0.5


def test_large_batches_are_chunked_with_identical_results(pred_trained) -> None:
    x = pred_trained.data["X"][:70]
    whole = GraspPredictor(pred_trained.onnx_path, warmup_runs=0).score(x)
    chunked = GraspPredictor(pred_trained.onnx_path, warmup_runs=0, max_batch=16).score(x)
    np.testing.assert_allclose(whole, chunked, atol=1e-6)


def test_task_head(pred_trained_task) -> None:
    pred = GraspPredictor(pred_trained_task.onnx_path)
    out = pred.predict(pred_trained_task.data["X"][:20])
    assert pred.has_task_head and out.task_success is not None and out.task_success.shape == (20,)


def test_never_imports_torch(pred_trained) -> None:
    code = textwrap.dedent(
        f"""
        import sys
        import numpy as np
        from policy.predictor import GraspPredictor
        p = GraspPredictor({str(pred_trained.onnx_path)!r})
        out = p.predict(np.zeros((4, 2, 32, 32), np.float32))
        assert out.grasp_success.shape == (4,)
        heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'onnx'))
        print('HEAVY', heavy)
        """
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "HEAVY []" in res.stdout


def test_encoder_mismatch_names_the_field(pred_trained) -> None:
    runtime = {**ENCODER_CONFIG, "task_channel": False, "representation": "thickness"}
    with pytest.raises(ModelMismatchError) as info:
        GraspPredictor(pred_trained.onnx_path, encoder_config=runtime)
    err = info.value
    assert isinstance(err, ConfigError) and isinstance(err, PredictorError)
    assert err.field == "encoder_config.representation"
    assert "model 'constant', runtime 'thickness'" in str(err)
    # every difference is listed, not only the first
    runtime2 = {**runtime, "size_px": [64, 64]}
    with pytest.raises(ModelMismatchError) as info2:
        GraspPredictor(pred_trained.onnx_path, encoder_config=runtime2)
    assert len(info2.value.differences) == 2
    with pytest.raises(ModelMismatchError, match="input_shape"):
        GraspPredictor(pred_trained.onnx_path, input_shape=(3, 32, 32))


@dataclasses.dataclass(frozen=True, kw_only=True)
class _FakeEncoderConfig:
    """Stands in for perception.encoder.EncoderConfig: a later version with one more field that has a default."""

    version: int = 1
    representation: str = "constant"
    view: str = "crop"
    task_channel: bool = False
    size_px: tuple[int, int] = (32, 32)
    inpaint: bool = True  # new field, absent from the model's metadata

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["size_px"] = list(self.size_px)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> _FakeEncoderConfig:
        return cls(**{**d, "size_px": tuple(d["size_px"])})


def test_config_objects_fill_defaults_before_comparing(pred_trained) -> None:
    GraspPredictor(pred_trained.onnx_path, encoder_config=_FakeEncoderConfig(), warmup_runs=0)
    with pytest.raises(ModelMismatchError, match="inpaint"):
        GraspPredictor(pred_trained.onnx_path, encoder_config=_FakeEncoderConfig(inpaint=False), warmup_runs=0)


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros((2, 3, 32, 32), np.float32), "shape"),
        (np.zeros((2, 2, 32), np.float32), "shape"),
        (np.zeros((2, 2, 32, 31), np.float32), "shape"),
        (np.zeros((1, 2, 32, 32), np.int32), "float32"),
        ([[0.0]], "numpy array"),
        (np.full((1, 2, 32, 32), np.nan, np.float32), "NaN"),
    ],
)
def test_wrong_inputs_raise_clear_errors(pred_trained, bad: Any, message: str) -> None:
    pred = GraspPredictor(pred_trained.onnx_path, warmup_runs=0)
    with pytest.raises(InputShapeError, match=message):
        pred.predict(bad)


def test_missing_empty_and_directory_paths(tmp_path) -> None:
    with pytest.raises(ModelFileError, match="not found"):
        GraspPredictor(tmp_path / "nope.onnx")
    (tmp_path / "empty.onnx").write_bytes(b"")
    with pytest.raises(ModelFileError, match="empty"):
        GraspPredictor(tmp_path / "empty.onnx")
    with pytest.raises(ModelFileError, match="not a file"):
        GraspPredictor(tmp_path)


def test_truncated_files_never_load(pred_trained, tmp_path) -> None:
    data = pred_trained.onnx_path.read_bytes()
    cuts = sorted({1, 7, 100, len(data) // 3, len(data) // 2, len(data) - 2000, len(data) - 10, len(data) - 1})
    for cut in cuts:
        p = tmp_path / f"cut{cut}.onnx"
        p.write_bytes(data[:cut])
        with pytest.raises((ModelFileError, ModelMetadataError)) as info:
            GraspPredictor(p)
        assert isinstance(info.value, VtgraspError)


def test_corrupt_files_are_refused(pred_trained, tmp_path) -> None:
    data = bytearray(pred_trained.onnx_path.read_bytes())
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8)))
    with pytest.raises(ModelFileError):
        GraspPredictor(garbage)
    # bytes flipped inside the weights: still a parseable protobuf that onnxruntime would run, caught by the graph checksum
    flipped = bytearray(data)
    mid = len(flipped) // 2
    for i in range(mid, mid + 8):
        flipped[i] ^= 0x5A
    p = tmp_path / "flipped.onnx"
    p.write_bytes(bytes(flipped))
    with pytest.raises(ModelFileError, match="checksum|complete|onnxruntime"):
        GraspPredictor(p)


def _rewrite_metadata(src: Path, dst: Path, change) -> None:
    proto = onnx.load(str(src))
    for prop in proto.metadata_props:
        if prop.key == METADATA_KEY:
            meta = json.loads(prop.value)
            prop.value = json.dumps(change(meta)) if callable(change) else change
    onnx.save(proto, str(dst))


def test_bad_metadata(pred_trained, tmp_path) -> None:
    p = tmp_path / "m.onnx"
    _rewrite_metadata(pred_trained.onnx_path, p, lambda m: {**m, "format_version": 99})
    with pytest.raises(ModelMetadataError, match="version 99"):
        GraspPredictor(p)
    _rewrite_metadata(pred_trained.onnx_path, p, "{not json")
    with pytest.raises(ModelMetadataError, match="JSON"):
        GraspPredictor(p)
    _rewrite_metadata(pred_trained.onnx_path, p, lambda m: {**m, "inputs": [{**m["inputs"][0], "shape": ["batch", 2, 64, 64]}]})
    with pytest.raises(ModelMetadataError, match="graph input shape"):
        GraspPredictor(p)
    # unchanged metadata rewritten by onnx: still loads (the graph checksum is of the graph only)
    _rewrite_metadata(pred_trained.onnx_path, p, lambda m: m)
    assert read_metadata(p)["graph_sha256"] == read_metadata(pred_trained.onnx_path)["graph_sha256"]
    GraspPredictor(p, warmup_runs=0)


def test_predictor_config(pred_trained) -> None:
    cfg = PredictorConfig(model_path=str(pred_trained.onnx_path), warmup_runs=0, max_batch=8)
    pred = GraspPredictor.from_config(cfg, input_shape=(2, 32, 32))
    assert pred.max_batch == 8 and str(pred) == "GraspPredictor(model.onnx)"
    with pytest.raises(ConfigError):
        PredictorConfig(model_path="")
    with pytest.raises(ConfigError):
        PredictorConfig(model_path="m.onnx", intra_op_threads=0)


# ------------------------------------------------------------------------------------------------------------------------------
# issue 19: every metadata field checked (defect 3), the checksum required (11), the file size capped (9), inferences
# cancellable (16), and the one check that a model fits the runtime (check_model_fits)


@pytest.mark.parametrize("change, field", [
    (lambda m: {**m, "threshold": -1}, "threshold"),
    (lambda m: {**m, "threshold": float("nan")}, "not valid JSON"),  # json.dumps writes NaN; strict JSON refuses it
    (lambda m: {**m, "threshold": "abc"}, "threshold"),
    (lambda m: {**m, "threshold": 1.5}, "threshold"),
    (lambda m: {**m, "threshold": True}, "threshold"),
    (lambda m: {**m, "threshold": None}, "threshold"),
    (lambda m: {**m, "training": {"loss": float("inf")}}, "not valid JSON"),
    (lambda m: {**m, "format_version": True}, "format version"),
    (lambda m: {k: v for k, v in m.items() if k != "graph_sha256"}, "graph_sha256"),
    (lambda m: {**m, "graph_sha256": "abc"}, "graph_sha256"),
    (lambda m: {**m, "graph_sha256": 5}, "graph_sha256"),
    (lambda m: {**m, "inputs": [{**m["inputs"][0], "shape": ["batch", 2, 0, 32]}]}, "inputs[0].shape"),
    (lambda m: {**m, "inputs": [{**m["inputs"][0], "shape": ["batch", "2", 32, 32]}]}, "inputs[0].shape"),
    (lambda m: {**m, "inputs": [{**m["inputs"][0], "name": 7}]}, "inputs[0].name"),
    (lambda m: {**m, "inputs": m["inputs"] * 2}, "inputs"),
    (lambda m: {**m, "outputs": [{"name": "score"}]}, "outputs"),
    (lambda m: {**m, "outputs": "grasp_success"}, "outputs"),
    (lambda m: {**m, "model_config": []}, "model_config"),
    (lambda m: {**m, "channel_names": ["depth"]}, "channel_names"),
    (lambda m: {**m, "channel_names": "depth,tactile"}, "channel_names"),
    (lambda m: {**m, "encoder_config": "crop"}, "encoder_config"),
    (lambda m: {**m, "created_utc": 5}, "created_utc"),
    (lambda m: {**m, "training": [1, 2]}, "training"),
    (lambda m: {**m, "lineage": {"kind": "train"}}, "lineage"),
    (lambda m: {**m, "lineage": ["train"]}, "lineage"),
])
def test_every_bad_metadata_field_is_refused_with_its_name(pred_trained, tmp_path, change, field: str) -> None:
    p = tmp_path / "m.onnx"
    _rewrite_metadata(pred_trained.onnx_path, p, change)
    with pytest.raises(ModelMetadataError) as info:
        GraspPredictor(p, warmup_runs=0)
    assert field in str(info.value)
    with pytest.raises(ModelMetadataError):
        read_metadata(p)


def test_valid_edge_thresholds_load(pred_trained, tmp_path) -> None:
    p = tmp_path / "m.onnx"
    for t in (0, 0.0, 1, 1.0):
        _rewrite_metadata(pred_trained.onnx_path, p, lambda m, t=t: {**m, "threshold": t})
        assert GraspPredictor(p, warmup_runs=0).threshold == float(t)
    _rewrite_metadata(pred_trained.onnx_path, p, lambda m: {**m, "future_field": {"any": "thing"}})  # unknown: kept
    assert read_metadata(p)["future_field"] == {"any": "thing"}


def test_files_above_the_size_limit_are_refused_before_they_are_read(pred_trained, tmp_path) -> None:
    huge = tmp_path / "huge.onnx"
    with open(huge, "wb") as f:
        f.truncate(2 * 2**30)  # a 2 GB sparse file: refused from its size, never read into memory
    with pytest.raises(ModelFileError, match="above the limit"):
        GraspPredictor(huge)
    with pytest.raises(ModelFileError, match="above the limit"):
        read_metadata(huge)
    size = pred_trained.onnx_path.stat().st_size
    with pytest.raises(ModelFileError, match=f"{size} bytes, above the limit of {size - 1}"):
        GraspPredictor(pred_trained.onnx_path, max_file_bytes=size - 1)
    GraspPredictor(pred_trained.onnx_path, max_file_bytes=size, warmup_runs=0)


@pytest.fixture(scope="module")
def fit_models(tmp_path_factory) -> dict[str, Path]:
    from tests.runtime.daemon.helpers import export_untrained_model

    d = tmp_path_factory.mktemp("fit")
    return {"plain": export_untrained_model(d / "plain.onnx"),
            "task": export_untrained_model(d / "task.onnx", encoder={"task_channel": True}, task_head=True)}


def test_cancel_stops_an_inference_in_flight(fit_models, tmp_path) -> None:
    import threading

    from policy.predictor import InferenceCancelled
    from tests.runtime.daemon.helpers import slow_model

    pred = GraspPredictor(slow_model(fit_models["plain"], tmp_path / "slow.onnx", trips=2**40), warmup_runs=0)  # hours
    x = np.zeros((1, *pred.input_shape), np.float32)
    started = threading.Timer(0.5, pred.cancel)
    started.start()
    with pytest.raises(InferenceCancelled):
        pred.predict(x)
    with pytest.raises(InferenceCancelled):  # and later ones are refused at once
        pred.predict(x)
    started.join()
    fast = GraspPredictor(slow_model(fit_models["plain"], tmp_path / "fast.onnx", trips=3), warmup_runs=0)
    plain = GraspPredictor(fit_models["plain"], warmup_runs=0)
    assert np.array_equal(fast.score(x), plain.score(x))  # the loop is folded in times zero: same scores


def test_check_model_fits_is_the_one_check(fit_models) -> None:
    from perception.encoder import EncoderConfig
    from policy.predictor import TaskChannelUnavailableError, check_model_fits

    pred = GraspPredictor(fit_models["plain"], warmup_runs=0)
    cfg = check_model_fits(pred, task_map_available=False)  # the model's own config
    assert isinstance(cfg, EncoderConfig) and cfg.to_dict() == EncoderConfig.from_dict(pred.encoder_config).to_dict()
    assert check_model_fits(pred.metadata, cfg, task_map_available=False) == cfg  # metadata or predictor, a runtime config
    with pytest.raises(ModelMismatchError) as info:
        check_model_fits(pred, {**cfg.to_dict(), "output_width_px": 48}, task_map_available=True)
    assert info.value.field == "encoder_config.output_width_px"
    with pytest.raises(ModelMismatchError) as info:
        check_model_fits({**pred.metadata, "inputs": [{**pred.metadata["inputs"][0], "shape": ["batch", 2, 30, 41]}]},
                         task_map_available=True)
    assert info.value.field == "input_shape"
    with pytest.raises(ModelMismatchError) as info:
        check_model_fits({**pred.metadata, "encoder_config": None}, task_map_available=True)
    assert info.value.field == "encoder_config"
    task = GraspPredictor(fit_models["task"], warmup_runs=0)
    assert check_model_fits(task, task_map_available=True).task_channel
    with pytest.raises(TaskChannelUnavailableError) as info:
        check_model_fits(task, task_map_available=False)
    assert info.value.field == "task_channel" and isinstance(info.value, ConfigError)
