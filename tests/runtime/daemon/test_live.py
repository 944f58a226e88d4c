"""The live page's views without a browser or a simulator: a recorded-like frame (the ray-cast cylinder of the wheel test),
real planner candidates, the pictures and the history the service keeps."""

from __future__ import annotations

import cv2
import numpy as np

from perception.planner import create_planner
from perception.viz import depth_to_bgr
from policy.selection import AttemptResult, RankedCandidate, SelectionResult
from runtime.daemon.live import ViewKeeper, attempt_views, draw_gripper
from tests.runtime.test_wheel_install import cylinder_frame


class _Encoder:  # a depth-only model: no tactile channel to draw
    channel_names = ("depth",)


def _result(task: str = "carry") -> SelectionResult:
    frame = cylinder_frame()
    cands = create_planner({"type": "antipodal"}).plan(frame, n_candidates=8, seed=0)
    assert cands, "the planner found no candidate on the cylinder"
    ranked = [RankedCandidate(rank=i, candidate=c, planner_rank=i, task_score=None, rank_score=c.score) for i, c in enumerate(cands)]
    tried = AttemptResult(index=0, candidate=ranked[0], success_probability=0.31, committed=False)
    return SelectionResult(task=task, strategy="touch", outcome="failure", reason="no grasp cleared the threshold 0.50",
                           attempts=[tried], n_candidates=len(ranked), candidates=ranked, frame=frame,
                           task_map=np.zeros(frame.depth_m.shape, np.float32), timings_s={"plan_s": 0.2, "total_s": 3.0})


def test_an_attempt_view_has_its_figures_and_pictures() -> None:
    res = _result()
    (view,) = attempt_views({"id": "job1", "seed": None}, res, encoder=_Encoder(), threshold=0.5)
    assert (view["job_id"], view["attempt_index"], view["success_probability"], view["threshold"]) == ("job1", 0, 0.31, 0.5)
    assert view["committed"] is False and view["chosen"] is False and view["request_timings_s"]["plan_s"] == 0.2
    assert set(view["pictures"]) == {"scene", "task"}  # no tactile channel in this model, a task map from the result
    scene = cv2.imdecode(np.frombuffer(view["pictures"]["scene"], np.uint8), cv2.IMREAD_COLOR)
    assert scene.shape == (240, 320, 3)


def test_the_gripper_is_drawn_at_the_grasp() -> None:
    res = _result()
    base = depth_to_bgr(res.frame.depth_m, res.frame.valid)
    drawn = draw_gripper(base, res.candidates[0].candidate, res.frame.intrinsics, res.frame.T_world_camera, color=(0, 255, 0))
    changed = np.any(drawn != base, axis=2)
    assert changed.sum() > 200  # palm, three fingers, wrist: lines, not a dot
    assert (drawn[changed] == (0, 255, 0)).all(axis=1).any()


def test_the_keeper_numbers_views_and_keeps_the_newest() -> None:
    keeper = ViewKeeper(maxlen=2)
    res = _result()
    empty = SelectionResult(task="pour", strategy="touch", outcome="failure", reason="the planner found no grasp candidate",
                            frame=res.frame)
    assert keeper.keep({"id": "a"}, res, encoder=_Encoder(), threshold=0.5) == [1]
    assert keeper.keep({"id": "b"}, empty, encoder=_Encoder(), threshold=0.5) == [2]  # nothing tried: the frame alone
    assert keeper.keep({"id": "c"}, res, encoder=_Encoder(), threshold=0.5) == [3]
    listed = keeper.views(8)
    assert [v["id"] for v in listed] == [3, 2] and listed[1]["attempt_index"] is None
    assert listed[0]["pictures"] == ["scene", "task"] and listed[1]["picture_kinds"] == ["scene"]
    assert isinstance(keeper.views(1, pictures=True)[0]["pictures"]["scene"], bytes) and keeper.views(0) == []
