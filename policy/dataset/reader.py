"""The dataset reader: typed records, fast columnar loads and training batches, with corrupt records reported and skipped.

Every row carries a checksum; a row that fails it (or fails to decode, or points at a record that does not exist) is logged
once at WARNING, added to :attr:`DatasetReader.skipped`, and left out: one damaged record never fails a whole load.
:meth:`DatasetReader.observation` and :meth:`DatasetReader.attempt`, which ask for one record by id, raise
:class:`CorruptRecordError` instead.

Readers open the database read-only and may run beside a writer (WAL mode: readers never block the writer, and see every
record committed before their query began). A reader is picklable: it reopens its connection in the process that uses it,
so it can be handed to ``torch.utils.data.DataLoader`` workers.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import sqlite3
from collections import OrderedDict
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np
from numpy.typing import NDArray

from hal.types import DepthFrame
from policy.dataset import codec, rows, schema
from policy.dataset.check import CheckReport, check_dataset
from policy.dataset.errors import CorruptRecordError, DatasetError
from policy.dataset.migrate import Migration, open_current, read_meta, translate
from policy.dataset.records import AttemptRecord, LabelRecord, ObservationRecord, SceneRecord
from policy.dataset.store import iter_verified_rows

if TYPE_CHECKING:  # annotations only (Python 3.10 has no typing.Unpack)
    from typing_extensions import Unpack

log = logging.getLogger(__name__)

_CHUNK = 512  # rows fetched per query while iterating
# connections inherited through fork(): never used and never closed in the child (closing one there could disturb the
# parent's file locks), so they are kept referenced here for the life of the process
_INHERITED: list[sqlite3.Connection] = []
_A = {name: i for i, name in enumerate(schema.ATTEMPTS.names)}  # column -> position in an attempts row (without id)
_L = {name: i for i, name in enumerate(schema.LABELS.names)}


@dataclass(frozen=True)
class SkippedRecord:
    """A record the reader left out, and why."""

    table: str
    record_id: int | str | None
    reason: str


@dataclass(frozen=True, kw_only=True, eq=False)
class AttemptArrays:
    """Columnar arrays of N attempts for training (row i of every array is the same attempt). No images: see
    :meth:`DatasetReader.depth_batch` and :meth:`DatasetReader.iter_batches`.

    Tri-state labels are int8: 1 true, 0 false, -1 unknown. Missing floats are NaN. ``task_index`` indexes ``tasks``
    (-1 = no task); ``label_source`` holds the LabelSource values as strings.
    """

    ids: NDArray[np.int64]  # (N,) attempt ids
    observation_ids: NDArray[np.int64]  # (N,)
    layout_id: str  # the one taxel layout of these attempts
    T_world_wrist: NDArray[np.float64]  # (N, 4, 4) goal wrist poses
    joint_positions_rad: NDArray[np.float64]  # (N, J)
    counts: NDArray[np.int16]  # (N, 4) gripper counts A, B, C, S when closed
    padc: NDArray[np.uint16]  # (N, T) raw pressure ADC counts
    tadc: NDArray[np.uint16]  # (N, T) raw temperature ADC counts
    pressure_kpa: NDArray[np.float32]  # (N, T), NaN where invalid
    delta_kpa: NDArray[np.float32]  # (N, T), NaN where invalid
    temperature_c: NDArray[np.float32]  # (N, T)
    contact: NDArray[np.bool_]  # (N, T)
    tactile_valid: NDArray[np.bool_]  # (N, T)
    planner_score: NDArray[np.float64]  # (N,), NaN = none
    pred_grasp_success_prob: NDArray[np.float64]  # (N,), NaN = no prediction
    grasp_success: NDArray[np.int8]  # (N,) 1 / 0 / -1 unknown
    task_index: NDArray[np.int16]  # (N,) index into tasks, -1 = none
    task_success: NDArray[np.int8]  # (N,) 1 / 0 / -1 unknown
    label_source: NDArray[np.object_]  # (N,) str
    tasks: tuple[str, ...]  # task vocabulary, sorted

    def __len__(self) -> int:
        return len(self.ids)

    def take(self, index: NDArray[Any] | Sequence[int] | slice) -> AttemptArrays:
        """The attempts at ``index`` (any numpy index), as a new AttemptArrays."""
        kw: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            kw[name] = v[index] if isinstance(v, np.ndarray) else v
        return AttemptArrays(**kw)


@dataclass(frozen=True, kw_only=True, eq=False)
class TrainingBatch:
    """One training batch: B attempts and the U distinct observations they were planned on, as the HAL's DepthFrames
    (depth, mask, intrinsics, camera pose; no RGB), each decoded once and shared, not copied.

    ``frame(i)`` is attempt i's frame: what :meth:`perception.encoder.Encoder.encode_batch` takes, one per attempt.
    """

    attempts: AttemptArrays  # B attempts
    observation_index: NDArray[np.int64]  # (B,) index of each attempt's observation in ``frames``
    observation_ids: NDArray[np.int64]  # (U,)
    frames: tuple[DepthFrame, ...]  # (U,)

    def __len__(self) -> int:
        return len(self.attempts)

    def frame(self, i: int) -> DepthFrame:
        return self.frames[int(self.observation_index[i])]

    def attempt_frames(self) -> list[DepthFrame]:
        """The B frames in attempt order (references, no copies)."""
        return [self.frames[int(k)] for k in self.observation_index]

    def depth_stack(self) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
        """(depth_m, valid) of the U observations stacked as (U, H, W) (a copy); they must share one size."""
        _same_size(self.frames, None)
        if not self.frames:
            return np.zeros((0, 0, 0), np.float32), np.zeros((0, 0, 0), np.bool_)
        return np.stack([f.depth_m for f in self.frames]), np.stack([f.valid for f in self.frames])


@dataclass(frozen=True, kw_only=True)
class DatasetInfo:
    """Counts, balance, tasks, objects and versions of a dataset (what ``vtgrasp dataset info`` prints)."""

    path: str
    schema_version: int
    dataset_uid: str
    created_by: str
    attempts: int
    observations: int
    scenes: int  # distinct scene ids among the observations
    scenes_complete: int
    scenes_failed: int
    positives: int  # current label grasp_success == True
    negatives: int
    unlabelled: int  # grasp_success unknown
    tasks: dict[str, dict[str, int]]  # task -> {attempts, task_success, task_failure, task_unknown}
    label_sources: dict[str, int]
    sources: dict[str, int]  # observation source (sim / real) -> observations
    object_families: dict[str, int]  # family -> object instances over all observations
    objects: int  # distinct object ids
    layouts: dict[str, int]  # taxel layout id -> attempts
    software_versions: dict[str, int]  # -> attempts
    model_versions: dict[str, int]  # -> attempts with a prediction
    encoder_configs: int
    relabelled: int  # attempts with more than one label row
    first_wall_time_s: float | None
    last_wall_time_s: float | None
    size_bytes: int

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class AttemptFilters(TypedDict, total=False):
    """The attempt filters every query of :class:`DatasetReader` takes (keyword arguments; see ``attempt_ids``)."""

    ids: Iterable[int] | None
    scene_id: str | None
    observation_id: int | None
    task: str | None
    label_source: str | None
    layout_id: str | None
    labelled_only: bool


@dataclass(frozen=True)
class _Filter:
    ids: tuple[int, ...] | None = None
    scene_id: str | None = None
    observation_id: int | None = None
    task: str | None = None
    label_source: str | None = None
    layout_id: str | None = None
    labelled_only: bool = False

    def sql(self) -> tuple[str, list[object]]:
        where: list[str] = []
        args: list[object] = []
        if self.ids is not None:
            where.append(f"a.id IN ({','.join('?' * len(self.ids))})")
            args.extend(self.ids)
        for col, v in (("a.scene_id", self.scene_id), ("a.observation_id", self.observation_id), ("a.layout_id", self.layout_id)):
            if v is not None:
                where.append(f"{col} = ?")
                args.append(v)
        if self.task is not None:
            where.append("l.task = ?")
            args.append(self.task)
        if self.label_source is not None:
            where.append("l.source = ?")
            args.append(str(getattr(self.label_source, "value", self.label_source)))
        if self.labelled_only:
            where.append("l.grasp_success IS NOT NULL")
        join = " LEFT JOIN current_labels l ON l.attempt_id = a.id" if (self.task or self.label_source or self.labelled_only) else ""
        clause = f" WHERE {' AND '.join(where)}" if where else ""
        return f"SELECT a.id FROM attempts a{join}{clause} ORDER BY a.id", args


class DatasetReader:
    """Read the dataset in directory ``path``.

    Decoded records are kept because many attempts share one observation: ``cache_observations`` full observations (with
    RGB and heat maps; LRU by count) and depth-only images (what training batches use; LRU by size) up to
    ``depth_cache_mb``. The default 1024 MB holds ~650 640x480 depth images, so after the first epoch a dataset of that many
    scenes trains from memory; 0 turns a cache off. An older schema is migrated
    in place on open (``migrate=True``, a backup is kept); a newer one is refused with :class:`SchemaVersionError`.
    ``migrations`` overrides the migration steps (for tools and tests).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        cache_observations: int = 16,
        depth_cache_mb: float = 1024.0,
        migrate: bool = True,
        migrations: Mapping[int, Migration] | None = None,
        lock_timeout_s: float = 30.0,
    ) -> None:
        if isinstance(cache_observations, bool) or not isinstance(cache_observations, int) or cache_observations < 0:
            raise ValueError(f"cache_observations must be an integer >= 0, got {cache_observations!r}")
        if isinstance(depth_cache_mb, bool) or not isinstance(depth_cache_mb, (int, float)) or not depth_cache_mb >= 0:
            raise ValueError(f"depth_cache_mb must be a number >= 0, got {depth_cache_mb!r}")
        self.depth_cache_bytes = int(depth_cache_mb * 1e6)
        self._depth_cached_bytes = 0
        self.path = Path(path)
        self.lock_timeout_s = lock_timeout_s
        self.cache_observations = cache_observations
        self.skipped: list[SkippedRecord] = []
        self._skipped_keys: set[tuple[str, int | str | None]] = set()
        conn, self.schema_version = open_current(
            self.path, read_only=True, timeout_s=lock_timeout_s, migrate=migrate, steps=migrations
        )
        self._conn: sqlite3.Connection | None = conn
        self._pid = os.getpid()
        self._cache: OrderedDict[int, ObservationRecord] = OrderedDict()
        self._depth_cache: OrderedDict[int, DepthFrame] = OrderedDict()
        self._configs: dict[str, dict[str, Any] | None] = {}

    def __str__(self) -> str:
        return f"DatasetReader({self.path})"

    # --- lifecycle ---------------------------------------------------------------------------------------------------------

    @property
    def _db(self) -> sqlite3.Connection:
        if self._conn is None or self._pid != os.getpid():
            # closed, or inherited through fork: an SQLite connection must not cross processes
            if self._conn is not None:
                _INHERITED.append(self._conn)
            self._conn, _ = open_current(self.path, read_only=True, timeout_s=self.lock_timeout_s, migrate=False)
            self._pid = os.getpid()
        return self._conn

    def close(self) -> None:
        """Close the connection (idempotent); a later call on the reader opens a new one."""
        if self._conn is not None:
            if self._pid == os.getpid():
                self._conn.close()
            else:
                _INHERITED.append(self._conn)  # the parent's, through fork: leave it alone
        self._conn = None

    def __enter__(self) -> DatasetReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_conn"] = None
        state["_cache"] = OrderedDict()
        state["_depth_cache"] = OrderedDict()
        state["_depth_cached_bytes"] = 0
        return state

    def __len__(self) -> int:
        return int(self._query("SELECT COUNT(*) FROM attempts")[0][0])

    def _query(self, sql: str, args: Sequence[object] = ()) -> list[tuple[Any, ...]]:
        try:
            return self._db.execute(sql, args).fetchall()
        except sqlite3.Error as exc:
            raise translate(exc, self.path, "reading") from exc

    def _skip(self, table: str, record_id: int | str | None, reason: str) -> None:
        key = (table, record_id)
        if key not in self._skipped_keys:
            self._skipped_keys.add(key)
            self.skipped.append(SkippedRecord(table, record_id, reason))
            log.warning("%s: skipping corrupt %s record %s: %s", self.path, table, record_id, reason)

    # --- raw rows with their checks ------------------------------------------------------------------------------------------

    def _rows(
        self, table: schema.Table, ids: Sequence[int], *, key: str = "id", chunk: int = _CHUNK, skip: frozenset[str] = frozenset()
    ) -> Iterator[tuple[int, tuple[Any, ...] | str]]:
        for rid, r in iter_verified_rows(self._db, table, ids, key=key, chunk=chunk, skip=skip):
            yield int(rid), r

    def _labels_for(self, attempt_ids: Sequence[int]) -> dict[int, tuple[int, tuple[Any, ...]] | str]:
        """attempt id -> (label row id, newest label row) or a reason it is unusable."""
        out: dict[int, tuple[int, tuple[Any, ...]] | str] = {}
        for lid, r in self._rows(schema.LABELS, attempt_ids, key="attempt_id"):
            if isinstance(r, str):
                # which attempt a damaged label belongs to is unknowable from the row; find it if SQLite can
                try:
                    owner = self._db.execute("SELECT attempt_id FROM labels WHERE id = ?", (lid,)).fetchone()
                except sqlite3.DatabaseError:
                    owner = None
                self._skip("labels", lid, r)
                if owner is not None:
                    out[int(owner[0])] = f"label row {lid}: {r}"
                continue
            # rows of one attempt arrive in id order, so the last one assigned is the newest (damaged or not)
            out[int(r[_L["attempt_id"]])] = (lid, r)
        return out

    def _encoder_config(self, h: str | None) -> dict[str, Any] | None:
        if h is None:
            return None
        if h not in self._configs:
            found = self._query(f"{schema.ENCODER_CONFIGS.select_sql()} WHERE config_hash = ?", (h,))
            if not found:
                raise ValueError(f"encoder config {h} is missing")
            r = found[0]
            if rows.row_checksum(schema.ENCODER_CONFIGS, r[1:3]) != r[3] or rows.config_hash(r[2]) != h:
                raise ValueError(f"encoder config {h} fails its checksum")
            self._configs[h] = json.loads(r[2])
        return self._configs[h]

    # --- typed records -----------------------------------------------------------------------------------------------------

    def attempt_ids(
        self,
        *,
        ids: Iterable[int] | None = None,
        scene_id: str | None = None,
        observation_id: int | None = None,
        task: str | None = None,
        label_source: str | None = None,
        layout_id: str | None = None,
        labelled_only: bool = False,
    ) -> list[int]:
        """Ids of the attempts that match every given filter (on the current labels for task / source / labelled_only)."""
        wanted = None if ids is None else {int(i) for i in ids}
        small = wanted is not None and len(wanted) <= 500  # larger id sets are intersected here, not bound as SQL variables
        f = _Filter(tuple(sorted(wanted)) if small and wanted is not None else None, scene_id, observation_id, task, label_source,
                    layout_id, labelled_only)
        sql, args = f.sql()
        found = [int(r[0]) for r in self._query(sql, args)]
        return found if wanted is None or small else [i for i in found if i in wanted]

    def attempts(self, **filters: Unpack[AttemptFilters]) -> Iterator[AttemptRecord]:
        """Iterate the matching attempts as typed records, in id order; corrupt ones are skipped. Filters: see attempt_ids."""
        found = self.attempt_ids(**filters)
        for start in range(0, len(found), _CHUNK):
            chunk = found[start : start + _CHUNK]
            labels = self._labels_for(chunk)
            for aid, r in self._rows(schema.ATTEMPTS, chunk):
                rec = self._decode_attempt(aid, r, labels)
                if rec is not None:
                    yield rec

    def _decode_attempt(self, aid: int, r: tuple[Any, ...] | str, labels: Mapping[int, Any]) -> AttemptRecord | None:
        if isinstance(r, str):
            self._skip("attempts", aid, r)
            return None
        lab = labels.get(aid)
        if lab is None or isinstance(lab, str):
            self._skip("attempts", aid, lab or "has no label row")
            return None
        try:
            label = rows.label_from_row(lab[0], dict(zip(schema.LABELS.names, lab[1], strict=True)))
            row = dict(zip(schema.ATTEMPTS.names, r, strict=True))
            if label.attempt_id != aid:
                raise ValueError("label row points at another attempt")
            return rows.attempt_from_row(aid, row, label, self._encoder_config(row["encoder_config_hash"]))
        except (codec.BlobError, ValueError, KeyError, TypeError) as exc:
            self._skip("attempts", aid, f"cannot decode: {exc}")
            return None

    def attempt(self, attempt_id: int) -> AttemptRecord:
        """One attempt by id. Raises KeyError if absent, CorruptRecordError if damaged."""
        before = len(self.skipped)
        got = list(self.attempts(ids=[int(attempt_id)]))
        if got:
            return got[0]
        if len(self.skipped) > before or self._skipped_keys & {("attempts", attempt_id)}:
            reason = next((s.reason for s in self.skipped if s.table == "attempts" and s.record_id == attempt_id), "damaged")
            raise CorruptRecordError("attempts", attempt_id, reason, path=str(self.path))
        raise KeyError(f"no attempt {attempt_id} in {self.path}")

    def label_history(self, attempt_id: int) -> list[LabelRecord]:
        """Every label row of an attempt, oldest first (the last one is its current labels); damaged rows skipped."""
        out = []
        for lid, r in self._rows(schema.LABELS, [attempt_id], key="attempt_id"):
            if isinstance(r, str):
                self._skip("labels", lid, r)
            else:
                out.append(rows.label_from_row(lid, dict(zip(schema.LABELS.names, r, strict=True))))
        return out

    def observation_ids(self, *, scene_id: str | None = None) -> list[int]:
        if scene_id is None:
            return [int(r[0]) for r in self._query("SELECT id FROM observations ORDER BY id")]
        return [int(r[0]) for r in self._query("SELECT id FROM observations WHERE scene_id = ? ORDER BY id", (scene_id,))]

    def observations(self, *, scene_id: str | None = None) -> Iterator[ObservationRecord]:
        """Iterate observations as typed records (corrupt ones skipped). Not cached: use observation() for random access."""
        ids = self.observation_ids(scene_id=scene_id)
        for oid in ids:
            rec = self._load_observation(oid)
            if rec is not None:
                yield rec

    def _load_observation(self, oid: int) -> ObservationRecord | None:
        for rid, r in self._rows(schema.OBSERVATIONS, [oid], chunk=1):
            if isinstance(r, str):
                self._skip("observations", rid, r)
                return None
            try:
                return rows.observation_from_row(rid, dict(zip(schema.OBSERVATIONS.names, r, strict=True)))
            except (codec.BlobError, ValueError, KeyError, TypeError) as exc:
                self._skip("observations", rid, f"cannot decode: {exc}")
                return None
        return None

    def depth(self, observation_id: int) -> DepthFrame:
        """The DepthFrame of one observation without its RGB, decoding neither RGB nor heat maps (cached, by size).

        Only the blobs it reads are verified (each large blob has its own CRC). Raises KeyError / CorruptRecordError.
        """
        oid = int(observation_id)
        hit = self._depth_cache.get(oid)
        if hit is not None:
            self._depth_cache.move_to_end(oid)
            return hit
        full = self._cache.get(oid)
        frame = dataclasses.replace(full.frame, rgb=None) if full is not None else self._load_depth(oid)
        size = _frame_bytes(frame)
        if size <= self.depth_cache_bytes:
            self._depth_cache[oid] = frame
            self._depth_cached_bytes += size
            while self._depth_cached_bytes > self.depth_cache_bytes:
                _, old = self._depth_cache.popitem(last=False)
                self._depth_cached_bytes -= _frame_bytes(old)
        return frame

    def _load_depth(self, oid: int) -> DepthFrame:
        for rid, r in self._rows(schema.OBSERVATIONS, [oid], chunk=1, skip=schema.NOT_FOR_DEPTH):
            if isinstance(r, str):
                self._skip("observations", rid, r)
                raise CorruptRecordError("observations", oid, r, path=str(self.path))
            try:
                return rows.depth_from_row(dict(zip(schema.OBSERVATIONS.names, r, strict=True)))
            except (codec.BlobError, ValueError, KeyError, TypeError) as exc:
                self._skip("observations", rid, f"cannot decode: {exc}")
                raise CorruptRecordError("observations", oid, f"cannot decode: {exc}", path=str(self.path)) from exc
        raise KeyError(f"no observation {oid} in {self.path}")

    def observation(self, observation_id: int) -> ObservationRecord:
        """One observation by id (LRU-cached). Raises KeyError if absent, CorruptRecordError if damaged."""
        oid = int(observation_id)
        hit = self._cache.get(oid)
        if hit is not None:
            self._cache.move_to_end(oid)
            return hit
        rec = self._load_observation(oid)
        if rec is None:
            bad = next((s.reason for s in self.skipped if s.table == "observations" and s.record_id == oid), None)
            if bad is not None:
                raise CorruptRecordError("observations", oid, bad, path=str(self.path))
            raise KeyError(f"no observation {oid} in {self.path}")
        if self.cache_observations > 0:
            self._cache[oid] = rec
            while len(self._cache) > self.cache_observations:
                self._cache.popitem(last=False)
        return rec

    def scenes(self, *, status: str | None = None) -> list[SceneRecord]:
        """Scene rows (collection status), in insertion order; damaged rows skipped."""
        ids = [int(r[0]) for r in self._query("SELECT id FROM scenes ORDER BY id")]
        out = []
        for sid, r in self._rows(schema.SCENES, ids):
            if isinstance(r, str):
                self._skip("scenes", sid, r)
                continue
            rec = rows.scene_from_row(dict(zip(schema.SCENES.names, r, strict=True)))
            if status is None or rec.status == status:
                out.append(rec)
        return out

    def scene_ids(self, *, status: str = "complete") -> set[str]:
        return {s.scene_id for s in self.scenes(status=status)}

    # --- fast columnar loading -----------------------------------------------------------------------------------------------

    def arrays(self, **filters: Unpack[AttemptFilters]) -> AttemptArrays:
        """All matching attempts as columnar arrays, checksums verified, corrupt rows skipped. Filters: see attempt_ids.

        Needs one taxel layout and one joint count among the matches (filter by ``layout_id`` otherwise).
        """
        found = self.attempt_ids(**filters)
        good: list[tuple[int, tuple[Any, ...], tuple[Any, ...]]] = []
        for start in range(0, len(found), _CHUNK):
            chunk = found[start : start + _CHUNK]
            labels = self._labels_for(chunk)
            for aid, r in self._rows(schema.ATTEMPTS, chunk):
                if isinstance(r, str):
                    self._skip("attempts", aid, r)
                    continue
                lab = labels.get(aid)
                if lab is None or isinstance(lab, str):
                    self._skip("attempts", aid, lab or "has no label row")
                    continue
                good.append((aid, r, lab[1]))
        return _columns(good, self)

    def depth_batch(self, observation_ids: Sequence[int]) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
        """(depth_m, valid) stacked as (B, H, W) for the given observation ids (cached decode). All must share one size."""
        frames = [self.depth(i) for i in observation_ids]
        _same_size(frames, self.path)
        if not frames:
            return np.zeros((0, 0, 0), np.float32), np.zeros((0, 0, 0), np.bool_)
        return np.stack([f.depth_m for f in frames]), np.stack([f.valid for f in frames])

    def iter_batches(
        self,
        batch_size: int,
        *,
        shuffle: bool = True,
        seed: int = 0,
        drop_last: bool = False,
        with_depth: bool = True,
        group_by_observation: bool = True,
        **filters: Unpack[AttemptFilters],
    ) -> Iterator[TrainingBatch]:
        """Training batches over the matching attempts (one epoch).

        ``group_by_observation`` (with ``shuffle``) shuffles the order of the observations, then shuffles attempts inside
        windows of as many observations as half the depth cache holds, so each depth image is decoded about once per epoch
        instead of once per batch (and not at all in later epochs when the cache holds them all); with it off, attempts are
        shuffled globally. Corrupt attempts and attempts whose observation is
        corrupt are skipped (and reported in :attr:`skipped`). Filters: see attempt_ids.
        """
        if batch_size <= 0:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        arr = self.arrays(**filters)
        order = _batch_order(arr.observation_ids, shuffle=shuffle, seed=seed, window=self._window(arr.observation_ids),
                             grouped=group_by_observation)
        for start in range(0, len(order), batch_size):
            idx = order[start : start + batch_size]
            if drop_last and len(idx) < batch_size:
                return
            sub = arr.take(idx)
            if not with_depth:
                yield TrainingBatch(
                    attempts=sub, observation_index=np.zeros(len(sub), np.int64), observation_ids=np.zeros(0, np.int64), frames=()
                )
                continue
            uniq, inverse = np.unique(sub.observation_ids, return_inverse=True)
            frames: list[DepthFrame] = []
            bad: set[int] = set()
            for oid in uniq:
                try:
                    frames.append(self.depth(int(oid)))
                except (CorruptRecordError, KeyError) as exc:
                    bad.add(int(oid))
                    log.debug("%s: observation %s unusable: %s", self.path, oid, exc)
            if bad:
                keep = ~np.isin(sub.observation_ids, list(bad))
                for aid in sub.ids[~keep]:
                    self._skip("attempts", int(aid), "its observation is corrupt or missing")
                sub = sub.take(keep)
                uniq, inverse = np.unique(sub.observation_ids, return_inverse=True)
                if len(sub) == 0:
                    continue
            yield TrainingBatch(
                attempts=sub,
                observation_index=inverse.astype(np.int64).reshape(-1),
                observation_ids=uniq.astype(np.int64),
                frames=tuple(frames),
            )

    def _window(self, observation_ids: NDArray[np.int64]) -> int:
        """How many observations' depth images fit in half the depth cache (sized from one image)."""
        if len(observation_ids) == 0 or self.depth_cache_bytes == 0:
            return 1
        try:
            per = _frame_bytes(self.depth(int(observation_ids[0])))
        except (CorruptRecordError, KeyError):
            return 1
        return max(1, self.depth_cache_bytes // (2 * max(per, 1)))

    # --- summary and integrity -----------------------------------------------------------------------------------------------

    def info(self) -> DatasetInfo:
        """Counts, balance, tasks, objects and versions, from the index alone (no image is decoded).

        Counts what the tables hold, damaged records included: run :meth:`check` for integrity.
        """
        db = self._db
        try:
            db.execute("BEGIN")  # one read snapshot for all the counts
            try:
                return self._info()
            finally:
                if db.in_transaction:
                    db.execute("COMMIT")
        except sqlite3.Error as exc:
            raise translate(exc, self.path, "summarising") from exc

    def _info(self) -> DatasetInfo:
        q = self._query
        meta = read_meta(self._db, schema.db_path(self.path))
        lab = dict(
            q("SELECT COALESCE(grasp_success, -1), COUNT(*) FROM current_labels GROUP BY COALESCE(grasp_success, -1)")
        )
        tasks: dict[str, dict[str, int]] = {}
        for task, ts, n in q("SELECT task, task_success, COUNT(*) FROM current_labels WHERE task IS NOT NULL GROUP BY task, task_success"):
            t = tasks.setdefault(task, {"attempts": 0, "task_success": 0, "task_failure": 0, "task_unknown": 0})
            t["attempts"] += n
            t["task_success" if ts == 1 else "task_failure" if ts == 0 else "task_unknown"] += n
        families: dict[str, int] = {}
        object_ids: set[str] = set()
        for (objs,) in q("SELECT objects FROM observations"):
            try:
                for o in json.loads(objs):
                    families[o["family"]] = families.get(o["family"], 0) + 1
                    object_ids.add(o["object_id"])
            except (ValueError, KeyError, TypeError):
                continue  # a damaged row; check() reports it
        span = q("SELECT MIN(wall_time_s), MAX(wall_time_s) FROM attempts")[0]
        scenes = dict(q("SELECT status, COUNT(*) FROM scenes GROUP BY status"))
        db = schema.db_path(self.path)
        size = sum(p.stat().st_size for p in (db, db.with_name(db.name + "-wal")) if p.exists())
        return DatasetInfo(
            path=str(self.path),
            schema_version=self.schema_version,
            dataset_uid=meta.get("dataset_uid", ""),
            created_by=meta.get("created_by", ""),
            attempts=int(q("SELECT COUNT(*) FROM attempts")[0][0]),
            observations=int(q("SELECT COUNT(*) FROM observations")[0][0]),
            scenes=int(q("SELECT COUNT(DISTINCT scene_id) FROM observations")[0][0]),
            scenes_complete=int(scenes.get("complete", 0)),
            scenes_failed=int(scenes.get("failed", 0)),
            positives=int(lab.get(1, 0)),
            negatives=int(lab.get(0, 0)),
            unlabelled=int(lab.get(-1, 0)),
            tasks=dict(sorted(tasks.items())),
            label_sources=dict(q("SELECT source, COUNT(*) FROM current_labels GROUP BY source ORDER BY source")),
            sources=dict(q("SELECT source, COUNT(*) FROM observations GROUP BY source ORDER BY source")),
            object_families=dict(sorted(families.items())),
            objects=len(object_ids),
            layouts=dict(q("SELECT layout_id, COUNT(*) FROM attempts GROUP BY layout_id ORDER BY layout_id")),
            software_versions=dict(q("SELECT software_version, COUNT(*) FROM attempts GROUP BY 1 ORDER BY 1")),
            model_versions=dict(q("SELECT model_version, COUNT(*) FROM attempts WHERE model_version IS NOT NULL GROUP BY 1 ORDER BY 1")),
            encoder_configs=int(q("SELECT COUNT(*) FROM encoder_configs")[0][0]),
            relabelled=int(q("SELECT COUNT(*) FROM (SELECT attempt_id FROM labels GROUP BY attempt_id HAVING COUNT(*) > 1)")[0][0]),
            first_wall_time_s=span[0],
            last_wall_time_s=span[1],
            size_bytes=size,
        )

    def check(self, *, quick: bool = False) -> CheckReport:
        """Verify the whole dataset (see :func:`policy.dataset.check.check_dataset`)."""
        return check_dataset(self.path, quick=quick, lock_timeout_s=self.lock_timeout_s)


def _frame_bytes(f: DepthFrame) -> int:
    return int(f.depth_m.nbytes + f.valid.nbytes + (0 if f.rgb is None else f.rgb.nbytes))


def _same_size(frames: Sequence[DepthFrame], path: Path | None) -> None:
    sizes = {f.depth_m.shape for f in frames}
    if len(sizes) > 1:
        raise DatasetError(
            f"observations of different image sizes {sorted(sizes)} cannot be stacked in one batch",
            path=None if path is None else str(path),
            hint="filter the attempts by scene or source, or resize in the encoder",
        )


def _batch_order(
    observation_ids: NDArray[np.int64], *, shuffle: bool, seed: int, window: int, grouped: bool
) -> NDArray[np.int64]:
    n = len(observation_ids)
    if not shuffle:
        return np.arange(n, dtype=np.int64)
    rng = np.random.default_rng(seed)
    if not grouped:
        return rng.permutation(n).astype(np.int64)
    uniq, inverse = np.unique(observation_ids, return_inverse=True)
    obs_order = rng.permutation(len(uniq))
    rank = np.empty(len(uniq), np.int64)
    rank[obs_order] = np.arange(len(uniq))
    group = rank[inverse] // window  # attempts of the same window of observations share a group
    jitter = rng.random(n)
    return np.lexsort((jitter, group)).astype(np.int64)


def _columns(good: list[tuple[int, tuple[Any, ...], tuple[Any, ...]]], reader: DatasetReader) -> AttemptArrays:
    n = len(good)
    layouts = {r[_A["layout_id"]] for _, r, _ in good}
    taxels = {r[_A["n_taxels"]] for _, r, _ in good}
    joints = {r[_A["n_joints"]] for _, r, _ in good}
    if len(layouts) > 1 or len(taxels) > 1 or len(joints) > 1:
        raise DatasetError(
            f"attempts mix taxel layouts {sorted(layouts)} / joint counts {sorted(joints)}; columnar arrays need one",
            path=str(reader.path),
            hint="pass layout_id=... to select one layout",
        )
    t = taxels.pop() if taxels else 0
    j = joints.pop() if joints else 0

    def fixed(col: str, dtype: str, shape: tuple[int, ...]) -> NDArray[Any]:
        i = _A[col]
        buf = b"".join(r[i] for _, r, _ in good)
        return np.frombuffer(buf, np.dtype(dtype)).reshape((n, *shape)).copy()

    def real(values: Iterable[Any]) -> NDArray[np.float64]:
        return np.array([np.nan if v is None else v for v in values], dtype=np.float64)

    def tri(values: Iterable[Any]) -> NDArray[np.int8]:
        return np.array([-1 if v is None else v for v in values], dtype=np.int8)

    task_names = [lab[_L["task"]] for _, _, lab in good]
    tasks = tuple(sorted({x for x in task_names if x is not None}))
    tix = {x: k for k, x in enumerate(tasks)}
    return AttemptArrays(
        ids=np.array([aid for aid, _, _ in good], dtype=np.int64),
        observation_ids=np.array([r[_A["observation_id"]] for _, r, _ in good], dtype=np.int64),
        layout_id=layouts.pop() if layouts else "",
        T_world_wrist=fixed("T_world_wrist", schema.POSE_DTYPE, (4, 4)),
        joint_positions_rad=fixed("joint_positions_rad", schema.JOINTS_DTYPE, (j,)),
        counts=np.array([[r[_A[c]] for c in ("count_a", "count_b", "count_c", "count_s")] for _, r, _ in good], np.int16).reshape(n, 4),
        padc=fixed("padc", schema.TACTILE_DTYPES["padc"], (t,)),
        tadc=fixed("tadc", schema.TACTILE_DTYPES["tadc"], (t,)),
        pressure_kpa=fixed("pressure_kpa", schema.TACTILE_DTYPES["pressure_kpa"], (t,)),
        delta_kpa=fixed("delta_kpa", schema.TACTILE_DTYPES["delta_kpa"], (t,)),
        temperature_c=fixed("temperature_c", schema.TACTILE_DTYPES["temperature_c"], (t,)),
        contact=fixed("contact", schema.TACTILE_DTYPES["contact"], (t,)),
        tactile_valid=fixed("tactile_valid", schema.TACTILE_DTYPES["tactile_valid"], (t,)),
        planner_score=real(r[_A["planner_score"]] for _, r, _ in good),
        pred_grasp_success_prob=real(r[_A["pred_grasp_success_prob"]] for _, r, _ in good),
        grasp_success=tri(lab[_L["grasp_success"]] for _, _, lab in good),
        task_index=np.array([-1 if x is None else tix[x] for x in task_names], dtype=np.int16),
        task_success=tri(lab[_L["task_success"]] for _, _, lab in good),
        label_source=np.array([lab[_L["source"]] for _, _, lab in good], dtype=object),
        tasks=tasks,
    )

