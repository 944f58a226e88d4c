"""``check``: verify a whole dataset and report every problem found, without stopping at the first one and without raising.

What it verifies: the file opens and is a vtgrasp dataset of a schema version this code reads; SQLite's own page-level
``integrity_check``; every row of every table against its checksum; every array blob and JSON field decodes to valid typed
records; every reference resolves (attempt -> observation, label -> attempt, attempt -> encoder config) and agrees with the
uid stored beside it; every attempt has labels; every complete scene holds the observations and attempts it was committed with.
"""

from __future__ import annotations

import sqlite3
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from policy.dataset import codec, rows, schema
from policy.dataset.errors import DatasetError, SchemaVersionError
from policy.dataset.migrate import open_current
from policy.dataset.records import Labels
from policy.dataset.store import iter_verified_rows


@dataclass(frozen=True)
class Problem:
    table: str  # table name, or "database" / "schema" for file-level problems
    record_id: int | str | None
    kind: str  # "open", "schema", "sqlite", "checksum", "unreadable", "decode", "reference", "incomplete"
    message: str

    def to_dict(self) -> dict[str, Any]:
        return {"table": self.table, "record_id": self.record_id, "kind": self.kind, "message": self.message}


@dataclass
class CheckReport:
    path: str
    schema_version: int | None = None
    rows_checked: dict[str, int] = field(default_factory=dict)
    problems: list[Problem] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def add(self, table: str, record_id: int | str | None, kind: str, message: str) -> None:
        self.problems.append(Problem(table, record_id, kind, message))

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "ok": self.ok,
            "schema_version": self.schema_version,
            "rows_checked": dict(self.rows_checked),
            "problems": [p.to_dict() for p in self.problems],
        }


def check_dataset(path: str | Path, *, quick: bool = False, lock_timeout_s: float = 30.0) -> CheckReport:
    """Check the dataset in directory ``path``. ``quick`` uses SQLite's quick_check (skips index/table cross-checks)."""
    report = CheckReport(path=str(path))
    try:
        conn, version = open_current(path, read_only=True, timeout_s=lock_timeout_s, migrate=False)
    except DatasetError as exc:
        report.add("database", None, "schema" if isinstance(exc, SchemaVersionError) else "open", str(exc))
        return report
    report.schema_version = version
    try:
        conn.execute("BEGIN")  # one read snapshot: a writer running beside the check cannot make it see half a scene
        _check(conn, report, quick=quick)
    except sqlite3.DatabaseError as exc:
        report.add("database", None, "unreadable", f"{type(exc).__name__}: {exc}")
    finally:
        try:
            if conn.in_transaction:
                conn.execute("COMMIT")
        except sqlite3.DatabaseError as exc:  # ending the read snapshot of a damaged file can fail too; say so
            report.add("database", None, "unreadable", f"closing the read snapshot: {exc}")
        conn.close()
    return report


def _ids(conn: sqlite3.Connection, table: str, report: CheckReport) -> list[int] | None:
    try:
        return [int(r[0]) for r in conn.execute(f"SELECT id FROM {table} ORDER BY id")]
    except sqlite3.DatabaseError as exc:
        report.add(table, None, "unreadable", f"cannot list the table's rows: {exc}")
        return None


def _check(conn: sqlite3.Connection, report: CheckReport, *, quick: bool) -> None:
    try:
        msgs = [str(r[0]) for r in conn.execute("PRAGMA quick_check" if quick else "PRAGMA integrity_check")]
    except sqlite3.DatabaseError as exc:
        msgs = [f"integrity check could not run: {exc}"]
    for m in msgs:
        if m != "ok":
            report.add("database", None, "sqlite", m)

    good: dict[str, dict[int, dict[str, Any]]] = {}
    for table in schema.TABLES:
        ids = _ids(conn, table.name, report)
        good[table.name] = {}
        if ids is None:
            continue
        report.rows_checked[table.name] = len(ids)
        chunk = 4 if table is schema.OBSERVATIONS else 512
        for rid, r in iter_verified_rows(conn, table, ids, chunk=chunk):
            if isinstance(r, str):
                report.add(table.name, rid, "unreadable" if r.startswith("unreadable") else "checksum", r)
                continue
            row = dict(zip(table.names, r, strict=True))
            try:
                _decode(table, int(rid), row)
            except (codec.BlobError, ValueError, KeyError, TypeError) as exc:
                report.add(table.name, rid, "decode", f"{type(exc).__name__}: {exc}")
                continue
            if table is schema.OBSERVATIONS:
                row = {k: row[k] for k in ("uid", "scene_id")}  # keep no image in memory
            good[table.name][int(rid)] = row
    _references(conn, good, report)


def _decode(table: schema.Table, rid: int, row: dict[str, Any]) -> None:
    if table is schema.OBSERVATIONS:
        rows.observation_from_row(rid, row)
    elif table is schema.ATTEMPTS:
        rows.attempt_from_row(rid, row, Labels.unlabelled(), None)
    elif table is schema.LABELS:
        rows.label_from_row(rid, row)
    elif table is schema.SCENES:
        rec = rows.scene_from_row(row)
        if rec.status not in ("complete", "failed"):
            raise ValueError(f"unknown scene status {rec.status!r}")
    elif table is schema.ENCODER_CONFIGS:
        if rows.config_hash(row["config"]) != row["config_hash"]:
            raise ValueError("config text does not hash to its id")


def _references(conn: sqlite3.Connection, good: dict[str, dict[int, dict[str, Any]]], report: CheckReport) -> None:
    obs = good["observations"]
    atts = good["attempts"]
    configs = {r["config_hash"] for r in good["encoder_configs"].values()}
    bad_ids = {(p.table, p.record_id) for p in report.problems}
    for aid, a in atts.items():
        o = obs.get(int(a["observation_id"]))
        if o is None:
            if ("observations", a["observation_id"]) not in bad_ids:
                report.add("attempts", aid, "reference", f"observation {a['observation_id']} does not exist")
        elif o["uid"] != a["observation_uid"] or o["scene_id"] != a["scene_id"]:
            report.add("attempts", aid, "reference", f"observation {a['observation_id']} is not {a['observation_uid']!r}")
        h = a["encoder_config_hash"]
        if h is not None and h not in configs:
            report.add("attempts", aid, "reference", f"encoder config {h} does not exist")
    labelled: Counter[int] = Counter()
    for lid, lab in good["labels"].items():
        owner = atts.get(int(lab["attempt_id"]))
        if owner is None:
            if ("attempts", lab["attempt_id"]) not in bad_ids:
                report.add("labels", lid, "reference", f"attempt {lab['attempt_id']} does not exist")
        elif owner["uid"] != lab["attempt_uid"]:
            report.add("labels", lid, "reference", f"attempt {lab['attempt_id']} is not {lab['attempt_uid']!r}")
        else:
            labelled[int(lab["attempt_id"])] += 1
    for aid in atts:
        if labelled[aid] == 0 and not any(p.table == "labels" for p in report.problems):
            report.add("attempts", aid, "reference", "has no label row")
    obs_per_scene = Counter(o["scene_id"] for o in obs.values())
    att_per_scene = Counter(a["scene_id"] for a in atts.values())
    try:  # count damaged rows too (as SQLite reads their scene id): they are reported already, not as missing
        obs_per_scene = Counter(dict(conn.execute("SELECT scene_id, COUNT(*) FROM observations GROUP BY scene_id").fetchall()))
        att_per_scene = Counter(dict(conn.execute("SELECT scene_id, COUNT(*) FROM attempts GROUP BY scene_id").fetchall()))
    except sqlite3.DatabaseError:
        pass  # unreadable pages are reported by integrity_check; the intact rows' counts stand
    for sid, s in good["scenes"].items():
        if s["status"] != "complete":
            continue
        n_o, n_a = obs_per_scene[s["scene_id"]], att_per_scene[s["scene_id"]]
        if (n_o, n_a) != (s["n_observations"], s["n_attempts"]):
            report.add(
                "scenes",
                sid,
                "incomplete",
                f"scene {s['scene_id']!r} was committed with {s['n_observations']} observations and {s['n_attempts']} attempts; "
                f"{n_o} and {n_a} are intact",
            )
