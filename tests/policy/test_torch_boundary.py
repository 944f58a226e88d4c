"""The torch boundary of policy/: the robot side imports neither torch nor sapien; the training side lives in policy/training/."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROBOT_SIDE = ("policy.executor", "policy.selection", "policy.touch_retry", "policy.predictor", "policy.taskmap",
              "policy.replay_camera", "policy.dataset", "policy.inputs", "policy.metrics", "runtime.daemon.service",
              "runtime.daemon.app", "runtime.daemon.remote", "runtime.cli")


def test_the_robot_side_imports_without_torch_or_sapien() -> None:
    # a finder that refuses torch, onnx and sapien: importing them fails as on a robot install without the extras
    code = ("import sys\n"
            "class Refuse:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] in ('torch', 'onnx', 'sapien'):\n"
            "            raise ModuleNotFoundError(f'{name} is not installed here', name=name)\n"
            "sys.meta_path.insert(0, Refuse())\n"
            + "".join(f"import {m}\n" for m in ROBOT_SIDE)
            + "assert not any(m.split('.')[0] in ('torch', 'onnx', 'sapien') for m in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=Path(__file__).resolve().parents[2])
    assert out.returncode == 0, out.stderr[-2000:]


def test_torch_code_lives_only_in_policy_training() -> None:
    root = Path(__file__).resolve().parents[2] / "policy"
    offenders = []
    for path in root.rglob("*.py"):
        if "training" in path.relative_to(root).parts:
            continue
        if re.search(r"^\s*(import torch|from torch[ .])", path.read_text(), re.M):
            offenders.append(str(path.relative_to(root)))
    assert offenders == [], f"torch imported on the robot side of policy/: {offenders}"
