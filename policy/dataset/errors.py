"""Errors of the grasp dataset, one hierarchy (the dataset's own; device errors live in :mod:`hal.errors`).

    DatasetError
    ├── DatasetNotFoundError    the directory holds no dataset; FileNotFoundError too
    ├── SchemaVersionError      the dataset's schema is newer than this code, or no migration path exists
    ├── InvalidRecordError      a record handed to the writer is invalid (field named); ValueError too
    ├── CorruptRecordError      a stored record fails its checksum or cannot be decoded (table and id named)
    ├── DuplicateSceneError     a scene id is already complete in this dataset (resume and merge rely on it)
    └── DatasetLockedError      the write lock was not obtained within the explicit timeout; TimeoutError too

Every SQLite exception is translated into one of these once, where it happens, with ``raise ... from``.
"""

from __future__ import annotations

from hal.errors import VtgraspError


class DatasetError(VtgraspError):
    """Base of every error raised by :mod:`policy.dataset`."""

    def __init__(self, message: str, *, path: str | None = None, hint: str | None = None) -> None:
        self.path = path
        self.hint = hint
        super().__init__(message, device=path, hint=hint)


class DatasetNotFoundError(DatasetError, FileNotFoundError):
    """The path is not a dataset directory (no ``dataset.sqlite`` inside)."""


class SchemaVersionError(DatasetError):
    """The dataset's schema version is newer than this code understands, or older with no migration step."""

    def __init__(self, message: str, *, found: int, supported: int, path: str | None = None, hint: str | None = None) -> None:
        self.found = found
        self.supported = supported
        super().__init__(message, path=path, hint=hint)


class InvalidRecordError(DatasetError, ValueError):
    """A record handed to the writer is invalid. ``field`` names the offending field, e.g. ``attempt.T_world_wrist``."""

    def __init__(self, field: str, message: str, *, hint: str | None = None) -> None:
        self.field = field
        super().__init__(f"record field '{field}': {message}", hint=hint)


class CorruptRecordError(DatasetError):
    """A stored record fails its checksum, cannot be decoded, or points at a record that does not exist."""

    def __init__(self, table: str, record_id: int | str | None, message: str, *, path: str | None = None) -> None:
        self.table = table
        self.record_id = record_id
        super().__init__(f"{table} record {record_id}: {message}", path=path)


class DuplicateSceneError(DatasetError):
    """The scene id is already complete in this dataset."""


class DatasetLockedError(DatasetError, TimeoutError):
    """Another process held the dataset's write lock for longer than the writer's ``lock_timeout_s``."""
