"""What every trained or exported model records about how it was made: when (UTC) and with which library versions.

Its own module so that training (:mod:`policy.training.train`) and export (:mod:`policy.training.export`) both use it without importing each
other. Training side: imports torch and onnx.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
from typing import Any

import numpy as np
import onnx
import torch

OPSET = 17  # the ONNX opset every export uses (onnxruntime >= 1.17 runs it)


def utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def versions() -> dict[str, Any]:
    return {
        "vtgrasp": importlib.metadata.version("vtgrasp"),
        "torch": torch.__version__,
        "onnx": onnx.__version__,
        "numpy": np.__version__,
        "opset": OPSET,
    }


__all__ = ["OPSET", "utc_now", "versions"]
