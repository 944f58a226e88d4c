"""`vtgrasp gripper taxels`: joint angles and taxel poses for given gripper counts (checks the kinematics from outside)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from hal.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("gripper", help="gripper description and kinematics")
    gsub = p.add_subparsers(dest="gripper_command", metavar="ACTION", required=True)
    t = gsub.add_parser("taxels", help="joint angles and every taxel's position and normal in the wrist (URDF root) frame")
    t.add_argument("--counts", required=True, help="A,B,C,S encoder counts, each 0..255")
    t.add_argument("--mode", default="pinch", choices=["basic", "pinch", "wide", "scissor"])
    t.add_argument("--json", action="store_true", help="print one JSON object (the default output is a table)")
    t.add_argument("--layout", default=None,
                   help="taxel layout JSON or shipped file name (default: hal.layout.DEFAULT_LAYOUT); its URDF unless --urdf")
    t.add_argument("--urdf", default=None, help="a gripper URDF other than the layout's (it must carry the layout's taxel frames)")
    t.set_defaults(func=taxels)


def taxels(args: argparse.Namespace) -> int:
    from hal.layout import load_layout
    from perception.kinematics import GripperKinematics, counts_to_joint_angles

    try:
        counts = [float(x) for x in args.counts.split(",")]
    except ValueError:
        raise ConfigError("--counts", f"expected four numbers A,B,C,S, got {args.counts!r}") from None
    kin = GripperKinematics(args.urdf, layout=load_layout(args.layout) if args.layout else None)
    q = counts_to_joint_angles(counts, args.mode)
    pos, nrm = kin.taxel_poses(q)
    doc: dict[str, Any] = {
        "urdf": str(kin.urdf_path), "layout_id": kin.layout.layout_id,
        "joints": {name: float(v) for name, v in zip(kin.joint_names, q[0], strict=True)},
        "taxels": [
            {"name": name, "position_m": pos[0, i].tolist(), "normal": nrm[0, i].tolist()}
            for i, name in enumerate(kin.taxel_names)
        ],
    }
    if args.json:
        print(json.dumps(doc))
    else:
        for name, v in doc["joints"].items():
            print(f"{name:28s} {v:+.4f} rad")
        for t in doc["taxels"]:
            print(f"{t['name']:22s} pos {[round(x, 4) for x in t['position_m']]} n {[round(x, 3) for x in t['normal']]}")
    return 0
