"""The driver in the calling process (workers=0, the session's warm simulator): a run, a Ctrl-C (a real SIGINT to this
process) and a resume that neither repeats nor misses a scene; the `vtgrasp collect` command end to end."""

from __future__ import annotations

import json
import os
import signal
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from policy.dataset import DatasetReader, check_dataset
from runtime.cli import main
from runtime.collect import PoolConfig, ResumeError
from runtime.collect.driver import run_collection
from runtime.collect.progress import ProgressState
from runtime.collect.scene import SceneCollector, scene_tasks
from tests.runtime.collect.conftest import scene_ids, small_config

pytestmark = pytest.mark.sim

INLINE = PoolConfig(workers=0)


def test_sigint_then_resume_gives_every_scene_once(tmp_path: Path, collector: SceneCollector) -> None:
    out = tmp_path / "ds"
    cfg = small_config(scenes=4, grasps_per_scene=1)
    states: list[ProgressState] = []

    def ctrl_c_after_two(state: ProgressState) -> None:
        states.append(state)
        if state.scenes_done == 2 and not state.stopping:
            os.kill(os.getpid(), signal.SIGINT)  # what a terminal's Ctrl-C does; the driver's handler turns it into a stop

    first = run_collection(out, cfg, pool=INLINE, collector=collector, on_progress=ctrl_c_after_two)
    assert first.interrupted and first.scenes_collected == 2 and first.scenes_left == 2 and not first.scenes_failed
    assert states[-1].stopping
    assert check_dataset(out).ok
    assert sorted(scene_ids(out)) == [t.scene_id for t in scene_tasks(cfg)][:2]
    with pytest.raises(ResumeError):
        run_collection(out, cfg, pool=INLINE, collector=collector)  # without --resume: refused
    with pytest.raises(ResumeError, match="grasps_per_scene"):
        run_collection(out, small_config(scenes=4, grasps_per_scene=2), pool=INLINE, collector=collector, resume=True)
    second = run_collection(out, cfg, pool=INLINE, collector=collector, resume=True)
    assert not second.interrupted and second.scenes_already_complete == 2 and second.scenes_collected == 2
    assert second.scenes_left == 0
    ids = scene_ids(out)
    assert Counter(ids) == Counter(t.scene_id for t in scene_tasks(cfg))  # every scene, once
    with DatasetReader(out) as r:
        uids = [a.uid for a in r.attempts()]
        info = r.info()
    assert len(uids) == len(set(uids)) == info.attempts == first.grasps + second.grasps
    assert info.positives == first.positives + second.positives
    assert info.scenes_complete == 4 and info.scenes_failed == 0
    again = run_collection(out, cfg, pool=INLINE, collector=collector, resume=True)  # nothing left: a no-op
    assert again.scenes_collected == 0 and again.scenes_already_complete == 4 and scene_ids(out) == ids


def _run(argv: list[str], capsys: Any) -> tuple[int, dict[str, Any]]:
    code = main(argv)
    out = capsys.readouterr().out.strip().splitlines()
    return code, json.loads(out[-1]) if out else {}


def test_collect_command(tmp_path: Path, capsys: Any, collector: SceneCollector) -> None:
    out = str(tmp_path / "cli")
    args = ["collect", "--out", out, "--scenes", "2", "--grasps-per-scene", "1", "--workers", "0", "--seed", "5",
            "--objects", "box,can,bottle", "--no-progress"]
    code, report = _run(args, capsys)
    assert code == 0, report
    assert report["scenes_collected"] == 2 and report["backend"] == "inline" and report["grasps"] >= 1
    for key in ("grasps_per_s", "realtime_grasps_per_s", "speedup_vs_realtime", "positives", "negatives", "wall_s"):
        assert key in report
    assert main(["collect", "--out", out, "--scenes", "2", "--workers", "0", "--no-progress"]) == 2  # exists: needs --resume
    capsys.readouterr()
    # --resume takes seed, objects and grasps per scene from the directory; one more scene is collected
    code, report = _run(["collect", "--out", out, "--scenes", "3", "--workers", "0", "--resume", "--no-progress"], capsys)
    assert code == 0 and report["scenes_already_complete"] == 2 and report["scenes_collected"] == 1
    assert sorted(scene_ids(Path(out))) == ["seed5-s000000", "seed5-s000001", "seed5-s000002"]
    code, info = _run(["dataset", "info", out, "--json"], capsys)
    assert code == 0 and info["scenes"] == 3 and info["attempts"] == info["positives"] + info["negatives"]
    assert set(info["object_families"]) <= {"box", "can", "bottle"}
    assert main(["dataset", "check", out]) == 0
    assert main(["collect", "--out", out, "--scenes", "3", "--workers", "0", "--resume", "--seed", "6", "--no-progress"]) == 2
