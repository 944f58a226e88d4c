"""`vtgrasp collect`: grasp collection in simulation (runtime.collect), local worker processes or a Ray cluster.

    vtgrasp collect --out DIR --scenes N [--grasps-per-scene K] [--workers W] [--seed S] [--objects FAMILIES] [--resume]
                    [--ray ADDRESS|auto] [--regime nominal|realistic] [--objects-dir DIR]

``--objects-dir DIR`` draws the scenes' objects from a lab's URDF / mesh files (docs/objects.md; ``--split`` picks train or
test files); given together with ``--objects FAMILIES`` it mixes them with those library families.

A tqdm bar on a terminal (scenes, grasps, rate, ETA; quiet off one); at the end one human summary line on stderr and one JSON
object on stdout (:class:`runtime.collect.driver.CollectReport`). Ctrl-C stops cleanly: in-flight scenes finish (a second
Ctrl-C stops at once), everything completed is merged, and ``--resume`` continues without duplicates. See docs/collect.md.

Exit codes: 0 every scene complete; 1 some scenes recorded as failed; 2 bad usage, a resume mismatch, or no worker could
start; 130 interrupted (resume it).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import TYPE_CHECKING

from hal.sim.regime import REGIME_NAMES  # light: numpy only, no sapien
from runtime.collect.progress import CollectionBar  # light: no simulator, no Ray (tqdm)

if TYPE_CHECKING:
    from hal.sim.config import SimWorldConfig

EXIT_OK = 0
EXIT_SCENES_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("collect", help="collect labelled grasps in simulation (local workers or a Ray cluster)")
    p.add_argument("--out", required=True, metavar="DIR", help="dataset directory (created; shards live under DIR/shards)")
    p.add_argument("--scenes", required=True, type=int, metavar="N", help="scenes 0..N-1 (a resumed run may ask for more)")
    p.add_argument("--grasps-per-scene", type=int, default=None, metavar="K", help="labelled grasps per scene (default 4)")
    p.add_argument("--workers", type=int, default=None, metavar="W",
                   help="local worker processes (default: one per CPU core); 0 runs in this process")
    p.add_argument("--seed", type=int, default=None, metavar="S", help="run seed; scene seeds and ids follow from it (default 0)")
    p.add_argument("--objects", default=None, metavar="FAMILIES", help="comma-separated object families (default: all)")
    p.add_argument("--objects-dir", default=None, metavar="DIR",
                   help="draw objects from this folder of URDF / OBJ / STL / GLB files (docs/objects.md); with --objects: "
                        "mixed with those families")
    p.add_argument("--tasks", default=None, metavar="TASKS", help="comma-separated tasks scenes draw from (default: all four)")
    p.add_argument("--split", default=None, choices=["train", "test", "all"], help="object library split (default train)")
    p.add_argument("--regime", default=None, choices=list(REGIME_NAMES),
                   help="simulation regime (hal.sim.regime, docs/regime.md): nominal (default) or realistic (randomized "
                        "mass, centre of mass, friction, hand-eye, depth, finger force and speed)")
    p.add_argument("--resume", action="store_true",
                   help="continue the collection in DIR; options not given are taken from DIR/collect.json")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help="run as Ray tasks on this cluster ('auto': the local node's)")
    p.add_argument("--scenes-per-task", type=int, default=4, help="with --ray: scenes per task, one shard each (default 4)")
    p.add_argument("--scene-timeout", type=float, default=120.0, metavar="S",
                   help="a worker silent this long on one scene counts as hung and is killed (default 120 s)")
    p.add_argument("--max-retries", type=int, default=1, help="retries of a scene whose worker crashed or hung (default 1)")
    p.add_argument("--keep-shards", action="store_true", help="keep the workers' shards after merging them")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=collect)


def _csv(value: str | None) -> tuple[str, ...] | None:
    if value is None:
        return None
    return tuple(v.strip() for v in value.split(",") if v.strip())


def _check_objects(world: SimWorldConfig) -> None:
    """Load the objects folder once here: a folder without a usable object fails before any worker starts, the rejected files
    are listed, and the convex decompositions are computed once into the cache the workers then read."""
    from hal.sim.mesh_objects import FileObjectLibrary

    assert world.objects_dir is not None
    rep = FileObjectLibrary(world.objects_dir, split=world.objects_split or world.split,
                            held_out_every=world.held_out_shape_every).report()
    print(f"objects from {rep['objects_dir']} ({rep['split']} split): {', '.join(rep['objects_loaded'])}", file=sys.stderr)
    for r in rep["objects_rejected"]:
        print(f"  rejected {r['file']}: {r['reason']}", file=sys.stderr)


def collect(args: argparse.Namespace) -> int:
    from runtime.collect import CollectConfig, PoolConfig, RayConfig
    from runtime.collect.driver import read_stored_config, run_collection, summary_line

    kw: dict[str, object] = {}
    if args.resume:
        stored = read_stored_config(args.out)
        if stored is not None:
            kw.update(stored.to_dict())
    given = {"grasps_per_scene": args.grasps_per_scene, "seed": args.seed, "split": args.split,
             "families": _csv(args.objects), "tasks": _csv(args.tasks), "regime": args.regime}
    if args.objects_dir is not None:  # absolute: collect.json must name the same folder wherever a resume runs from
        given.update(objects_dir=os.path.abspath(args.objects_dir), mix_library=args.objects is not None)
    kw.update({k: v for k, v in given.items() if v is not None})
    kw["scenes"] = args.scenes
    config = CollectConfig.from_dict(kw)
    if config.objects_dir is not None:
        _check_objects(config.world_config())
    workers = args.workers if args.workers is not None else max(1, os.cpu_count() or 1)
    pool = PoolConfig(workers=workers, scene_timeout_s=args.scene_timeout, max_retries=args.max_retries,
                      keep_shards=args.keep_shards)
    ray = RayConfig(address=args.ray, scenes_per_task=args.scenes_per_task) if args.ray else None
    bar = None if args.no_progress else CollectionBar(sys.stderr)  # draws on a terminal only
    try:
        report = run_collection(args.out, config, pool=pool, ray=ray, resume=args.resume, on_progress=bar)
    finally:
        if bar is not None:
            bar.end()
    print(summary_line(report), file=sys.stderr)
    if report.interrupted:
        print(f"resume with: vtgrasp collect --out {args.out} --scenes {args.scenes} --resume", file=sys.stderr)
    print(json.dumps(report.to_dict()))
    if report.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_SCENES_FAILED if report.scenes_failed else EXIT_OK
