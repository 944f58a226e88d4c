"""Helpers of the dataset tests: write small datasets of synthetic records, compare records, damage files on purpose."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import numpy as np

from policy.dataset import DatasetWriter, WriterConfig, synthetic
from policy.dataset.records import Attempt, Observation


def write_scenes(
    path: Path, *, scenes: int, attempts: int = 3, seed: int = 0, prefix: str = "s", durable: bool = False, **obs_kw: Any
) -> dict[str, list[int]]:
    """Write ``scenes`` complete scenes of one observation and ``attempts`` attempts; returns scene id -> attempt ids."""
    rng = np.random.default_rng(seed)
    out: dict[str, list[int]] = {}
    with DatasetWriter(path, WriterConfig(durable=durable)) as w:
        for s in range(scenes):
            sid = f"{prefix}{s:04d}"
            with w.scene(sid, seed=seed * 1000 + s):
                oid = w.add_observation(synthetic.observation(rng, scene_id=sid, seed=seed * 1000 + s, **obs_kw))
                out[sid] = [w.add_attempt(synthetic.attempt(rng, oid)) for _ in range(attempts)]
    return out


def assert_arrays_equal(a: np.ndarray, b: np.ndarray) -> None:
    assert a.dtype == b.dtype and a.shape == b.shape, (a.dtype, b.dtype, a.shape, b.shape)
    np.testing.assert_array_equal(a, b)  # NaN == NaN here


def assert_observation_equal(got: Observation, want: Observation) -> None:
    f, g = got.frame, want.frame
    for name in ("depth_m", "valid"):
        assert_arrays_equal(getattr(f, name), getattr(g, name))
    assert (f.rgb is None) == (g.rgb is None)
    if g.rgb is not None:
        assert f.rgb is not None
        assert_arrays_equal(f.rgb, g.rgb)
    assert_arrays_equal(f.intrinsics.K, g.intrinsics.K)
    assert_arrays_equal(f.intrinsics.dist, g.intrinsics.dist)
    assert (f.intrinsics.width, f.intrinsics.height, f.seq, f.timestamp_s) == (
        g.intrinsics.width, g.intrinsics.height, g.seq, g.timestamp_s
    )
    assert_arrays_equal(f.T_world_camera, g.T_world_camera)
    assert got.scene_id == want.scene_id and got.source == want.source and got.seed == want.seed
    assert got.meta == want.meta and got.wall_time_s == want.wall_time_s
    assert sorted(got.heatmaps) == sorted(want.heatmaps)
    for t in want.heatmaps:
        assert_arrays_equal(got.heatmaps[t], want.heatmaps[t])
    assert len(got.objects) == len(want.objects)
    for a, b in zip(got.objects, want.objects, strict=True):
        assert (a.object_id, a.family, a.meta) == (b.object_id, b.family, b.meta)
        assert_arrays_equal(a.T_world_object, b.T_world_object)


def assert_attempt_equal(got: Attempt, want: Attempt) -> None:
    assert_arrays_equal(got.T_world_wrist, want.T_world_wrist)
    assert (got.T_world_wrist_actual is None) == (want.T_world_wrist_actual is None)
    if want.T_world_wrist_actual is not None:
        assert got.T_world_wrist_actual is not None
        assert_arrays_equal(got.T_world_wrist_actual, want.T_world_wrist_actual)
    assert got.command == want.command
    assert got.status_before == want.status_before
    assert got.status_after == want.status_after
    assert got.counts == want.counts
    t, u = got.tactile, want.tactile
    for name in ("padc", "tadc", "pressure_kpa", "delta_kpa", "temperature_c", "contact", "valid"):
        assert_arrays_equal(getattr(t, name), getattr(u, name))
    assert (t.seq, t.timestamp_s, t.layout_id, t.dropped_before) == (u.seq, u.timestamp_s, u.layout_id, u.dropped_before)
    assert_arrays_equal(got.joint_positions_rad, want.joint_positions_rad)
    assert got.joint_names == want.joint_names
    for name in ("grasp_success", "source", "task", "task_success", "task_success_all", "note"):
        assert getattr(got.labels, name) == getattr(want.labels, name), name
    assert got.planner_score == want.planner_score
    assert got.prediction == want.prediction
    assert got.encoder_config == want.encoder_config
    assert got.meta == want.meta and got.wall_time_s == want.wall_time_s


def flip_byte_of(db_file: Path, blob: bytes) -> int:
    """Flip one byte of ``blob`` where it is stored in the file (bit rot); returns the file offset.

    A row larger than a page spills onto overflow pages, so the blob may be split; a unique 16-byte window of it is searched.
    """
    data = bytearray(db_file.read_bytes())
    for start in range(len(blob) // 2, len(blob) - 16):
        needle = blob[start : start + 16]
        off = data.find(needle)
        if off >= 0 and data.find(needle, off + 1) < 0:
            data[off + 8] ^= 0x5A
            db_file.write_bytes(bytes(data))
            return off + 8
    raise AssertionError("no unique window of the blob in the file (checkpoint the WAL first)")


def column(db_file: Path, sql: str, args: tuple[Any, ...] = ()) -> Any:
    conn = sqlite3.connect(str(db_file))
    try:
        return conn.execute(sql, args).fetchone()[0]
    finally:
        conn.close()


def execute(db_file: Path, sql: str, args: tuple[Any, ...] = ()) -> None:
    conn = sqlite3.connect(str(db_file))
    try:
        conn.execute(sql, args)
        conn.commit()
    finally:
        conn.close()
