"""`vtgrasp sim grasp` and `vtgrasp sim render` (runtime/commands/sim.py): the JSON contract and the pictures."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from runtime.cli import main

pytestmark = pytest.mark.sim


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, dict]:
    code = main(argv)
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1, out  # exactly one JSON object
    return code, json.loads(out[0])


def test_sim_grasp_prints_the_contract(capsys: pytest.CaptureFixture[str]) -> None:
    code, doc = _run(["sim", "grasp", "--seed", "5", "--task", "handover", "--no-render"], capsys)
    assert code == 0
    assert isinstance(doc["success"], bool) and isinstance(doc["valid"], bool) and doc["valid"]
    assert isinstance(doc["task_success"], bool)
    assert isinstance(doc["taxels_in_contact"], int) and doc["taxels_in_contact"] == len(doc["taxels"])
    assert isinstance(doc["wall_s"], float) and doc["wall_s"] > 0
    assert {"approach", "close", "read", "lift"} <= set(doc["timings_s"])
    assert doc["sim_time_s"] > 3.0  # approach 1 s, close, lift 2 s, hold 0.5 s of simulated time
    code, doc = _run(["sim", "grasp", "--seed", "5", "--no-render", "--offset", "0.1,0,0"], capsys)
    assert code == 0 and doc["task_success"] is None and doc["success"] is False  # beside the object
    assert main(["sim", "grasp", "--seed", "5", "--offset", "1,2"]) == 2  # usage error


@pytest.mark.slow
def test_sim_render_writes_rgb_depth_and_task_maps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, doc = _run(["sim", "render", "--seed", "1", "--out", str(tmp_path)], capsys)
    assert code == 0
    for key in ("rgb", "depth", "task_carry", "task_pour", "task_handover", "task_open"):
        img = cv2.imread(doc["files"][key])
        assert img is not None and img.shape == (480, 640, 3), key
    depth = np.load(doc["files"]["depth_npy"])
    assert depth.dtype == np.float32 and depth.shape == (480, 640)
    assert 0.3 < float(np.median(depth[depth > 0])) < 1.5  # metres to the table
    # a task map differs from the plain picture only on the objects
    rgb, pour = cv2.imread(doc["files"]["rgb"]), cv2.imread(doc["files"]["task_pour"])
    changed = np.any(rgb != pour, axis=2)
    assert 0.001 < changed.mean() < 0.3
