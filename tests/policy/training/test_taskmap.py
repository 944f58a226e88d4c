"""The task-map trainer's crops and their shape augmentation (policy/training/taskmap.py)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

from policy.training.taskmap import TaskMapTrainConfig, _crops, inputs  # noqa: E402
from tests.policy.training.helpers import synthetic_data  # noqa: E402


def _scene(h: int = 120, w: int = 160, box: tuple[int, int, int, int] = (50, 70, 70, 90)) -> tuple[np.ndarray, np.ndarray]:
    """One frame: input (1, 2, 2h, 2w) with relief -0.5 on an object rectangle (rows r0:r1, cols c0:c1 at the output's
    resolution), targets (1, 5, h, w) uint8 with the object channel set there."""
    r0, r1, c0, c1 = box
    x = np.zeros((1, 2, 2 * h, 2 * w), dtype=np.float32)
    x[0, 1] = 1.0
    x[0, 0, 2 * r0 : 2 * r1, 2 * c0 : 2 * c1] = -0.5
    y = np.zeros((1, 5, h, w), dtype=np.uint8)
    y[0, :, r0:r1, c0:c1] = 255
    return x, y


def _object_width(yb: np.ndarray) -> int:
    cols = np.flatnonzero(yb[0, -1].max(axis=0) > 0.5)
    return int(cols[-1] - cols[0] + 1)


def test_without_augmentation_a_crop_is_a_slice_of_the_frame() -> None:
    x, y = _scene()
    xb, yb = _crops(x, y, np.array([0]), (64, 96), np.random.default_rng(3))
    xb, yb = xb.numpy(), yb.numpy()
    # the crop's object is the frame's object, unscaled: 20 output pixels wide, relief -0.5, targets in [0, 1]
    assert _object_width(yb) == 20
    assert set(np.unique(xb[0, 0]).tolist()) <= {0.0, -0.5}
    assert yb.max() == 1.0


def test_zoom_below_one_makes_objects_wider_and_relief_scales_their_depth() -> None:
    x, y = _scene(box=(56, 62, 70, 76))  # small enough to stay whole in the half-size region
    xb, yb = _crops(x, y, np.array([0]), (64, 96), np.random.default_rng(3), zoom_range=(0.5, 0.5),
                    relief_range=(2.0, 2.0))
    xb, yb = xb.numpy(), yb.numpy()
    assert _object_width(yb) in (11, 12, 13)  # twice as wide (bilinear edges)
    assert xb[0, 0].min() == pytest.approx(-1.0)  # the relief doubled
    assert xb[0, 1].min() == pytest.approx(1.0)  # the valid channel is not scaled
    assert 0.0 <= yb.min() and yb.max() <= 1.0


def test_zoom_above_one_makes_objects_narrower() -> None:
    x, y = _scene()
    _, yb = _crops(x, y, np.array([0]), (64, 96), np.random.default_rng(3), zoom_range=(2.0, 2.0))
    assert _object_width(yb.numpy()) == 10


@pytest.mark.parametrize("field,value", [("zoom_range", (0.1, 1.0)), ("zoom_range", (1.5, 1.2)), ("relief_range", (1.0, 6.0))])
def test_the_config_refuses_bad_ranges_by_name(field: str, value: tuple[float, float]) -> None:
    with pytest.raises(ValueError, match=field):
        TaskMapTrainConfig(**{field: value})


def test_relief_scales_every_channel_it_is_given_and_no_other() -> None:
    x, y = _scene()
    x = np.concatenate([x, -x[:, :1]], axis=1)  # a third channel: the height (the relief, positive)
    xb, _ = _crops(x, y, np.array([0]), (64, 96), np.random.default_rng(3), relief_range=(2.0, 2.0),
                   relief_channels=(0, 2))
    xb = xb.numpy()
    assert xb[0, 0].min() == pytest.approx(-1.0) and xb[0, 2].max() == pytest.approx(1.0)
    assert xb[0, 1].min() == pytest.approx(1.0)


def test_the_height_channel_needs_data_with_their_intrinsics() -> None:
    data = synthetic_data(3)
    norm = TaskMapTrainConfig().normalisation
    x = inputs(data, norm, rgb=False, height=True)
    box = 0.06 / norm["depth_scale_m"]  # the raised box, 6 cm up (2 mm depth noise per pixel)
    assert x.shape[1] == 3 and np.median(x[:, 2][x[:, 2] > box / 2]) == pytest.approx(box, rel=0.03)
    assert np.median(np.abs(x[:, 2][x[:, 2] < box / 2])) < 0.02
    data.camera = None
    with pytest.raises(ValueError, match="render them again"):
        inputs(data, norm, rgb=False, height=True)
    assert inputs(data, norm, rgb=False).shape[1] == 2  # depth only needs none
