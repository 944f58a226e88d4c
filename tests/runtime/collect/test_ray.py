"""The same scenes as Ray tasks on a local Ray instance: shards come back through the object store and merge into one
dataset holding exactly the records of the run in one process (same seeds, same records)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from policy.dataset import check_dataset
from runtime.collect import RayConfig
from runtime.collect.driver import run_collection
from runtime.collect.scene import scene_tasks
from tests.runtime.collect.conftest import REFERENCE_SCENES, scene_ids, small_config, snapshot, snapshot_diff

pytestmark = [pytest.mark.sim, pytest.mark.slow]


@pytest.fixture
def local_ray() -> Iterator[Any]:
    ray = pytest.importorskip("ray", reason="the cluster extra (ray) is not installed")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.timeout(900)  # about 10 s on two free cores; Ray's niced workers crawl on a CPU shared with unniced work
def test_ray_run_matches_the_local_run(tmp_path: Path, local_ray: Any, reference: tuple[Path, dict[str, Any]]) -> None:
    out = tmp_path / "ray"
    cfg = small_config(scenes=REFERENCE_SCENES, grasps_per_scene=1)
    report = run_collection(out, cfg, ray=RayConfig(scenes_per_task=2))
    assert report.backend == "ray" and report.scenes_collected == REFERENCE_SCENES and not report.scenes_failed
    assert report.backend_report["tasks_merged"] == REFERENCE_SCENES // 2
    assert Counter(scene_ids(out)) == Counter(t.scene_id for t in scene_tasks(cfg))
    assert check_dataset(out).ok and not (out / "shards").exists()
    assert snapshot_diff(snapshot(out), reference[1]) == []
    # resuming on Ray finds nothing to do
    again = run_collection(out, cfg, ray=RayConfig(scenes_per_task=2), resume=True)
    assert again.scenes_collected == 0 and again.scenes_already_complete == REFERENCE_SCENES
