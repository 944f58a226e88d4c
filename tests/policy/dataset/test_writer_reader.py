from __future__ import annotations

import dataclasses
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hal.config import config_from_dict
from hal.errors import ConfigError
from policy.dataset import (
    CorruptRecordError,
    DatasetError,
    DatasetNotFoundError,
    DatasetReader,
    DatasetWriter,
    DuplicateSceneError,
    InvalidRecordError,
    Labels,
    LabelSource,
    WriterConfig,
    synthetic,
)

from .helpers import assert_attempt_equal, assert_observation_equal, write_scenes


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(11)


def test_what_is_written_is_read_back(tmp_path: Path, rng: np.random.Generator) -> None:
    obs = [synthetic.observation(rng, scene_id="real-1", rgb=False, heatmaps=False), synthetic.observation(rng, scene_id="s2")]
    with DatasetWriter(tmp_path) as w:
        oids = [w.add_observation(o) for o in obs]
        atts = [synthetic.attempt(rng, oids[i % 2], with_prediction=i % 3 == 0) for i in range(6)]
        aids = [w.add_attempt(a) for a in atts]
    with DatasetReader(tmp_path) as r:
        assert len(r) == 6
        for oid, o in zip(oids, obs, strict=True):
            assert_observation_equal(r.observation(oid), o)
        got = list(r.attempts())
        assert [a.id for a in got] == aids
        for g, a, oid in zip(got, atts, [oids[i % 2] for i in range(6)], strict=True):
            assert_attempt_equal(g, a)
            assert g.observation_id == oid and g.scene_id == obs[oids.index(oid)].scene_id
        assert len({a.uid for a in got}) == 6  # random uids outside scenes
        assert r.check().ok
        assert r.skipped == []


def test_scene_transaction_commits_together_with_deterministic_uids(tmp_path: Path, rng: np.random.Generator) -> None:
    with DatasetWriter(tmp_path) as w:
        with w.scene("seed3-s7", seed=3):
            oid = w.add_observation(synthetic.observation(rng, scene_id="seed3-s7"))
            w.add_attempt(synthetic.attempt(rng, oid))
            w.add_attempt(synthetic.attempt(rng, oid))
        assert w.scene_status("seed3-s7") == "complete"
        with pytest.raises(DuplicateSceneError):
            with w.scene("seed3-s7"):
                pass
        with pytest.raises(RuntimeError, match="worker died"):
            with w.scene("seed3-s8", seed=3):
                oid2 = w.add_observation(synthetic.observation(rng, scene_id="seed3-s8"))
                w.add_attempt(synthetic.attempt(rng, oid2))
                raise RuntimeError("worker died")
        assert w.scene_status("seed3-s8") is None
        w.mark_scene_failed("seed3-s8", "timeout after 60 s", seed=3)
        assert w.scene_status("seed3-s8") == "failed"
        with pytest.raises(InvalidRecordError, match="scene_id"):
            with w.scene("seed3-s9"):
                w.add_observation(synthetic.observation(rng, scene_id="other"))
        with w.scene("seed3-s10"):  # a record refused inside a scene leaves nothing; the rest of the scene commits
            oid3 = w.add_observation(synthetic.observation(rng, scene_id="seed3-s10"))
            bad = dataclasses.replace(synthetic.attempt(rng, oid3), meta={"not json": object()}, encoder_config={"only": "bad"})
            with pytest.raises(InvalidRecordError, match="attempt.meta"):
                w.add_attempt(bad)
            with pytest.raises(InvalidRecordError, match="no observation"):
                w.add_attempt(synthetic.attempt(rng, 999))
            w.add_attempt(synthetic.attempt(rng, oid3))
        with w.scene("seed3-s8", seed=3):  # a failed scene can be collected again
            w.add_observation(synthetic.observation(rng, scene_id="seed3-s8"))
        assert w.completed_scene_ids() == {"seed3-s7", "seed3-s8", "seed3-s10"}
        with pytest.raises(DuplicateSceneError):
            w.mark_scene_failed("seed3-s7", "late report from a hung worker")
    with DatasetReader(tmp_path) as r:
        assert [a.uid for a in r.attempts()] == ["seed3-s7/a0", "seed3-s7/a1", "seed3-s10/a0"]
        assert [o.uid for o in r.observations()] == ["seed3-s7/o0", "seed3-s10/o0", "seed3-s8/o0"]
        scenes = {s.scene_id: s for s in r.scenes()}
        assert (scenes["seed3-s7"].n_observations, scenes["seed3-s7"].n_attempts, scenes["seed3-s7"].seed) == (1, 2, 3)
        assert set(scenes) == {"seed3-s7", "seed3-s8", "seed3-s10"}  # the rolled-back s9 left nothing
        assert scenes["seed3-s10"].n_attempts == 1
        info = r.info()
        assert info.encoder_configs == 1  # the refused attempt's config row was rolled back with it
        assert (info.scenes, info.scenes_complete, info.scenes_failed, info.observations, info.attempts) == (3, 3, 0, 3, 3)
        assert r.check().ok


def test_relabel_keeps_history_and_changes_the_current_label(tmp_path: Path, rng: np.random.Generator) -> None:
    with DatasetWriter(tmp_path) as w:
        oid = w.add_observation(synthetic.observation(rng, scene_id="real-7", rgb=False))
        a = dataclasses.replace(synthetic.attempt(rng, oid), labels=Labels.unlabelled(task="pour"))
        aid = w.add_attempt(a)
        w.relabel(aid, Labels(grasp_success=True, source=LabelSource.GRIPPER_DETECTION, task="pour"))
        w.relabel(aid, Labels(grasp_success=False, source=LabelSource.HUMAN, task="pour", task_success=False, note="dropped it"))
        with pytest.raises(InvalidRecordError, match="no attempt"):
            w.relabel(aid + 1, Labels(grasp_success=True, source=LabelSource.HUMAN))
    with DatasetReader(tmp_path) as r:
        hist = r.label_history(aid)
        assert [h.source for h in hist] == [LabelSource.UNLABELLED, LabelSource.GRIPPER_DETECTION, LabelSource.HUMAN]
        cur = r.attempt(aid).labels
        assert (cur.grasp_success, cur.task_success, cur.note) == (False, False, "dropped it")
        info = r.info()
        assert (info.positives, info.negatives, info.unlabelled, info.relabelled) == (0, 1, 0, 1)
        assert info.label_sources == {"human": 1}
        assert info.tasks == {"pour": {"attempts": 1, "task_success": 0, "task_failure": 1, "task_unknown": 0}}
        assert r.arrays(label_source=LabelSource.HUMAN).grasp_success.tolist() == [0]
        assert len(r.arrays(label_source="gripper_detection")) == 0


def test_filters_and_info_agree_with_the_records(tmp_path: Path) -> None:
    write_scenes(tmp_path, scenes=6, attempts=5)
    with DatasetReader(tmp_path) as r:
        every = list(r.attempts())
        info = r.info()
        assert info.attempts == 30 and info.scenes == 6 and info.observations == 6
        assert info.positives == sum(a.labels.grasp_success is True for a in every)
        assert info.negatives == sum(a.labels.grasp_success is False for a in every)
        for task in synthetic.TASKS:
            got = [a.id for a in r.attempts(task=task)]
            assert got == [a.id for a in every if a.labels.task == task]
            if got:
                assert info.tasks[task]["attempts"] == len(got)
        assert [a.id for a in r.attempts(scene_id="s0002")] == [a.id for a in every if a.scene_id == "s0002"]
        assert [a.id for a in r.attempts(ids=[every[3].id, every[1].id, 999])] == [every[1].id, every[3].id]
        assert len(r.attempt_ids(ids=range(1000))) == 30  # a large id set is intersected, not bound as SQL variables
        families: dict[str, int] = {}
        for o in r.observations():
            for ob in o.objects:
                families[ob.family] = families.get(ob.family, 0) + 1
        assert info.object_families == families
        with pytest.raises(KeyError):
            r.attempt(999)
        with pytest.raises(KeyError):
            r.observation(999)


def test_columnar_arrays_match_the_typed_records(tmp_path: Path) -> None:
    write_scenes(tmp_path, scenes=4, attempts=4)
    with DatasetReader(tmp_path) as r:
        every = list(r.attempts())
        arr = r.arrays()
        assert len(arr) == len(every) == 16 and arr.layout_id == synthetic.LAYOUT_ID
        for i, a in enumerate(every):
            assert arr.ids[i] == a.id and arr.observation_ids[i] == a.observation_id
            np.testing.assert_array_equal(arr.T_world_wrist[i], a.T_world_wrist)
            np.testing.assert_array_equal(arr.delta_kpa[i], a.tactile.delta_kpa)
            np.testing.assert_array_equal(arr.padc[i], a.tactile.padc)
            np.testing.assert_array_equal(arr.contact[i], a.tactile.contact)
            np.testing.assert_array_equal(arr.tactile_valid[i], a.tactile.valid)
            np.testing.assert_array_equal(arr.joint_positions_rad[i], a.joint_positions_rad)
            assert tuple(arr.counts[i]) == a.counts
            assert arr.grasp_success[i] == int(bool(a.labels.grasp_success))
            assert arr.tasks[arr.task_index[i]] == a.labels.task
            assert arr.planner_score[i] == a.planner_score
            assert a.prediction is not None and arr.pred_grasp_success_prob[i] == a.prediction.grasp_success_prob
        sub = arr.take(np.array([3, 1]))
        assert sub.ids.tolist() == [arr.ids[3], arr.ids[1]] and sub.tasks == arr.tasks


def test_training_batches_cover_each_attempt_once_with_its_depth(tmp_path: Path) -> None:
    write_scenes(tmp_path, scenes=7, attempts=3)
    with DatasetReader(tmp_path, cache_observations=4, depth_cache_mb=0.05) as r:  # room for ~3 of the 48x64 images
        for grouped in (True, False):
            seen: list[int] = []
            for b in r.iter_batches(5, seed=1, group_by_observation=grouped):
                assert len(b.attempts) <= 5 and len(b.frames) == len(b.observation_ids) == len(set(b.observation_ids))
                for i in range(len(b.attempts)):
                    o = r.observation(int(b.attempts.observation_ids[i]))
                    assert b.observation_ids[b.observation_index[i]] == o.id
                    f = b.frame(i)
                    assert f is b.attempt_frames()[i] and f.rgb is None  # shared, not copied; depth-only
                    np.testing.assert_array_equal(f.depth_m, o.frame.depth_m)
                    np.testing.assert_array_equal(f.valid, o.frame.valid)
                    np.testing.assert_array_equal(f.intrinsics.K, o.frame.intrinsics.K)
                    np.testing.assert_array_equal(f.intrinsics.dist, o.frame.intrinsics.dist)
                    np.testing.assert_array_equal(f.T_world_camera, o.frame.T_world_camera)
                    assert (f.seq, f.timestamp_s) == (o.frame.seq, o.frame.timestamp_s)
                    assert not f.depth_m.flags.writeable  # cached images cannot be changed in place
                d, v = b.depth_stack()
                assert d.shape == (len(b.frames), 48, 64) and v.dtype == np.bool_
                seen.extend(b.attempts.ids.tolist())
            assert sorted(seen) == list(r.arrays().ids)
        assert 0 < r._depth_cached_bytes <= 50_000 and len(r._depth_cache) < 7  # noqa: SLF001 - the LRU keeps its budget
        order = [b.attempts.ids.tolist() for b in r.iter_batches(4, seed=5)]
        assert order == [b.attempts.ids.tolist() for b in r.iter_batches(4, seed=5)]
        assert order != [b.attempts.ids.tolist() for b in r.iter_batches(4, seed=6)]
        plain = [b.attempts.ids.tolist() for b in r.iter_batches(4, shuffle=False, with_depth=False)]
        assert sum(plain, []) == list(r.arrays().ids)
        assert all(len(b.attempts) == 4 for b in r.iter_batches(4, drop_last=True))


def test_mixed_image_sizes_and_layouts_are_refused_clearly(tmp_path: Path, rng: np.random.Generator) -> None:
    with DatasetWriter(tmp_path) as w:
        a = w.add_observation(synthetic.observation(rng, scene_id="a", height=8, width=8))
        b = w.add_observation(synthetic.observation(rng, scene_id="b", height=10, width=8))
        w.add_attempt(synthetic.attempt(rng, a))
        other = synthetic.attempt(rng, b)
        t = dataclasses.replace(other.tactile, layout_id="other-layout")
        w.add_attempt(dataclasses.replace(other, tactile=t))
    with DatasetReader(tmp_path) as r:
        with pytest.raises(DatasetError, match="image sizes"):
            r.depth_batch([a, b])
        with pytest.raises(DatasetError, match="layout"):
            r.arrays()
        assert r.arrays(layout_id="other-layout").layout_id == "other-layout"
        assert r.depth_batch([a])[0].shape == (1, 8, 8)


def test_writer_errors(tmp_path: Path, rng: np.random.Generator) -> None:
    with pytest.raises(DatasetNotFoundError):
        DatasetWriter(tmp_path / "missing", create_missing=False)
    with pytest.raises(ConfigError, match="compression_level"):
        WriterConfig(compression_level=12)
    with pytest.raises(ConfigError, match="lock_timeout_s"):
        WriterConfig(lock_timeout_s=0)
    assert config_from_dict(WriterConfig, {"durable": False, "compression_level": 0}) == WriterConfig(durable=False, compression_level=0)
    w = DatasetWriter(tmp_path)
    with pytest.raises(InvalidRecordError, match="no observation 5"):
        w.add_attempt(synthetic.attempt(rng, 5))
    with pytest.raises(InvalidRecordError, match="must be an Observation"):
        w.add_observation("depth.png")  # type: ignore[arg-type]
    with w.transaction():
        with pytest.raises(DatasetError, match="nest"):
            with w.transaction():
                pass
    w.close()
    w.close()
    with pytest.raises(DatasetError, match="closed"):
        w.add_observation(synthetic.observation(rng, scene_id="x"))
    with pytest.raises(DatasetNotFoundError):
        DatasetReader(tmp_path / "missing")


def test_reader_sees_commits_of_a_live_writer_and_survives_pickling(tmp_path: Path, rng: np.random.Generator) -> None:
    w = DatasetWriter(tmp_path)
    oid = w.add_observation(synthetic.observation(rng, scene_id="s"))
    r = DatasetReader(tmp_path)
    assert len(r) == 0
    w.add_attempt(synthetic.attempt(rng, oid))
    assert len(r) == 1
    with w.transaction():
        w.add_attempt(synthetic.attempt(rng, oid))
        assert len(r) == 1  # uncommitted records are invisible
    assert len(r) == 2
    clone = pickle.loads(pickle.dumps(r))
    assert [a.uid for a in clone.attempts()] == [a.uid for a in r.attempts()]
    clone.close()
    r.close()
    w.close()


def test_one_record_by_id_raises_when_damaged(tmp_path: Path, rng: np.random.Generator) -> None:
    from .helpers import execute

    write_scenes(tmp_path, scenes=2, attempts=2)
    execute(tmp_path / "dataset.sqlite", "UPDATE observations SET seq = seq + 1 WHERE id = 2")
    execute(tmp_path / "dataset.sqlite", "UPDATE attempts SET planner_score = 0.123 WHERE id = 1")
    with DatasetReader(tmp_path) as r:
        with pytest.raises(CorruptRecordError, match="observations record 2: checksum"):
            r.observation(2)
        with pytest.raises(CorruptRecordError, match="attempts record 1"):
            r.attempt(1)
        assert r.observation(1).id == 1


def test_a_reader_inherited_through_fork_reopens_in_the_child(tmp_path: Path) -> None:
    import multiprocessing as mp

    write_scenes(tmp_path, scenes=2, attempts=2)
    r = DatasetReader(tmp_path)
    want = [a.uid for a in r.attempts()]  # the connection is open and used before the fork
    _FORKED.append(r)
    try:
        ctx = mp.get_context("fork")
        q = ctx.Queue()
        child = ctx.Process(target=_uids_in_child, args=(q,))  # the reader is inherited, not pickled
        child.start()
        got = q.get(timeout=30)
        child.join(timeout=30)
    finally:
        _FORKED.clear()
    assert child.exitcode == 0 and got == (want, True)
    assert [a.uid for a in r.attempts()] == want  # the parent's connection still works
    r.close()


_FORKED: list[DatasetReader] = []


def _uids_in_child(q: Any) -> None:
    import os

    r = _FORKED[0]
    inherited = r._conn  # noqa: SLF001 - the test checks the reader replaced it
    uids = [a.uid for a in r.attempts()]
    q.put((uids, r._conn is not inherited and r._pid == os.getpid()))  # noqa: SLF001


def test_two_writers_share_a_dataset_and_a_held_lock_times_out(tmp_path: Path, rng: np.random.Generator) -> None:
    import threading

    from policy.dataset import DatasetLockedError

    with DatasetWriter(tmp_path) as w:
        oid = w.add_observation(synthetic.observation(rng, scene_id="real-1", source="real"))
    attempts = [synthetic.attempt(np.random.default_rng(i), oid) for i in range(2)]

    def log(k: int) -> None:  # e.g. the daemon logging while a person relabels
        with DatasetWriter(tmp_path) as w:
            for _ in range(15):
                aid = w.add_attempt(attempts[k])
                w.relabel(aid, Labels(grasp_success=True, source=LabelSource.HUMAN))

    threads = [threading.Thread(target=log, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    with DatasetReader(tmp_path) as r:
        assert len(r) == 30 and r.info().relabelled == 30
        assert r.check().ok

    holder = DatasetWriter(tmp_path)
    waiter = DatasetWriter(tmp_path, WriterConfig(lock_timeout_s=0.2))
    with holder.transaction():
        holder.add_attempt(attempts[0])
        with pytest.raises(DatasetLockedError, match="locked"):
            waiter.add_attempt(attempts[1])
    waiter.add_attempt(attempts[1])  # free again once the holder commits
    holder.close()
    waiter.close()
    with DatasetReader(tmp_path) as r:
        assert len(r) == 32
