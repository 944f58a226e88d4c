from __future__ import annotations

from pathlib import Path

import numpy as np

from policy.dataset import (
    DatasetReader,
    DatasetWriter,
    Labels,
    LabelSource,
    check_dataset,
    completed_scene_ids,
    list_shards,
    merge_datasets,
    merge_shards,
    shard_path,
    synthetic,
)

from .helpers import assert_attempt_equal, assert_observation_equal, column, flip_byte_of, write_scenes


def _by_uid(path: Path) -> tuple[dict, dict]:
    with DatasetReader(path) as r:
        return {a.uid: a for a in r.attempts()}, {o.uid: o for o in r.observations()}


def test_shards_merge_into_one_dataset_without_duplicates(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    write_scenes(shard_path(root, "worker-00"), scenes=3, attempts=2, seed=1, prefix="a")
    write_scenes(shard_path(root, "worker-01"), scenes=4, attempts=3, seed=2, prefix="b")
    with DatasetWriter(shard_path(root, "worker-01")) as w:
        w.relabel(1, Labels(grasp_success=False, source=LabelSource.HUMAN, note="checked by hand"))
        w.mark_scene_failed("b-crashed", "worker lost", seed=9)
    assert [p.name for p in list_shards(root)] == ["worker-00", "worker-01"]
    expected = {f"a{i:04d}" for i in range(3)} | {f"b{i:04d}" for i in range(4)}
    assert completed_scene_ids(root) == expected  # before the merge: from the shards (the failed scene is not complete)
    reports = merge_shards(root)
    assert [(r.observations, r.attempts, r.scenes) for r in reports] == [(3, 6, 3), (4, 12, 5)]
    assert check_dataset(root).ok
    merged_a, merged_o = _by_uid(root)
    for shard in list_shards(root):
        a, o = _by_uid(shard)
        for uid, rec in a.items():
            assert_attempt_equal(merged_a[uid], rec)
            assert merged_a[uid].observation_uid == rec.observation_uid
        for uid, rec in o.items():
            assert_observation_equal(merged_o[uid], rec)
    with DatasetReader(root) as r:
        info = r.info()
        assert (info.scenes_complete, info.scenes_failed, info.attempts, info.relabelled) == (7, 1, 18, 1)
        relabelled = next(a for a in r.attempts() if a.uid == "b0000/a0")
        assert [h.source.value for h in r.label_history(relabelled.id)] == ["sim_oracle", "human"]
    assert completed_scene_ids(root) == expected
    again = merge_shards(root)  # idempotent
    assert all(r.attempts == 0 and r.observations == 0 for r in again)
    assert len(_by_uid(root)[0]) == 18


def test_a_scene_collected_twice_is_kept_once(tmp_path: Path) -> None:
    write_scenes(tmp_path / "w0", scenes=3, attempts=2, seed=1)  # s0000..s0002
    write_scenes(tmp_path / "w1", scenes=5, attempts=2, seed=2)  # s0000..s0004: a retry of a "hung" worker's scenes
    reports = merge_datasets(tmp_path / "out", [tmp_path / "w0", tmp_path / "w1"])
    assert sorted(reports[1].duplicate_scenes) == ["s0000", "s0001", "s0002"]
    with DatasetReader(tmp_path / "out") as r:
        assert sorted(r.scene_ids()) == [f"s{i:04d}" for i in range(5)]
        assert len(r) == 10
        first, _ = _by_uid(tmp_path / "w0")
        np.testing.assert_array_equal(
            next(a for a in r.attempts() if a.uid == "s0000/a0").tactile.padc, first["s0000/a0"].tactile.padc
        )
    assert check_dataset(tmp_path / "out").ok


def test_corrupt_rows_stay_behind_and_the_merge_still_checks_clean(tmp_path: Path) -> None:
    write_scenes(tmp_path / "w0", scenes=3, attempts=2)
    db = tmp_path / "w0" / "dataset.sqlite"
    flip_byte_of(db, column(db, "SELECT joint_positions_rad FROM attempts WHERE id = 3"))
    (rep,) = merge_datasets(tmp_path / "out", [tmp_path / "w0"])
    assert rep.attempts == 5 and rep.corrupt == ["attempts 3: checksum mismatch"]
    assert check_dataset(tmp_path / "out").ok
    with DatasetReader(tmp_path / "out") as r:
        scene = next(s for s in r.scenes() if s.scene_id == "s0001")
        assert scene.n_attempts == 1 and "1 of 2 attempts" in scene.detail


def test_merge_of_daemon_logs_without_scenes(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    for name in ("robot-a", "robot-b"):
        with DatasetWriter(tmp_path / name) as w:
            oid = w.add_observation(synthetic.observation(rng, scene_id=f"{name}-1", source="real"))
            for _ in range(2):
                w.add_attempt(synthetic.attempt(rng, oid))
    merge_datasets(tmp_path / "all", [tmp_path / "robot-a", tmp_path / "robot-b"])
    with DatasetReader(tmp_path / "all") as r:
        info = r.info()
        assert (info.observations, info.attempts, info.sources, info.scenes_complete) == (2, 4, {"real": 2}, 0)
    assert check_dataset(tmp_path / "all").ok
