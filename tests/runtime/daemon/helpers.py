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
    """An untrained GraspCNN exported with the predictor engineer's policy.export (needs torch: tests only)."""
    import torch

    from perception.encoder import EncoderConfig
    from policy.export import build_metadata, export_onnx
    from policy.model import GraspCNN, ModelConfig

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
