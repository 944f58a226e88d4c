"""The dataset writer: crash-safe appends of observations, attempts, labels and scenes.

Crash safety comes from SQLite in WAL mode: every record (or every scene, see :meth:`DatasetWriter.scene`) is one
transaction, committed before the call returns. A process killed at any instant (SIGKILL included) loses at most the
transaction in flight; the next open rolls the WAL forward to the last commit. With ``durable=True`` (the default) every
commit is also fsynced (``synchronous = FULL``), so a power cut loses nothing committed either; with ``durable=False``
(``synchronous = NORMAL``, for fast sim collection) a killed *process* still loses nothing committed, a power cut may lose
the last commits but never corrupts the file.

One writer per process and dataset. Several processes may write the same dataset (SQLite serialises them, waiting up to
``lock_timeout_s``), but collection workers should each write a shard of their own and merge (:mod:`policy.dataset.merge`):
that never waits on a lock and works on filesystems where SQLite locking does not (NFS).
"""

from __future__ import annotations

import logging
import math
import sqlite3
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from hal.config import check_int, check_positive, check_range
from hal.errors import ConfigError
from policy.dataset import rows, schema
from policy.dataset.errors import DatasetError, DatasetNotFoundError, DuplicateSceneError, InvalidRecordError
from policy.dataset.migrate import create, open_current, translate
from policy.dataset.records import Attempt, Labels, Observation, software_version

log = logging.getLogger(__name__)
T = TypeVar("T")


@dataclass(frozen=True, kw_only=True)
class WriterConfig:
    # fsync every commit (SQLite synchronous=FULL): survives a power cut, not only a killed process. The robot daemon keeps
    # it on (one attempt per few seconds, the fsync is free); sim collection may turn it off for speed.
    durable: bool = True
    # zlib level of the image blobs, 0 (store raw) .. 9; 1..3 decode at the same speed and 3 is ~10% smaller than 1.
    compression_level: int = 3
    # the longest wait for another process's write lock (SQLite busy timeout) before DatasetLockedError
    lock_timeout_s: float = 30.0
    # recorded in every record that does not carry its own; "" means vtgrasp's installed version
    software_version: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.durable, bool):
            raise ConfigError("durable", f"must be a bool, got {self.durable!r}")
        check_int("compression_level", self.compression_level)
        check_range("compression_level", self.compression_level, 0, 9)
        check_positive("lock_timeout_s", self.lock_timeout_s)
        if not math.isfinite(self.lock_timeout_s):
            raise ConfigError("lock_timeout_s", "must be finite")
        if not isinstance(self.software_version, str):
            raise ConfigError("software_version", f"must be a string, got {self.software_version!r}")


@dataclass
class _SceneTx:
    scene_id: str
    seed: int | None
    n_observations: int = 0
    n_attempts: int = 0


class DatasetWriter:
    """Append records to the dataset in directory ``path`` (created when missing and ``create`` is True).

    Every ``add_*`` call outside :meth:`scene` / :meth:`transaction` is its own committed transaction and returns the new
    row id; inside them, the records commit together when the block ends (and vanish together if it raises or the process
    dies). Not thread-safe: use one writer per thread.
    """

    def __init__(self, path: str | Path, config: WriterConfig | None = None, *, create_missing: bool = True) -> None:
        self.path = Path(path)
        self.config = config or WriterConfig()
        self._software_version = self.config.software_version or software_version()
        db = schema.db_path(self.path)
        if not db.is_file():
            if not create_missing:
                raise DatasetNotFoundError(f"no {schema.DB_NAME} here: not a dataset directory", path=str(self.path))
            create(self.path, timeout_s=self.config.lock_timeout_s)
        self._conn: sqlite3.Connection | None
        self._conn, _ = open_current(self.path, read_only=False, timeout_s=self.config.lock_timeout_s)
        try:
            self._conn.execute("PRAGMA journal_mode = WAL")
            self._conn.execute(f"PRAGMA synchronous = {'FULL' if self.config.durable else 'NORMAL'}")
            self._conn.execute("PRAGMA foreign_keys = ON")
            meta = dict(self._conn.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.Error as exc:
            self._conn.close()
            raise translate(exc, db, "configuring the writer") from exc
        self.dataset_uid: str = meta["dataset_uid"]
        self._scene: _SceneTx | None = None
        self._in_tx = False
        log.debug("%s: opened for writing (durable=%s)", self, self.config.durable)

    def __str__(self) -> str:
        return f"DatasetWriter({self.path})"

    # --- lifecycle ---------------------------------------------------------------------------------------------------------

    def close(self) -> None:
        """Close the database (idempotent). An open scene or transaction is rolled back."""
        if self._conn is None:
            return
        try:
            if self._conn.in_transaction:
                log.warning("%s: closing with an open transaction; rolling it back", self)
                self._conn.execute("ROLLBACK")
        finally:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def _db(self) -> sqlite3.Connection:
        if self._conn is None:
            raise DatasetError("the writer is closed", path=str(self.path))
        return self._conn

    # --- transactions ------------------------------------------------------------------------------------------------------

    def _begin(self) -> None:
        try:
            self._db.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise translate(exc, self.path, "starting a write") from exc

    def _commit(self) -> None:
        try:
            self._db.execute("COMMIT")
        except sqlite3.Error as exc:
            raise translate(exc, self.path, "committing") from exc

    def _rollback(self) -> None:
        if self._conn is not None and self._conn.in_transaction:
            self._conn.execute("ROLLBACK")

    def _write(self, fn: Callable[[], T], doing: str) -> T:
        if self._in_tx:
            # inside a scene / transaction: a savepoint per record, so a record that fails halfway leaves nothing behind
            # even when the caller catches the error and goes on with the block
            self._db.execute("SAVEPOINT record_")
            try:
                result = fn()
                self._db.execute("RELEASE record_")
                return result
            except BaseException as exc:
                self._db.execute("ROLLBACK TO record_")
                self._db.execute("RELEASE record_")
                if isinstance(exc, sqlite3.Error):
                    raise translate(exc, self.path, doing) from exc
                raise
        self._begin()
        try:
            result = fn()
            self._commit()
            return result
        except sqlite3.Error as exc:
            self._rollback()
            raise translate(exc, self.path, doing) from exc
        except BaseException:
            self._rollback()
            raise

    @contextmanager
    def transaction(self) -> Iterator[None]:
        """Group several ``add_*`` calls into one atomic commit (no nesting)."""
        if self._in_tx:
            raise DatasetError("transactions do not nest", path=str(self.path))
        self._begin()
        self._in_tx = True
        try:
            yield
            self._commit()
        except BaseException:
            self._rollback()
            raise
        finally:
            self._in_tx = False

    @contextmanager
    def scene(self, scene_id: str, *, seed: int | None = None) -> Iterator[None]:
        """Write one scene atomically: its observations and attempts commit together with a ``complete`` scene row.

        Inside, records get deterministic uids (``<scene_id>/o<k>``, ``<scene_id>/a<k>``), so the same seeds give the same
        uids on any worker. Raises :class:`DuplicateSceneError` if the scene is already complete (resume never duplicates).
        If the block raises, nothing of the scene is kept (record the failure with :meth:`mark_scene_failed`).
        """
        if not isinstance(scene_id, str) or not scene_id:
            raise InvalidRecordError("scene_id", "must be a non-empty string")
        with self.transaction():
            if self.scene_status(scene_id) == "complete":
                raise DuplicateSceneError(f"scene {scene_id!r} is already complete", path=str(self.path))
            self._scene = _SceneTx(scene_id, seed)
            try:
                yield
                sc = self._scene
                self._db.execute("DELETE FROM scenes WHERE scene_id = ?", (scene_id,))
                self._db.execute(
                    schema.SCENES.insert_sql(),
                    rows.scene_row(
                        scene_id,
                        status="complete",
                        seed=seed,
                        n_observations=sc.n_observations,
                        n_attempts=sc.n_attempts,
                        detail="",
                        wall_time_s=time.time(),
                    ),
                )
            finally:
                self._scene = None

    def mark_scene_failed(self, scene_id: str, detail: str, *, seed: int | None = None) -> None:
        """Record that a scene could not be collected (worker crash, timeout): ``info`` counts it, resume retries it."""

        def do() -> None:
            status = self.scene_status(scene_id)
            if status == "complete":
                raise DuplicateSceneError(f"scene {scene_id!r} is already complete; not marking it failed", path=str(self.path))
            self._db.execute("DELETE FROM scenes WHERE scene_id = ?", (scene_id,))
            self._db.execute(
                schema.SCENES.insert_sql(),
                rows.scene_row(
                    scene_id, status="failed", seed=seed, n_observations=0, n_attempts=0, detail=detail, wall_time_s=time.time()
                ),
            )

        self._write(do, "marking a scene failed")

    def scene_status(self, scene_id: str) -> str | None:
        """``"complete"``, ``"failed"`` or None (never recorded)."""
        try:
            row = self._db.execute("SELECT status FROM scenes WHERE scene_id = ?", (scene_id,)).fetchone()
        except sqlite3.Error as exc:
            raise translate(exc, self.path, "reading a scene status") from exc
        return None if row is None else str(row[0])

    def completed_scene_ids(self) -> set[str]:
        """Every scene id whose scene is complete (what ``collect --resume`` skips)."""
        try:
            return {r[0] for r in self._db.execute("SELECT scene_id FROM scenes WHERE status = 'complete'")}
        except sqlite3.Error as exc:
            raise translate(exc, self.path, "listing scenes") from exc

    # --- records -----------------------------------------------------------------------------------------------------------

    def _uid(self, kind: str, given: str | None) -> str:
        if given is not None:
            if not isinstance(given, str) or not given:
                raise InvalidRecordError(f"{kind}.uid", "must be a non-empty string")
            return given
        if self._scene is not None:
            n = self._scene.n_observations if kind == "observation" else self._scene.n_attempts
            return f"{self._scene.scene_id}/{kind[0]}{n}"
        return uuid.uuid4().hex

    def add_observation(self, observation: Observation, *, uid: str | None = None) -> int:
        """Store one observation; returns its id (use it as ``Attempt.observation_id``)."""
        if not isinstance(observation, Observation):
            raise InvalidRecordError("observation", f"must be an Observation, got {type(observation).__name__}")
        if self._scene is not None and observation.scene_id != self._scene.scene_id:
            raise InvalidRecordError(
                "observation.scene_id", f"{observation.scene_id!r} inside the transaction of scene {self._scene.scene_id!r}"
            )
        row = rows.observation_row(
            observation, uid=self._uid("observation", uid), software_version=self._software_version, level=self.config.compression_level
        )

        def do() -> int:
            cur = self._db.execute(schema.OBSERVATIONS.insert_sql(), row)
            assert cur.lastrowid is not None
            if self._scene is not None:
                self._scene.n_observations += 1
            return int(cur.lastrowid)

        return self._write(do, "adding an observation")

    def add_attempt(self, attempt: Attempt, *, uid: str | None = None) -> int:
        """Store one attempt with its initial labels; returns its id."""
        if not isinstance(attempt, Attempt):
            raise InvalidRecordError("attempt", f"must be an Attempt, got {type(attempt).__name__}")
        config = None if attempt.encoder_config is None else rows.encoder_config_row(attempt.encoder_config)
        attempt_uid = self._uid("attempt", uid)

        def do() -> int:
            found = self._db.execute(
                "SELECT uid, scene_id FROM observations WHERE id = ?", (int(attempt.observation_id),)
            ).fetchone()
            if found is None:
                raise InvalidRecordError("attempt.observation_id", f"no observation {attempt.observation_id} in {self.path}")
            obs_uid, scene_id = found
            if self._scene is not None and scene_id != self._scene.scene_id:
                raise InvalidRecordError(
                    "attempt.observation_id", f"observation of scene {scene_id!r} inside scene {self._scene.scene_id!r}"
                )
            if config is not None:
                self._db.execute(schema.ENCODER_CONFIGS.insert_sql().replace("INSERT", "INSERT OR IGNORE", 1), config[1])
            row = rows.attempt_row(
                attempt,
                uid=attempt_uid,
                observation_uid=obs_uid,
                scene_id=scene_id,
                software_version=self._software_version,
                encoder_config_hash=None if config is None else config[0],
            )
            cur = self._db.execute(schema.ATTEMPTS.insert_sql(), row)
            assert cur.lastrowid is not None
            attempt_id = int(cur.lastrowid)
            self._db.execute(
                schema.LABELS.insert_sql(),
                rows.label_row(attempt.labels, attempt_id=attempt_id, attempt_uid=attempt_uid, wall_time_s=attempt.wall_time_s),
            )
            if self._scene is not None:
                self._scene.n_attempts += 1
            return attempt_id

        return self._write(do, "adding an attempt")

    def relabel(self, attempt_id: int, labels: Labels) -> int:
        """Give an attempt new labels (e.g. a person's); the old ones stay in its history. Returns the label row id."""
        if not isinstance(labels, Labels):
            raise InvalidRecordError("labels", f"must be a Labels, got {type(labels).__name__}")

        def do() -> int:
            found = self._db.execute("SELECT uid FROM attempts WHERE id = ?", (int(attempt_id),)).fetchone()
            if found is None:
                raise InvalidRecordError("attempt_id", f"no attempt {attempt_id} in {self.path}")
            cur = self._db.execute(
                schema.LABELS.insert_sql(),
                rows.label_row(labels, attempt_id=int(attempt_id), attempt_uid=found[0], wall_time_s=time.time()),
            )
            assert cur.lastrowid is not None
            return int(cur.lastrowid)

        return self._write(do, "relabelling")
