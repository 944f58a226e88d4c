"""The grasp-selection loop: ranking with task maps (pure), and the loop itself on the real SAPIEN HAL with an exported model.

One simulated rig for the module (the shader compile is paid once per process). The models are small untrained exports;
the threshold decides whether the loop commits (0: always) or rejects (1: never, a sigmoid never reaches 1).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.geometry import look_at, make_pose
from hal.types import CameraIntrinsics, DepthFrame
from perception.planner import AntipodalPlanner, GraspCandidate
from policy.selection import (
    GraspSelector,
    ModelScorer,
    SelectionConfig,
    SimGroundTruth,
    rank_candidates,
    task_scores,
)
from tests.runtime.daemon.helpers import export_untrained_model

SEEDS = (103, 105, 109)  # held-out scenes where the planner finds candidates


# ---------------------------------------------------------------------------------------------------------------- pure parts


def _frame() -> DepthFrame:
    K = CameraIntrinsics(width=64, height=48, K=np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]]))
    T = look_at((0.0, -0.3, 1.0), (0.0, 0.0, 0.0))  # image u grows with world x
    return DepthFrame(depth_m=np.full((48, 64), 1.0, np.float32), valid=np.ones((48, 64), bool), timestamp_s=0.0, seq=1,
                      intrinsics=K, T_world_camera=T)


def _candidate(x: float, score: float) -> GraspCandidate:
    R = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    return GraspCandidate(T_world_wrist=make_pose(R, (x, 0.0, 0.2)), score=score, width_m=0.04,
                          contact_a_world=np.array([x + 0.02, 0.0, 0.0]), contact_bc_world=np.array([x - 0.02, 0.0, 0.0]),
                          approach_world=np.array([0.0, 0.0, -1.0]), closing_axis_world=np.array([1.0, 0.0, 0.0]))


def test_task_map_reranks_candidates_toward_task_compatible_parts() -> None:
    frame = _frame()
    cands = [_candidate(-0.2, 0.9), _candidate(0.2, 0.6)]  # the planner prefers the left one
    task_map = np.zeros((48, 64), np.float32)
    task_map[:, 32:] = 1.0  # only the right half of the image is compatible with the task
    ts = task_scores(cands, frame, task_map, window_px=2)
    assert ts[1] > 0.9 and ts[0] < 0.1
    ranked = rank_candidates(cands, frame, task_map, SelectionConfig(task_weight=0.5))
    assert [r.planner_rank for r in ranked] == [1, 0]
    assert ranked[0].task_score == pytest.approx(ts[1])
    without = rank_candidates(cands, frame, None, SelectionConfig())
    assert [r.planner_rank for r in without] == [0, 1] and without[0].task_score is None
    only_vision = rank_candidates(cands, frame, task_map, SelectionConfig(task_weight=0.0))
    assert [r.planner_rank for r in only_vision] == [0, 1]


def test_a_ranking_models_scores_replace_the_planners_and_still_blend_with_the_task_map() -> None:
    frame = _frame()
    cands = [_candidate(-0.2, 0.9), _candidate(0.2, 0.6)]  # the planner prefers the left one, the model the right one
    learned = np.array([0.2, 0.8])
    ranked = rank_candidates(cands, frame, None, SelectionConfig(), grasp_scores=learned)
    assert [r.planner_rank for r in ranked] == [1, 0] and ranked[0].rank_score == pytest.approx(0.8)
    task_map = np.zeros((48, 64), np.float32)
    task_map[:, :32] = 1.0  # the task wants the left one: 0.5 * 0.2 + 0.5 * 1 > 0.5 * 0.8 + 0.5 * 0
    blended = rank_candidates(cands, frame, task_map, SelectionConfig(task_weight=0.5, task_blend="sum"), grasp_scores=learned)
    assert [r.planner_rank for r in blended] == [0, 1]
    with pytest.raises(ValueError, match="1 grasp scores for 2 candidates"):
        rank_candidates(cands, frame, None, SelectionConfig(), grasp_scores=learned[:1])


def test_a_product_blend_lets_the_task_map_scale_the_grasp_score() -> None:
    frame = _frame()
    cands = [_candidate(-0.2, 0.9), _candidate(0.2, 0.6), _candidate(0.25, 0.3)]
    learned = np.array([0.95, 0.3, 0.2])  # a sure grasp off the task's parts, two doubtful ones on them
    task_map = np.zeros((48, 64), np.float32)
    task_map[:, 32:] = 1.0
    summed = rank_candidates(cands, frame, task_map, SelectionConfig(task_weight=0.5, task_blend="sum"), grasp_scores=learned)
    assert [r.planner_rank for r in summed] == [1, 2, 0]  # 0.65, 0.6 against 0.475
    half = rank_candidates(cands, frame, task_map, SelectionConfig(task_weight=0.5, task_blend="product"),
                           grasp_scores=learned)
    assert [r.planner_rank for r in half] == [0, 1, 2]  # the map halves the sure grasp's 0.95: 0.475 still leads 0.3
    assert half[0].rank_score == pytest.approx(0.95 * 0.5)
    full = rank_candidates(cands, frame, task_map, SelectionConfig(task_weight=1.0, task_blend="product"),
                           grasp_scores=learned)
    assert [r.planner_rank for r in full] == [1, 2, 0] and full[2].rank_score == pytest.approx(0.0)
    nowhere = rank_candidates(cands, frame, np.zeros((48, 64), np.float32),
                              SelectionConfig(task_weight=1.0, task_blend="product"), grasp_scores=learned)
    assert [r.planner_rank for r in nowhere] == [0, 1, 2]  # every product 0: the grasp score decides


def test_contacts_outside_the_image_score_zero() -> None:
    frame = _frame()
    far = _candidate(5.0, 0.5)  # projects far outside the 64 px image
    assert task_scores([far], frame, np.ones((48, 64), np.float32))[0] == 0.0


@pytest.mark.parametrize("field,value", [("strategy", "greedy"), ("max_attempts", 0), ("threshold", 1.5),
                                         ("task_weight", -0.1), ("task_blend", "max"), ("n_candidates", True)])
def test_selection_config_names_the_bad_field(field: str, value: Any) -> None:
    with pytest.raises(ConfigError) as info:
        SelectionConfig(**{field: value})
    assert info.value.field == field


# ---------------------------------------------------------------------------------------------------------------- sim loop


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("sel_models")
    return {"plain": export_untrained_model(d / "plain.onnx"),
            "task": export_untrained_model(d / "task.onnx", encoder={"task_channel": True}, task_head=True),
            "depth_only": export_untrained_model(d / "depth.onnx", encoder={"representation": "none", "view": "crop"})}


@pytest.fixture(scope="module")
def rig() -> Iterator[Any]:
    from hal.sim.config import SimWorldConfig
    from hal.sim.trial import SimRig

    r = SimRig(SimWorldConfig(split="test")).connect()
    yield r
    r.close()


def _selector(rig: Any, model: Path | None, **cfg: Any) -> GraspSelector:
    from policy.executor import AttemptExecutor, HalBundle
    from policy.predictor import GraspPredictor

    gt = SimGroundTruth(rig.world, rig.camera, rig.oracle)
    scorer = None if model is None else ModelScorer(GraspPredictor(model))
    hal = HalBundle(rig.gripper, rig.tactile, rig.camera, rig.arm)
    return GraspSelector(AttemptExecutor(hal), AntipodalPlanner(), scorer, SelectionConfig(**cfg), task_maps=gt, ground_truth=gt)


def test_a_rejecting_model_tries_the_next_candidates_then_gives_up_with_the_fingers_open(rig: Any, models: dict[str, Path]) -> None:
    sel = _selector(rig, models["plain"], threshold=1.0, max_attempts=2, retry_separation_m=0.0)
    rig.world.reset(SEEDS[0])
    seen: list[int] = []
    result = sel.run("pour", seed=SEEDS[0], on_attempt=lambda a: seen.append(a.index))
    closed = [a for a in result.attempts if a.skipped is None]
    assert result.outcome == "failure" and "threshold" in (result.reason or "")
    assert 1 <= len(closed) <= 2 and not any(a.committed or a.lifted for a in result.attempts)
    assert seen == [a.index for a in result.attempts]  # reported as they happened, in order
    for a in closed:
        assert a.success_probability is not None and 0.0 < a.success_probability < 1.0
        assert a.decision_s > 0 and "kinematics_s" in a.timings_s and "release_s" in a.timings_s
        assert a.oracle_success is None  # never lifted: the oracle has nothing to judge
    assert not result.holding and result.chosen is None
    assert max(rig.gripper.status().counts()[:3]) < 10  # released: the fingers are open again
    json.dumps(result.to_dict())


def test_a_committing_model_lifts_the_best_candidate_and_is_checked_against_the_oracle(rig: Any, models: dict[str, Path]) -> None:
    sel = _selector(rig, models["plain"], threshold=0.0)
    rig.world.reset(SEEDS[1])
    result = sel.run("carry", seed=SEEDS[1])
    assert result.committed and len(result.attempts) >= 1
    chosen = result.chosen
    assert chosen is not None and chosen.lifted and chosen.committed and chosen.candidate.rank == min(
        a.candidate.rank for a in result.attempts if a.skipped is None)
    assert isinstance(chosen.oracle_success, bool) and isinstance(chosen.held, bool)
    assert result.outcome == ("success" if chosen.held else "failure")
    assert result.holding == chosen.held
    assert result.task_map is not None and result.task_map.shape == result.frame.depth_m.shape  # type: ignore[union-attr]
    for k in ("prepare_s", "observe_s", "task_map_s", "plan_s", "total_s"):
        assert result.timings_s[k] >= 0
    doc = json.loads(json.dumps(result.to_dict()))
    assert doc["outcome"] == result.outcome and doc["task"] == "carry" and doc["chosen"] == chosen.index


def test_vision_strategy_commits_the_top_candidate_without_a_model(rig: Any) -> None:
    sel = _selector(rig, None, strategy="vision")
    rig.world.reset(SEEDS[2])
    result = sel.run(None, seed=SEEDS[2])
    closed = [a for a in result.attempts if a.skipped is None]
    if result.n_candidates == 0:
        pytest.skip("the planner found no candidate on this scene")
    assert len(closed) == 1 and closed[0].committed and closed[0].lifted
    assert closed[0].success_probability is None
    assert result.task is None and result.task_success is None


def test_abort_before_the_lift_releases_and_reports_aborted(rig: Any, models: dict[str, Path]) -> None:
    sel = _selector(rig, models["plain"], threshold=0.0)
    rig.world.reset(SEEDS[1])
    calls = {"n": 0}

    def should_abort() -> bool:
        calls["n"] += 1
        return calls["n"] > 2  # false at the start and before the first candidate; true at its decision (after closing)

    result = sel.run("pour", seed=SEEDS[1], should_abort=should_abort)
    assert result.outcome == "aborted"
    assert all(not a.lifted for a in result.attempts) and not result.holding
    assert max(rig.gripper.status().counts()[:3]) < 10


def test_a_task_channel_model_needs_task_maps_and_the_touch_strategy_needs_a_model(rig: Any, models: dict[str, Path]) -> None:
    from policy.executor import AttemptExecutor, HalBundle
    from policy.predictor import GraspPredictor

    ex = AttemptExecutor(HalBundle(rig.gripper, rig.tactile, rig.camera, rig.arm))
    with pytest.raises(ConfigError, match="task heat map"):
        GraspSelector(ex, AntipodalPlanner(), ModelScorer(GraspPredictor(models["task"])), SelectionConfig())
    with pytest.raises(ConfigError) as info:
        GraspSelector(ex, AntipodalPlanner(), None, SelectionConfig(strategy="touch"))
    assert info.value.field == "selection.strategy"


def test_a_task_model_scores_with_the_task_map(rig: Any, models: dict[str, Path]) -> None:
    sel = _selector(rig, models["task"], threshold=1.0, max_attempts=1)
    rig.world.reset(SEEDS[0])
    result = sel.run("open", seed=SEEDS[0])
    closed = [a for a in result.attempts if a.skipped is None]
    assert closed and closed[0].task_probability is not None and 0.0 < closed[0].task_probability < 1.0
    with pytest.raises(ConfigError, match="task"):
        sel.run("fly", seed=0)


def test_when_every_grasp_is_rejected_the_best_one_can_be_lifted_after_all(rig: Any, models: dict[str, Path]) -> None:
    sel = _selector(rig, models["plain"], threshold=1.0, max_attempts=1, on_exhausted="best", min_fallback_probability=0.0)
    rig.world.reset(SEEDS[1])
    result = sel.run("carry", seed=SEEDS[1])
    closed = [a for a in result.attempts if a.outcome is not None]
    assert len(closed) == 2 and not closed[0].committed and closed[1].fallback and closed[1].lifted
    assert closed[1].candidate.rank == closed[0].candidate.rank  # the same grasp, closed again
    assert result.chosen is closed[1] and result.outcome == ("success" if closed[1].held else "failure")
    strict = _selector(rig, models["plain"], threshold=1.0, max_attempts=1, on_exhausted="best", min_fallback_probability=0.99)
    rig.world.reset(SEEDS[1])
    assert not strict.run("carry", seed=SEEDS[1]).committed  # the model's best is below the fallback floor: nothing lifted


def test_a_lift_that_stops_just_short_is_judged_and_one_that_stops_far_short_raises(
        rig: Any, models: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    from hal.errors import DeviceTimeoutError

    sel = _selector(rig, models["plain"], threshold=0.0)
    real_lift = rig.arm.lift

    def sagging_lift(height_m: float, **kw: Any) -> Any:
        real_lift(height_m - 0.004, **kw)  # a held load: the wrist ends 4 mm low and the arm's arrival check refuses it
        raise DeviceTimeoutError("the wrist stopped 4.0 mm from the goal", device="sim-arm")

    monkeypatch.setattr(rig.arm, "lift", sagging_lift)
    rig.world.reset(SEEDS[1])
    result = sel.run("carry", seed=SEEDS[1])
    chosen = result.chosen
    assert chosen is not None and chosen.lifted and isinstance(chosen.oracle_success, bool)
    assert chosen.timings_s["lift_blocked_m"] == pytest.approx(0.004, abs=0.003)
    rig.gripper.open(timeout_s=5.0)

    def blocked_lift(height_m: float, **kw: Any) -> Any:
        raise DeviceTimeoutError("the wrist did not move", device="sim-arm")  # 50 cm short: a real fault

    monkeypatch.setattr(rig.arm, "lift", blocked_lift)
    rig.world.reset(SEEDS[1])
    with pytest.raises(DeviceTimeoutError, match="did not move"):
        sel.run("carry", seed=SEEDS[1])
    rig.gripper.open(timeout_s=5.0)


def test_a_retreat_twisted_by_contact_after_a_rejection_carries_on(
        rig: Any, models: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    from hal.errors import DeviceTimeoutError

    sel = _selector(rig, models["plain"], threshold=1.0, max_attempts=1, on_exhausted="fail")
    real_lift = rig.arm.lift

    def dragged_lift(height_m: float, **kw: Any) -> Any:
        real_lift(height_m, **kw)  # arrived in position, but an open finger dragging on the object twisted the wrist
        raise DeviceTimeoutError("the wrist stopped 0.2 mm and 1.74 deg from the goal (blocked by contact?)", device="sim-arm")

    monkeypatch.setattr(rig.arm, "lift", dragged_lift)
    rig.world.reset(SEEDS[1])
    result = sel.run("carry", seed=SEEDS[1])
    rejected = [a for a in result.attempts if a.outcome is not None]
    assert rejected and not result.committed and result.outcome == "failure"
    assert rejected[0].timings_s["retreat_blocked_m"] < 0.001 and "release_s" in rejected[0].timings_s
    rig.gripper.open(timeout_s=5.0)


def test_touch_retry_tries_the_rejected_grasp_corrected_by_its_contacts_first(rig: Any, models: dict[str, Path]) -> None:
    from policy.touch_retry import TouchRetryConfig

    sel = _selector(rig, models["plain"], threshold=1.0, max_attempts=2, retry="touch",
                    touch_retry=TouchRetryConfig(min_shift_m=0.0))
    for seed in (*SEEDS, 111, 113):
        rig.world.reset(seed)
        result = sel.run("carry", seed=seed)
        closed = [a for a in result.attempts if a.outcome is not None]
        if closed and closed[0].n_contacts > 0:
            break
    else:
        pytest.fail("no scene gave a rejected grasp with a taxel in contact")
    first = closed[0]
    assert first.touch_correction is not None and first.touch_correction["n_contacts"] == first.n_contacts
    assert len(closed) == 2 and closed[1].candidate.retry_of == first.index  # the correction came next, before the ranking
    shift = np.asarray(first.touch_correction["shift_world_m"])
    moved = closed[1].candidate.candidate.T_world_wrist[:3, 3] - first.candidate.candidate.T_world_wrist[:3, 3]
    np.testing.assert_allclose(moved, shift, atol=1e-5)  # the logged shift is rounded to 0.01 mm
    assert closed[1].touch_correction is None  # a corrected grasp is not corrected again
    json.dumps(result.to_dict())


def test_the_plan_report_reaches_the_observation_callback_and_the_result(rig: Any) -> None:
    sel = _selector(rig, None, strategy="vision")
    reports: list[dict[str, Any]] = []
    rig.world.reset(SEEDS[0])
    result = sel.run("pour", seed=SEEDS[0], on_observation=lambda frame, task_map, plan: reports.append(plan))
    assert len(reports) == 1 and reports[0]["n_candidates"] == result.n_candidates
    assert reports[0]["rejections"] == result.planner_rejections and sum(result.planner_rejections.values()) > 0
    assert result.to_dict()["planner_rejections"] == result.planner_rejections


def test_a_depth_only_ranker_orders_the_candidates_before_any_close_and_the_top_one_is_tried(
        rig: Any, models: dict[str, Path]) -> None:
    from policy.executor import AttemptExecutor, HalBundle
    from policy.predictor import GraspPredictor

    gt = SimGroundTruth(rig.world, rig.camera, rig.oracle)
    ranker = ModelScorer(GraspPredictor(models["depth_only"]))
    hal = HalBundle(rig.gripper, rig.tactile, rig.camera, rig.arm)
    sel = GraspSelector(AttemptExecutor(hal), AntipodalPlanner(), None, SelectionConfig(strategy="vision"),
                        task_maps=gt, ground_truth=gt, ranker=ranker)
    rig.world.reset(SEEDS[1])
    result = sel.run(None, seed=SEEDS[1])
    if result.n_candidates < 2:
        pytest.skip("fewer than two candidates on this scene: nothing to order")
    assert result.frame is not None
    in_planner_order = sorted(result.candidates, key=lambda r: r.planner_rank)
    ps = ranker.score_before_closing(result.frame, [r.candidate for r in in_planner_order])
    assert float(np.ptp(ps)) > 0  # the (untrained) net tells the candidates apart, so the order below says something
    assert [r.rank_score for r in in_planner_order] == pytest.approx(ps.tolist(), abs=1e-7)
    assert [r.planner_rank for r in result.candidates] == sorted(range(len(ps)), key=lambda i: (-float(ps[i]), i))
    closed = [a for a in result.attempts if a.skipped is None]
    assert closed and closed[0].candidate.rank == min(a.candidate.rank for a in result.attempts)
    with pytest.raises(ConfigError, match="taxel channels") as info:  # touch exists only after a close
        GraspSelector(AttemptExecutor(hal), AntipodalPlanner(), None, SelectionConfig(strategy="vision"),
                      ranker=ModelScorer(GraspPredictor(models["plain"])))
    assert info.value.field == "ranker"
