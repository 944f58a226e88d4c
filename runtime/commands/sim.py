"""`vtgrasp sim render|grasp`: look at a simulated scene, or run one scripted grasp trial in it.

- ``vtgrasp sim render --seed S --out DIR`` writes the scene's RGB, depth and the four ground-truth task maps (overlaid on the
  RGB, as the paper's Fig. 4b) as PNG files, plus ``depth.npy`` (float32 metres, 0 = invalid), and prints one JSON object.
- ``vtgrasp sim grasp --seed S [--task T]`` runs a planner-free scripted pinch grasp on the scene's largest object
  (approach, close, read the taxels, lift 50 cm) and prints one JSON object with at least ``success``, ``task_success``
  (null without a task), ``taxels_in_contact``, ``valid`` and ``wall_s``. Exit code 0 whatever the grasp's outcome;
  an invalid (diverged) trial exits 1.
- Both take ``--objects-dir DIR`` (scenes from a lab's URDF / mesh files, docs/objects.md; the JSON then lists
  ``objects_loaded`` and ``objects_rejected`` with reasons).
- Both take ``--regime nominal|realistic`` (:mod:`hal.sim.regime`, docs/regime.md): what the camera cannot see randomized.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING

from hal.errors import ConfigError
from hal.sim.regime import REGIME_NAMES  # light: numpy only, no sapien
from hal.tasks import TASKS

if TYPE_CHECKING:
    from hal.sim.config import SimWorldConfig

SPLITS = ("train", "test", "all")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="SAPIEN simulation: render a scene, run a scripted grasp")
    ssub = p.add_subparsers(dest="sim_command", metavar="ACTION", required=True)
    r = ssub.add_parser("render", help="write RGB, depth and task-map pictures of a scene")
    r.add_argument("--seed", type=int, required=True)
    r.add_argument("--out", required=True, help="output directory (created)")
    r.add_argument("--split", default="train", choices=SPLITS, help="object split the scene draws from")
    r.add_argument("--noise", default="d435", choices=["none", "d435"], help="depth noise model")
    r.add_argument("--regime", default="nominal", choices=REGIME_NAMES, help="simulation regime (docs/regime.md)")
    r.add_argument("--objects-dir", default=None, metavar="DIR",
                   help="draw the scene's objects from this folder of URDF / OBJ / STL / GLB files (docs/objects.md)")
    r.set_defaults(func=render)
    g = ssub.add_parser("grasp", help="one scripted pinch grasp trial on the largest object; prints JSON")
    g.add_argument("--seed", type=int, required=True)
    g.add_argument("--task", default=None, choices=TASKS)
    g.add_argument("--split", default="train", choices=SPLITS)
    g.add_argument("--offset", default="0,0,0", help="wrist offset from the scripted grasp, x,y,z metres in the world")
    g.add_argument("--force", type=int, default=60, help="grasp force count 0..255")
    g.add_argument("--no-render", action="store_true", help="skip the depth frame (the first render of a process costs ~4 s)")
    g.add_argument("--regime", default="nominal", choices=REGIME_NAMES, help="simulation regime (docs/regime.md)")
    g.add_argument("--objects-dir", default=None, metavar="DIR", help="draw the scene's objects from this folder (docs/objects.md)")
    g.set_defaults(func=grasp)


def _world_config(split: str, render: bool, regime: str, objects_dir: str | None = None) -> SimWorldConfig:
    from hal.sim.config import SimWorldConfig

    # with a lab's files --split picks among them too (each file is wholly train or test; "all": any of them)
    return SimWorldConfig(split=split, render=render, regime=regime, objects_dir=objects_dir)


def render(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from hal.sim.camera import SimDepthCamera
    from hal.sim.config import SimCameraConfig
    from hal.sim.mesh_objects import objects_report
    from hal.sim.world import SimWorld

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    world = SimWorld(_world_config(args.split, True, args.regime, args.objects_dir))
    info = world.reset(args.seed)
    cam = SimDepthCamera(SimCameraConfig(noise=args.noise), world=world)
    cam.connect()
    t1 = time.perf_counter()
    frame = cam.capture()
    render_s = time.perf_counter() - t1
    assert frame.rgb is not None
    files = {}
    bgr = frame.rgb[..., ::-1]
    files["rgb"] = out / "rgb.png"
    cv2.imwrite(str(files["rgb"]), bgr)
    np.save(out / "depth.npy", frame.depth_m)
    files["depth_npy"] = out / "depth.npy"
    d = frame.depth_m
    lo, hi = (float(np.percentile(d[frame.valid], 1)), float(np.percentile(d[frame.valid], 99))) if frame.valid.any() else (0.0, 1.0)
    norm = np.clip((d - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    depth_img = cv2.applyColorMap((255 * (1.0 - norm)).astype(np.uint8), cv2.COLORMAP_TURBO)
    depth_img[~frame.valid] = 0
    files["depth"] = out / "depth.png"
    cv2.imwrite(str(files["depth"]), depth_img)
    for task in TASKS:
        m = cam.task_map(task)
        heat = cv2.applyColorMap((255 * m).astype(np.uint8), cv2.COLORMAP_JET)
        on_obj = cam.object_mask() >= 0
        over = bgr.copy()
        over[on_obj] = (0.45 * bgr[on_obj] + 0.55 * heat[on_obj]).astype(np.uint8)
        files[f"task_{task}"] = out / f"task_{task}.png"
        cv2.imwrite(str(files[f"task_{task}"]), over)
    doc = {
        "seed": args.seed, "regime": args.regime, "out": str(out), "files": {k: str(v) for k, v in files.items()},
        "scene": info.to_dict(), "intrinsics": frame.intrinsics.to_dict(), "T_world_camera": frame.T_world_camera.tolist(),
        "valid_fraction": round(float(frame.valid.mean()), 4), "render_s": round(render_s, 4),
        **objects_report(world.library),  # with --objects-dir: objects_loaded, objects_rejected (with reasons)
        "wall_s": round(time.perf_counter() - t0, 4),
    }
    print(json.dumps(doc))
    return 0


def grasp(args: argparse.Namespace) -> int:
    from hal.sim.mesh_objects import objects_report
    from hal.sim.trial import SimRig, run_scripted_trial

    try:
        values = [float(x) for x in args.offset.split(",")]
    except ValueError:
        raise ConfigError("--offset", f"expected x,y,z metres, got {args.offset!r}") from None
    if len(values) != 3:
        raise ConfigError("--offset", f"expected three numbers x,y,z, got {args.offset!r}")
    offset = (values[0], values[1], values[2])
    if not 0 <= args.force <= 255:
        raise ConfigError("--force", f"must be a count in 0..255, got {args.force}")
    render_frame = not args.no_render
    t0 = time.perf_counter()
    rig = SimRig(_world_config(args.split, render_frame, args.regime, args.objects_dir), camera=render_frame).connect()
    setup_s = time.perf_counter() - t0
    try:
        result = run_scripted_trial(rig, args.seed, task=args.task, offset_m=offset, render=render_frame, grasp_force=args.force)
    finally:
        rig.close()
    doc = result.to_dict()
    doc["setup_s"] = round(setup_s, 4)
    doc["regime"] = args.regime
    doc.update(objects_report(rig.world.library))
    print(json.dumps(doc))
    return 0 if result.valid else 1
