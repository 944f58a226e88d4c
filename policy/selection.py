"""The grasp-selection loop: one depth frame in, grasps tried until touch confirms one, a structured result out.

One loop for sim and robot; only the HAL (and the optional sim ground truth) behind it differs::

    depth frame -> planner candidates -> (task heat map) -> rank -> for the best candidates, in order:
        move to the wrist pose, close in pinch mode, read the taxels, taxel poses from the kinematics (the executor)
        -> encode -> predict grasp success (and task success) with the ONNX model
        -> prediction clears the threshold: commit, lift, judge the hold (gripper object detection and taxels; in sim also
           the oracle) and stop;
           otherwise: open, retreat and try again, up to ``max_attempts`` closed grasps: with ``retry="touch"`` first the
           rejected grasp corrected by where its taxels felt the object (:mod:`policy.touch_retry`), else (and after it)
           the next candidate of the ranking (then, with ``on_exhausted="best"``, close once more on the best-scored
           rejected grasp and lift it).

Strategies: ``"touch"`` (the above) and ``"vision"`` (the baseline: commit the top vision candidate without asking the
model; the model, when there is one, still scores it so the log has its prediction).

Planning and ranking: the planner is given the task heat map when there is one (task-conditioned sampling: contacts are
drawn from the task's compatible regions first); the ranking is the planner's geometric score (or a ranking model's
P(success)) blended with the map (``task_weight``, ``task_blend``): the planner's own reading of the map over what the closed fingers
would touch where it gives one (``quality["task"]``, the pinch planner's footprint), else the map's value at the two
contact points, projected into the frame. When the planner offers nothing,
the result's reason and ``planner_rejections`` say why (the planner's counts of grasps thrown away per test). Candidates
within ``retry_separation_m`` of a rejected one are skipped (the model has just said no to that grasp).

Approach failures (the arm stops short of a goal and the executor refuses to close there, or a goal is outside the arm's
workspace) skip the candidate: the fingers are opened, the wrist retreats, the next one is tried. Every other device error
propagates to the caller, which decides what is safe (the daemon: stop the arm, keep the fingers as they are).

The caller gets every attempt as it happens (``on_attempt``), so it can log it in the dataset format before the next one
starts: a crash loses at most the attempt in flight.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from hal.config import check_choice, check_int, check_positive, check_range
from hal.errors import ConfigError, DeviceTimeoutError, HalError
from hal.geometry import invert
from hal.sim.ground_truth import GroundTruthVerdict, SimGroundTruth  # noqa: F401  (SimGroundTruth: re-exported)
from hal.tasks import TASKS
from hal.types import DepthFrame
from perception.encoder import VisuotactileEncoder
from perception.planner import GraspCandidate, GraspPlanner
from perception.projection import project_points
from policy.executor import AttemptExecutor, AttemptOutcome, GraspObservation
from policy.predictor import GraspPredictor, check_model_fits
from policy.touch_retry import RETRY_MODES, TouchRetryConfig, corrected_candidate, touch_correction

log = logging.getLogger(__name__)

STRATEGIES = ("touch", "vision")
ON_EXHAUSTED = ("fail", "best")
TASK_BLENDS = ("sum", "product")
OUTCOMES = ("success", "failure", "aborted", "error")


@dataclass(frozen=True, kw_only=True)
class SelectionConfig:
    """How candidates are ranked and when a closed grasp is committed (daemon config section ``selection``)."""

    strategy: str = "touch"  # "touch": the model verifies each closed grasp; "vision": commit the top candidate (baseline)
    n_candidates: int = 16  # candidates asked of the planner per frame
    max_attempts: int = 3  # closed grasps tried per request before giving up (touch strategy)
    threshold: float | None = None  # commit when P(success) >= this; None = the threshold stored in the model
    task_threshold: float = 0.5  # with a task-head model and a task: also P(task success) >= this
    # with a task map, how its score t over a candidate meets the grasp score b (the planner's, or the ranker's P(success)):
    # "product", b (1 - w + w t), the map scales the grasp score (at w = 1 the expected task success when b is P(success)
    # and t the chance that only compatible parts are touched); or "sum", (1 - w) b + w t, the ranking until 2026-12-23.
    # product at 0.7 was chosen on 200 validation scenes (docs/benchmarks.md): the task success of sum at 0.5 (one scene
    # either way) and 5-7 points more held, because a sure grasp off the task's parts no longer loses to a doubtful one on them
    task_weight: float = 0.7
    task_blend: str = "product"
    task_map_window_px: int = 4  # the task map is read as its maximum within this many pixels of each projected contact
    retry_separation_m: float = 0.015  # skip candidates whose grasp centre is this close to a rejected one's (0: never)
    max_skipped_candidates: int = 8  # approach failures (unreachable, blocked) tolerated per request before giving up
    # when max_attempts closed grasps were all rejected: "fail" (lift nothing; the request fails) or "best" (close once
    # more on the rejected grasp the model liked best and lift it, when its P(success) >= min_fallback_probability)
    on_exhausted: str = "fail"
    min_fallback_probability: float = 0.3
    # after the model rejects a closed grasp: "next" (the next candidate of the ranking) or "touch" (first a grasp corrected
    # by where the taxels felt the object, see policy.touch_retry; then the ranking as with "next")
    retry: str = "next"
    touch_retry: TouchRetryConfig = field(default_factory=TouchRetryConfig)

    def __post_init__(self) -> None:
        check_choice("strategy", self.strategy, STRATEGIES)
        for name, low in (("n_candidates", 1), ("max_attempts", 1), ("task_map_window_px", 0), ("max_skipped_candidates", 0)):
            v = getattr(self, name)
            check_int(name, v, low=low)
        if self.threshold is not None:
            check_range("threshold", self.threshold, 0.0, 1.0)
        check_range("task_threshold", self.task_threshold, 0.0, 1.0)
        check_range("task_weight", self.task_weight, 0.0, 1.0)
        check_choice("task_blend", self.task_blend, TASK_BLENDS)
        check_positive("retry_separation_m", self.retry_separation_m, allow_zero=True)
        check_choice("on_exhausted", self.on_exhausted, ON_EXHAUSTED)
        check_range("min_fallback_probability", self.min_fallback_probability, 0.0, 1.0)
        check_choice("retry", self.retry, RETRY_MODES)
        if not isinstance(self.touch_retry, TouchRetryConfig):
            raise ConfigError("touch_retry", f"must be a TouchRetryConfig, got {type(self.touch_retry).__name__}")


# ------------------------------------------------------------------------------------------------------------------------------
# What the loop needs besides the executor and the planner


class TaskMapSource(Protocol):
    """Per-pixel task compatibility of the frame just captured (the paper's visual semantics; sim: ground truth)."""

    def task_map(self, frame: DepthFrame, task: str) -> NDArray[np.float32] | None: ...


class GroundTruth(Protocol):
    """Sim only: the oracle that checks a lift. ``closed()`` is called once the fingers closed (before the decision),
    ``lifted()`` after a committed lift."""

    def closed(self) -> None: ...

    def lifted(self, *, task: str | None, lift_m: float) -> GroundTruthVerdict: ...


class ModelScorer:
    """Encode a closed grasp and score it with the predictor. Checks once, here, that the model fits the encoder."""

    def __init__(self, predictor: GraspPredictor, encoder: VisuotactileEncoder | None = None) -> None:
        # the one fit check (policy.predictor.check_model_fits); whether a task map can be fed is the selector's to check
        config = check_model_fits(predictor, None if encoder is None else encoder.config, task_map_available=True)
        self.predictor = predictor
        self.encoder = encoder if encoder is not None else VisuotactileEncoder(config)

    @property
    def needs_task_map(self) -> bool:
        return self.encoder.config.task_channel

    def encode(self, obs: GraspObservation, task_map: NDArray[np.float32] | None) -> NDArray[np.float32]:
        return self.encoder.encode(obs.frame, obs.taxel_positions_cam, obs.taxel_normals_cam, obs.contact,
                                   task_map=task_map if self.needs_task_map else None, T_camera_wrist=obs.T_camera_wrist,
                                   pressure_kpa=obs.tactile.delta_kpa)

    @property
    def sees_touch(self) -> bool:
        """The model reads taxel channels (False: a depth-only model, which can score a grasp before it closes)."""
        return self.encoder.config.representation != "none"

    def score_before_closing(self, frame: DepthFrame, candidates: list[GraspCandidate],
                             task_map: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
        """P(grasp success) of each candidate from the depth frame alone, as GQ-CNN ranks grasps: the image seen around
        the planned wrist pose, no taxels. Only for a depth-only model (``representation: none``)."""
        if self.sees_touch:
            raise ConfigError("ranker", f"a model with {self.encoder.config.representation!r} taxel channels cannot score a "
                                        "grasp before it closes", hint="train one with --representation none")
        if self.needs_task_map and task_map is None:
            raise ConfigError("task_map", "the ranking model has a task channel but no task heat map is available")
        if not candidates:
            return np.zeros(0, dtype=np.float32)
        T_cw = invert(np.asarray(frame.T_world_camera, dtype=np.float64))
        none3, none = np.zeros((0, 3)), np.zeros(0, dtype=bool)
        x = np.stack([self.encoder.encode(frame, none3, none3, none, task_map=task_map if self.needs_task_map else None,
                                          T_camera_wrist=T_cw @ c.T_world_wrist) for c in candidates])
        return self.predictor.predict(x).grasp_success

    def score(self, obs: GraspObservation, task_map: NDArray[np.float32] | None) -> tuple[float, float | None]:
        """(P(grasp success), P(task success) or None)."""
        if self.needs_task_map and task_map is None:
            raise ConfigError("task_map", "the model has a task channel but no task heat map is available for this grasp")
        out = self.predictor.predict(self.encode(obs, task_map))
        p = float(out.grasp_success[0])
        t = None if out.task_success is None else float(out.task_success[0])
        return p, t


# ------------------------------------------------------------------------------------------------------------------------------
# Results


@dataclass
class RankedCandidate:
    rank: int  # position in the ranking, 0 = best
    candidate: GraspCandidate
    planner_rank: int  # position in the planner's order
    task_score: float | None  # the task map at the contacts, in [0, 1]
    rank_score: float
    retry_of: int | None = None  # a touch-corrected grasp: the index of the rejected attempt it corrects

    def to_dict(self) -> dict[str, Any]:
        c = self.candidate
        return {
            "rank": self.rank, "planner_rank": self.planner_rank, "planner_score": round(c.score, 4), "retry_of": self.retry_of,
            "task_score": None if self.task_score is None else round(self.task_score, 4), "rank_score": round(self.rank_score, 4),
            "width_m": round(float(c.width_m), 4), "T_world_wrist": np.round(c.T_world_wrist, 6).tolist(),
            "grasp_center_world": None if c.grasp_center_world is None else np.round(c.grasp_center_world, 5).tolist(),
        }


@dataclass
class AttemptResult:
    """One candidate tried: closed and decided (``outcome`` set), or skipped before closing (``skipped`` says why)."""

    index: int  # 0.. within the request
    candidate: RankedCandidate
    success_probability: float | None = None
    task_probability: float | None = None
    committed: bool = False
    lifted: bool = False
    held: bool | None = None  # the robot's judgement after the lift (gripper detection / taxels)
    oracle_success: bool | None = None  # sim ground truth (None on the robot)
    oracle_task_success: bool | None = None
    n_contacts: int = 0  # taxels in contact when closed
    object_detected: bool | None = None  # gripper's object detection when closed
    skipped: str | None = None  # why the candidate was given up before a decision (unreachable, blocked)
    decision_s: float = 0.0  # tactile frame in -> decision out: kinematics + encode + predict
    timings_s: dict[str, float] = field(default_factory=dict)
    outcome: AttemptOutcome | None = None  # the executor's full record (not serialised)
    logged_attempt_id: int | None = None  # set by the caller once the attempt is in the dataset
    fallback: bool = False  # the best rejected grasp, closed again and lifted after every attempt was rejected
    touch_correction: dict[str, Any] | None = None  # what the taxels of this rejected grasp asked the next one to change

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index, "candidate": self.candidate.to_dict(),
            "success_probability": _r(self.success_probability), "task_probability": _r(self.task_probability),
            "committed": self.committed, "lifted": self.lifted, "held": self.held, "oracle_success": self.oracle_success,
            "oracle_task_success": self.oracle_task_success, "n_contacts": self.n_contacts,
            "object_detected": self.object_detected, "skipped": self.skipped, "decision_ms": round(1e3 * self.decision_s, 3),
            "timings_s": {k: round(v, 4) for k, v in self.timings_s.items()}, "logged_attempt_id": self.logged_attempt_id,
            "fallback": self.fallback, "touch_correction": self.touch_correction,
        }


def _centre(a: AttemptResult) -> NDArray[np.float64]:
    c = a.candidate.candidate.grasp_center_world
    assert c is not None  # GraspCandidate always computes it
    return c


def _r(x: float | None, n: int = 4) -> float | None:
    return None if x is None else round(float(x), n)


@dataclass
class SelectionResult:
    """What one request did. ``outcome``: "success" (the committed lift holds, by the robot's judgement), "failure" (it did
    not, or nothing was committed), "aborted" (asked to stop) or "error" (a device or the model failed; ``reason``)."""

    task: str | None
    strategy: str
    outcome: str = "failure"
    reason: str | None = None
    attempts: list[AttemptResult] = field(default_factory=list)
    chosen: AttemptResult | None = None  # the committed attempt
    n_candidates: int = 0
    candidates: list[RankedCandidate] = field(default_factory=list)
    frame: DepthFrame | None = None
    task_map: NDArray[np.float32] | None = None
    timings_s: dict[str, float] = field(default_factory=dict)
    holding: bool = False  # the gripper is left holding the lifted object
    planner_rejections: dict[str, int] = field(default_factory=dict)  # why sampled grasps were thrown away (planner's counts)

    @property
    def committed(self) -> bool:
        return self.chosen is not None

    @property
    def oracle_success(self) -> bool | None:
        return None if self.chosen is None else self.chosen.oracle_success

    @property
    def oracle_task_success(self) -> bool | None:
        return None if self.chosen is None else self.chosen.oracle_task_success

    @property
    def task_success(self) -> bool | None:
        """Sim: the task was done, i.e. the committed grasp held the object *and* gripped it only on parts that suit the task
        (the oracle's grip verdict alone, ``oracle_task_success``, is what the attempt log stores as the task label: it
        says where the fingers were, whether or not the object then stayed in the hand); robot: unknown (None) until a
        person labels it."""
        if self.chosen is None:
            return False if self.task is not None and self.outcome == "failure" else None
        grip = self.chosen.oracle_task_success
        if grip is None or self.chosen.oracle_success is None:
            return grip
        return bool(grip and self.chosen.oracle_success)

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task, "strategy": self.strategy, "outcome": self.outcome, "reason": self.reason,
            "attempts": [a.to_dict() for a in self.attempts],
            "chosen": None if self.chosen is None else self.chosen.index,
            "committed": self.committed, "holding": self.holding,
            "oracle_success": self.oracle_success, "task_success": self.task_success, "n_candidates": self.n_candidates,
            "planner_rejections": dict(self.planner_rejections),
            "timings_s": {k: round(v, 4) for k, v in self.timings_s.items()},
        }


class SelectionAborted(Exception):
    """Raised inside the loop when ``should_abort`` turns true at a safe point (never escapes :meth:`GraspSelector.run`)."""


# ------------------------------------------------------------------------------------------------------------------------------
# Ranking


def task_scores(candidates: list[GraspCandidate], frame: DepthFrame, task_map: NDArray[np.float32], *,
                window_px: int = 4) -> NDArray[np.float64]:
    """Per candidate, how well the grasp suits the task on ``task_map``: the planner's own reading of this map where it
    gives one (``quality["task"]``: the pinch planner reads the map over everything the closed pads would touch), else
    the map's maximum within ``window_px`` of both projected contacts, averaged over the two (a contact outside the
    image scores 0)."""
    if not candidates:
        return np.zeros(0)
    if all("task" in c.quality for c in candidates):
        return np.clip(np.array([c.quality["task"] for c in candidates], dtype=np.float64), 0.0, 1.0)
    tm = np.asarray(task_map, dtype=np.float32)
    h, w = tm.shape
    T_cw = invert(np.asarray(frame.T_world_camera, dtype=np.float64))
    pts = np.concatenate([np.stack([c.contact_a_world, c.contact_bc_world]) for c in candidates])
    proj = project_points(pts @ T_cw[:3, :3].T + T_cw[:3, 3], frame.intrinsics)
    vals = np.zeros(len(pts))
    r = int(window_px)
    for i, ((u, v), ok) in enumerate(zip(proj.pixel, proj.in_image, strict=True)):
        if not ok:
            continue
        patch = tm[max(0, int(v) - r): min(h, int(v) + r + 1), max(0, int(u) - r): min(w, int(u) + r + 1)]
        vals[i] = float(patch.max()) if patch.size else 0.0
    return np.clip(vals.reshape(-1, 2).mean(axis=1), 0.0, 1.0)


def rank_candidates(candidates: list[GraspCandidate], frame: DepthFrame, task_map: NDArray[np.float32] | None,
                    config: SelectionConfig, *, grasp_scores: NDArray[np.floating[Any]] | None = None) -> list[RankedCandidate]:
    """Candidates best first: planner score (or ``grasp_scores``, a ranking model's P(success) per candidate, in its
    place), blended with the task-map score when there is a map."""
    base = [c.score for c in candidates] if grasp_scores is None else [float(g) for g in grasp_scores]
    if len(base) != len(candidates):
        raise ValueError(f"{len(base)} grasp scores for {len(candidates)} candidates")
    if task_map is None:
        # the planner's own order as it is (a planner may order by more than its score, e.g. spread); a model's by score
        order = list(range(len(candidates))) if grasp_scores is None else sorted(range(len(candidates)),
                                                                                 key=lambda i: (-base[i], i))
        return [RankedCandidate(rank=k, candidate=candidates[i], planner_rank=i, task_score=None, rank_score=base[i])
                for k, i in enumerate(order)]
    ts = task_scores(candidates, frame, task_map, window_px=config.task_map_window_px)
    w = config.task_weight
    if config.task_blend == "product":
        scores = [b * (1.0 - w + w * float(t)) for b, t in zip(base, ts, strict=True)]
    else:
        scores = [(1.0 - w) * b + w * float(t) for b, t in zip(base, ts, strict=True)]
    # ties (every candidate off the task's parts, in a product at w = 1) fall back on the grasp score
    order = sorted(range(len(candidates)), key=lambda i: (-scores[i], -base[i], i))
    return [RankedCandidate(rank=k, candidate=candidates[i], planner_rank=i, task_score=float(ts[i]), rank_score=scores[i])
            for k, i in enumerate(order)]


# ------------------------------------------------------------------------------------------------------------------------------
# The loop


class GraspSelector:
    """Runs requests: ``run(task, seed=...) -> SelectionResult``. Not thread-safe: one request at a time, on the thread that
    owns the devices."""

    def __init__(
        self,
        executor: AttemptExecutor,
        planner: GraspPlanner,
        scorer: ModelScorer | None,
        config: SelectionConfig | None = None,
        *,
        task_maps: TaskMapSource | None = None,
        ground_truth: GroundTruth | None = None,
        ranker: ModelScorer | None = None,
    ) -> None:
        """``ranker``: a depth-only model (``representation: none``) that orders the candidates by its P(success) before
        any closes, in place of the planner's score (the GQ-CNN way); None keeps the planner's order."""
        self.executor = executor
        self.planner = planner
        self.scorer = scorer
        self.ranker = ranker
        if ranker is not None and ranker.sees_touch:
            raise ConfigError("ranker", f"the ranking model reads {ranker.encoder.config.representation!r} taxel channels, "
                                        "which exist only after a grasp closes", hint="rank with a depth-only model")
        self.config = config if config is not None else SelectionConfig()
        self.task_maps = task_maps
        self.ground_truth = ground_truth
        if self.config.strategy == "touch" and scorer is None:
            raise ConfigError("selection.strategy", "the touch strategy needs a model", hint="give a model, or use strategy 'vision'")
        if scorer is not None:
            check_model_fits(scorer.predictor, scorer.encoder.config, task_map_available=task_maps is not None)

    def threshold(self) -> float:
        if self.config.threshold is not None:
            return self.config.threshold
        return self.scorer.predictor.threshold if self.scorer is not None else 0.5

    def run(
        self,
        task: str | None,
        *,
        seed: int = 0,
        should_abort: Callable[[], bool] = lambda: False,
        on_observation: Callable[[DepthFrame, NDArray[np.float32] | None, dict[str, Any]], None] | None = None,
        on_attempt: Callable[[AttemptResult], None] | None = None,
        max_attempts: int | None = None,
    ) -> SelectionResult:
        """One request: observe, plan, rank, try candidates. Device and model errors propagate (the caller makes the
        robot safe and reports them); an abort ends the request at the next safe point with outcome "aborted".

        ``on_observation(frame, task_map, plan)`` is called once the candidates are planned, before the first attempt
        (``plan``: :meth:`_plan_report`, what the planner offered and why it threw grasps away)."""
        if task is not None and task not in TASKS:
            raise ConfigError("task", f"must be one of {list(TASKS)}, got {task!r}")
        cfg = self.config
        limit = cfg.max_attempts if max_attempts is None else int(max_attempts)
        if cfg.strategy == "vision":
            limit = 1
        result = SelectionResult(task=task, strategy=cfg.strategy)
        timings = result.timings_s
        t_all = time.perf_counter()

        def lap(name: str, t0: float) -> float:
            now = time.perf_counter()
            timings[name] = now - t0
            return now

        try:
            if should_abort():
                raise SelectionAborted
            t = time.perf_counter()
            self.executor.prepare()
            t = lap("prepare_s", t)
            frame = self.executor.observe()
            result.frame = frame
            t = lap("observe_s", t)
            task_map = None
            if task is not None and self.task_maps is not None:
                task_map = self.task_maps.task_map(frame, task)
                t = lap("task_map_s", t)
            result.task_map = task_map
            # task-conditioned sampling: the planner draws contacts from the task's compatible regions first
            candidates = self.planner.plan(frame, n_candidates=cfg.n_candidates, seed=seed, task_map=task_map)
            result.planner_rejections = {k: int(v) for k, v in dict(getattr(self.planner, "last_rejections", {}) or {}).items()}
            t = lap("plan_s", t)
            learned = None if self.ranker is None else self.ranker.score_before_closing(frame, candidates, task_map)
            ranked = rank_candidates(candidates, frame, task_map, cfg, grasp_scores=learned)
            result.n_candidates = len(ranked)
            result.candidates = ranked
            lap("rank_s", t)
            if on_observation is not None:
                on_observation(frame, task_map, self._plan_report(result))
            if not ranked:
                why = ", ".join(f"{k} {v}" for k, v in sorted(result.planner_rejections.items(), key=lambda kv: -kv[1]) if v)
                result.outcome = "failure"
                result.reason = "the planner found no grasp candidate" + (f" (sampled grasps rejected by {why})" if why else "")
                return result
            self._try_candidates(result, ranked, task, task_map, limit, should_abort, on_attempt)
        except SelectionAborted:
            result.outcome, result.reason = "aborted", "stopped on request"
        finally:
            timings["total_s"] = time.perf_counter() - t_all
        return result

    def _try_candidates(self, result: SelectionResult, ranked: list[RankedCandidate], task: str | None,
                        task_map: NDArray[np.float32] | None, limit: int, should_abort: Callable[[], bool],
                        on_attempt: Callable[[AttemptResult], None] | None) -> None:
        cfg = self.config
        thr = self.threshold()
        rejected: list[AttemptResult] = []
        skipped = 0
        queue = list(ranked)
        while queue:
            rc = queue.pop(0)
            if len(rejected) >= limit:
                break
            if should_abort():
                raise SelectionAborted
            centre = rc.candidate.grasp_center_world
            assert centre is not None
            if rc.retry_of is None and cfg.retry_separation_m > 0 and any(
                    float(np.linalg.norm(centre - _centre(r))) < cfg.retry_separation_m for r in rejected):
                continue  # the model has just said no to (nearly) this grasp; a touch-corrected one is meant to be near
            attempt = self._attempt(result, rc, task, task_map, thr, should_abort, on_attempt)
            if attempt is None:
                skipped += 1
                if skipped > cfg.max_skipped_candidates:
                    result.reason = f"{skipped} candidates could not be reached"
                    return
                continue
            if attempt.lifted:
                return
            rejected.append(attempt)
            retry = self._touch_retry(attempt, rc)
            if retry is not None and len(rejected) < limit:
                queue.insert(0, retry)
        n = len(rejected)
        result.reason = f"no grasp cleared the threshold {thr:.2f} in {n} attempts" if n else "no candidate could be reached"
        scored = [a for a in rejected if a.success_probability is not None]
        if cfg.on_exhausted == "best" and scored:
            best = max(scored, key=lambda a: float(a.success_probability or 0.0))
            if float(best.success_probability or 0.0) >= cfg.min_fallback_probability and not should_abort():
                again = self._attempt(result, best.candidate, task, task_map, thr, should_abort, on_attempt, fallback=True)
                if again is not None and again.lifted:
                    return
        if not result.committed:
            result.outcome = "failure"

    def _plan_report(self, result: SelectionResult) -> dict[str, Any]:
        """What the planner offered for this request, for the attempt log's observation."""
        return {"planner": str(self.planner), "n_candidates": result.n_candidates,
                "rejections": dict(result.planner_rejections)}

    def _touch_retry(self, attempt: AttemptResult, rc: RankedCandidate) -> RankedCandidate | None:
        """With ``retry="touch"``: the rejected grasp corrected by its contacts (policy.touch_retry), or None (no contact,
        a correction too small to matter, or this grasp already a correction)."""
        cfg = self.config
        if cfg.retry != "touch" or attempt.outcome is None or rc.retry_of is not None or cfg.touch_retry.max_retries < 1:
            return None
        fingers = tuple(t.finger for t in self.executor.hal.tactile.layout.taxels)
        corr = touch_correction(attempt.outcome.observation, rc.candidate, fingers, cfg.touch_retry)
        if corr is None or corr.norm_m < cfg.touch_retry.min_shift_m:
            return None
        attempt.touch_correction = corr.to_dict()
        return RankedCandidate(rank=rc.rank, candidate=corrected_candidate(rc.candidate, corr), planner_rank=rc.planner_rank,
                               task_score=rc.task_score, rank_score=rc.rank_score, retry_of=attempt.index)

    def _attempt(self, result: SelectionResult, rc: RankedCandidate, task: str | None, task_map: NDArray[np.float32] | None,
                 thr: float, should_abort: Callable[[], bool], on_attempt: Callable[[AttemptResult], None] | None, *,
                 fallback: bool = False) -> AttemptResult | None:
        """Try one candidate through the executor's steps: approach, close and sense, decide, then lift and judge or release.
        Returns the attempt (lifted, or rejected and released), or None when the approach failed (skipped, backed off).
        ``fallback``: lift whatever the model says (the best of the rejected ones)."""
        ex = self.executor
        attempt = AttemptResult(index=len(result.attempts), candidate=rc, fallback=fallback)
        timings: dict[str, float] = {}
        goal = rc.candidate.T_world_wrist
        try:
            reached = ex.approach(goal, timings)
        except HalError as exc:
            if not ex.is_approach_failure(exc):
                raise
            attempt.skipped = f"approach failed: {exc}"
            log.info("candidate %d skipped: %s", rc.rank, exc)
            ex.release(retreat=isinstance(exc, DeviceTimeoutError))  # a refused goal never moved the arm: open only
            self._report(result, attempt, on_attempt)
            return None
        assert result.frame is not None
        obs = ex.close_and_sense(result.frame, goal, reached, timings)
        t0 = time.perf_counter()
        if self.ground_truth is not None:
            self.ground_truth.closed()
        attempt.n_contacts = obs.n_contacts
        attempt.object_detected = obs.gripper_after.object_detected
        commit, aborted = self._decide(attempt, obs, task, task_map, thr, should_abort, fallback=fallback)
        # tactile frame in -> decision out: the kinematics after the frame, then the decision itself
        attempt.decision_s = timings.get("kinematics_s", 0.0) + (time.perf_counter() - t0)
        attempt.committed = commit
        lift = None
        if commit:
            lift = ex.lift_and_judge(timings)
            attempt.lifted, attempt.held = True, lift.held
            if self.ground_truth is not None:
                verdict = self.ground_truth.lifted(task=task, lift_m=ex.config.lift_height_m)
                attempt.oracle_success, attempt.oracle_task_success = verdict.success, verdict.task_success
        else:
            ex.release(timings)  # not lifted: the object still rests on the table, opening is safe
        attempt.outcome = AttemptOutcome(observation=obs, lifted=commit, held=attempt.held, timings_s=timings,
                                         gripper_after_lift=None if lift is None else lift.gripper,
                                         tactile_after_lift=None if lift is None else lift.tactile)
        attempt.timings_s = dict(timings)
        self._report(result, attempt, on_attempt)
        if aborted:
            raise SelectionAborted
        if attempt.lifted:
            result.chosen = attempt
            result.holding = bool(attempt.held)
            result.outcome = "success" if attempt.held else "failure"
            result.reason = None if attempt.held else "the object was not held after the lift"
        return attempt

    def _decide(self, attempt: AttemptResult, obs: GraspObservation, task: str | None, task_map: NDArray[np.float32] | None,
                thr: float, should_abort: Callable[[], bool], *, fallback: bool) -> tuple[bool, bool]:
        """Score the closed grasp (when there is a model) and decide: (commit, aborted). An abort here never lifts."""
        p = t_p = None
        if self.scorer is not None:
            p, t_p = self.scorer.score(obs, task_map)
        attempt.success_probability, attempt.task_probability = p, t_p
        if should_abort():
            return False, True
        if self.config.strategy == "vision" or fallback:
            return True, False
        assert p is not None
        commit = p >= thr
        if commit and t_p is not None and task is not None and task_map is not None:
            commit = t_p >= self.config.task_threshold
        return commit, False

    @staticmethod
    def _report(result: SelectionResult, attempt: AttemptResult, on_attempt: Callable[[AttemptResult], None] | None) -> None:
        result.attempts.append(attempt)
        if on_attempt is not None:
            on_attempt(attempt)


__all__ = [
    "OUTCOMES",
    "STRATEGIES",
    "TASKS",
    "AttemptResult",
    "GraspSelector",
    "GroundTruth",
    "GroundTruthVerdict",
    "ModelScorer",
    "RankedCandidate",
    "SelectionConfig",
    "SelectionResult",
    "SimGroundTruth",
    "TaskMapSource",
    "rank_candidates",
    "task_scores",
]
