"""Reading table rows with their checksums verified, isolating rows that SQLite itself cannot read."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

from policy.dataset import rows, schema

RowOrReason = tuple[Any, ...] | str


def iter_verified_rows(
    conn: sqlite3.Connection,
    table: schema.Table,
    ids: Sequence[int | str],
    *,
    key: str = "id",
    chunk: int = 512,
    skip: frozenset[str] = frozenset(),
) -> Iterator[tuple[int | str, RowOrReason]]:
    """Yield (row id, row values without id and checksum) for each row of ``table`` whose ``key`` column is in ``ids``, in
    id order within each chunk of ``ids``; or (row id, reason) for a row that fails its checksum or whose large blob fails
    its CRC, or (key value, reason) for one that SQLite cannot read (damaged pages). A chunk that SQLite cannot read is
    retried key by key to isolate the damage. Large blobs named in ``skip`` are neither read nor verified (they are None).
    """
    sel = table.select_sql(skip=skip)
    blobs = tuple(c.name for c in table.large if c.name not in skip)
    n = len(table.columns)
    for start in range(0, len(ids), chunk):
        part = list(ids[start : start + chunk])
        try:
            got = conn.execute(f"{sel} WHERE {key} IN ({','.join('?' * len(part))}) ORDER BY id", part).fetchall()
        except sqlite3.DatabaseError:
            for i in part:
                try:
                    one = conn.execute(f"{sel} WHERE {key} = ? ORDER BY id", (i,)).fetchall()
                except sqlite3.DatabaseError as exc:
                    yield i, f"unreadable ({exc})"
                    continue
                yield from _verify(table, one, n, blobs)
        else:
            yield from _verify(table, got, n, blobs)


def _verify(
    table: schema.Table, got: Iterable[tuple[Any, ...]], n: int, blobs: tuple[str, ...]
) -> Iterator[tuple[int | str, RowOrReason]]:
    for r in got:
        values = r[1 : n + 1]
        if rows.row_checksum(table, values) != r[n + 1]:
            yield r[0], "checksum mismatch"
            continue
        bad = [b for b in blobs if not rows.blob_ok(table, values, b)]
        if bad:
            yield r[0], f"{', '.join(bad)} blob fails its CRC"
        else:
            yield r[0], values
