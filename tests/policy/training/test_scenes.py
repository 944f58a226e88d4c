"""Scoring a task-map source against the ground truth (`policy.training.scenes.evaluate_source`), on hand-made scenes."""

from __future__ import annotations

import numpy as np
import pytest

from hal.tasks import TASKS
from hal.types import CameraIntrinsics, DepthFrame
from policy.training.scenes import RenderedScene, evaluate_source, task_iou

H, W = 6, 8
K = CameraIntrinsics(width=W, height=H, K=np.array([[10.0, 0, 4.0], [0, 10.0, 3.0], [0, 0, 1]]))


class _FixedSource:
    """Returns the same maps for every frame: what a task-map source's interface gives the scorer."""

    def __init__(self, maps: dict[str, np.ndarray], mask: np.ndarray) -> None:
        self.maps, self.mask, self._last = maps, mask, None

    def task_map(self, frame: DepthFrame, task: str) -> np.ndarray:
        return self.maps[task]

    def object_mask(self, frame: DepthFrame) -> np.ndarray:
        return self.mask


def _scene(truth: dict[str, np.ndarray], on: np.ndarray) -> RenderedScene:
    frame = DepthFrame(depth_m=np.full((H, W), 0.5, np.float32), valid=np.ones((H, W), bool), timestamp_s=0.0, seq=0,
                       intrinsics=K, T_world_camera=np.eye(4))
    return RenderedScene(seed=0, frame=frame, object_index=np.where(on, 0, -1).astype(np.int32), task_maps=truth,
                         families=["bowl"])


def test_task_iou_is_undefined_without_a_compatible_pixel() -> None:
    none = np.zeros(4, bool)
    assert task_iou(none, none) is None and task_iou(none, np.ones(4, bool)) is None
    assert task_iou(np.array([1, 1, 0, 0], bool), np.array([1, 0, 0, 0], bool)) == pytest.approx(0.5)


def test_a_task_absent_from_every_scene_has_no_iou_and_its_false_claims_are_counted() -> None:
    on = np.zeros((H, W), bool)
    on[1:5, 2:6] = True  # 16 object pixels
    top = np.zeros((H, W), np.float32)
    top[1:3, 2:6] = 1.0  # the upper half compatible
    truth = {t: (on.astype(np.float32) if t != "pour" else top) for t in TASKS}
    truth["open"] = np.zeros((H, W), np.float32)  # no open part, as on a bowl
    pred = {t: truth[t].copy() for t in TASKS}
    pred["pour"] = np.where(on, 0.3, 0.0).astype(np.float32)
    pred["pour"][1:2, 2:6] = 0.9  # half of the compatible band found, ranked above the rest
    pred["open"] = np.zeros((H, W), np.float32)
    pred["open"][4, 2:6] = 0.8  # 4 of 16 object pixels claimed for a task with nothing to find
    out = evaluate_source(_FixedSource(pred, on), [_scene(truth, on)], timing_frames=1)
    assert out["tasks"]["open"]["iou"] is None and out["open_iou"] is None and out["tasks"]["open"]["auc"] is None
    assert out["tasks"]["open"]["predicted_fraction"] == pytest.approx(0.25)
    assert out["tasks"]["pour"]["iou"] == pytest.approx(0.5)  # 4 found of 8 compatible, nothing claimed outside
    assert out["min_iou"] == pytest.approx(0.5)  # over the tasks that have something to find
    assert out["tasks"]["carry"]["iou"] == pytest.approx(1.0)
    assert out["mean_auc"] == pytest.approx(out["tasks"]["pour"]["auc"])  # the only task with both classes
