"""The grasp-success CNN (torch; the training extra). Inference on the robot goes through ONNX (:mod:`policy.predictor`).

Input: one float32 tensor ``(B, C, H, W)`` laid out exactly as the encoder builds it (:mod:`perception.encoder`): channel 0 is depth,
then the tactile channels of the chosen representation (none: 0, constant / z / thickness: 1, normal: 3), then the task channel
when the encoder has one. Outputs: the logit of grasp success ``(B,)`` and, when ``task_head`` is set, the logit of task success
``(B,)``. The exported graph (:mod:`policy.training.export`) applies the sigmoid, so ONNX outputs are probabilities.

Architecture, and why:

- **Per-channel normalisation inside the network** (``channel_mean`` / ``channel_std`` buffers, fitted on the training split): the
  encoder's own depth normalisation leaves channels on different scales (metres, kPa-free blobs, unit normals scaled by thickness);
  putting the affine step in the graph means the ONNX file cannot be run with the wrong statistics. It is folded into the stem
  convolution's weights (see ``forward``), so it costs nothing at inference (as separate Sub/Div nodes it was a third of the
  batch-64 time).
- **A small VGG-like stack of 3x3 convolutions with batch norm**, the shape of the Dex-Net 2.0 GQ-CNN the paper builds on
  ("augment the first and last layers") but about 50x narrower: a stride-2 stem of ``widths[0]`` filters, then one stage per further
  width (a stride-2 3x3 convolution, then a 3x3 convolution), and extra stride-2 stages of the last width until the map is at most
  ``max_final_px`` on each side. Inputs of 96 pixels and more per side (the encoder's 120x160 default) get a 5x5 stem at
  stride 4 instead of 3x3 at stride 2, so no full-resolution feature map is ever stored and every later layer costs a quarter
  (blobs are several pixels wide after the encoder's blur, so nothing is lost). Cost with the defaults: about 8 MMAC per grasp
  at 64x64 and about 11 MMAC at 5x120x160 (:func:`macs_per_sample`), so thousands of grasps train in
  minutes on a 2-core CPU and a batch of 64 scores in a few milliseconds with onnxruntime. Batch norm folds into the
  convolutions at export, so it is free at inference.
- **Flatten, not global pooling**, before the fully-connected layer: where a contact sits relative to the depth edges (left jaw vs
  right jaw, on the rim vs on the handle) is the information the tactile channels add, and global pooling would discard it.
- **Two heads on one trunk**: grasp success is trained on every attempt; task success only on attempts that carry a task label
  (masked loss, :mod:`policy.training.train`), so the task head never degrades the grasp head when labels are sparse.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from hal.config import check_int, check_positive, check_range
from hal.errors import ConfigError

GRASP_OUTPUT = "grasp_success"
TASK_OUTPUT = "task_success"
INPUT_NAME = "x"
STRIDE4_MIN_PX = 96


@dataclass(frozen=True, kw_only=True)
class ModelConfig:
    """Architecture of :class:`GraspCNN`; stored in every checkpoint and exported model so the network can be rebuilt."""

    in_channels: int  # C of the encoder's input_shape: depth + tactile channels (+ task channel)
    height_px: int  # H of the encoder's input_shape; fixed, so the flattened feature size is known
    width_px: int  # W of the encoder's input_shape
    task_head: bool = False  # add the task-success head (only meaningful with an encoder task channel)
    widths: tuple[int, ...] = (16, 32, 64)  # filters of the stem, then of each stride-2 stage
    max_final_px: int = 8  # extra stride-2 stages are added until the feature map is at most this on each side
    # stride of the stem convolution (3x3 at stride 2, 5x5 at stride 4); None = automatic: 4 when the smaller input side is
    # at least STRIDE4_MIN_PX (the encoder's 120x160 default: a quarter of the cost of every later layer), else 2 (small crops
    # such as Dex-Net's 32x32 keep their detail)
    stem_stride: int | None = None
    hidden: int = 64  # units of the fully-connected layer shared by the heads
    dropout: float = 0.2  # dropout before the heads; training only
    channel_names: tuple[str, ...] = field(default_factory=tuple)  # the encoder's channel names, for metadata and errors

    def __post_init__(self) -> None:
        for name in ("in_channels", "height_px", "width_px", "hidden", "max_final_px"):
            value = getattr(self, name)
            check_int(name, value)
            check_positive(name, value)
        if self.height_px < 8 or self.width_px < 8:
            raise ConfigError("height_px/width_px", f"input must be at least 8x8 pixels, got {self.height_px}x{self.width_px}")
        if not self.widths or any(isinstance(w, bool) or not isinstance(w, int) or w <= 0 for w in self.widths):
            raise ConfigError("widths", f"must be a non-empty tuple of positive integers, got {self.widths!r}")
        check_range("dropout", self.dropout, 0.0, 0.9)
        if self.stem_stride is None:
            object.__setattr__(self, "stem_stride", 4 if min(self.height_px, self.width_px) >= STRIDE4_MIN_PX else 2)
        elif self.stem_stride not in (2, 4) or isinstance(self.stem_stride, bool):
            raise ConfigError("stem_stride", f"must be 2, 4 or null (automatic), got {self.stem_stride!r}")
        if self.channel_names and len(self.channel_names) != self.in_channels:
            raise ConfigError(
                "channel_names", f"has {len(self.channel_names)} names for {self.in_channels} input channels: {self.channel_names}"
            )

    @property
    def input_shape(self) -> tuple[int, int, int]:
        return (self.in_channels, self.height_px, self.width_px)

    def to_dict(self) -> dict[str, Any]:
        return {
            "in_channels": self.in_channels,
            "height_px": self.height_px,
            "width_px": self.width_px,
            "task_head": self.task_head,
            "widths": list(self.widths),
            "max_final_px": self.max_final_px,
            "stem_stride": self.stem_stride,
            "hidden": self.hidden,
            "dropout": self.dropout,
            "channel_names": list(self.channel_names),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        from hal.config import config_from_dict

        return config_from_dict(cls, d, path="model_config")


def _conv_bn_relu(c_in: int, c_out: int, *, stride: int, kernel: int = 3) -> list[nn.Module]:
    return [
        nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    ]


def _out_px(px: int, stride: int) -> int:
    # 3x3 convolution, padding 1: ceil(px / stride)
    return math.ceil(px / stride)


class GraspCNN(nn.Module):
    """See the module docstring. ``forward`` returns logits: ``(grasp (B,), task (B,) or None)``."""

    channel_mean: torch.Tensor
    channel_std: torch.Tensor

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        c, h, w = config.input_shape
        self.register_buffer("channel_mean", torch.zeros(c))
        self.register_buffer("channel_std", torch.ones(c))
        stride = int(config.stem_stride or 2)
        layers: list[nn.Module] = _conv_bn_relu(c, config.widths[0], stride=stride, kernel=3 if stride == 2 else 5)
        h, w = _out_px(h, stride), _out_px(w, stride)
        prev = config.widths[0]
        for width in config.widths[1:]:
            layers += _conv_bn_relu(prev, width, stride=2) + _conv_bn_relu(width, width, stride=1)
            h, w = _out_px(h, 2), _out_px(w, 2)
            prev = width
        while max(h, w) > config.max_final_px:
            layers += _conv_bn_relu(prev, prev, stride=2)
            h, w = _out_px(h, 2), _out_px(w, 2)
        self.features = nn.Sequential(*layers)
        self.feature_shape = (prev, h, w)
        self.trunk = nn.Sequential(
            nn.Flatten(),
            nn.Linear(prev * h * w, config.hidden),
            nn.ReLU(inplace=True),
            nn.Dropout(config.dropout),
        )
        self.grasp_head = nn.Linear(config.hidden, 1)
        self.task_head: nn.Linear | None = nn.Linear(config.hidden, 1) if config.task_head else None

    def set_normalisation(self, mean: Sequence[float], std: Sequence[float]) -> None:
        """Per-channel affine normalisation applied first in ``forward``: ``(x - mean) / std``. A zero or non-finite std is
        replaced by 1 (a channel that never varies in the training data, e.g. a tactile channel with no contacts)."""
        m = torch.as_tensor(list(mean), dtype=torch.float32)
        s = torch.as_tensor(list(std), dtype=torch.float32)
        c = self.config.in_channels
        if m.shape != (c,) or s.shape != (c,):
            raise ConfigError("normalisation", f"mean and std need {c} values each, got {tuple(m.shape)} and {tuple(s.shape)}")
        if not torch.all(torch.isfinite(m)):
            raise ConfigError("normalisation.mean", "must be finite")
        s = torch.where(torch.isfinite(s) & (s > 1e-6), s, torch.ones_like(s))
        self.channel_mean.copy_(m)
        self.channel_std.copy_(s)

    def normalisation(self) -> dict[str, list[float]]:
        return {"channel_mean": self.channel_mean.tolist(), "channel_std": self.channel_std.tolist()}

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        # The normalisation is folded into the stem convolution: conv(W / std, x) - sum(W * mean / std) equals
        # conv(W, (x - mean) / std) with the zero padding taken in raw input units. Same maths in training and in the
        # exported graph (constant folding turns it into one Conv), and it saves two full passes over the input batch.
        stem = self.features[0]
        assert isinstance(stem, nn.Conv2d)
        weight = stem.weight / self.channel_std.view(1, -1, 1, 1)
        bias = -(weight * self.channel_mean.view(1, -1, 1, 1)).sum(dim=(1, 2, 3))
        y = nn.functional.conv2d(x, weight, bias, stride=stem.stride, padding=stem.padding)
        z = self.trunk(self.features[1:](y))
        grasp = self.grasp_head(z).squeeze(1)
        task = self.task_head(z).squeeze(1) if self.task_head is not None else None
        return grasp, task


class ProbabilityWrapper(nn.Module):
    """The exported form: sigmoid of each head, so ONNX outputs are probabilities in [0, 1]."""

    def __init__(self, model: GraspCNN) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        grasp, task = self.model(x)
        if task is None:
            return torch.sigmoid(grasp)
        return torch.sigmoid(grasp), torch.sigmoid(task)


def output_names(config: ModelConfig) -> list[str]:
    return [GRASP_OUTPUT, TASK_OUTPUT] if config.task_head else [GRASP_OUTPUT]


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def macs_per_sample(config: ModelConfig) -> int:
    """Multiply-accumulates of one forward pass (convolutions and linear layers), for the docstring's cost claim and reports."""
    model = GraspCNN(config)
    total = 0
    h, w = config.height_px, config.width_px
    for layer in model.features:
        if isinstance(layer, nn.Conv2d):
            h, w = _out_px(h, layer.stride[0]), _out_px(w, layer.stride[1])
            kh, kw = layer.kernel_size
            total += h * w * layer.out_channels * layer.in_channels * kh * kw
    for head in [*model.trunk, model.grasp_head, model.task_head]:  # the task head may be None
        if isinstance(head, nn.Linear):
            total += head.in_features * head.out_features
    return total
