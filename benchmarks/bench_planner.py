"""Planner benchmark: the pinch planner beside the antipodal (height-map) planner on the same fresh held-out sim scenes, and
both against the ground-truth pinch oracle on the true shapes.

    .venv/bin/python benchmarks/bench_planner.py --scenes 200 --seed 50000 [--objects 1,4] [--split test]
                                                [--candidates 16] [--timing-candidates 200] [--oracle-trials 3]
                                                [--pictures docs/planner] [--task-oracle-trials K [--task-oracle-tasks open]]

Per scene (a seed; held-out shapes of every family with ``--split test``, D435 depth noise, the sim's head camera):

1. One depth frame; both planners plan ``--candidates`` grasps (task-blind), and, for the timing, ``--timing-candidates``
   grasps each, one after the other on the same frame, on one core (BLAS and OpenCV limited to one thread).
2. Per task the scene makes possible (an object with a part compatible with it, :meth:`ObjectSpec.supports`): the ground-truth
   task map of the frame; the pinch planner plans with it (``task_map=``), the antipodal planner without (it ignores maps);
   both lists are ranked as the selection loop ranks them (:func:`policy.selection.rank_candidates`, default task weight);
   the top candidate is task-compatible when both its contacts lie on parts compatible with the task (true shapes).
3. The oracle (:mod:`hal.sim.grasp_oracle`) samples pinches on the true shapes and tries up to ``--oracle-trials`` in physics:
   the scene is holdable when one holds.
4. With ``--task-oracle-trials K``, per possible task of ``--task-oracle-tasks`` (default every task), the oracle tries up to K
   pinches with both contacts on the task's parts: the task is *oracle-possible* when one holds and touches only such parts
   (a bottle's cap is labelled ``open``, and no pinch of this hand holds one). The top candidate's compatibility is then also
   given over those scenes: is a task the planner misses one the hand can do?

``--objects-dir DIR``: the scenes draw from a lab's URDF / mesh files (docs/objects.md; family "file"); the JSON adds
objects_dir, objects_loaded and objects_rejected (with reasons).

Prints per-family and overall comparisons, then one JSON line: scenes, scenes_with_candidate_rate, oracle_holdable_rate,
coverage_vs_oracle (of the scenes the oracle can hold, the share where the planner gives a candidate),
median_candidates, task_compatible_top_rate (per task), old_scenes_with_candidate_rate, plan_ms_median, old_plan_ms_median,
task_plan_ms_median and task_plan_no_footprint_ms_median (a task-conditioned plan with and without the task footprint),
and the old planner's figures beside the new ones (old_*); with ``--task-oracle-trials``, task_oracle_possible_scenes and
task_compatible_top_rate_oracle_possible (per task, over the scenes where the oracle did the task).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core: set before numpy loads BLAS
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hal.tasks import TASKS  # noqa: E402


def median(xs: list[float]) -> float:
    return float(statistics.median(xs)) if xs else float("nan")


def top_compatible(world: Any, candidates: list[Any], frame: Any, task_map: Any, task: str) -> bool:
    """Whether the top-ranked candidate (the selection loop's ranking) has both contacts on task-compatible parts of one object."""
    from hal.sim.grasp_oracle import contact_labels
    from policy.selection import SelectionConfig, rank_candidates

    if not candidates:
        return False
    top = rank_candidates(candidates, frame, task_map, SelectionConfig())[0].candidate
    labels = contact_labels(world, np.stack([top.contact_a_world, top.contact_bc_world]))
    if labels[0] is None or labels[1] is None or labels[0][0] != labels[1][0]:
        return False
    return bool(labels[0][2][task] and labels[1][2][task])


def distinct_violations(cands: list[Any], sep_m: float, sep_rad: float) -> int:
    """Pairs of candidates closer than sep_m in centre and sep_rad in axis (0 when every candidate is distinct)."""
    bad = 0
    for i in range(len(cands)):
        for j in range(i):
            near = np.linalg.norm(cands[i].grasp_center_world - cands[j].grasp_center_world) < sep_m
            same = float(cands[i].closing_axis_world @ cands[j].closing_axis_world) > np.cos(sep_rad)
            bad += int(near and same)
    return bad


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=50000, help="first scene seed (validation seeds used for tuning: 1000-1199)")
    ap.add_argument("--objects", default="1,4", help="objects per scene, LOW,HIGH")
    ap.add_argument("--split", default="test", choices=("train", "test", "all"))
    ap.add_argument("--candidates", type=int, default=16)
    ap.add_argument("--timing-candidates", type=int, default=200)
    ap.add_argument("--oracle-trials", type=int, default=3, help="physics trials per scene (0: no oracle)")
    ap.add_argument("--task-oracle-trials", type=int, default=0, metavar="K",
                    help="per possible task, up to K oracle pinches on its parts: is the task possible for this hand (0: no)")
    ap.add_argument("--task-oracle-tasks", default=",".join(TASKS), help="the tasks --task-oracle-trials tries (comma list)")
    ap.add_argument("--pictures", default=None, help="write one picture of the candidates per family here (PNG)")
    ap.add_argument("--objects-dir", default=None, metavar="DIR",
                    help="scenes from this folder of URDF / OBJ / STL / GLB files, every file of it (docs/objects.md)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    cv2.setNumThreads(1)
    lo, hi = (int(x) for x in args.objects.split(","))

    from hal.sim.config import SimWorldConfig
    from hal.sim.grasp_oracle import GraspOracle, GraspOracleConfig
    from hal.sim.mesh_objects import objects_report
    from hal.sim.trial import SimRig
    from hal.sim.world import SimulationDivergedError
    from perception.antipodal import AntipodalPlanner
    from perception.gripper_model import oracle_geometry
    from perception.pinch import PinchPlanner, PinchPlannerConfig

    # --objects-dir: a lab's files (family "file"), every one of them (no model is trained here, so no file is a training one)
    rig = SimRig(SimWorldConfig(split=args.split, n_objects=(lo, hi), objects_dir=args.objects_dir,
                                objects_split=None if args.objects_dir is None else "all")).connect()
    rep = objects_report(rig.world.library)  # {} on the library
    args.objects_report = {k: rep[k] for k in ("objects_dir", "objects_loaded", "objects_rejected") if k in rep}
    assert rig.camera is not None
    oracle = GraspOracle(rig, oracle_geometry(), GraspOracleConfig(max_trials=max(1, args.oracle_trials)))
    task_oracle = GraspOracle(rig, oracle.geometry, GraspOracleConfig(max_trials=max(1, args.task_oracle_trials)))
    oracle_tasks = [t for t in args.task_oracle_tasks.split(",") if t] if args.task_oracle_trials > 0 else []
    for t in oracle_tasks:
        if t not in TASKS:
            ap.error(f"--task-oracle-tasks: {t!r} is not a task (one of {', '.join(TASKS)})")
    old, new = AntipodalPlanner(), PinchPlanner()
    no_footprint = PinchPlanner(PinchPlannerConfig(task_footprint=False))  # the cost of the task footprint, same map
    sep_m, sep_rad = new.config.separation_m, new.config.separation_rad
    rows: list[dict[str, Any]] = []
    pictured: set[str] = set()
    t_all = time.perf_counter()
    for i, seed in enumerate(range(args.seed, args.seed + args.scenes)):
        world = rig.world
        world.reset(seed)
        frame = rig.camera.capture()
        fams = sorted({o.spec.family for o in world.objects})
        row: dict[str, Any] = {"seed": seed, "families": fams, "objects": len(world.objects)}
        c_old = old.plan(frame, n_candidates=args.candidates, seed=seed)
        c_new = new.plan(frame, n_candidates=args.candidates, seed=seed)
        row.update(old_n=len(c_old), new_n=len(c_new), rejections=dict(new.last_rejections),
                   duplicates=distinct_violations(c_new, sep_m, sep_rad))
        # timing: the same frame and seed, old then new, one core
        t0 = time.perf_counter()
        old.plan(frame, n_candidates=args.timing_candidates, seed=seed)
        t1 = time.perf_counter()
        big = new.plan(frame, n_candidates=args.timing_candidates, seed=seed)
        t2 = time.perf_counter()
        row.update(old_ms=1e3 * (t1 - t0), new_ms=1e3 * (t2 - t1), new_n_timing=len(big))
        tasks: dict[str, dict[str, bool]] = {}
        for task in TASKS:
            if not any(o.spec.supports(task) for o in world.objects):
                continue
            tm = rig.camera.task_map(task)
            t0 = time.perf_counter()
            no_footprint.plan(frame, n_candidates=args.candidates, seed=seed, task_map=tm)
            t1 = time.perf_counter()
            c_task = new.plan(frame, n_candidates=args.candidates, seed=seed, task_map=tm)
            t2 = time.perf_counter()
            row.setdefault("task_plan_ms", []).append((1e3 * (t2 - t1), 1e3 * (t1 - t0)))
            tasks[task] = {"new": top_compatible(world, c_task, frame, tm, task),
                           "old": top_compatible(world, c_old, frame, tm, task)}
        row["tasks"] = tasks
        if args.pictures and len(world.objects) == 1 and fams[0] not in pictured:
            from perception.viz import depth_to_bgr, draw_candidates, write_png

            base = depth_to_bgr(frame.depth_m, frame.valid)
            # both panels cropped to the object (the seen points above the table, from the true object mask) plus a margin
            ys, xs = np.nonzero(rig.camera.object_mask() >= 0)
            pad = 60
            y0, y1 = max(0, ys.min() - pad), min(base.shape[0], ys.max() + pad)
            x0, x1 = max(0, xs.min() - pad), min(base.shape[1], xs.max() + pad)
            panels = []
            for name, cs in (("antipodal", c_old), ("pinch", c_new)):
                img = draw_candidates(base, cs, frame.intrinsics, frame.T_world_camera)[y0:y1, x0:x1].copy()
                cv2.putText(img, f"{name}: {len(cs)}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
                panels.append(img)
            write_png(Path(args.pictures) / f"{fams[0]}.png", np.concatenate(panels, axis=1))
            pictured.add(fams[0])
        if args.oracle_trials > 0:
            try:
                v = oracle.evaluate(seed)
                row.update(holdable=v.holdable, pairs=v.pairs, oracle_trials=len(v.trials), oracle_invalid=v.invalid)
            except SimulationDivergedError as exc:
                row.update(holdable=False, pairs=0, oracle_trials=0, oracle_invalid=str(exc))
        for task in oracle_tasks:
            if task in tasks:  # a diverged simulation counts as not possible (a lower bound, as holdable is)
                try:
                    tasks[task]["oracle_possible"] = bool(task_oracle.evaluate(seed, task=task).task_holdable[task])
                except SimulationDivergedError:
                    tasks[task]["oracle_possible"] = False
        rows.append(row)
        if (i + 1) % 10 == 0 or i + 1 == args.scenes:
            print(f"  {i + 1}/{args.scenes} scenes ({time.perf_counter() - t_all:.0f} s): with a candidate: pinch "
                  f"{sum(r['new_n'] > 0 for r in rows)}, antipodal {sum(r['old_n'] > 0 for r in rows)}; oracle holdable "
                  f"{sum(bool(r.get('holdable')) for r in rows)}", flush=True)
    rig.close()
    rig.world.close()
    return report(rows, args)


def report(rows: list[dict[str, Any]], args: argparse.Namespace) -> int:
    n = len(rows)
    scored = [r for r in rows if not r.get("oracle_invalid")]
    holdable = [r for r in scored if r.get("holdable")]

    def rate(xs: list[bool]) -> float:
        return sum(xs) / len(xs) if xs else float("nan")

    doc: dict[str, Any] = {"scenes": n, "seed": args.seed, "objects": args.objects, "split": args.split,
                           "candidates_asked": args.candidates, **getattr(args, "objects_report", {})}
    for tag, key in (("", "new_n"), ("old_", "old_n")):
        doc[f"{tag}scenes_with_candidate_rate"] = round(rate([r[key] > 0 for r in rows]), 4)
        doc[f"{tag}median_candidates"] = median([float(r[key]) for r in rows])
        doc[f"{tag}coverage_vs_oracle"] = round(rate([r[key] > 0 for r in holdable]), 4) if holdable else None
        doc[f"{tag}full_rate"] = round(rate([r[key] >= args.candidates for r in rows]), 4)
    doc["oracle_holdable_rate"] = round(rate([bool(r.get("holdable")) for r in scored]), 4) if args.oracle_trials else None
    doc["oracle_invalid_scenes"] = n - len(scored)
    doc["candidate_not_holdable_scenes"] = sum(r["new_n"] > 0 and not r.get("holdable") for r in scored)
    doc["holdable_without_candidate_seeds"] = [r["seed"] for r in holdable if r["new_n"] == 0]
    for tag, who in (("", "new"), ("old_", "old")):
        doc[f"{tag}task_compatible_top_rate"] = {
            t: round(rate([r["tasks"][t][who] for r in rows if t in r["tasks"]]), 4) for t in TASKS}
    doc["task_possible_scenes"] = {t: sum(t in r["tasks"] for r in rows) for t in TASKS}
    if args.task_oracle_trials > 0:
        able = {t: [r["tasks"][t] for r in rows if r["tasks"].get(t, {}).get("oracle_possible")] for t in TASKS}
        tried = {t for r in rows for t, v in r["tasks"].items() if "oracle_possible" in v}
        doc["task_oracle_trials"] = args.task_oracle_trials
        doc["task_oracle_possible_scenes"] = {t: len(able[t]) for t in TASKS if t in tried}
        for tag, who in (("", "new"), ("old_", "old")):
            doc[f"{tag}task_compatible_top_rate_oracle_possible"] = {
                t: round(rate([v[who] for v in able[t]]), 4) if able[t] else None for t in TASKS if t in tried}
    doc["plan_ms_median"] = round(median([r["new_ms"] for r in rows]), 2)
    doc["old_plan_ms_median"] = round(median([r["old_ms"] for r in rows]), 2)
    doc["plan_ms_ratio_new_over_old"] = round(median([r["new_ms"] / max(r["old_ms"], 1e-6) for r in rows]), 3)
    task_ms = [pair for r in rows for pair in r.get("task_plan_ms", [])]  # (footprint on, off) per task-conditioned plan
    if task_ms:
        doc["task_plan_ms_median"] = round(median([a for a, _ in task_ms]), 2)
        doc["task_plan_no_footprint_ms_median"] = round(median([b for _, b in task_ms]), 2)
        doc["task_plan_footprint_ratio"] = round(median([a / max(b, 1e-6) for a, b in task_ms]), 3)
    doc["timing_candidates"] = args.timing_candidates
    doc["timing_candidates_median_returned"] = median([float(r["new_n_timing"]) for r in rows])
    doc["duplicate_pairs"] = sum(r["duplicates"] for r in rows)
    rej: dict[str, int] = defaultdict(int)
    for r in rows:
        if r["new_n"] < args.candidates:
            for k, v in r["rejections"].items():
                rej[k] += v
    doc["rejections_in_short_scenes"] = dict(rej)
    fam: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        for f in r["families"]:
            fam[f]["new"].append(r["new_n"])
            fam[f]["old"].append(r["old_n"])
            if "holdable" in r:
                fam[f]["holdable"].append(float(bool(r["holdable"])))
    print(f"\n{n} scenes (seeds {args.seed}..{args.seed + n - 1}, split {args.split}, {args.objects} objects), "
          f"{args.candidates} candidates asked:")
    print(f"  {'family':<10} {'scenes':>6} {'pinch: with cand / median':>27} {'antipodal: with cand / median':>31} {'oracle holdable':>16}")
    for f in sorted(fam):
        d = fam[f]
        print(f"  {f:<10} {len(d['new']):>6} {rate([x > 0 for x in d['new']]):>19.2f} / {median(d['new']):>5.1f} "
              f"{rate([x > 0 for x in d['old']]):>23.2f} / {median(d['old']):>5.1f} {rate([x > 0 for x in d['holdable']]):>16.2f}")
    print(f"  scenes with a candidate: pinch {doc['scenes_with_candidate_rate']:.3f}, antipodal "
          f"{doc['old_scenes_with_candidate_rate']:.3f}; oracle holdable {doc['oracle_holdable_rate']}; coverage of the "
          f"holdable scenes: pinch {doc['coverage_vs_oracle']}, antipodal {doc['old_coverage_vs_oracle']}")
    print(f"  median candidates: pinch {doc['median_candidates']}, antipodal {doc['old_median_candidates']} (of {args.candidates})")
    print(f"  top-ranked candidate task-compatible (ground-truth maps): pinch {doc['task_compatible_top_rate']}, "
          f"antipodal {doc['old_task_compatible_top_rate']} (possible scenes {doc['task_possible_scenes']})")
    if args.task_oracle_trials > 0:
        print(f"  ... over the scenes where the oracle did the task ({doc['task_oracle_possible_scenes']}): pinch "
              f"{doc['task_compatible_top_rate_oracle_possible']}, antipodal {doc['old_task_compatible_top_rate_oracle_possible']}")
    print(f"  {args.timing_candidates} candidates, one core, median: pinch {doc['plan_ms_median']} ms, antipodal "
          f"{doc['old_plan_ms_median']} ms (ratio {doc['plan_ms_ratio_new_over_old']})")
    if task_ms:
        print(f"  {args.candidates} candidates with a ground-truth task map, median: pinch {doc['task_plan_ms_median']} ms, "
              f"without the task footprint {doc['task_plan_no_footprint_ms_median']} ms (ratio {doc['task_plan_footprint_ratio']})")
    print(f"  rejections in scenes short of {args.candidates}: {doc['rejections_in_short_scenes']}")
    print(json.dumps(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
