"""Labelled grasps per second of sim collection with 1 and 2 local workers, and the paper's real-time-bound rate.

    .venv/bin/python benchmarks/bench_collect.py [--scenes-per-worker 10] [--rounds 2] [--grasps-per-scene 4]
                                                [--regimes nominal,realistic]

Each round runs the full collection (vtgrasp collect's own driver and worker pool) once with 1 worker and once with 2, into
fresh temporary datasets, in alternating order. The rate counted is the steady state: labelled grasps finished between
the moment every worker was ready (the warm-up of a process, its first render, compiles the renderer's shaders: seconds
on a CPU renderer) and the last scene, over that time. The whole-run rate (start-up, warm-up and the final merge included)
is printed beside it. Medians over the rounds; the machine is shared, so its load average is printed too.

The real-time-bound rate is what the same motions cost when executed in real time, as the paper's Gazebo collection was
("the bottleneck is in the gripper movement, which cannot be sped up"): labelled grasps / simulated seconds of every
device motion of the run (activation, approach, close, lift, hold, and the free-space travel to the pre-grasp that the
simulation skips by teleporting). The paper ran 10 such computers in parallel.

With ``--regimes nominal,realistic`` every round also runs each regime (hal.sim.regime, docs/regime.md) on the same scene
seeds, and the comparison adds the realistic / nominal ratios of the 2-worker rate and of the CPU seconds per grasp: on a
shared machine the absolute rates move with the other users' load, the same-run ratio much less.

Ends with one JSON line: grasps_per_s_1w, grasps_per_s_2w, scaling_efficiency (= 2w / (2 x 1w)), and the rest (of the first
regime), plus ``by_regime`` and the ``realistic_vs_nominal`` ratios when both ran.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

PAPER_COMPUTERS = 10  # "over 10,000 grasps in Gazebo on 10 computers in parallel"
TARGET_GRASPS_PER_S = 2.0
TARGET_EFFICIENCY = 0.8


def run_once(workers: int, scenes: int, grasps_per_scene: int, seed: int, root: Path, regime: str = "nominal") -> dict[str, Any]:
    from runtime.collect import CollectConfig, PoolConfig
    from runtime.collect.driver import run_collection
    from runtime.collect.progress import ProgressState

    out = root / f"w{workers}-s{seed}-{regime}"
    marks: dict[str, Any] = {"t_ready": None, "g_ready": 0, "t_last": None, "g_last": 0}

    def watch(state: ProgressState) -> None:
        now = time.monotonic()
        if marks["t_ready"] is None and state.workers_ready >= workers:
            marks["t_ready"], marks["g_ready"] = now, state.grasps
        if state.grasps != marks["g_last"]:
            marks["t_last"], marks["g_last"] = now, state.grasps

    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    report = run_collection(out, CollectConfig(scenes=scenes, grasps_per_scene=grasps_per_scene, seed=seed, regime=regime),
                            pool=PoolConfig(workers=workers), on_progress=watch, handle_sigint=False)
    wall = time.monotonic() - t0
    shutil.rmtree(out, ignore_errors=True)
    steady = None
    if marks["t_ready"] is not None and marks["t_last"] is not None and marks["t_last"] > marks["t_ready"]:
        steady = (marks["g_last"] - marks["g_ready"]) / (marks["t_last"] - marks["t_ready"])
    return {
        "workers": workers, "regime": regime, "scenes": scenes, "grasps": report.grasps, "positives": report.positives,
        "steady_grasps_per_s": steady, "overall_grasps_per_s": report.grasps / wall if wall > 0 else None, "wall_s": wall,
        "warm_up_s": report.warm_up_s, "realtime_s": report.realtime_s,
        "realtime_grasps_per_s": report.realtime_grasps_per_s, "cpu_s_per_grasp": report.cpu_s_per_grasp,
        "scenes_without_candidates": report.scenes_without_candidates,
        "failed": len(report.scenes_failed), "load_before": load0, "load_after": os.getloadavg()[0],
    }


def _med(values: list[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return statistics.median(v) if v else None


def _fmt(v: float | None, digits: int = 2) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def summary(runs: list[dict[str, Any]], label: str) -> dict[str, Any]:
    """Print the comparison of one regime's runs; returns its figures."""
    one = [x for x in runs if x["workers"] == 1]
    two = [x for x in runs if x["workers"] == 2]
    g1 = _med([x["steady_grasps_per_s"] for x in one])
    g2 = _med([x["steady_grasps_per_s"] for x in two])
    eff = None if not g1 or g2 is None else g2 / (2.0 * g1)
    o1 = _med([x["overall_grasps_per_s"] for x in one])
    o2 = _med([x["overall_grasps_per_s"] for x in two])
    rt = _med([x["realtime_grasps_per_s"] for x in runs])
    paper = None if rt is None else PAPER_COMPUTERS * rt
    load = _med([x["load_before"] for x in runs] + [x["load_after"] for x in runs])
    grasps = sum(x["grasps"] for x in runs)
    positives = sum(x["positives"] for x in runs)
    print()
    print(f"regime {label}")
    print(f"machine: {os.cpu_count()} CPUs, median load average {_fmt(load, 1)} during the runs")
    print(f"steady state   1 worker {_fmt(g1)} grasps/s   2 workers {_fmt(g2)} grasps/s   scaling efficiency {_fmt(eff)} "
          f"(target >= {TARGET_EFFICIENCY}: {'met' if eff is not None and eff >= TARGET_EFFICIENCY else 'NOT met'})")
    print(f"whole run      1 worker {_fmt(o1)} grasps/s   2 workers {_fmt(o2)} grasps/s (start-up, warm-up and merge included)")
    met = g2 is not None and g2 >= TARGET_GRASPS_PER_S
    print(f"target >= {TARGET_GRASPS_PER_S} grasps/s on this machine: {'met' if met else 'NOT met'}")
    cpu = _med([x["cpu_s_per_grasp"] for x in runs])
    c1 = _med([x["cpu_s_per_grasp"] for x in one])
    c2 = _med([x["cpu_s_per_grasp"] for x in two])
    cpu_eff = None if not c1 or not c2 else c1 / c2
    print(f"CPU time       {_fmt(cpu, 3)} CPU-s per grasp (1 worker {_fmt(c1, 3)}, 2 workers {_fmt(c2, 3)}): an idle core "
          f"collects {_fmt(1 / cpu if cpu else None)} grasps/s; CPU cost per grasp 1w / 2w = {_fmt(cpu_eff)} (1.00: the "
          f"workers do not slow each other down; what is lost beyond that is CPU time the workers did not get)")
    print(f"real time      {_fmt(rt, 3)} grasps/s per machine executing the same motions in real time; the paper's "
          f"{PAPER_COMPUTERS} computers: {_fmt(paper, 2)} grasps/s")
    if rt and g2:
        print(f"ratios         2 workers / one real-time machine {g2 / rt:.1f}x;  2 workers / the paper's {PAPER_COMPUTERS} "
              f"machines {g2 / (PAPER_COMPUTERS * rt):.2f}x")
    print(f"labels         {positives} positive of {grasps} ({100.0 * positives / max(grasps, 1):.0f}%)")
    return {
        "grasps_per_s_1w": g1, "grasps_per_s_2w": g2, "scaling_efficiency": eff,
        "overall_grasps_per_s_1w": o1, "overall_grasps_per_s_2w": o2,
        "realtime_grasps_per_s": rt, "paper_grasps_per_s_10_machines": paper,
        "speedup_2w_vs_realtime": None if not rt or g2 is None else g2 / rt,
        "grasps": grasps, "positive_fraction": positives / grasps if grasps else None,
        "cpus": os.cpu_count(), "load_avg_median": load, "cpu_s_per_grasp": cpu, "cpu_s_per_grasp_1w": c1,
        "cpu_s_per_grasp_2w": c2, "cpu_scaling_efficiency": cpu_eff,
    }


def main() -> int:
    from hal.sim.regime import REGIME_NAMES

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes-per-worker", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--grasps-per-scene", type=int, default=4)
    ap.add_argument("--regimes", default="nominal", help=f"comma-separated simulation regimes, each run every round {REGIME_NAMES}")
    args = ap.parse_args()
    regimes = [r.strip() for r in args.regimes.split(",") if r.strip()]
    bad = [r for r in regimes if r not in REGIME_NAMES]
    if bad or not regimes:
        ap.error(f"--regimes: unknown {bad}; choose from {list(REGIME_NAMES)}")
    root = Path(tempfile.mkdtemp(prefix="bench-collect-"))
    runs: list[dict[str, Any]] = []
    try:
        for r in range(args.rounds):
            order = (1, 2) if r % 2 == 0 else (2, 1)
            for regime in (regimes if r % 2 == 0 else regimes[::-1]):  # alternate the order: neither regime always goes first
                for w in order:
                    res = run_once(w, args.scenes_per_worker * w, args.grasps_per_scene, seed=100 + r, root=root, regime=regime)
                    runs.append(res)
                    print(f"round {r} {regime} workers {w}: {res['grasps']} grasps in {res['wall_s']:.1f} s, steady "
                          f"{_fmt(res['steady_grasps_per_s'])} grasps/s, overall {_fmt(res['overall_grasps_per_s'])} grasps/s, "
                          f"warm-up {res['warm_up_s']} s, load {res['load_before']:.1f} -> {res['load_after']:.1f}", flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    by_regime = {regime: summary([x for x in runs if x["regime"] == regime], regime) for regime in regimes}
    doc: dict[str, Any] = {**by_regime[regimes[0]], "regime": regimes[0], "rounds": args.rounds,
                           "scenes_per_worker": args.scenes_per_worker, "grasps_per_scene": args.grasps_per_scene}
    if len(regimes) > 1:
        doc["by_regime"] = by_regime
    if "nominal" in by_regime and "realistic" in by_regime:
        n, r = by_regime["nominal"], by_regime["realistic"]

        def ratio(key: str) -> float | None:
            return None if not n[key] or r[key] is None else r[key] / n[key]

        doc["realistic_vs_nominal"] = {"grasps_per_s_2w": ratio("grasps_per_s_2w"), "cpu_s_per_grasp": ratio("cpu_s_per_grasp"),
                                       "positive_fraction": ratio("positive_fraction")}
        print(f"\nrealistic / nominal, same run and seeds: 2-worker rate x{_fmt(ratio('grasps_per_s_2w'))}, CPU-s per grasp "
              f"x{_fmt(ratio('cpu_s_per_grasp'))}, positive share {_fmt(n['positive_fraction'])} -> {_fmt(r['positive_fraction'])}")
    print(json.dumps(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
