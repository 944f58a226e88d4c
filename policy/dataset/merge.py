"""Shards and merging: collection workers each write a dataset of their own, then the shards merge into one.

A shard is an ordinary dataset (``<root>/shards/<name>/``), written by one process, so workers never wait on each other's
locks and a crashed worker damages nothing but its own record in flight. :func:`merge_into` copies a shard's rows into the
destination in one transaction (atomic: a merge killed midway leaves the destination as it was), verifying every row's
checksum on the way (corrupt rows are counted and left behind) and without re-encoding any blob.

Merging is idempotent and never duplicates: observations and attempts are matched by uid, and a scene that is already
complete in the destination is skipped wholesale (a scene retried by a second worker after the first one hung is kept once).
"""

from __future__ import annotations

import logging
import sqlite3
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from policy.dataset import rows, schema
from policy.dataset.errors import DatasetError
from policy.dataset.migrate import open_current, translate
from policy.dataset.store import iter_verified_rows
from policy.dataset.writer import DatasetWriter, WriterConfig

log = logging.getLogger(__name__)

_OA = {n: i for i, n in enumerate(schema.OBSERVATIONS.names)}
_AA = {n: i for i, n in enumerate(schema.ATTEMPTS.names)}
_LA = {n: i for i, n in enumerate(schema.LABELS.names)}
_SA = {n: i for i, n in enumerate(schema.SCENES.names)}


@dataclass
class MergeReport:
    source: str
    observations: int = 0
    attempts: int = 0
    labels: int = 0
    scenes: int = 0
    duplicate_scenes: list[str] = field(default_factory=list)  # complete in the destination already: skipped
    duplicate_records: int = 0  # observations / attempts whose uid the destination already had
    corrupt: list[str] = field(default_factory=list)  # "table id: reason" of rows left behind

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def shard_path(root: str | Path, name: str) -> Path:
    """Where the shard called ``name`` (e.g. ``worker-03``) of the dataset at ``root`` lives."""
    if not name or "/" in name or name.startswith("."):
        raise DatasetError(f"bad shard name {name!r}", path=str(root))
    return Path(root) / schema.SHARDS_DIR / name


def list_shards(root: str | Path) -> list[Path]:
    d = Path(root) / schema.SHARDS_DIR
    return sorted(p for p in d.iterdir() if schema.db_path(p).is_file()) if d.is_dir() else []


def completed_scene_ids(root: str | Path) -> set[str]:
    """Scene ids complete in the dataset at ``root`` or in any of its shards: what ``collect --resume`` must skip."""
    from policy.dataset.reader import DatasetReader

    done: set[str] = set()
    for p in [Path(root), *list_shards(root)]:
        if schema.db_path(p).is_file():
            with DatasetReader(p) as r:
                done |= r.scene_ids()
    return done


def merge_into(writer: DatasetWriter, source: str | Path) -> MergeReport:
    """Copy every intact record of the dataset at ``source`` into ``writer``'s dataset, in one transaction."""
    src_path = Path(source)
    if src_path.resolve() == writer.path.resolve():
        raise DatasetError("cannot merge a dataset into itself", path=str(src_path))
    src, _ = open_current(src_path, read_only=True, timeout_s=writer.config.lock_timeout_s)
    report = MergeReport(source=str(src_path))
    try:
        with writer.transaction():
            _merge(writer._db, src, report)  # noqa: SLF001 - merge is the writer's own package
    except sqlite3.Error as exc:
        raise translate(exc, src_path, "merging") from exc
    finally:
        src.close()
    log.info("merged %s into %s: %s", src_path, writer.path, report)
    return report


def merge_datasets(
    dest: str | Path, sources: Sequence[str | Path], *, config: WriterConfig | None = None
) -> list[MergeReport]:
    """Merge each source dataset into ``dest`` (created when missing); one transaction per source."""
    with DatasetWriter(dest, config) as w:
        return [merge_into(w, s) for s in sources]


def merge_shards(root: str | Path, *, config: WriterConfig | None = None) -> list[MergeReport]:
    """Merge every shard under ``<root>/shards/`` into the dataset at ``root`` (safe to repeat: nothing is duplicated)."""
    return merge_datasets(root, list_shards(root), config=config)


def _ids(conn: sqlite3.Connection, table: str) -> list[int]:
    return [int(r[0]) for r in conn.execute(f"SELECT id FROM {table} ORDER BY id")]


def _merge(dst: sqlite3.Connection, src: sqlite3.Connection, report: MergeReport) -> None:
    have_obs = dict(dst.execute("SELECT uid, id FROM observations").fetchall())
    have_att = {r[0] for r in dst.execute("SELECT uid FROM attempts")}
    complete = {r[0] for r in dst.execute("SELECT scene_id FROM scenes WHERE status = 'complete'")}

    def corrupt(table: str, rid: int | str, why: str) -> None:
        report.corrupt.append(f"{table} {rid}: {why}")

    scenes: dict[str, tuple[Any, ...]] = {}
    for rid, r in iter_verified_rows(src, schema.SCENES, _ids(src, "scenes")):
        if isinstance(r, str):
            corrupt("scenes", rid, r)
            continue
        sid = r[_SA["scene_id"]]
        if sid in complete:
            report.duplicate_scenes.append(sid)
        else:
            scenes[sid] = r
    skip_scenes = set(report.duplicate_scenes)

    obs_map: dict[int, int] = {}
    copied_per_scene: dict[str, list[int]] = {}
    for rid, r in iter_verified_rows(src, schema.OBSERVATIONS, _ids(src, "observations"), chunk=4):
        if isinstance(r, str):
            corrupt("observations", rid, r)
            continue
        if r[_OA["scene_id"]] in skip_scenes:
            continue
        uid = r[_OA["uid"]]
        if uid in have_obs:
            obs_map[int(rid)] = int(have_obs[uid])
            report.duplicate_records += 1
            continue
        cur = dst.execute(schema.OBSERVATIONS.insert_sql(), (*r, rows.row_checksum(schema.OBSERVATIONS, r)))
        assert cur.lastrowid is not None
        obs_map[int(rid)] = int(cur.lastrowid)
        have_obs[uid] = int(cur.lastrowid)
        copied_per_scene.setdefault(r[_OA["scene_id"]], [0, 0])[0] += 1
        report.observations += 1

    for rid, r in iter_verified_rows(src, schema.ENCODER_CONFIGS, _ids(src, "encoder_configs")):
        if isinstance(r, str):
            corrupt("encoder_configs", rid, r)
            continue
        sql = schema.ENCODER_CONFIGS.insert_sql().replace("INSERT", "INSERT OR IGNORE", 1)
        dst.execute(sql, (*r, rows.row_checksum(schema.ENCODER_CONFIGS, r)))

    att_map: dict[int, int] = {}
    for rid, r in iter_verified_rows(src, schema.ATTEMPTS, _ids(src, "attempts")):
        if isinstance(r, str):
            corrupt("attempts", rid, r)
            continue
        if r[_AA["scene_id"]] in skip_scenes:
            continue
        if r[_AA["uid"]] in have_att:
            report.duplicate_records += 1
            continue
        new_obs = obs_map.get(int(r[_AA["observation_id"]]))
        if new_obs is None:
            corrupt("attempts", rid, f"its observation {r[_AA['observation_id']]} was not copied")
            continue
        values = list(r)
        values[_AA["observation_id"]] = new_obs
        cur = dst.execute(schema.ATTEMPTS.insert_sql(), (*values, rows.row_checksum(schema.ATTEMPTS, values)))
        assert cur.lastrowid is not None
        att_map[int(rid)] = int(cur.lastrowid)
        have_att.add(r[_AA["uid"]])
        copied_per_scene.setdefault(r[_AA["scene_id"]], [0, 0])[1] += 1
        report.attempts += 1

    for rid, r in iter_verified_rows(src, schema.LABELS, _ids(src, "labels")):
        if isinstance(r, str):
            corrupt("labels", rid, r)
            continue
        new_att = att_map.get(int(r[_LA["attempt_id"]]))
        if new_att is None:
            continue
        values = list(r)
        values[_LA["attempt_id"]] = new_att
        dst.execute(schema.LABELS.insert_sql(), (*values, rows.row_checksum(schema.LABELS, values)))
        report.labels += 1

    for sid, r in scenes.items():
        status = r[_SA["status"]]
        n_obs, n_att = copied_per_scene.get(sid, [0, 0])
        detail = r[_SA["detail"]]
        if status == "complete":
            # the counts of what arrived here (equal to the shard's unless rows were corrupt or already present)
            prev_obs = dst.execute("SELECT COUNT(*) FROM observations WHERE scene_id = ?", (sid,)).fetchone()[0]
            prev_att = dst.execute("SELECT COUNT(*) FROM attempts WHERE scene_id = ?", (sid,)).fetchone()[0]
            if (prev_obs, prev_att) != (r[_SA["n_observations"]], r[_SA["n_attempts"]]):
                detail = f"merged from {report.source} with {prev_obs} of {r[_SA['n_observations']]} observations and " \
                         f"{prev_att} of {r[_SA['n_attempts']]} attempts intact"
            n_obs, n_att = prev_obs, prev_att
        elif dst.execute("SELECT 1 FROM scenes WHERE scene_id = ?", (sid,)).fetchone() is not None:
            continue  # failed here and failed there: keep the first record
        dst.execute("DELETE FROM scenes WHERE scene_id = ?", (sid,))
        dst.execute(
            schema.SCENES.insert_sql(),
            rows.scene_row(
                sid, status=status, seed=r[_SA["seed"]], n_observations=n_obs, n_attempts=n_att, detail=detail,
                wall_time_s=float(r[_SA["wall_time_s"]]) if status == "complete" else time.time(),
            ),
        )
        report.scenes += 1
