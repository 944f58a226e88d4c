"""Mission benchmark: task-aware grasping in closed loop in simulation, with the task heat map from nowhere (task-blind),
from the task-map model (as on the robot) or from the simulator's ground truth; the same held-out scenes for every
strategy in one run.

    .venv/bin/python benchmarks/bench_mission.py [--trials 200] [--seed-base 60000] [--taskmap models/vtgrasp-taskmap.onnx]
                                                [--model models/vtgrasp-default.onnx] [--objects 3,5] [--regime realistic]

Strategies, each run on every scene from identical starts (the trial rig of benchmarks/bench_runtime.py: one world, fresh
devices per run, the same frame, planner seed and candidates):

- ``task_blind``: rank by the planner's score alone, commit the top candidate (vision);
- ``predicted_map``: the planner's score blended with the predicted task map (policy.taskmap), commit the top candidate;
- ``ground_truth_map``: the same with the simulator's ground-truth map (the ceiling of the map);
- ``touch_predicted_map``: the predicted map's ranking, and touch verification of each closed grasp by the grasp model
  (``--model``; with a task head also its task probability against ``--task-threshold``), at most ``--max-attempts``
  closes, then the best-scored one.

Task ``TASKS[i % 4]`` on scene ``i``. Task success: the committed lift held the object (the oracle) and the fingers
touched only parts compatible with the task; counted over the scenes where the task is possible (an object in the scene
has a compatible part; an object without a lid cannot be opened). Held: the committed lift held, over all valid scenes.
Scenes where the simulation diverged in any run are left out of all. With ``--oracle-trials K`` the pinch oracle
(hal.sim.grasp_oracle, exact shapes and poses, physics) first tries up to K pinches with both contacts on compatible parts
on every possible scene: the scenes where one did the task are "oracle-possible" (a lower bound: the hand can do the task
there), and the JSON adds ``oracle_trials``, ``task_oracle_possible_trials`` (overall and ``_by_task``) and per strategy
``<s>_task_success_oracle_possible`` with ``strategies.<s>.per_task_oracle_possible``: the figure without the scenes
where no tried pinch of this hand did the task (a 30 mm cap passes between B and C; the part labels still count it).
``--objects-dir DIR``: scenes from a lab's URDF / mesh files (docs/objects.md; an unlabelled file makes only carry
possible); the JSON adds objects_dir, objects_loaded and objects_rejected. Prints a table, then ends with one JSON line:
``trials``, per strategy ``<s>_task_success``, ``<s>_held``, and ``strategies.<s>`` with ``per_task``.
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

from benchmarks.bench_runtime import TrialRig, add_rig_arguments, planner_options  # noqa: E402  (the trial rig, owned there)
from hal.tasks import TASKS  # noqa: E402
from policy.selection import TASK_BLENDS, SelectionConfig  # noqa: E402
from runtime.daemon.config import DEFAULT_MODEL_PATH, DEFAULT_TASKMAP_PATH  # noqa: E402

STRATEGIES = ("task_blind", "predicted_map", "ground_truth_map", "touch_predicted_map")


class MissionRig(TrialRig):
    """TrialRig with the task heat map chosen per run (``"none"``, ``"predicted"`` or ``"ground_truth"``)."""

    def __init__(self, n_objects: tuple[int, int], taskmap: Any, *, objects_dir: str | None = None,
                 regime: str = "nominal", planner_options: dict[str, Any] | None = None) -> None:
        super().__init__(n_objects, objects_dir=objects_dir, regime=regime, planner_options=planner_options)
        self.taskmap = taskmap

    def run_with(self, seed: int, task: str, selection: dict[str, Any], scorer: Any, maps: str, ranker: Any = None) -> Any:
        """:meth:`TrialRig.run` with the map ``maps`` names, and whether ``task`` is possible on that scene."""
        source = {"none": None, "predicted": self.taskmap, "ground_truth": "ground_truth"}[maps]
        result = self.run(seed, task, selection, scorer, ranker, task_maps=source)
        return result, self.task_possible(task)


def rate(xs: list[bool]) -> float | None:
    return round(sum(xs) / len(xs), 4) if xs else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed-base", type=int, default=60000, help="first scene seed (held-out shapes: the test split)")
    ap.add_argument("--taskmap", default=str(DEFAULT_TASKMAP_PATH), help="task-map model (vtgrasp taskmap export)")
    ap.add_argument("--model", default=str(DEFAULT_MODEL_PATH), help="grasp-success model of the touch strategy")
    ap.add_argument("--objects", default="3,5", help="objects per scene, LOW,HIGH")
    ap.add_argument("--task-weight", type=float, default=SelectionConfig().task_weight,
                    help="selection.task_weight of the map strategies (default: the daemon's)")
    ap.add_argument("--task-blend", default=SelectionConfig().task_blend, choices=TASK_BLENDS,
                    help="selection.task_blend of the map strategies (default: the daemon's)")
    ap.add_argument("--max-attempts", type=int, default=3)
    ap.add_argument("--task-threshold", type=float, default=0.5)
    ap.add_argument("--strategies", default=",".join(STRATEGIES))
    ap.add_argument("--ranker-model", default=None, metavar="MODEL.onnx",
                    help="a depth-only model that ranks the candidates before closing in every strategy (the daemon's ranker; "
                         "e.g. models/vtgrasp-ranker.onnx); default: the planner's order")
    ap.add_argument("--oracle-trials", type=int, default=0, metavar="K",
                    help="pinch-oracle trials per scene on the task's compatible parts (0: no oracle; see above)")
    ap.add_argument("--regime", default="nominal", help="simulation regime (hal.sim.regime; docs/regime.md): nominal or realistic")
    add_rig_arguments(ap)
    ap.add_argument("--objects-dir", default=None, metavar="DIR",
                    help="scenes from this folder of URDF / OBJ / STL / GLB files, every file of it (docs/objects.md)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from hal.sim.world import SimulationDivergedError
    from policy.predictor import GraspPredictor
    from policy.selection import ModelScorer
    from policy.taskmap import OnnxTaskMapSource

    strategies = [s for s in args.strategies.split(",") if s]
    bad = [s for s in strategies if s not in STRATEGIES]
    if bad:
        ap.error(f"unknown strategies {bad}; known: {list(STRATEGIES)}")
    taskmap = OnnxTaskMapSource(args.taskmap)
    scorer = ModelScorer(GraspPredictor(args.model))
    ranker = None if args.ranker_model is None else ModelScorer(GraspPredictor(args.ranker_model))
    lo, hi = (int(x) for x in args.objects.split(","))
    from hal.sim.mesh_objects import objects_report

    rig = MissionRig((lo, hi), taskmap, objects_dir=None if args.objects_dir is None else str(Path(args.objects_dir).resolve()),
                     regime=args.regime, planner_options=planner_options(args.planner_option))
    objects = objects_report(rig.world.library)  # {} on the library; with --objects-dir what loaded and what was rejected
    w = args.task_weight
    plans: dict[str, tuple[dict[str, Any], str]] = {
        "task_blind": ({"strategy": "vision"}, "none"),
        "predicted_map": ({"strategy": "vision", "task_weight": w, "task_blend": args.task_blend}, "predicted"),
        "ground_truth_map": ({"strategy": "vision", "task_weight": w, "task_blend": args.task_blend}, "ground_truth"),
        "touch_predicted_map": ({"strategy": "touch", "task_weight": w, "task_blend": args.task_blend,
                                 "max_attempts": args.max_attempts,
                                 "task_threshold": args.task_threshold, "on_exhausted": "best"}, "predicted"),
    }
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for i in range(args.trials):
        seed = args.seed_base + i
        task = TASKS[i % len(TASKS)]
        row: dict[str, Any] = {"seed": seed, "task": task}
        try:
            if args.oracle_trials > 0:
                row["oracle"] = rig.task_oracle(seed, task, args.oracle_trials)
            for s in strategies:
                sel, maps = plans[s]
                res, possible = rig.run_with(seed, task, sel, scorer, maps, ranker)
                row["possible"] = possible
                row[s] = {"held": bool(res.committed and res.oracle_success), "task": bool(res.task_success)}
        except SimulationDivergedError as exc:
            row["invalid"] = str(exc)
        rows.append(row)
        if (i + 1) % 10 == 0 or i + 1 == args.trials:
            ok = [r for r in rows if "invalid" not in r and r["possible"]]
            print(f"  {i + 1}/{args.trials} scenes ({time.perf_counter() - t0:.0f} s): task success "
                  + ", ".join(f"{s} {sum(r[s]['task'] for r in ok)}" for s in strategies) + f" of {len(ok)} possible",
                  flush=True)
    rig.close()
    if args.rows_out:
        Path(args.rows_out).write_text("".join(json.dumps(r) + "\n" for r in rows))
    valid = [r for r in rows if "invalid" not in r]
    possible = [r for r in valid if r["possible"]]
    doc: dict[str, Any] = {"trials": len(valid), "invalid_trials": len(rows) - len(valid), "task_possible_trials": len(possible),
                           "seed_base": args.seed_base, "objects": [lo, hi], "task_weight": w,
                           "task_blend": args.task_blend, "taskmap": args.taskmap,
                           "model": args.model, "ranker_model": args.ranker_model, "planner": type(rig.planner).__name__,
                           "regime": args.regime, "planner_options": planner_options(args.planner_option),
                           "device_error_runs": len(rig.device_errors),
                           "wall_s": round(time.perf_counter() - t0, 1), "strategies": {},
                           **{k: objects[k] for k in ("objects_dir", "objects_loaded", "objects_rejected") if k in objects}}
    print(f"\nclosed-loop sim, {len(valid)} held-out scenes (seeds {args.seed_base}..{args.seed_base + args.trials - 1}; "
          f"{len(rows) - len(valid)} invalid), {lo}-{hi} objects; task possible in {len(possible)}:")
    print(f"  {'strategy':22s} {'task success':>12s} {'held':>6s}  " + "  ".join(f"{t:>8s}" for t in TASKS))
    for s in strategies:
        ts = rate([r[s]["task"] for r in possible])
        held = rate([r[s]["held"] for r in valid])
        per = {t: rate([r[s]["task"] for r in possible if r["task"] == t]) for t in TASKS}
        n_per = {t: len([r for r in possible if r["task"] == t]) for t in TASKS}
        doc["strategies"][s] = {"task_success": ts, "held": held, "per_task": per, "per_task_trials": n_per}
        doc[f"{s}_task_success"] = ts
        doc[f"{s}_held"] = held
        print(f"  {s:22s} {ts!s:>12s} {held!s:>6s}  " + "  ".join(f"{per[t]!s:>8s}" for t in TASKS))
    if args.oracle_trials > 0:
        doable = [r for r in possible if r["oracle"]["possible"]]
        doc["oracle_trials"] = args.oracle_trials
        doc["task_oracle_possible_trials"] = len(doable)
        doc["task_oracle_possible_by_task"] = {t: len([r for r in doable if r["task"] == t]) for t in TASKS}
        doc["oracle_invalid_trials"] = len([r for r in possible if r["oracle"]["invalid"]])
        print(f"\n  oracle-possible scenes (a pinch of the {args.oracle_trials} tried did the task): {len(doable)} of "
              f"{len(possible)}; " + ", ".join(f"{t} {doc['task_oracle_possible_by_task'][t]}" for t in TASKS))
        for s in strategies:
            ts = rate([r[s]["task"] for r in doable])
            per = {t: rate([r[s]["task"] for r in doable if r["task"] == t]) for t in TASKS}
            doc["strategies"][s]["per_task_oracle_possible"] = per
            doc[f"{s}_task_success_oracle_possible"] = ts
            print(f"  {s:22s} {ts!s:>12s} {'':>6s}  " + "  ".join(f"{per[t]!s:>8s}" for t in TASKS))
    base = doc.get("task_blind_task_success")
    for s in strategies:
        v = doc.get(f"{s}_task_success")
        if base is not None and v is not None and s != "task_blind":
            doc[f"{s}_vs_task_blind_points"] = round(100 * (v - base), 2)
            print(f"  {s}: {100 * (v - base):+.1f} points over task_blind")
    print(json.dumps(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
