"""`vtgrasp demo`: the main job on its embedded default (what `make demo` runs)."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the main job on its embedded default")
    p.set_defaults(func=demo)


def demo(args: argparse.Namespace) -> int:
    from perception.kinematics import GripperKinematics, fingertip_gap_m

    kin = GripperKinematics()
    rows = [{"count": c, "fingertip_gap_m": round(fingertip_gap_m(kin, c), 4)} for c in (0, 40, 80, 120, 140)]
    print(json.dumps({"demo": "pinch closure kinematics", "taxels": kin.n_taxels, "closure": rows}))
    return 0
