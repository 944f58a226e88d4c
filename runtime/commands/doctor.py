"""`vtgrasp doctor`: check the environment and say what to fix; exit 1 when something required is missing."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("doctor", help="check Python packages, the Vulkan device for SAPIEN, ports and the default model")
    p.add_argument("--json", action="store_true", help="one JSON object with every check")
    p.add_argument("--no-vulkan", action="store_true", help="skip the SAPIEN render probe (it takes a few seconds)")
    p.set_defaults(func=doctor)


def doctor(args: argparse.Namespace) -> int:
    from runtime.doctor import run_checks

    checks = run_checks(vulkan=not args.no_vulkan)
    failed = [c for c in checks if c.status == "FAIL"]
    if args.json:
        print(json.dumps({"ok": not failed, "checks": [c.to_dict() for c in checks]}))
    else:
        for c in checks:
            line = f"[{c.status:>4}] {c.name:28s} {c.detail}"
            if not c.ok and c.fix:
                line += f"\n       fix: {c.fix}"
            print(line)
        print("all required checks passed" if not failed else f"{len(failed)} required check(s) failed")
    return 1 if failed else 0
