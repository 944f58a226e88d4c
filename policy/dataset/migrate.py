"""Schema versions: creating a dataset, reading its version, refusing newer ones and migrating older ones in place.

A migration step upgrades a database from version ``v`` to ``v + 1`` inside the caller's exclusive transaction (SQLite DDL is
transactional, so a failing step leaves the dataset as it was). Before the first step runs, the database is copied to
``dataset.v<old>.bak.sqlite`` beside it with SQLite's online backup, so a migration can always be undone by hand.

Version history:
    1  first version (this file's SCHEMA_VERSION): scenes, observations, encoder_configs, attempts, labels, meta, schema_history.
"""

from __future__ import annotations

import logging
import sqlite3
import time
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path

from policy.dataset import schema
from policy.dataset.errors import DatasetError, DatasetLockedError, DatasetNotFoundError, SchemaVersionError
from policy.dataset.records import software_version

log = logging.getLogger(__name__)

Migration = Callable[[sqlite3.Connection], None]

# from_version -> the step that upgrades a database at from_version to from_version + 1
MIGRATIONS: Mapping[int, Migration] = {}


def translate(exc: sqlite3.Error, path: Path, doing: str) -> DatasetError:
    """One place where SQLite errors become dataset errors."""
    text = str(exc)
    if isinstance(exc, sqlite3.OperationalError) and ("locked" in text or "busy" in text):
        return DatasetLockedError(
            f"{doing}: the dataset stayed locked by another process ({text})",
            path=str(path),
            hint="another writer holds it; raise lock_timeout_s or write to a shard of your own",
        )
    if isinstance(exc, sqlite3.DatabaseError) and ("malformed" in text or "not a database" in text):
        return DatasetError(f"{doing}: the database file is damaged ({text})", path=str(path), hint="run `vtgrasp dataset check`")
    return DatasetError(f"{doing}: {type(exc).__name__}: {text}", path=str(path))


def read_meta(conn: sqlite3.Connection, path: Path) -> dict[str, str]:
    try:
        rows = conn.execute("SELECT key, value FROM meta").fetchall()
    except sqlite3.Error as exc:
        if "no such table" in str(exc):
            raise DatasetError("is not a vtgrasp grasp dataset (no meta table)", path=str(path)) from exc
        raise translate(exc, path, "reading the schema version") from exc
    meta = {str(k): str(v) for k, v in rows}
    if meta.get("format") != schema.FORMAT_NAME:
        raise DatasetError(f"is not a vtgrasp grasp dataset (format {meta.get('format')!r})", path=str(path))
    return meta


def read_schema_version(conn: sqlite3.Connection, path: Path) -> int:
    meta = read_meta(conn, path)
    try:
        return int(meta["schema_version"])
    except (KeyError, ValueError) as exc:
        raise DatasetError(f"has no valid schema_version in its meta table ({meta.get('schema_version')!r})", path=str(path)) from exc


def _too_new(found: int, path: Path) -> SchemaVersionError:
    return SchemaVersionError(
        f"dataset schema version {found} is newer than this vtgrasp understands (it reads versions up to "
        f"{schema.SCHEMA_VERSION}); refusing to read it rather than misread it",
        found=found,
        supported=schema.SCHEMA_VERSION,
        path=str(path),
        hint="upgrade vtgrasp to the version that wrote this dataset",
    )


def check_version(found: int, path: Path, *, steps: Mapping[int, Migration], target: int) -> None:
    """Raise SchemaVersionError unless ``found`` is ``target`` or can be migrated to it with ``steps``."""
    if found > target:
        raise _too_new(found, path)
    missing = [v for v in range(found, target) if v not in steps]
    if missing:
        raise SchemaVersionError(
            f"dataset schema version {found} is older than {target} and no migration from version {missing[0]} exists",
            found=found,
            supported=target,
            path=str(path),
            hint="open it with the vtgrasp release that wrote it and export the records",
        )


def create(directory: Path, *, timeout_s: float) -> None:
    """Create an empty dataset in ``directory`` (made if missing). Safe when several processes race to create the same one."""
    directory.mkdir(parents=True, exist_ok=True)
    path = schema.db_path(directory)
    try:
        conn = schema.connect(path, read_only=False, timeout_s=timeout_s)
    except sqlite3.Error as exc:
        raise translate(exc, path, "creating the dataset") from exc
    try:
        # 16 KiB pages: image blobs of ~1 MB span 4x fewer overflow pages than with the 4 KiB default (reads ~2x faster);
        # only takes effect on a new, empty file, which is the only case that creates tables below
        conn.execute(f"PRAGMA page_size = {schema.PAGE_SIZE}")
        conn.execute("PRAGMA journal_mode = WAL")
        conn.execute("BEGIN EXCLUSIVE")
        exists = conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'meta'").fetchone()
        if exists is None:
            for stmt in schema.create_statements():
                conn.execute(stmt)
            now = time.time()
            meta = {
                "format": schema.FORMAT_NAME,
                "schema_version": str(schema.SCHEMA_VERSION),
                "dataset_uid": uuid.uuid4().hex,
                "created_wall_s": repr(now),
                "created_by": software_version(),
            }
            conn.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", list(meta.items()))
            conn.execute(
                "INSERT INTO schema_history (version, applied_wall_s, software_version, note) VALUES (?, ?, ?, ?)",
                (schema.SCHEMA_VERSION, now, software_version(), "created"),
            )
        conn.execute("COMMIT")
    except sqlite3.Error as exc:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise translate(exc, path, "creating the dataset") from exc
    finally:
        conn.close()


def upgrade(
    directory: str | Path,
    *,
    steps: Mapping[int, Migration] | None = None,
    target: int = schema.SCHEMA_VERSION,
    timeout_s: float = 30.0,
    backup: bool = True,
) -> list[int]:
    """Migrate the dataset in ``directory`` to ``target`` in place; returns the versions it passed through (empty if current).

    Refuses newer versions and versions with a missing step (:class:`SchemaVersionError`), before touching anything.
    """
    steps = MIGRATIONS if steps is None else steps
    directory = Path(directory)
    path = schema.db_path(directory)
    if not path.is_file():
        raise DatasetNotFoundError(f"no {schema.DB_NAME} in this directory", path=str(directory))
    try:
        conn = schema.connect(path, read_only=False, timeout_s=timeout_s)
    except sqlite3.Error as exc:
        raise translate(exc, path, "opening for migration") from exc
    try:
        found = read_schema_version(conn, path)
        check_version(found, path, steps=steps, target=target)
        if found == target:
            return []
        if backup:
            bak = directory / f"dataset.v{found}.bak.sqlite"
            dst = sqlite3.connect(str(bak))
            try:
                conn.backup(dst)
            finally:
                dst.close()
            log.warning("%s: migrating dataset schema %d -> %d (backup in %s)", directory, found, target, bak)
        conn.execute("BEGIN EXCLUSIVE")
        found = read_schema_version(conn, path)  # another process may have migrated it meanwhile
        done: list[int] = []
        for v in range(found, target):
            steps[v](conn)
            conn.execute(
                "INSERT OR REPLACE INTO schema_history (version, applied_wall_s, software_version, note) VALUES (?, ?, ?, ?)",
                (v + 1, time.time(), software_version(), f"migrated from {v}"),
            )
            done.append(v + 1)
        conn.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(target),))
        conn.execute("COMMIT")
        return done
    except sqlite3.Error as exc:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise translate(exc, path, "migrating the schema") from exc
    except BaseException:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise
    finally:
        conn.close()


def open_current(
    directory: str | Path,
    *,
    read_only: bool,
    timeout_s: float,
    migrate: bool = True,
    steps: Mapping[int, Migration] | None = None,
) -> tuple[sqlite3.Connection, int]:
    """Open an existing dataset at the current schema version, migrating an older one first when ``migrate`` is True."""
    steps = MIGRATIONS if steps is None else steps
    directory = Path(directory)
    path = schema.db_path(directory)
    if not path.is_file():
        raise DatasetNotFoundError(
            f"no {schema.DB_NAME} here: not a dataset directory", path=str(directory), hint="check the path, or write one first"
        )
    try:
        conn = schema.connect(path, read_only=read_only, timeout_s=timeout_s)
    except sqlite3.Error as exc:
        raise translate(exc, path, "opening the dataset") from exc
    try:
        version = read_schema_version(conn, path)
    except BaseException:
        conn.close()
        raise
    if version == schema.SCHEMA_VERSION:
        return conn, version
    conn.close()
    check_version(version, path, steps=steps, target=schema.SCHEMA_VERSION)
    if not migrate:
        raise SchemaVersionError(
            f"dataset schema version {version} is older than {schema.SCHEMA_VERSION} and migration was not allowed",
            found=version,
            supported=schema.SCHEMA_VERSION,
            path=str(path),
            hint="open it with migrate=True (the default) to upgrade it in place",
        )
    upgrade(directory, steps=steps, timeout_s=timeout_s)
    return open_current(directory, read_only=read_only, timeout_s=timeout_s, migrate=False, steps=steps)
