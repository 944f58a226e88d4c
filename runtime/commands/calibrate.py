"""`vtgrasp calibrate hand-eye`: collect (wrist pose, ChArUco board pose) pairs, solve the hand-eye transform, report the
residual and write the result into the config.

Live: ``--config robot.yaml`` with ``camera`` and ``arm`` sections (each with its ``type``); the arm visits ``--poses`` poses
around where it stands (or the 4x4 poses listed in ``--poses-file``), the camera's colour image gives the board.
Offline: ``--samples DIR`` re-solves what ``--save-samples DIR`` wrote (samples.json + PNG images).

Writes (with ``--write``, into ``--config`` or ``--output``): eye-to-hand -> ``camera.T_world_camera``; eye-in-hand ->
``hand_eye.T_wrist_camera``; both add a ``hand_eye`` summary (method, residual, samples, board). Nothing is written when
the residual exceeds ``--max-residual-mm`` or ``--max-residual-deg`` (exit 1).

Exit codes: 0 solved (and written when asked), 1 residual over the limit, 2 bad input or device/config error.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="calibrations: hand-eye (camera to robot)")
    csub = p.add_subparsers(dest="calibration", metavar="CALIBRATION")
    h = csub.add_parser("hand-eye", help="ChArUco hand-eye calibration: writes T_world_camera or T_wrist_camera")
    h.add_argument("--config", type=Path, help="robot config (YAML or JSON) with camera and arm sections")
    h.add_argument("--samples", type=Path, help="solve offline from a directory written by --save-samples")
    h.add_argument("--save-samples", type=Path, help="keep the collected images and poses here")
    h.add_argument("--setup", choices=("eye-to-hand", "eye-in-hand"), default="eye-to-hand",
                   help="eye-to-hand: fixed camera, board on the gripper; eye-in-hand: camera on the wrist, board fixed")
    h.add_argument("--method", default="park",
                   help="tsai, park, horaud, andreff, daniilidis, shah, li, or auto (all; keep the smallest residual)")
    h.add_argument("--poses", type=int, default=15, help="live: number of poses around the current one")
    h.add_argument("--poses-file", type=Path, help="live: JSON list of 4x4 T_world_wrist poses to visit instead")
    h.add_argument("--tilt-deg", type=float, default=15.0, help="live: wrist tilt between generated poses")
    h.add_argument("--shift-m", type=float, default=0.04, help="live: wrist shift between generated poses")
    h.add_argument("--speed-m-s", type=float, default=0.1)
    h.add_argument("--settle-s", type=float, default=0.5, help="live: wait after each move before the picture")
    h.add_argument("--squares", default="7x5", help="board squares, XxY")
    h.add_argument("--square-m", type=float, default=0.04, help="printed square side (measure it)")
    h.add_argument("--marker-m", type=float, default=0.03, help="printed marker side (measure it)")
    h.add_argument("--dictionary", default="DICT_5X5_100")
    h.add_argument("--legacy-pattern", action="store_true", help="board from OpenCV < 4.6 or calib.io, even rows")
    h.add_argument("--write", action="store_true", help="write the result into the config")
    h.add_argument("--output", type=Path, help="write the updated config here instead of over --config")
    h.add_argument("--max-residual-mm", type=float, default=5.0)
    h.add_argument("--max-residual-deg", type=float, default=1.0)
    h.set_defaults(func=hand_eye)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _load_config(path: Path) -> dict[str, Any]:
    import yaml

    text = path.read_text()
    data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping at the top level")
    return data


def _dump_config(path: Path, data: dict[str, Any]) -> None:
    import yaml

    text = json.dumps(data, indent=2) if path.suffix == ".json" else yaml.safe_dump(data, sort_keys=False)
    path.write_text(text)


def _board(args: argparse.Namespace) -> Any:
    from perception.calibration import CharucoBoardSpec

    try:
        sx, sy = (int(v) for v in args.squares.lower().split("x"))
    except ValueError:
        raise ValueError(f"--squares must look like 7x5, got {args.squares!r}") from None
    return CharucoBoardSpec(squares_x=sx, squares_y=sy, square_length_m=args.square_m, marker_length_m=args.marker_m,
                            dictionary=args.dictionary, legacy_pattern=args.legacy_pattern)


def _collect_live(args: argparse.Namespace, config: dict[str, Any], spec: Any) -> list[Any]:
    import numpy as np

    from hal.registry import create
    from perception.calibration import collect_samples, save_samples, wrist_poses_around

    for key in ("camera", "arm"):
        if key not in config:
            raise ValueError(f"{args.config}: live calibration needs a '{key}' section")
    camera = create("camera", config["camera"])
    arm = create("arm", config["arm"])
    with camera, arm:
        if args.poses_file:
            poses = [np.asarray(p, dtype=np.float64) for p in json.loads(args.poses_file.read_text())]
        else:
            poses = wrist_poses_around(arm.wrist_pose(), args.poses, tilt_deg=args.tilt_deg, shift_m=args.shift_m)
        samples = collect_samples(arm, camera, poses, spec, speed_m_s=args.speed_m_s, settle_s=args.settle_s)
        if args.save_samples:
            save_samples(args.save_samples, samples, camera.intrinsics, spec)
    return samples


def hand_eye(args: argparse.Namespace) -> int:
    import numpy as np

    from perception.calibration import CalibrationError, load_samples, solve_samples

    setup = args.setup.replace("-", "_")
    try:
        spec = _board(args)
        config = _load_config(args.config) if args.config else None
        if args.samples:
            samples, _, spec = load_samples(args.samples, spec=None)
        elif config is not None:
            samples = _collect_live(args, config, spec)
        else:
            print("error: give --config (live) or --samples DIR (offline)", file=sys.stderr)
            return 2
        result = solve_samples(samples, setup=setup, method=args.method)
    except (CalibrationError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    report = result.to_dict()
    report["detected"] = [s.detection is not None for s in samples]
    report["reprojection_rms_px"] = [round(s.detection.reprojection_rms_px, 4) if s.detection else None for s in samples]
    too_big = (result.translation_rms_m * 1000 > args.max_residual_mm or result.rotation_rms_deg > args.max_residual_deg)
    report["accepted"] = not too_big
    written = None
    if args.write and not too_big:
        target = args.output or args.config
        if target is None:
            print("error: --write needs --config or --output", file=sys.stderr)
            return 2
        data = dict(config or {})
        T = np.round(result.T, 9).tolist()
        summary = {
            "setup": setup, "method": result.method, "n_samples": result.n_samples, "board": spec.to_dict(),
            "residual": report["residual"], "calibrated_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        if setup == "eye_to_hand":
            camera = dict(data.get("camera") or {})
            camera["T_world_camera"] = T
            data["camera"] = camera
        else:
            summary["T_wrist_camera"] = T
        data["hand_eye"] = summary
        _dump_config(target, data)
        written = str(target)
    report["written"] = written
    print(json.dumps(report))
    return 1 if too_big else 0
