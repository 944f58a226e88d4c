from __future__ import annotations

import pytest
import torch

from hal.errors import ConfigError
from policy.training.model import GraspCNN, ModelConfig, ProbabilityWrapper, count_parameters, macs_per_sample, output_names


@pytest.mark.parametrize("shape", [(1, 32, 32), (5, 64, 64), (7, 48, 80), (2, 120, 160)])
def test_forward_shapes_follow_the_encoder_shape(shape: tuple[int, int, int]) -> None:
    c, h, w = shape
    model = GraspCNN(ModelConfig(in_channels=c, height_px=h, width_px=w)).eval()
    grasp, task = model(torch.zeros(3, c, h, w))
    assert grasp.shape == (3,)
    assert task is None
    # extra stride-2 stages keep the flattened map small whatever the input size
    assert max(model.feature_shape[1:]) <= model.config.max_final_px


def test_task_head_present_only_when_asked() -> None:
    cfg = ModelConfig(in_channels=3, height_px=32, width_px=32, task_head=True)
    model = GraspCNN(cfg).eval()
    grasp, task = model(torch.zeros(2, 3, 32, 32))
    assert task is not None and task.shape == (2,)
    assert output_names(cfg) == ["grasp_success", "task_success"]
    probs = ProbabilityWrapper(model)(torch.randn(4, 3, 32, 32))
    assert isinstance(probs, tuple) and all(((p >= 0) & (p <= 1)).all() for p in probs)


def test_normalisation_is_applied_inside_the_network() -> None:
    torch.manual_seed(0)
    model = GraspCNN(ModelConfig(in_channels=2, height_px=16, width_px=16)).eval()
    mean, std = torch.tensor([10.0, -3.0]), torch.tensor([2.0, 0.5])
    model.set_normalisation(mean.tolist(), std.tolist())
    x = torch.randn(4, 2, 16, 16) * std.view(1, 2, 1, 1) + mean.view(1, 2, 1, 1)
    got, _ = model(x)
    # reference: zero-pad in raw units, normalise, then the unchanged network without the stem's own padding
    stem = model.features[0]
    p = stem.padding[0]
    xn = (torch.nn.functional.pad(x, (p, p, p, p)) - mean.view(1, 2, 1, 1)) / std.view(1, 2, 1, 1)
    y = torch.nn.functional.conv2d(xn, stem.weight, None, stride=stem.stride)
    ref = model.grasp_head(model.trunk(model.features[1:](y))).squeeze(1)
    assert torch.allclose(got, ref, atol=1e-4)
    # and it matters: the same weights without the normalisation give different scores
    model.set_normalisation([0.0, 0.0], [1.0, 1.0])
    assert not torch.allclose(model(x)[0], got, atol=1e-3)
    # a channel that never varies gets std 1 instead of a division by zero
    model.set_normalisation([0.0, 0.0], [0.0, float("nan")])
    assert model.normalisation()["channel_std"] == [1.0, 1.0]
    with pytest.raises(ConfigError):
        model.set_normalisation([0.0], [1.0])


def test_small_enough_for_a_cpu() -> None:
    cfg = ModelConfig(in_channels=5, height_px=64, width_px=64)
    assert macs_per_sample(cfg) < 12e6  # the docstring's claim: about 8 MMAC per 64x64 grasp
    assert count_parameters(GraspCNN(cfg)) < 500_000


@pytest.mark.parametrize(
    "kwargs",
    [
        {"in_channels": 0, "height_px": 32, "width_px": 32},
        {"in_channels": 2, "height_px": 4, "width_px": 32},
        {"in_channels": 2, "height_px": 32, "width_px": 32, "widths": ()},
        {"in_channels": 2, "height_px": 32, "width_px": 32, "dropout": 1.5},
        {"in_channels": 2, "height_px": 32, "width_px": 32, "channel_names": ("depth",)},
        {"in_channels": True, "height_px": 32, "width_px": 32},
    ],
)
def test_invalid_configs_are_refused(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        ModelConfig(**kwargs)


def test_config_round_trip() -> None:
    cfg = ModelConfig(in_channels=2, height_px=32, width_px=40, task_head=True, widths=(8, 16), channel_names=("depth", "z"))
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="model_config.hiden"):
        ModelConfig.from_dict({**cfg.to_dict(), "hiden": 3})
