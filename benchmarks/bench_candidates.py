"""Candidate benchmark: every candidate of a scene tried alone in physics, so that rankings are compared on the very same
outcomes (how the planner's task footprint and the task weight were chosen, on validation seeds; docs/benchmarks.md).

    .venv/bin/python benchmarks/bench_candidates.py [--scenes 60] [--seed-base 40000] [--candidates 16]
        [--regime realistic] [--maps ground_truth|predicted] [--ranker-model models/vtgrasp-ranker.onnx]
        [--planner-option KEY=VALUE ...] [--task-weight W] [--task-blend product|sum] [--rows-out FILE.jsonl]

Per scene ``i`` (seed ``seed_base + i``, task ``TASKS[i % 4]`` as in bench_runtime, held-out shapes, 3-5 objects): one
frame, the task map (the simulator's ground truth, or the shipped task-map model's), the planner's candidates with it;
then each candidate alone, from the same start (the world reset to the scene's seed, fresh devices): approach, close, lift,
no verification, and the oracle's verdicts (held; task success: held and every contact on a compatible part).

Rankings, each judged by its top candidate's task success over the scenes where the task is possible:
``planner`` (the planner's own order), ``selection`` (the selection loop's ranking: planner score blended with the task
value, ``policy.selection.rank_candidates``), ``ranker_selection`` (the same with the depth-only ranker's P(success) in the
planner score's place; with ``--ranker-model``), and ``ceiling`` (some candidate succeeds). Prints a table, then one JSON
line: ``scenes``, ``task_possible_scenes``, ``<ranking>_task_success`` and ``<ranking>_held`` per ranking,
``ceiling_task_success``, ``attempts``, ``wall_s``. ``--rows-out`` writes one row per scene: every candidate's outcome
with its ``pads`` (whether finger A's, B's and C's pads meet the seen object, the pinch planner's ``pad_check`` test,
recorded whatever the check's setting) and every ranking's full order, so other rankings and filters can be judged on
the same outcomes afterwards.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.bench_runtime import TrialRig, add_rig_arguments, planner_options  # noqa: E402
from hal.tasks import TASKS  # noqa: E402
from perception.planner import GraspCandidate, GraspPlanner  # noqa: E402
from policy.selection import TASK_BLENDS, SelectionConfig  # noqa: E402
from runtime.daemon.config import DEFAULT_MODEL_PATH, DEFAULT_TASKMAP_PATH  # noqa: E402


class OneCandidate(GraspPlanner):
    """A planner that offers one given candidate (so the selection loop tries exactly that grasp)."""

    config_class = dict
    name = "one"

    def __init__(self, candidate: GraspCandidate) -> None:
        super().__init__({})
        self.candidate = candidate

    def plan(self, frame: Any, *, n_candidates: int, seed: int, task_map: Any = None) -> list[GraspCandidate]:
        return [self.candidate]


def scene_row(rig: TrialRig, seed: int, task: str, n_candidates: int, taskmap: Any, scorer: Any, ranker: Any,
              task_weight: float, task_blend: str) -> dict[str, Any]:
    from policy.selection import SimGroundTruth, rank_candidates

    rig.world.reset(seed)
    dev = rig.devices()
    try:
        frame = dev["camera"].capture()
        gt = SimGroundTruth(rig.world, dev["camera"], rig.oracle)
        task_map = (gt if taskmap is None else taskmap).task_map(frame, task)
        candidates = rig.planner.plan(frame, n_candidates=n_candidates, seed=seed, task_map=task_map)
        pads = _pads_meet(rig.planner, frame, candidates)
    finally:
        for d in dev.values():
            d.close()
    outcomes = []
    for c in candidates:
        res = rig.run(seed, task, {"strategy": "vision"}, scorer, task_maps=None, planner=OneCandidate(c))
        outcomes.append({"held": bool(res.committed and res.oracle_success), "task": bool(res.task_success),
                         "pads": pads[len(outcomes)]})
    cfg = SelectionConfig(task_weight=task_weight, task_blend=task_blend)
    ranked = {"planner": list(range(len(candidates))),
              "selection": [r.planner_rank for r in rank_candidates(candidates, frame, task_map, cfg)]}
    if ranker is not None and candidates:
        p = ranker.score_before_closing(frame, candidates, task_map)
        ranked["ranker_selection"] = [r.planner_rank for r in rank_candidates(candidates, frame, task_map, cfg, grasp_scores=p)]
    row: dict[str, Any] = {"seed": seed, "task": task, "possible": rig.task_possible(task), "candidates": len(candidates),
                           "outcomes": outcomes, "ceiling": any(o["task"] for o in outcomes), "orders": ranked}
    for name, order in ranked.items():
        top = outcomes[order[0]] if order else {"held": False, "task": False}
        row[name] = dict(top)
    return row


def _pads_meet(planner: Any, frame: Any, candidates: list[GraspCandidate]) -> list[list[bool]]:
    """Per candidate, whether the pads of fingers A, B and C meet the seen object (the pinch planner's test; [] without
    it), so that the pad check can be judged on the same outcomes."""
    import numpy as np

    if not hasattr(planner, "pads_meet") or not candidates:
        return [[] for _ in candidates]
    scene = planner.scene_model(frame)
    T = np.stack([np.asarray(c.T_world_wrist) for c in candidates])
    met = planner.pads_meet(scene, frame, T, np.array([c.width_m for c in candidates]))
    return [[bool(x) for x in row] for row in met]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--seed-base", type=int, default=40000, help="first scene seed (40000..: the validation seeds)")
    ap.add_argument("--candidates", type=int, default=16)
    ap.add_argument("--regime", default="realistic", choices=("nominal", "realistic"))
    ap.add_argument("--maps", default="ground_truth", choices=("ground_truth", "predicted"))
    ap.add_argument("--taskmap", default=str(DEFAULT_TASKMAP_PATH), help="task-map model of --maps predicted")
    ap.add_argument("--model", default=str(DEFAULT_MODEL_PATH), help="grasp model (the loop needs one; vision never asks it)")
    ap.add_argument("--ranker-model", default=None, metavar="MODEL.onnx")
    ap.add_argument("--task-weight", type=float, default=SelectionConfig().task_weight, help="default: the daemon's")
    ap.add_argument("--task-blend", default=SelectionConfig().task_blend, choices=TASK_BLENDS, help="default: the daemon's")
    add_rig_arguments(ap, rows="every scene's row (each candidate's outcome and pads, every ranking's order)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from policy.predictor import GraspPredictor
    from policy.selection import ModelScorer

    taskmap = None
    if args.maps == "predicted":
        from policy.taskmap import OnnxTaskMapSource

        taskmap = OnnxTaskMapSource(args.taskmap)
    scorer = ModelScorer(GraspPredictor(args.model))
    ranker = None if args.ranker_model is None else ModelScorer(GraspPredictor(args.ranker_model))
    rig = TrialRig((3, 5), regime=args.regime, planner_options=planner_options(args.planner_option))
    rows = []
    t0 = time.perf_counter()
    try:
        for i in range(args.scenes):
            seed = args.seed_base + i
            rows.append(scene_row(rig, seed, TASKS[i % len(TASKS)], args.candidates, taskmap, scorer, ranker,
                                  args.task_weight, args.task_blend))
            if (i + 1) % 10 == 0 or i + 1 == args.scenes:
                print(f"  {i + 1}/{args.scenes} scenes ({time.perf_counter() - t0:.0f} s)", flush=True)
    finally:
        rig.close()
    if args.rows_out:
        Path(args.rows_out).write_text("".join(json.dumps(r) + "\n" for r in rows))
    possible = [r for r in rows if r["possible"]]
    names = [n for n in ("planner", "selection", "ranker_selection") if rows and n in rows[0]]
    doc: dict[str, Any] = {"scenes": len(rows), "task_possible_scenes": len(possible), "seed_base": args.seed_base,
                           "regime": args.regime, "maps": args.maps, "task_weight": args.task_weight,
                           "task_blend": args.task_blend,
                           "planner_options": planner_options(args.planner_option), "ranker_model": args.ranker_model,
                           "attempts": sum(len(r["outcomes"]) for r in rows)}

    def rate(xs: list[bool]) -> float | None:
        return round(sum(xs) / len(xs), 4) if xs else None

    print(f"\n{len(rows)} scenes ({len(possible)} task-possible), every candidate tried alone; the top candidate of each "
          f"ranking ({args.maps} maps):")
    for n in names:
        doc[f"{n}_task_success"] = rate([r[n]["task"] for r in possible])
        doc[f"{n}_held"] = rate([r[n]["held"] for r in rows])
        per = {t: rate([r[n]["task"] for r in possible if r["task"] == t]) for t in TASKS}
        doc[f"{n}_task_success_by_task"] = per
        print(f"  {n:18s} task success {doc[f'{n}_task_success']}  held {doc[f'{n}_held']}  by task {per}")
    doc["ceiling_task_success"] = rate([r["ceiling"] for r in possible])
    doc["wall_s"] = round(time.perf_counter() - t0, 1)
    print(f"  a candidate that succeeds exists in {doc['ceiling_task_success']} of the task-possible scenes")
    print(json.dumps(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
