"""Export a trained :class:`~policy.training.model.GraspCNN` to ONNX with its metadata inside the file (training extra: torch, onnx).

The metadata is one JSON document stored in the ONNX ``metadata_props`` under :data:`METADATA_KEY` (plus the format version under
:data:`FORMAT_VERSION_KEY`), so a model file is self-describing and the robot side (:mod:`policy.predictor`, onnxruntime only)
reads it with ``InferenceSession.get_modelmeta().custom_metadata_map``. It holds:

- ``encoder_config``: the encoder config dict the inputs were built with (the runtime must use the same one),
- ``inputs`` / ``outputs``: names, shapes (``"batch"`` for the dynamic axis), dtypes, and what each output means,
- ``normalisation``: what the encoder does (from its config) and the per-channel affine step inside the graph,
- ``model_config``, ``channel_names``, ``threshold`` (the decision threshold used for error rates),
- ``training``: a summary of the training data and run (counts, split, seed, best epoch, test metrics, error-vs-steps history),
- ``versions``: vtgrasp, torch, onnx, numpy, opset,
- ``lineage``: a list of provenance entries, oldest first; training writes the first, fine-tuning appends with
  :func:`extend_lineage`.

Uses the TorchScript-based exporter (``dynamo=False``): the torch.export-based one needs ``onnxscript``, which is not a dependency,
and this network (convolutions, batch norm, linear) exports exactly with the classic exporter at opset 17.
"""

from __future__ import annotations

import copy
import io
import json
import logging
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch

from hal.digest import file_sha256
from policy.metrics import json_safe
from policy.predictor import FORMAT, FORMAT_VERSION, FORMAT_VERSION_KEY, METADATA_KEY, graph_sha256
from policy.training.model import INPUT_NAME, TASK_OUTPUT, GraspCNN, ModelConfig, ProbabilityWrapper, output_names
from policy.training.provenance import OPSET, utc_now, versions
from policy.training.train import load_checkpoint, weights_path

log = logging.getLogger(__name__)

OUTPUT_MEANINGS = {
    "grasp_success": "probability in [0, 1] that the grasp lifts the object and holds it through the lift (sigmoid of the grasp head)",
    TASK_OUTPUT: "probability in [0, 1] that the grasp is compatible with the task of the encoder's task channel (sigmoid of the "
    "task head); only meaningful when the input has a task channel",
}


def build_metadata(
    model: GraspCNN,
    *,
    encoder_config: Mapping[str, Any] | None,
    training: Mapping[str, Any] | None = None,
    lineage: list[dict[str, Any]] | None = None,
    threshold: float = 0.5,
) -> dict[str, Any]:
    """The metadata document for ``model`` (see the module docstring). ``lineage`` defaults to one ``export`` entry."""
    cfg = model.config
    c, h, w = cfg.input_shape
    enc = json.loads(json.dumps(dict(encoder_config))) if encoder_config is not None else None
    outputs = [
        {"name": name, "shape": ["batch"], "dtype": "float32", "meaning": OUTPUT_MEANINGS[name]} for name in output_names(cfg)
    ]
    norm = model.normalisation()
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "created_utc": utc_now(),
        "encoder_config": enc,
        "channel_names": list(cfg.channel_names),
        "inputs": [{"name": INPUT_NAME, "shape": ["batch", c, h, w], "dtype": "float32", "layout": "NCHW"}],
        "outputs": outputs,
        "normalisation": {
            "encoder": "applied by the encoder before the network, as its config says (encoder_config)",
            "model": {
                "applied": "inside the graph, first: x_c = (x_c - channel_mean[c]) / channel_std[c]",
                **norm,
            },
        },
        "model_config": cfg.to_dict(),
        "threshold": float(threshold),
        "training": json_safe(json.loads(json.dumps(dict(training or {}), default=_json_default))),  # NaN -> null: strict JSON
        "versions": versions(),
        "lineage": list(lineage) if lineage is not None else [{"kind": "export", "created_utc": utc_now()}],
    }


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def extend_lineage(metadata: Mapping[str, Any], entry: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``metadata`` with ``entry`` (e.g. ``{"kind": "finetune", "data": {...}, "parent_sha256": ...}``) appended to its
    lineage and a ``created_utc`` added to the entry when it has none. Fine-tuning exports its model with the result."""
    out = copy.deepcopy(dict(metadata))
    item = dict(entry)
    if "kind" not in item:
        raise ValueError("a lineage entry needs a 'kind' (e.g. 'train', 'finetune')")
    item.setdefault("created_utc", utc_now())
    out["lineage"] = [*out.get("lineage", []), item]
    return out


def to_onnx_bytes(model: GraspCNN) -> bytes:
    """The ONNX graph of ``model`` (eval mode, sigmoid outputs, dynamic batch axis), without metadata."""
    model = model.eval()
    wrapper = ProbabilityWrapper(model).eval()
    names = output_names(model.config)
    dummy = torch.zeros(2, *model.config.input_shape, dtype=torch.float32)
    buf = io.BytesIO()
    dynamic = {INPUT_NAME: {0: "batch"}, **{n: {0: "batch"} for n in names}}
    with warnings.catch_warnings():
        # The classic exporter announces its own deprecation on every call; the choice is documented above.
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", message=".*legacy TorchScript-based ONNX export.*")
        torch.onnx.export(
            wrapper,
            (dummy,),
            buf,  # type: ignore[arg-type]  # a file-like object is accepted (documented), not in the annotation
            input_names=[INPUT_NAME],
            output_names=names,
            dynamic_axes=dynamic,
            opset_version=OPSET,
            do_constant_folding=True,
            dynamo=False,
        )
    return buf.getvalue()


def export_onnx(model: GraspCNN, out_path: str | Path, metadata: Mapping[str, Any]) -> dict[str, Any]:
    """Write ``model`` to ``out_path`` (atomically: temp file + rename) with ``metadata`` embedded, plus ``graph_sha256`` (the
    checksum of the graph bytes, which the predictor verifies). Returns the metadata as written."""
    proto = onnx.load_from_string(to_onnx_bytes(model))
    del proto.metadata_props[:]
    meta = dict(metadata)
    meta["graph_sha256"] = graph_sha256(proto.SerializeToString())
    doc = json.dumps(meta, sort_keys=True, default=_json_default)
    for key, value in ((METADATA_KEY, doc), (FORMAT_VERSION_KEY, str(FORMAT_VERSION))):
        prop = proto.metadata_props.add()
        prop.key, prop.value = key, value
    proto.producer_name = "vtgrasp"
    proto.producer_version = str(metadata.get("versions", {}).get("vtgrasp", ""))
    proto.doc_string = "vtgrasp grasp-success predictor; metadata JSON under metadata_props['vtgrasp.metadata']"
    onnx.checker.check_model(proto)
    data = proto.SerializeToString()
    if graph_sha256(data) != meta["graph_sha256"]:
        raise RuntimeError("the graph serialised differently once metadata was added; cannot record its checksum")
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(out)
    log.info("exported %s (%d bytes, inputs %s)", out, out.stat().st_size, model.config.input_shape)
    return meta


def export_checkpoint(checkpoint: str | Path, out_path: str | Path) -> dict[str, Any]:
    """Export a training checkpoint (:func:`policy.training.train.load_checkpoint`) to ONNX; returns the metadata written.

    The lineage is the checkpoint's lineage (training, and any fine-tuning) with the checkpoint's weights hash recorded in an
    ``export`` entry, so a model file can be traced back to the exact weights it came from.
    """
    model, meta = load_checkpoint(checkpoint)
    lineage = list(meta.get("lineage", []))
    lineage.append({"kind": "export", "created_utc": utc_now(), "weights_sha256": file_sha256(weights_path(checkpoint))})
    metadata = build_metadata(
        model,
        encoder_config=meta.get("encoder_config"),
        training=meta.get("training"),
        lineage=lineage,
        threshold=float(meta.get("threshold", 0.5)),
    )
    return export_onnx(model, out_path, metadata)


def parity_max_abs_diff(model: GraspCNN, onnx_path: str | Path, *, batch: int = 8, seed: int = 0) -> float:
    """Largest absolute difference between torch (eval, sigmoid) and onnxruntime outputs on fresh random inputs."""
    from policy.predictor import GraspPredictor

    rng = np.random.default_rng(seed)
    x = rng.standard_normal((batch, *model.config.input_shape)).astype(np.float32)
    with torch.inference_mode():
        out = ProbabilityWrapper(model.eval())(torch.from_numpy(x))
    ref = [out] if isinstance(out, torch.Tensor) else list(out)
    pred = GraspPredictor(onnx_path, warmup_runs=0)
    got = pred.predict(x)
    diffs = [float(np.max(np.abs(ref[0].numpy() - got.grasp_success)))]
    if got.task_success is not None:
        diffs.append(float(np.max(np.abs(ref[1].numpy() - got.task_success))))
    return max(diffs)


def model_config_of(metadata: Mapping[str, Any]) -> ModelConfig:
    return ModelConfig.from_dict(dict(metadata["model_config"]))
