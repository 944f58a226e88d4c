"""The per-scene procedure on the real simulator (SAPIEN, lavapipe): records, labels, the good/poor mix, the restore between
grasps, and that a scene's records do not depend on what the process collected before."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hal.tasks import TASKS
from perception.kinematics import JOINT_NAMES
from policy.dataset import DatasetReader, DatasetWriter, LabelSource
from runtime.collect.scene import SceneCollector, SceneOutcome, scene_tasks, write_scene
from tests.runtime.collect.conftest import small_config

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def outcomes(collector: SceneCollector) -> dict[int, SceneOutcome]:
    collector.reconfigure(small_config())
    return {t.index: collector.collect(t) for t in scene_tasks(small_config())}


def _same(a: SceneOutcome, b: SceneOutcome) -> None:
    fa, fb = a.observation.frame, b.observation.frame
    assert np.array_equal(fa.depth_m, fb.depth_m) and np.array_equal(fa.valid, fb.valid) and np.array_equal(fa.rgb, fb.rgb)
    assert fa.seq == fb.seq and fa.timestamp_s == fb.timestamp_s
    assert [o.object_id for o in a.observation.objects] == [o.object_id for o in b.observation.objects]
    assert len(a.attempts) == len(b.attempts)
    for x, y in zip(a.attempts, b.attempts, strict=True):
        assert np.array_equal(x.T_world_wrist, y.T_world_wrist) and np.array_equal(x.T_world_wrist_actual, y.T_world_wrist_actual)
        assert np.array_equal(x.tactile.padc, y.tactile.padc) and x.tactile.seq == y.tactile.seq
        assert x.status_after.counts() == y.status_after.counts()
        assert x.labels == y.labels and x.meta == y.meta and x.planner_score == y.planner_score


def test_scene_records(outcomes: dict[int, SceneOutcome], collector: SceneCollector) -> None:
    cfg = collector.config
    attempts = [a for o in outcomes.values() for a in o.attempts]
    assert attempts, "the planner found no candidate in any test scene"
    labels = [a.labels.grasp_success for a in attempts]
    assert True in labels and False in labels, "a scene mix must give positives and negatives"
    for o in outcomes.values():
        s = o.summary
        assert s.status == "complete" and s.attempts == len(o.attempts) <= cfg.grasps_per_scene
        assert s.positives == sum(bool(a.labels.grasp_success) for a in o.attempts)
        assert s.realtime_s >= s.sim_s >= s.grasp_sim_s > 0 or s.attempts == 0
        obs = o.observation
        assert obs.scene_id == o.task.scene_id and obs.seed == o.task.seed and obs.source == "sim"
        assert obs.meta["task"] in TASKS and obs.meta["candidates"] == s.candidates
        assert set(obs.heatmaps) == set(TASKS)
        for m in obs.heatmaps.values():
            assert m.shape == obs.frame.depth_m.shape and set(np.unique(m)) <= {0.0, 1.0}
        assert obs.objects and all(np.isfinite(x.T_world_object).all() for x in obs.objects)
        if obs.frame.valid.any():
            assert obs.frame.depth_m[obs.frame.valid].min() > 0
        kinds = [a.meta["pick"] for a in o.attempts]
        assert kinds[: min(2, len(kinds))] == ["good", "poor"][: len(kinds)] or s.aborted
        for a in o.attempts:
            assert a.labels.source == LabelSource.SIM_ORACLE and a.labels.task == obs.meta["task"]
            assert set(a.labels.task_success_all) == set(TASKS)
            assert a.labels.task_success == a.labels.task_success_all[a.labels.task]
            assert a.joint_names == JOINT_NAMES and a.joint_positions_rad.shape == (len(JOINT_NAMES),)
            assert a.tactile.layout_id == collector.world.layout.layout_id
            assert a.command.mode.name == "PINCH"
            poor = a.meta["pick"] == "poor"
            assert (a.meta["perturbation"] is not None) == poor and (a.planner_score is None) == poor
            assert a.meta["rank"] < s.candidates
            if a.labels.grasp_success:
                assert a.meta["object_id"] in {x.object_id for x in obs.objects}


def test_records_do_not_depend_on_the_process_history(outcomes: dict[int, SceneOutcome], collector: SceneCollector) -> None:
    tasks = scene_tasks(small_config())
    collector.reconfigure(small_config(grasps_per_scene=1))
    collector.collect(tasks[1])  # something else in between, with other settings
    collector.reconfigure(small_config())
    again = collector.collect(tasks[3])
    _same(outcomes[3], again)


def test_restore_between_grasps_rebuilds_the_observed_scene(outcomes: dict[int, SceneOutcome],
                                                            collector: SceneCollector) -> None:
    o = outcomes[0]
    collector.world.reset(o.task.seed)
    now = [obj.pose() for obj in collector.world.objects]
    seen = [x.T_world_object for x in o.observation.objects]
    assert len(now) == len(seen)
    for a, b in zip(now, seen, strict=True):
        assert np.allclose(a, b, atol=2e-3)  # the observation was taken after the gripper's activation: at rest, not moved


def test_write_scene_is_atomic_and_never_duplicates(outcomes: dict[int, SceneOutcome], tmp_path: Any) -> None:
    o = outcomes[0]
    with DatasetWriter(tmp_path) as w:
        assert write_scene(w, o).status == "complete"
        assert write_scene(w, o).status == "duplicate"
    with DatasetReader(tmp_path) as r:
        assert [x.scene_id for x in r.observations()] == [o.task.scene_id]
        assert len(list(r.attempts())) == len(o.attempts)
        assert r.check().ok
