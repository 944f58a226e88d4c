"""Local worker processes: one worker is SIGKILLed and the other SIGSTOPped (hung) in the middle of their scenes; both
are detected, their scenes retried on fresh workers, and the run ends with every scene once and exactly the records of a
run in one process. Also: shards a killed driver left behind are merged, not collected again, on resume."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from policy.dataset import DatasetWriter, WriterConfig, check_dataset, shard_path
from runtime.collect import PoolConfig
from runtime.collect.driver import prepare_output, run_collection
from runtime.collect.progress import ProgressState
from runtime.collect.scene import SceneCollector, collect_and_write, scene_tasks
from tests.runtime.collect.conftest import REFERENCE_SCENES, scene_ids, small_config, snapshot, snapshot_diff

pytestmark = pytest.mark.sim


def _alive(pid: int) -> bool:
    try:
        return "zombie" not in Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False


@pytest.mark.slow
def test_crashed_and_hung_workers_are_detected_and_their_scenes_retried(tmp_path: Path,
                                                                         reference: tuple[Path, dict[str, Any]]) -> None:
    out = tmp_path / "pool"
    cfg = small_config(scenes=REFERENCE_SCENES, grasps_per_scene=1)
    sabotaged: dict[str, int] = {}

    def sabotage(state: ProgressState) -> None:
        if sabotaged or state.scenes_in_flight < 2:
            return
        workers = {p.name: p.pid for p in mp.active_children() if p.name.startswith("vtgrasp-collect-")}
        os.kill(workers["vtgrasp-collect-00"], signal.SIGKILL)  # a crash (segfault, OOM kill)
        os.kill(workers["vtgrasp-collect-01"], signal.SIGSTOP)  # a hang: alive, silent
        sabotaged.update(workers)

    pool = PoolConfig(workers=2, scene_timeout_s=10.0, max_retries=2)
    report = run_collection(out, cfg, pool=pool, on_progress=sabotage)
    assert sabotaged, "both workers were never busy at once"
    assert report.backend_report["crashed"] >= 1 and report.backend_report["hung"] >= 1
    assert report.retried >= 2
    assert not report.interrupted and not report.scenes_failed and report.scenes_left == 0
    assert Counter(scene_ids(out)) == Counter(t.scene_id for t in scene_tasks(cfg))
    assert check_dataset(out).ok
    assert not (out / "shards").exists()  # merged and removed
    for pid in sabotaged.values():  # no worker survives the run
        assert not _alive(pid)
    # the same seeds give the same records, whichever process collected them and whatever it did before
    assert snapshot_diff(snapshot(out), reference[1]) == []


def test_resume_merges_what_a_killed_run_left_in_its_shards(tmp_path: Path, collector: SceneCollector) -> None:
    out = tmp_path / "killed"
    cfg = small_config(scenes=3, grasps_per_scene=1)
    tasks = scene_tasks(cfg)
    prepare_output(out, cfg, resume=False)
    collector.reconfigure(cfg)
    # what a worker of a driver killed with SIGKILL leaves: its shard, with the scenes it had committed, never merged
    with DatasetWriter(shard_path(out, "local-00"), WriterConfig(durable=False)) as w:
        first = collect_and_write(collector, w, tasks[0])
    assert first.status == "complete"
    report = run_collection(out, cfg, pool=PoolConfig(workers=0), collector=collector, resume=True)
    assert report.pre_merge and report.pre_merge[0]["scenes"] == 1
    assert report.scenes_already_complete == 1 and report.scenes_collected == 2
    assert Counter(scene_ids(out)) == Counter(t.scene_id for t in tasks)
    assert check_dataset(out).ok and not (out / "shards").exists()
