"""File digests, written once: model files, weights, datasets and caches are identified by the SHA-256 of their bytes."""

from __future__ import annotations

import hashlib
from pathlib import Path

CHUNK_BYTES = 1 << 20  # read in 1 MiB pieces: a multi-GB file never sits in memory whole


def file_sha256(path: str | Path) -> str:
    """The hex SHA-256 of the file's bytes, read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(CHUNK_BYTES), b""):
            h.update(chunk)
    return h.hexdigest()


__all__ = ["file_sha256"]
