"""`vtgrasp viz`: pictures like the paper's Fig. 2, each tactile channel as a heat map over RGB or depth, written as a PNG.

Input is either ``--demo`` (a synthetic box or cylinder on a table: the antipodal planner's best grasp, the free-motion
kinematics closed to the object, the taxels near its surface in contact) or ``--input FILE.npz`` with the raw inputs of one
grasp: ``depth_m`` (H, W) float32 metres, ``K`` (3, 3), ``taxel_positions_cam`` and ``taxel_normals_cam`` (N, 3), ``contact``
(N,) bool, and optionally ``valid`` (H, W) bool (default: depth > 0), ``dist``, ``rgb`` (H, W, 3) uint8 RGB, ``task_map``
(H, W), ``T_camera_wrist`` (4, 4, needed by the crop view) and ``T_world_camera`` (4, 4).

The PNG's top row is at the camera's resolution (scene, each tactile channel, all overlaid); the bottom row is the network
input the encoder builds (every channel, enlarged). One JSON line on stdout says what was drawn.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

REPRESENTATIONS = ("constant", "z", "thickness", "normal")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "viz", help="draw the tactile channels over RGB or depth (paper Fig. 2) into a PNG",
        description=__doc__.split("\n", 1)[1].strip(), formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--demo", action="store_true", help="a synthetic grasp on a box or cylinder (no hardware, no simulator)")
    src.add_argument("--input", type=Path, help="an .npz with one grasp's raw inputs (keys above)")
    p.add_argument("--object", choices=("box", "cylinder"), default="box", help="demo object")
    p.add_argument("--out", type=Path, default=Path("viz.png"), help="PNG to write (default: viz.png)")
    p.add_argument("--representation", choices=REPRESENTATIONS, default=None, help="tactile representation (default: normal)")
    p.add_argument("--view", choices=("full", "crop"), default=None, help="encoder view (default: full)")
    p.add_argument("--encoder-config", type=Path, default=None, help="EncoderConfig JSON (from a dataset or model); flags override")
    p.add_argument("--on", choices=("auto", "rgb", "depth"), default="auto", help="picture under the heat maps")
    p.add_argument("--candidates", type=int, default=0, help="also draw the planner's best N candidates (demo, or npz with T_world_camera)")
    p.add_argument("--seed", type=int, default=0, help="planner seed")
    p.set_defaults(func=viz)


def _encoder_config(args: argparse.Namespace) -> Any:
    from perception.encoder import EncoderConfig

    base = EncoderConfig.from_json(args.encoder_config.read_text()) if args.encoder_config else EncoderConfig(representation="normal")
    changes: dict[str, Any] = {}
    if args.representation:
        changes["representation"] = args.representation
    if args.view:
        changes["view"] = args.view
    if base.representation == "none" and "representation" not in changes:
        changes["representation"] = "normal"
    cfg = base.replace(**changes) if changes else base
    return cfg.replace(task_channel=False) if cfg.task_channel and args.demo else cfg


def _load_npz(path: Path) -> dict[str, Any]:
    import numpy as np

    from hal.errors import ConfigError
    from hal.types import CameraIntrinsics, DepthFrame

    if not path.is_file():
        raise ConfigError("input", f"no such file: {path}")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    missing = [k for k in ("depth_m", "K", "taxel_positions_cam", "taxel_normals_cam", "contact") if k not in data]
    if missing:
        raise ConfigError("input", f"{path} lacks {missing}", hint="see `vtgrasp viz --help` for the keys")
    depth = np.asarray(data["depth_m"], dtype=np.float32)
    valid = np.asarray(data["valid"], dtype=bool) if "valid" in data else depth > 0
    h, w = depth.shape
    intr = CameraIntrinsics(width=w, height=h, K=data["K"], dist=data.get("dist", np.zeros(5)))
    rgb = data.get("rgb")
    frame = DepthFrame(
        depth_m=np.where(valid, depth, 0.0).astype(np.float32), valid=valid, timestamp_s=0.0, seq=0, intrinsics=intr,
        T_world_camera=np.asarray(data.get("T_world_camera", np.eye(4)), dtype=np.float64),
        rgb=None if rgb is None else np.asarray(rgb, dtype=np.uint8),
    )
    return {
        "frame": frame, "P": data["taxel_positions_cam"], "N": data["taxel_normals_cam"], "contact": np.asarray(data["contact"], bool),
        "task_map": data.get("task_map"), "T_camera_wrist": data.get("T_camera_wrist"),
        "has_world": "T_world_camera" in data,
    }


def _demo(args: argparse.Namespace) -> dict[str, Any]:
    from hal.geometry import invert
    from perception.planner import AntipodalPlanner
    from perception.synthetic import Scene, box_on_table, cylinder_on_table, render_frame, synthetic_contacts

    obj = box_on_table(0.0, 0.0, (0.06, 0.08, 0.10), yaw_rad=0.3) if args.object == "box" else cylinder_on_table(0.0, 0.0, 0.035, 0.12)
    scene = Scene(objects=(obj,))
    frame = render_frame(scene, hole_fraction=0.01, seed=args.seed)
    planner = AntipodalPlanner()
    cands = planner.plan(frame, n_candidates=max(1, args.candidates), seed=args.seed)
    if not cands:
        raise RuntimeError("the planner found no grasp in the demo scene")
    best = cands[0]
    assert best.finger_count is not None
    P, N, contact = synthetic_contacts(scene, best.T_world_wrist, best.finger_count, T_world_camera=frame.T_world_camera)
    return {"frame": frame, "P": P, "N": N, "contact": contact, "task_map": None,
            "T_camera_wrist": invert(frame.T_world_camera) @ best.T_world_wrist, "candidates": cands, "has_world": True}


def viz(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from perception.encoder import VisuotactileEncoder
    from perception.planner import AntipodalPlanner
    from perception.viz import depth_to_bgr, draw_candidates, heat_overlay, rgb_to_bgr, tactile_figure, write_png

    cfg = _encoder_config(args)
    item = _demo(args) if args.demo else _load_npz(args.input)
    frame = item["frame"]
    enc = VisuotactileEncoder(cfg)
    T = item["T_camera_wrist"]
    x, info = enc.encode_with_info(frame, item["P"], item["N"], item["contact"], task_map=item["task_map"], T_camera_wrist=T)
    maps = enc.tactile_maps_full(frame, item["P"], item["N"], item["contact"], T_camera_wrist=T)
    use_rgb = frame.rgb is not None and args.on in ("auto", "rgb")
    base = rgb_to_bgr(frame.rgb) if use_rgb else depth_to_bgr(frame.depth_m, frame.valid)
    cands = item.get("candidates")
    if args.candidates and cands is None and item["has_world"]:
        cands = AntipodalPlanner().plan(frame, n_candidates=args.candidates, seed=args.seed)
    if args.candidates and cands:
        base = draw_candidates(base, cands[: args.candidates], frame.intrinsics, frame.T_world_camera)
    tactile_names = enc.channel_names[1 : 1 + len(maps)]
    top = tactile_figure(base, maps, tactile_names)
    # the network input, each channel enlarged to a tile
    tile_h = top.shape[0]
    tiles = []
    for k, name in enumerate(enc.channel_names):
        ch = x[k]
        small = depth_to_bgr(ch + 1.0) if k == 0 else heat_overlay(np.full((*ch.shape, 3), 30, np.uint8), ch)
        scale = tile_h / ch.shape[0]
        tile = cv2.resize(small, (int(round(ch.shape[1] * scale)), tile_h), interpolation=cv2.INTER_NEAREST)
        cv2.putText(tile, f"input {k}: {name}", (5, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    bottom = np.concatenate(tiles, axis=1)
    width = max(top.shape[1], bottom.shape[1])
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in (top, bottom)]
    out = write_png(args.out, np.concatenate(rows, axis=0))
    print(json.dumps({
        "png": str(out), "representation": cfg.representation, "view": cfg.view, "channels": list(enc.channel_names),
        "input_shape": list(enc.input_shape), "contacts": info.n_contacts, "contacts_used": info.n_contacts_used,
        "dropped_behind_camera": info.n_behind_camera, "dropped_outside_image": info.n_outside_image,
        "dropped_without_depth": info.n_without_depth, "invalid_px": info.invalid_px, "inpainted_px": info.inpainted_px,
        "encoder_fingerprint": cfg.fingerprint(),
    }))
    return 0
