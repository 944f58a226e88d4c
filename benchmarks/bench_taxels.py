"""Taxel coverage and the vision strategy's first-grasp hold rate, per simulation regime and taxel layout, on the same scenes.

    nice -n 5 .venv/bin/python benchmarks/bench_taxels.py [--scenes 60] [--seed-base 61000] [--regimes nominal,realistic]
                                                      [--layouts takktile_3f_default.json,takktile_3f_medial.json,...]
                                                      [--planner pinch]

For each regime, on the same seeded held-out scenes (split "test", 3 to 5 objects, D435 depth noise, as bench_runtime's
trials): the vision strategy of the one selection loop (policy.selection: plan, rank, commit the top candidate, lift 50 cm,
the sim ground truth's verdict). That is the first-grasp hold rate to set beside real depth-only planners (83-93 %).

Taxel coverage: every layout's simulated array (hal.sim.tactile, the real array logic) is read on the same hand at the moment
the fingers have closed (layouts differ only in massless taxel frames, so the physics is the same for all of them): the
share of held grasps with at least one taxel in contact, per layout. For held grasps that the first layout misses, the
hand-object contact points at closing are located on the hand: which link carries the force (palm, finger base, proximal,
medial or distal phalanx), on the pad face or not, and how far across the pad width (|across| in mm, the pad is 22 mm wide).

Prints the comparison, then one JSON line of the figures.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hal.layout import description_path, load_layout  # noqa: E402
from hal.sim.ground_truth import SimGroundTruth  # noqa: E402
from hal.tasks import TASKS  # noqa: E402

PAD_HALF_THICK_M = 0.007  # the phalanx boxes are 14 mm thick (scripts/gen_gripper_urdf.py THICK): the pad face is at +7 mm
PHALANX_ANGLE_RAD = {1: math.atan2(-0.028, 0.050), 2: 0.0, 3: 0.0}  # each phalanx's axis in its link frame (the generator's)
KIND = {"0": "finger base", "1": "proximal", "2": "medial", "3": "distal"}


def link_kind(link: str) -> str:
    return "palm" if link == "palm" else KIND.get(link[-1], link)


class CoverageProbe(SimGroundTruth):
    """The sim ground truth, plus a snapshot at closing: every probe layout's taxel contacts and the hand's contact points."""

    def __init__(self, *args: Any, arrays: dict[str, Any], **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.arrays = arrays
        self.snapshot: dict[str, Any] = {}

    def closed(self) -> None:
        super().closed()
        hand = self.world.hand
        contacts = []
        for c in self.world.hand_contacts(min_normal_force_n=0.05):
            if c.other < 0:
                continue  # the table
            T = hand.link_pose(c.link)
            local = np.linalg.inv(T) @ np.append(c.point_world, 1.0)
            k = int(c.link[-1]) if c.link.startswith("finger_") and c.link[-1] in "123" else None
            along = across = face = None
            if k is not None:
                a = PHALANX_ANGLE_RAD[k]
                d = np.array([math.cos(a), math.sin(a)])
                n = np.array([-math.sin(a), math.cos(a)])
                along, across = float(local[:2] @ d), float(local[2])
                face = bool(abs(float(local[:2] @ n) - PAD_HALF_THICK_M) < 0.003)
            contacts.append({"link": c.link, "kind": link_kind(c.link), "force_n": c.normal_force_n, "along_m": along,
                             "across_m": across, "face": face})
        self.snapshot = {"contacts": contacts,
                         "taxels": {name: int(arr.latest().contact.sum()) for name, arr in self.arrays.items()}}


def run_scene(world: Any, oracle: Any, planner: Any, layouts: dict[str, str], seed: int, task: str) -> dict[str, Any]:
    from hal.registry import create
    from policy.executor import AttemptExecutor, HalBundle
    from policy.selection import GraspSelector, SelectionConfig

    world.reset(seed)
    devices = {c: create(c, {"type": "sim"}, world=world) for c in ("gripper", "tactile", "camera", "arm")}
    arrays = {name: create("tactile", {"type": "sim", "layout": path}, world=world) for name, path in layouts.items()}
    for d in (*devices.values(), *arrays.values()):
        d.connect()
    try:
        probe = CoverageProbe(world, devices["camera"], oracle, arrays=arrays)
        executor = AttemptExecutor(HalBundle(devices["gripper"], devices["tactile"], devices["camera"], devices["arm"]))
        sel = GraspSelector(executor, planner, None, SelectionConfig(strategy="vision"), task_maps=probe, ground_truth=probe)
        res = sel.run(task, seed=seed)
    finally:
        for d in (*arrays.values(), *devices.values()):
            d.close()
    chosen = res.chosen
    return {"seed": seed, "task": task, "candidates": res.n_candidates, "committed": res.committed,
            "held": bool(res.oracle_success) if res.committed else False,
            "loop_contacts": None if chosen is None else chosen.n_contacts, **probe.snapshot}


def summarize(rows: list[dict[str, Any]], layout_names: list[str]) -> dict[str, Any]:
    ok = [r for r in rows if "invalid" not in r]
    held = [r for r in ok if r["held"]]
    with_cand = [r for r in ok if r["candidates"] > 0]
    out: dict[str, Any] = {
        "scenes": len(ok), "invalid": len(rows) - len(ok), "held": len(held),
        "vision_hold_rate": round(len(held) / len(ok), 4) if ok else None,
        "vision_hold_rate_with_candidate": round(sum(r["held"] for r in with_cand) / len(with_cand), 4) if with_cand else None,
        "loop_taxel_contact_rate_held": round(sum((r["loop_contacts"] or 0) > 0 for r in held) / len(held), 4) if held else None,
        "taxel_contact_rate_held": {n: round(sum(r["taxels"].get(n, 0) > 0 for r in held) / len(held), 4) if held else None
                                    for n in layout_names},
        "mean_taxels_in_contact_held": {n: round(float(np.mean([r["taxels"].get(n, 0) for r in held])), 2) if held else None
                                        for n in layout_names},
    }
    first = layout_names[0]
    missed = [r for r in held if r["taxels"].get(first, 0) == 0]
    kinds: Counter[str] = Counter()
    where: Counter[str] = Counter()
    for r in missed:
        by_kind: Counter[str] = Counter()
        for c in r["contacts"]:
            by_kind[c["kind"]] += c["force_n"]
            if c["across_m"] is not None:
                a = abs(c["across_m"]) * 1e3
                band = "centre (<4 mm)" if a < 4 else ("edge (4-8 mm)" if a < 8 else "rim (>8 mm)")
                where[f"{c['kind']} {'face' if c['face'] else 'off-face'} {band}"] += 1
        if by_kind:
            kinds[by_kind.most_common(1)[0][0]] += 1
    out["missed_by_first_layout"] = len(missed)
    out["missed_main_link"] = dict(kinds.most_common())
    out["missed_contact_points"] = dict(where.most_common(8))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=60)
    ap.add_argument("--seed-base", type=int, default=61000, help="first scene seed (bench_runtime's trials start at 50000)")
    ap.add_argument("--regimes", default="nominal,realistic")
    ap.add_argument("--layouts", default="takktile_3f_default.json,takktile_3f_medial.json,takktile_3f_wide.json",
                    help="layout files (names in hal/description or paths); the first is the one whose misses are located")
    ap.add_argument("--objects", default="3,5", help="objects per scene, LOW,HIGH")
    ap.add_argument("--planner", default="pinch", help="planner type string (perception.planner), as bench_runtime's --planner")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from hal.sim.config import SimWorldConfig
    from hal.sim.oracle import Oracle
    from hal.sim.world import SimulationDivergedError, SimWorld
    from perception.planner import create_planner

    layout_paths = {}
    for name in args.layouts.split(","):
        p = Path(name) if Path(name).is_file() else description_path(name)
        layout_paths[load_layout(p).layout_id] = str(p)
    names = list(layout_paths)
    lo, hi = (int(x) for x in args.objects.split(","))
    seeds = list(range(args.seed_base, args.seed_base + args.scenes))
    results: dict[str, Any] = {}
    for regime in args.regimes.split(","):
        world = SimWorld(SimWorldConfig(split="test", n_objects=(lo, hi), regime=regime))
        oracle = Oracle(world)
        planner = create_planner({"type": args.planner})
        rows = []
        t0 = time.perf_counter()
        for i, seed in enumerate(seeds):
            try:
                rows.append(run_scene(world, oracle, planner, layout_paths, seed, TASKS[i % len(TASKS)]))
            except SimulationDivergedError as exc:
                rows.append({"seed": seed, "invalid": str(exc)})
            if (i + 1) % 10 == 0:
                print(f"  {regime}: {i + 1}/{len(seeds)} scenes ({time.perf_counter() - t0:.0f} s)", flush=True)
        world.close()
        results[regime] = summarize(rows, names)
        results[regime]["wall_s"] = round(time.perf_counter() - t0, 1)
    print(f"\nvision strategy (top candidate committed, {args.planner} planner), {args.scenes} held-out scenes "
          f"(seeds {seeds[0]}..{seeds[-1]}), {lo}-{hi} objects; real depth-only planners hold 83-93 % of first grasps")
    for regime, s in results.items():
        print(f"  {regime:10s} first-grasp hold rate {s['vision_hold_rate']:.3f} ({s['held']} of {s['scenes']}; "
              f"{s['vision_hold_rate_with_candidate']:.3f} on scenes with a candidate)")
    print("taxel coverage: share of held grasps with >= 1 taxel in contact at closing (mean taxels in contact)")
    for regime, s in results.items():
        cells = ", ".join(f"{n} {s['taxel_contact_rate_held'][n]:.3f} ({s['mean_taxels_in_contact_held'][n]})" for n in names)
        print(f"  {regime:10s} {cells}; the loop's own reading ({names[0]}): {s['loop_taxel_contact_rate_held']}")
        print(f"  {'':10s} held grasps {names[0]} misses: {s['missed_by_first_layout']}, by the link carrying the most force "
              f"{s['missed_main_link']}; their contact points {s['missed_contact_points']}")
    print(json.dumps({"scenes": args.scenes, "seed_base": args.seed_base, "planner": args.planner, "layouts": names,
                      "regimes": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
