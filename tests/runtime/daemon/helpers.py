"""Shared helpers of the daemon and selection tests: small untrained models exported in the shipped format, and waits."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

# A small full-view encoder: the network input is cheap to build and to score (the daemon reads it from the model).
SMALL_ENCODER: dict[str, Any] = {"representation": "constant", "view": "full", "output_height_px": 30, "output_width_px": 40}


def export_untrained_model(path: Path, *, encoder: dict[str, Any] | None = None, task_head: bool = False,
                           threshold: float = 0.5, seed: int = 0) -> Path:
    """An untrained GraspCNN exported with the predictor engineer's policy.training.export (needs torch: tests only)."""
    import torch

    from perception.encoder import EncoderConfig
    from policy.training.export import build_metadata, export_onnx
    from policy.training.model import GraspCNN, ModelConfig

    enc = EncoderConfig.from_dict({**SMALL_ENCODER, **(encoder or {})})
    c = len(enc.channel_names)
    torch.manual_seed(seed)
    model = GraspCNN(ModelConfig(in_channels=c, height_px=enc.output_height_px, width_px=enc.output_width_px,
                                 task_head=task_head, widths=(4, 8), hidden=8, dropout=0.0, channel_names=enc.channel_names))
    export_onnx(model.eval(), path, build_metadata(model, encoder_config=enc.to_dict(), threshold=threshold))
    return path


def eventually(predicate: Callable[[], bool], *, timeout_s: float = 30.0, poll_s: float = 0.02) -> None:
    """Wait for a condition reached by another thread or process (a safety bound, not a timing assertion)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached within the safety bound"
        time.sleep(poll_s)


def rewrite_metadata(src: Path, dst: Path, change: Callable[[dict[str, Any]], dict[str, Any]] | str) -> Path:
    """A copy of the model ``src`` whose metadata JSON is ``change(metadata)`` (written with Python's json, so NaN
    stays NaN) or the raw text ``change``; the graph is untouched (its checksum still matches)."""
    import json

    import onnx

    from policy.predictor import METADATA_KEY

    proto = onnx.load(str(src))
    for prop in proto.metadata_props:
        if prop.key == METADATA_KEY:
            prop.value = change if isinstance(change, str) else json.dumps(change(json.loads(prop.value)))
    onnx.save(proto, str(dst))
    return dst


def slow_model(src: Path, dst: Path, *, trips: int) -> Path:
    """A valid copy of ``src`` whose every inference runs an ONNX Loop of ``trips`` iterations first, folded into the
    output times zero (the scores are unchanged): a model whose warm-up takes as long as one wants. The loop's start
    value depends on the input, so onnxruntime cannot fold it away at load; the graph checksum is recomputed."""
    import json

    import numpy as np
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    from policy.predictor import METADATA_KEY, graph_sha256

    proto = onnx.load(str(src))
    g = proto.graph
    out = g.output[0].name  # grasp_success
    for node in g.node:
        node.output[:] = [f"{out}_raw" if o == out else o for o in node.output]
    body = helper.make_graph(
        [helper.make_node("Identity", ["cond_in"], ["cond_out"]), helper.make_node("Add", ["v_in", "one"], ["v_out"])],
        "spin", [helper.make_tensor_value_info("i", TensorProto.INT64, []),
                 helper.make_tensor_value_info("cond_in", TensorProto.BOOL, []),
                 helper.make_tensor_value_info("v_in", TensorProto.FLOAT, [])],
        [helper.make_tensor_value_info("cond_out", TensorProto.BOOL, []),
         helper.make_tensor_value_info("v_out", TensorProto.FLOAT, [])],
        [numpy_helper.from_array(np.array(1.0, dtype=np.float32), "one")])
    g.initializer.extend([numpy_helper.from_array(np.array(trips, dtype=np.int64), "spin_trips"),
                          numpy_helper.from_array(np.array(True), "spin_cond"),
                          numpy_helper.from_array(np.array(0.0, dtype=np.float32), "spin_zero")])
    in_name = g.input[0].name
    g.node.extend([
        helper.make_node("ReduceSum", [in_name], ["spin_sum"], keepdims=0),
        helper.make_node("Mul", ["spin_sum", "spin_zero"], ["spin_start"]),
        helper.make_node("Loop", ["spin_trips", "spin_cond", "spin_start"], ["spin_end"], body=body),
        helper.make_node("Mul", ["spin_end", "spin_zero"], ["spin_nothing"]),
        helper.make_node("Add", [f"{out}_raw", "spin_nothing"], [out]),
    ])
    del proto.metadata_props[:]
    digest = graph_sha256(proto.SerializeToString())
    meta = json.loads(next(p.value for p in onnx.load(str(src)).metadata_props if p.key == METADATA_KEY))
    meta["graph_sha256"] = digest
    for key, value in ((METADATA_KEY, json.dumps(meta)),):
        prop = proto.metadata_props.add()
        prop.key, prop.value = key, value
    onnx.checker.check_model(proto)
    data = proto.SerializeToString()
    assert graph_sha256(data) == digest
    dst.write_bytes(data)
    return dst
