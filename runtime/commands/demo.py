"""`vtgrasp demo`: the main job on its embedded default (what `make demo` runs).

The robot-side daemon's service in sim mode, with the shipped default model (models/vtgrasp-default.onnx), grasps objects for a task in
a few seeded scenes: plan -> close in pinch mode -> read the taxels -> encode -> predict -> commit or try the next candidate. It prints a
summary (attempts, success, task success, latencies), writes pictures of the visuotactile inputs of every attempt and one
self-contained HTML report of every scene (runs/demo/report.html: the pictures with the gripper at the grasp tried, the
result table, the latencies). The last line of the output is the report's path.
"""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the sim daemon with the default model grasping in a few seeded scenes")
    p.add_argument("--scenes", type=int, default=8,
                   help="seeded scenes, tasks carry, pour, handover, open in turn (default 8: every task twice)")
    p.add_argument("--seed", type=int, default=0, help="first scene seed (default 0)")
    p.add_argument("--model", default=None, help="ONNX model (default: models/vtgrasp-default.onnx)")
    p.add_argument("--out", default="runs/demo", help="where the grasp log and the pictures go (default runs/demo)")
    p.add_argument("--no-pictures", action="store_true", help="no PNG files (the report is still written)")
    p.add_argument("--no-ranker", action="store_true",
                   help="rank by the planner's score, not the shipped depth-only ranker (models/vtgrasp-ranker.onnx)")
    p.set_defaults(func=demo)


def demo(args: argparse.Namespace) -> int:
    from runtime.daemon.config import DEFAULT_RANKER_PATH
    from runtime.daemon.demo import run_sim_demo

    summary = run_sim_demo(scenes=args.scenes, seed=args.seed, model_path=args.model, out_dir=args.out,
                           pictures=not args.no_pictures, ranker_path=None if args.no_ranker else DEFAULT_RANKER_PATH)
    for row in summary["grasps"]:
        print(f"scene seed {row['seed']:>3} task {row['task']:<8} {row['outcome']:<8} attempts {row['attempts']} "
              f"oracle success {row['success']} task success {row['task_success']} "
              f"decision ms {[round(d, 1) for d in row['decision_ms']]}")
    print(f"pictures: {len(summary['pictures'])} under {args.out}/pictures; grasp log (dataset format): {summary['log_dir']}")
    print(json.dumps({k: v for k, v in summary.items() if k not in ("grasps", "pictures", "report")}))
    print(f"report: {summary['report']}")
    return 0
