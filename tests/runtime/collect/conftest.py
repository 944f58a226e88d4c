"""Shared pieces of the collection tests: one warm simulator per test session (the first render of a process compiles the
renderer's shaders; every later SceneCollector in the process is fast), the small run config they use, and a canonical
snapshot of a dataset's records for comparing runs."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from policy.dataset import DatasetReader
from runtime.collect import CollectConfig

# Two grasps per scene: a good pick, then a poor one. The poor picks back off 4.5..6 cm along the approach (a pinch that
# reaches the object's top edge at best), so every scene with two candidates or more gives a negative beside its positive.
SCENES = 6


def small_config(scenes: int = SCENES, **kw: Any) -> CollectConfig:
    kw.setdefault("grasps_per_scene", 2)
    kw.setdefault("poor_backoff_m", (0.045, 0.06))
    return CollectConfig(scenes=scenes, **kw)


@pytest.fixture(scope="session")
def collector() -> Iterator[Any]:
    from runtime.collect.scene import SceneCollector

    c = SceneCollector(small_config(), name="test")
    c.warm_up()
    yield c
    c.close()


def _h(a: Any) -> str:
    return "none" if a is None else hashlib.sha1(np.ascontiguousarray(a).tobytes()).hexdigest()


def snapshot(path: Path) -> dict[str, Any]:
    """Every observation and attempt of a dataset by uid, as comparable values (no row ids, no wall-clock times)."""
    out: dict[str, Any] = {}
    with DatasetReader(path) as r:
        for o in r.observations():
            f = o.frame
            out[o.uid] = (
                o.scene_id, o.seed, o.source, _h(f.depth_m), _h(f.valid), _h(f.rgb), _h(f.T_world_camera), f.seq, f.timestamp_s,
                tuple(sorted((k, _h(v)) for k, v in o.heatmaps.items())),
                tuple((x.object_id, x.family, _h(x.T_world_object)) for x in o.objects), repr(sorted(o.meta.items())),
            )
        for a in r.attempts():
            t = a.tactile
            out[a.uid] = (
                a.scene_id, a.observation_uid, _h(a.T_world_wrist), _h(a.T_world_wrist_actual), repr(a.command),
                a.status_before.counts(), a.status_after.counts(), a.status_after.object_detected, a.status_after.timestamp_s,
                _h(t.padc), _h(t.tadc), _h(t.contact), t.seq, t.timestamp_s, _h(a.joint_positions_rad), a.planner_score,
                a.labels.grasp_success, a.labels.source, a.labels.task, a.labels.task_success,
                tuple(sorted(a.labels.task_success_all.items())), repr(sorted(a.meta.items())),
            )
    return out


def scene_ids(path: Path) -> list[str]:
    """Scene id of every observation (with repeats, if there were any)."""
    with DatasetReader(path) as r:
        return [o.scene_id for o in r.observations()]


REFERENCE_SCENES = 4  # the runs compared across backends: 4 scenes, one grasp each


@pytest.fixture(scope="session")
def reference(tmp_path_factory: pytest.TempPathFactory, collector: Any) -> tuple[Path, dict[str, Any]]:
    """The reference run, in this process (workers=0): its dataset and its snapshot."""
    from runtime.collect import PoolConfig
    from runtime.collect.driver import run_collection

    out = tmp_path_factory.mktemp("reference") / "ds"
    report = run_collection(out, small_config(scenes=REFERENCE_SCENES, grasps_per_scene=1), pool=PoolConfig(workers=0),
                            collector=collector)
    assert report.scenes_collected == REFERENCE_SCENES and report.grasps > 0
    return out, snapshot(out)


def snapshot_diff(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """What differs between two snapshots: missing uids and, per record, the indices of the differing fields."""
    out = [f"only in the first: {sorted(set(a) - set(b))[:5]}", f"only in the second: {sorted(set(b) - set(a))[:5]}"]
    out = [line for line, s in zip(out, (set(a) - set(b), set(b) - set(a)), strict=True) if s]
    for k in sorted(set(a) & set(b)):
        fields = [i for i, (x, y) in enumerate(zip(a[k], b[k], strict=True)) if x != y]
        if fields:
            out.append(f"{k}: fields {fields}: {[(a[k][i], b[k][i]) for i in fields][:2]}")
    return out
