from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from policy.dataset import SCHEMA_VERSION, DatasetReader, DatasetWriter, SchemaVersionError, check_dataset, upgrade

from .helpers import column, execute, write_scenes


@pytest.fixture
def ds(tmp_path: Path) -> Path:
    write_scenes(tmp_path / "ds", scenes=3, attempts=2)
    return tmp_path / "ds"


def _make_v0(ds: Path) -> None:
    """Turn the dataset into a plausible older version: version 0 lacked the attempts-by-scene index."""
    execute(ds / "dataset.sqlite", "DROP INDEX attempts_scene")
    execute(ds / "dataset.sqlite", "UPDATE meta SET value = '0' WHERE key = 'schema_version'")


def _add_index(conn: sqlite3.Connection) -> None:
    conn.execute("CREATE INDEX attempts_scene ON attempts(scene_id)")


def _index_exists(db: Path) -> bool:
    return column(db, "SELECT COUNT(*) FROM sqlite_master WHERE type = 'index' AND name = 'attempts_scene'") == 1


def test_newer_versions_are_refused_with_a_clear_message(ds: Path) -> None:
    execute(ds / "dataset.sqlite", "UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION + 1),))
    for opener in (DatasetReader, DatasetWriter):
        with pytest.raises(SchemaVersionError, match=f"version {SCHEMA_VERSION + 1} is newer") as exc:
            opener(ds)
        assert exc.value.found == SCHEMA_VERSION + 1 and exc.value.supported == SCHEMA_VERSION
        assert "upgrade vtgrasp" in str(exc.value)
    report = check_dataset(ds)
    assert [p.kind for p in report.problems] == ["schema"]
    assert column(ds / "dataset.sqlite", "SELECT value FROM meta WHERE key = 'schema_version'") == str(SCHEMA_VERSION + 1)


def test_older_versions_are_migrated_in_place_with_a_backup(ds: Path) -> None:
    before = [a.uid for a in DatasetReader(ds).attempts()]
    _make_v0(ds)
    db = ds / "dataset.sqlite"
    assert not _index_exists(db)
    with DatasetReader(ds, migrations={0: _add_index}) as r:
        assert r.schema_version == SCHEMA_VERSION
        assert [a.uid for a in r.attempts()] == before
    assert _index_exists(db)
    assert column(db, "SELECT note FROM schema_history WHERE version = ?", (SCHEMA_VERSION,)) == "migrated from 0"
    backup = ds / "dataset.v0.bak.sqlite"
    assert column(backup, "SELECT value FROM meta WHERE key = 'schema_version'") == "0"
    assert check_dataset(ds).ok
    assert upgrade(ds, steps={0: _add_index}) == []  # already current


def test_no_migration_path_or_migration_refused(ds: Path) -> None:
    _make_v0(ds)
    with pytest.raises(SchemaVersionError, match="no migration from version 0"):
        DatasetReader(ds)  # the real table has no step from 0
    with pytest.raises(SchemaVersionError, match="no migration from version 0"):
        DatasetWriter(ds)
    with pytest.raises(SchemaVersionError, match="not allowed"):
        DatasetReader(ds, migrate=False, migrations={0: _add_index})
    assert not _index_exists(ds / "dataset.sqlite")


def test_a_failing_step_leaves_the_dataset_as_it_was(ds: Path) -> None:
    _make_v0(ds)

    def half_done(conn: sqlite3.Connection) -> None:
        _add_index(conn)
        raise RuntimeError("step failed midway")

    with pytest.raises(RuntimeError, match="midway"):
        upgrade(ds, steps={0: half_done})
    db = ds / "dataset.sqlite"
    assert not _index_exists(db)
    assert column(db, "SELECT value FROM meta WHERE key = 'schema_version'") == "0"
    assert upgrade(ds, steps={0: _add_index}, backup=False) == [1]
    assert check_dataset(ds).ok
