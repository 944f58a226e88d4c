"""The dataset's on-disk schema: one SQLite database per dataset directory, in WAL mode.

Every table is declared once here as data (:data:`TABLES`); the writer's INSERTs, the reader's SELECTs, the checksums and the
DDL are all derived from these declarations, so they cannot drift apart. Bump :data:`SCHEMA_VERSION` and add a step to
:mod:`policy.dataset.migrate` for any change to them.

Row checksums cover every column except the local integer ids (``id`` and the ``*_id`` references), which change when
shards merge (references are also stored by ``uid``, checksummed, and ``check`` verifies that both agree), and except the
large image blobs: each of those has its own CRC-32 column (``<name>_crc``), which the row checksum covers. So a reader that
needs only the depth image reads and verifies the depth blob alone, never the heat maps or RGB beside it.
"""

from __future__ import annotations

import functools
import math
import sqlite3
from dataclasses import dataclass
from pathlib import Path

SCHEMA_VERSION = 1
FORMAT_NAME = "vtgrasp-grasp-dataset"
DB_NAME = "dataset.sqlite"
SHARDS_DIR = "shards"
PAGE_SIZE = 16384  # bytes per SQLite page, set when a dataset is created

# dtypes of the small per-attempt arrays, stored as raw little-endian bytes (the length follows from n_taxels / n_joints)
TACTILE_DTYPES: dict[str, str] = {
    "padc": "<u2",
    "tadc": "<u2",
    "pressure_kpa": "<f4",
    "delta_kpa": "<f4",
    "temperature_c": "<f4",
    "contact": "|b1",
    "tactile_valid": "|b1",
}
POSE_DTYPE = "<f8"
JOINTS_DTYPE = "<f8"


@dataclass(frozen=True)
class Column:
    name: str
    type: str  # INTEGER, REAL, TEXT or BLOB
    nullable: bool = False
    checksummed: bool = True  # False for local integer references (merging renumbers them) and large blobs (own CRC)
    references: str | None = None  # "table(id)" for a local reference
    crc_column: str | None = None  # for a large blob: the column holding its CRC-32 (None when the blob is NULL)


@dataclass(frozen=True)
class Table:
    name: str
    columns: tuple[Column, ...]  # without ``id`` and ``checksum``, which every table has
    unique: tuple[str, ...] = ()

    @functools.cached_property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.columns)

    def position(self, name: str) -> int:
        return self.names.index(name)

    @property
    def large(self) -> tuple[Column, ...]:
        """The large blob columns, each verified by its own CRC column."""
        return tuple(c for c in self.columns if c.crc_column)

    @functools.cached_property
    def checksummed(self) -> tuple[int, ...]:
        """Positions (in ``columns``) of the columns the checksum covers."""
        return tuple(i for i, c in enumerate(self.columns) if c.checksummed)

    def ddl(self) -> str:
        parts = ["id INTEGER PRIMARY KEY"]
        for c in self.columns:
            spec = f"{c.name} {c.type}" + ("" if c.nullable else " NOT NULL")
            if c.name in self.unique:
                spec += " UNIQUE"
            if c.references:
                spec += f" REFERENCES {c.references}"
            parts.append(spec)
        parts.append("checksum INTEGER NOT NULL")
        return f"CREATE TABLE {self.name} ({', '.join(parts)})"

    def insert_sql(self) -> str:
        cols = ", ".join(self.names)
        marks = ", ".join("?" for _ in range(len(self.columns) + 1))
        return f"INSERT INTO {self.name} ({cols}, checksum) VALUES ({marks})"

    def select_sql(self, *, skip: frozenset[str] = frozenset()) -> str:
        """SELECT id, <columns...>, checksum FROM table; the large blobs named in ``skip`` are selected as NULL (not read)."""
        cols = ", ".join(f"NULL AS {n}" if n in skip else n for n in self.names)
        return f"SELECT id, {cols}, checksum FROM {self.name}"


def _c(name: str, type_: str, *, null: bool = False, ref: str | None = None) -> Column:
    return Column(name, type_, nullable=null, checksummed=ref is None, references=ref)


def _large(name: str, *, null: bool = False) -> Column:
    """A large array blob, verified by its CRC-32 column ``<name>_crc`` (declare that with :func:`_crc`, before the blobs)."""
    return Column(name, "BLOB", nullable=null, checksummed=False, crc_column=f"{name}_crc")


def _crc(name: str, *, null: bool = False) -> Column:
    return Column(f"{name}_crc", "INTEGER", nullable=null)


SCENES = Table(
    "scenes",
    (
        _c("scene_id", "TEXT"),
        _c("status", "TEXT"),  # "complete" or "failed"
        _c("seed", "INTEGER", null=True),
        _c("n_observations", "INTEGER"),
        _c("n_attempts", "INTEGER"),
        _c("detail", "TEXT"),  # why a scene failed; free text
        _c("wall_time_s", "REAL"),
    ),
    unique=("scene_id",),
)

OBSERVATIONS = Table(
    "observations",
    (
        _c("uid", "TEXT"),
        _c("scene_id", "TEXT"),
        _c("source", "TEXT"),  # "sim" or "real"
        _c("seq", "INTEGER"),
        _c("timestamp_s", "REAL"),  # the DepthFrame's monotonic / simulated time
        _c("wall_time_s", "REAL"),  # Unix time when recorded
        _c("software_version", "TEXT"),
        _c("width", "INTEGER"),
        _c("height", "INTEGER"),
        _c("K", "BLOB"),  # 3x3 float64 raw
        _c("dist", "BLOB"),  # n float64 raw (OpenCV order)
        _c("T_world_camera", "BLOB"),  # 4x4 float64 raw
        _c("seed", "INTEGER", null=True),
        _c("objects", "TEXT"),  # JSON list of {object_id, family, T_world_object, meta}
        _c("meta", "TEXT"),  # JSON object
        _c("heatmap_tasks", "TEXT"),  # JSON list of task names, the order of the heatmaps stack
        _crc("depth_m"),
        _crc("depth_valid"),
        _crc("rgb", null=True),
        _crc("heatmaps", null=True),
        # The large blobs come last, in the order loads need them: SQLite stores a row as one payload spilling over a chain
        # of overflow pages, and reading a column means walking the chain up to it, so a depth-only load stops early.
        _large("depth_m"),  # array blob, float32 HxW metres
        _large("depth_valid"),  # array blob, bool HxW
        _large("rgb", null=True),  # array blob, uint8 HxWx3
        _large("heatmaps", null=True),  # array blob, float32 TxHxW
    ),
    unique=("uid",),
)

ENCODER_CONFIGS = Table(
    "encoder_configs",
    (
        _c("config_hash", "TEXT"),  # first 16 hex digits of sha256 of the canonical JSON
        _c("config", "TEXT"),  # canonical JSON (sorted keys)
    ),
    unique=("config_hash",),
)

ATTEMPTS = Table(
    "attempts",
    (
        _c("uid", "TEXT"),
        _c("observation_id", "INTEGER", ref="observations(id)"),
        _c("observation_uid", "TEXT"),
        _c("scene_id", "TEXT"),
        _c("wall_time_s", "REAL"),
        _c("software_version", "TEXT"),
        _c("T_world_wrist", "BLOB"),  # 4x4 float64 raw: the goal wrist pose
        _c("T_world_wrist_actual", "BLOB", null=True),  # 4x4 float64 raw: the wrist pose measured when closed
        _c("command", "TEXT"),  # JSON, GripperCommand.to_dict()
        _c("status_before", "TEXT"),  # JSON, GripperStatus.to_dict()
        _c("status_after", "TEXT"),  # JSON, GripperStatus.to_dict()
        _c("count_a", "INTEGER"),  # status_after.counts(), kept as columns for fast batch loads
        _c("count_b", "INTEGER"),
        _c("count_c", "INTEGER"),
        _c("count_s", "INTEGER"),
        _c("layout_id", "TEXT"),
        _c("n_taxels", "INTEGER"),
        _c("tactile_seq", "INTEGER"),
        _c("tactile_timestamp_s", "REAL"),
        _c("tactile_dropped_before", "INTEGER"),
        *(_c(name, "BLOB") for name in TACTILE_DTYPES),
        _c("n_joints", "INTEGER"),
        _c("joint_positions_rad", "BLOB"),
        _c("joint_names", "TEXT"),  # JSON list (may be empty)
        _c("planner_score", "REAL", null=True),
        _c("prediction", "TEXT", null=True),  # JSON, Prediction
        _c("pred_grasp_success_prob", "REAL", null=True),  # copy of prediction.grasp_success_prob for fast loads
        _c("model_version", "TEXT", null=True),
        _c("encoder_config_hash", "TEXT", null=True),
        _c("meta", "TEXT"),  # JSON object
    ),
    unique=("uid",),
)

LABELS = Table(
    "labels",
    (
        _c("attempt_id", "INTEGER", ref="attempts(id)"),
        _c("attempt_uid", "TEXT"),
        _c("grasp_success", "INTEGER", null=True),  # 1, 0, or NULL = unknown
        _c("task", "TEXT", null=True),
        _c("task_success", "INTEGER", null=True),
        _c("task_success_all", "TEXT"),  # JSON {task: bool}
        _c("source", "TEXT"),  # LabelSource value
        _c("note", "TEXT"),
        _c("wall_time_s", "REAL"),
    ),
)

TABLES: tuple[Table, ...] = (SCENES, OBSERVATIONS, ENCODER_CONFIGS, ATTEMPTS, LABELS)
# the observation blobs a depth-only load (training batches) leaves unread
NOT_FOR_DEPTH = frozenset({"rgb", "heatmaps"})
TABLE_BY_NAME = {t.name: t for t in TABLES}

INDEXES = (
    "CREATE INDEX observations_scene ON observations(scene_id)",
    "CREATE INDEX attempts_observation ON attempts(observation_id)",
    "CREATE INDEX attempts_scene ON attempts(scene_id)",
    "CREATE INDEX labels_attempt ON labels(attempt_id, id)",
)

META_DDL = "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)"
HISTORY_DDL = (
    "CREATE TABLE schema_history (version INTEGER PRIMARY KEY, applied_wall_s REAL NOT NULL, "
    "software_version TEXT NOT NULL, note TEXT NOT NULL)"
)
# the current label of an attempt is its newest label row
CURRENT_LABELS_DDL = (
    "CREATE VIEW current_labels AS SELECT l.* FROM labels l "
    "JOIN (SELECT attempt_id, MAX(id) AS last_id FROM labels GROUP BY attempt_id) m ON l.id = m.last_id"
)


def create_statements() -> list[str]:
    return [META_DDL, HISTORY_DDL, *(t.ddl() for t in TABLES), *INDEXES, CURRENT_LABELS_DDL]


def normalise(value: object, type_: str) -> object:
    """The value as SQLite will return it for a column of ``type_`` (so checksums computed at write time match at read time).

    NaN becomes NULL (SQLite stores NaN as NULL), ints in REAL columns become floats, memoryviews become bytes.
    """
    if value is None:
        return None
    if type_ == "REAL":
        f = float(value)  # type: ignore[arg-type]
        return None if math.isnan(f) else f
    if type_ == "INTEGER":
        return int(value)  # type: ignore[call-overload]
    if type_ == "TEXT":
        if not isinstance(value, str):
            raise TypeError(f"TEXT column given a {type(value).__name__}")
        return value
    if type_ == "BLOB":
        return bytes(value)  # type: ignore[call-overload]
    raise ValueError(f"unknown column type {type_}")


def db_path(directory: str | Path) -> Path:
    return Path(directory) / DB_NAME


def connect(path: Path, *, read_only: bool, timeout_s: float) -> sqlite3.Connection:
    """Open the database with the pragmas every dataset connection uses. ``timeout_s`` bounds every wait for a lock."""
    if read_only:
        conn = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=timeout_s, isolation_level=None)
    else:
        conn = sqlite3.connect(str(path), timeout=timeout_s, isolation_level=None)
    conn.execute(f"PRAGMA busy_timeout = {int(timeout_s * 1000)}")
    return conn
