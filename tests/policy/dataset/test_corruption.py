"""Damaged records are reported and skipped by readers, and make ``check`` fail, without failing the whole load."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

from policy.dataset import CorruptRecordError, DatasetError, DatasetReader, check_dataset

from .helpers import column, execute, flip_byte_of, write_scenes


@pytest.fixture
def ds(tmp_path: Path) -> Path:
    write_scenes(tmp_path / "ds", scenes=5, attempts=3)
    return tmp_path / "ds"


def test_bit_rot_in_an_attempt_skips_that_attempt_only(ds: Path, caplog: pytest.LogCaptureFixture) -> None:
    db = ds / "dataset.sqlite"
    victim = 7
    flip_byte_of(db, column(db, "SELECT joint_positions_rad FROM attempts WHERE id = ?", (victim,)))
    with caplog.at_level(logging.WARNING), DatasetReader(ds) as r:
        ids = [a.id for a in r.attempts()]
        assert ids == [i for i in range(1, 16) if i != victim]
        assert [(s.table, s.record_id, s.reason) for s in r.skipped] == [("attempts", victim, "checksum mismatch")]
        assert "skipping corrupt attempts record 7" in caplog.text
        assert r.arrays().ids.tolist() == ids
        assert sum(len(b.attempts) for b in r.iter_batches(4)) == 14
        assert len(r.skipped) == 1  # reported once, not once per load
    report = check_dataset(ds)
    assert not report.ok
    assert [(p.table, p.record_id, p.kind) for p in report.problems] == [("attempts", victim, "checksum")]


def test_bit_rot_in_a_depth_image_skips_the_observation_and_its_attempts_in_batches(ds: Path) -> None:
    db = ds / "dataset.sqlite"
    flip_byte_of(db, column(db, "SELECT depth_m FROM observations WHERE id = 2"))
    with DatasetReader(ds) as r:
        assert [o.id for o in r.observations()] == [1, 3, 4, 5]
        assert len(list(r.attempts())) == 15  # the attempts themselves are intact
        seen = [i for b in r.iter_batches(4, seed=0) for i in b.attempts.ids.tolist()]
        lost = set(r.attempt_ids(observation_id=2))
        assert sorted(seen) == sorted(set(range(1, 16)) - lost)
        assert {s.record_id for s in r.skipped if s.table == "attempts"} == lost
        assert ("observations", 2) in {(s.table, s.record_id) for s in r.skipped}
    report = check_dataset(ds)
    assert [(p.table, p.record_id) for p in report.problems] == [("observations", 2)]


def test_bit_rot_in_a_heat_map_spares_depth_only_loads(ds: Path) -> None:
    db = ds / "dataset.sqlite"
    flip_byte_of(db, column(db, "SELECT heatmaps FROM observations WHERE id = 3"))
    with DatasetReader(ds) as r:
        assert sum(len(b.attempts) for b in r.iter_batches(4)) == 15  # batches read depth only: each blob has its own CRC
        assert r.skipped == []
        with pytest.raises(CorruptRecordError, match="heatmaps blob fails its CRC"):
            r.observation(3)
    assert [(p.table, p.record_id, p.message) for p in check_dataset(ds).problems] == [
        ("observations", 3, "heatmaps blob fails its CRC")
    ]


def test_damaged_labels_and_broken_references_are_found(ds: Path) -> None:
    db = ds / "dataset.sqlite"
    execute(db, "UPDATE labels SET grasp_success = 1 - grasp_success WHERE attempt_id = 4")  # a tool that bypassed the writer
    execute(db, "PRAGMA foreign_keys = OFF")
    execute(db, "UPDATE attempts SET observation_id = 99 WHERE id = 9")  # not covered by the checksum, caught as a reference
    with DatasetReader(ds) as r:
        ids = [a.id for a in r.attempts()]
        assert 4 not in ids and len(ids) == 14
        assert ("attempts", 4) in {(s.table, s.record_id) for s in r.skipped}
    kinds = {(p.table, p.record_id, p.kind) for p in check_dataset(ds).problems}
    assert ("labels", 4, "checksum") in kinds
    assert ("attempts", 9, "reference") in kinds


def test_a_lost_attempt_of_a_complete_scene_is_reported(ds: Path) -> None:
    execute(ds / "dataset.sqlite", "DELETE FROM labels WHERE attempt_id = 2")
    execute(ds / "dataset.sqlite", "DELETE FROM attempts WHERE id = 2")
    problems = check_dataset(ds).problems
    assert [(p.table, p.kind) for p in problems] == [("scenes", "incomplete")]
    assert "s0000" in problems[0].message


def test_page_level_damage_fails_check_and_reads_fail_cleanly(ds: Path, tmp_path: Path) -> None:
    db = ds / "dataset.sqlite"
    page = column(db, "PRAGMA page_size")
    data = bytearray(db.read_bytes())
    n_pages = len(data) // page
    rng = np.random.default_rng(0)
    for p in range(n_pages // 2, n_pages):  # scribble over the second half of the file, page headers included
        data[p * page : p * page + 64] = rng.integers(0, 256, 64, dtype=np.uint8).tobytes()
    db.write_bytes(bytes(data))
    report = check_dataset(ds)
    assert not report.ok
    assert any(p.kind == "sqlite" for p in report.problems)
    try:
        with DatasetReader(ds) as r:
            got = list(r.attempts())
            assert len(got) < 15 and r.skipped  # whatever survived, reported
    except DatasetError as exc:
        assert "damaged" in str(exc) or "malformed" in str(exc)  # a dataset error, never a raw sqlite3 one

    trunc = tmp_path / "trunc"
    shutil.copytree(tmp_path / "ds", trunc)
    (trunc / "dataset.sqlite").write_bytes((ds / "dataset.sqlite").read_bytes()[: 3 * page])
    assert not check_dataset(trunc).ok


def test_files_that_are_not_datasets(tmp_path: Path) -> None:
    (tmp_path / "dataset.sqlite").write_bytes(b"this is not sqlite" * 100)
    report = check_dataset(tmp_path)
    assert [p.kind for p in report.problems] == ["open"]
    with pytest.raises(DatasetError, match="damaged|not a"):
        DatasetReader(tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert [p.kind for p in check_dataset(empty).problems] == ["open"]
