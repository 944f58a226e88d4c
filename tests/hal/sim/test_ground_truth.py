"""The one sim verdict: a collected attempt and a daemon-logged attempt of the same seeded grasp get the same labels.

Both paths run for real on one SAPIEN world: the collector (runtime.collect.scene) writes its scene into one dataset; the
selection loop the daemon runs (vision strategy, the same planner, the same seed, the same executor settings) logs its
attempt through the daemon's AttemptLog into another. The labels read back from the two datasets must agree.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytestmark = [pytest.mark.sim, pytest.mark.slow]

SEEDS = (103, 105, 109, 111)  # held-out scenes; the first one with a candidate is used


def _labels(path: Path) -> list[dict[str, object]]:
    from policy.dataset import DatasetReader

    with DatasetReader(path) as r:
        return [{"grasp_success": a.labels.grasp_success, "task": a.labels.task, "task_success": a.labels.task_success,
                 "task_success_all": dict(a.labels.task_success_all), "source": a.labels.source.value,
                 "object_id": a.meta.get("object_id")} for a in r.attempts()]


def test_collection_and_the_daemon_label_the_same_grasp_alike(tmp_path: Path) -> None:
    from hal.sim.ground_truth import SimGroundTruth
    from perception.planner import create_planner
    from policy.dataset import DatasetWriter
    from policy.executor import AttemptExecutor
    from policy.selection import GraspSelector, SelectionConfig
    from runtime.collect import CollectConfig
    from runtime.collect.scene import SceneCollector, SceneTask, write_scene
    from runtime.daemon.attempt_log import AttemptLog

    cfg = CollectConfig(scenes=1, grasps_per_scene=1, teleport_to_pregrasp=False, split="test", good_fraction=1.0)
    collector = SceneCollector(cfg, name="gt-test")
    try:
        for seed in SEEDS:
            outcome = collector.collect(SceneTask(index=0, scene_id=f"s{seed}", seed=seed))
            if outcome.attempts:
                break
        else:
            pytest.fail(f"no scene among {SEEDS} gave an executed grasp")
        task = str(outcome.observation.meta["task"])
        with DatasetWriter(tmp_path / "collected") as w:
            write_scene(w, outcome)

        # the daemon's path on the same scene: fresh devices, the selection loop, the daemon's attempt log
        world = collector.world
        world.reset(seed)
        hal = collector.devices()
        try:
            gt = SimGroundTruth(world, hal.camera, collector.oracle, hold_s=cfg.hold_s)
            ex = AttemptExecutor(hal, kinematics=collector.kinematics, config=collector.executor_config)
            selector = GraspSelector(ex, create_planner({"type": cfg.planner}), None, SelectionConfig(strategy="vision"),
                                     ground_truth=gt)
            alog = AttemptLog(tmp_path / "daemon", source="sim", durable=False)
            try:
                result = selector.run(task, seed=seed)
                assert result.frame is not None and result.attempts, result.reason
                oid = alog.log_observation("job1", result.frame, task=task, task_map=None, seed=seed, objects=None, meta={})
                a = result.attempts[0]
                meta = {} if gt.last_object_id is None else {"object_id": gt.last_object_id}
                alog.log_attempt("job1", oid, a, task=task, model_version=None, encoder_config=None,
                                 oracle_all=gt.oracle_labels() if a.lifted else None, meta=meta)
            finally:
                alog.close()
        finally:
            hal.close()
    finally:
        collector.close()

    collected, logged = _labels(tmp_path / "collected"), _labels(tmp_path / "daemon")
    assert len(collected) == 1 and len(logged) == 1
    c, d = collected[0], logged[0]
    # the dataset's labels of the grasp: the same object, the same grasp verdict, the same task verdict, the same source
    for key in ("grasp_success", "task", "task_success", "source", "object_id"):
        assert d[key] == c[key], key
    # every task's grip verdict is stored both ways; the two call sequences may leave PhysX contact points a little
    # apart, so an edge contact can flip a task the scene did not ask for: the keys, not the values, must agree
    assert set(c["task_success_all"]) == set(d["task_success_all"]) == {"carry", "pour", "handover", "open"}  # type: ignore[arg-type]
    assert c["task_success_all"][c["task"]] == c["task_success"]  # type: ignore[index]
