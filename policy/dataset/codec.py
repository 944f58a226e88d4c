"""Pure byte codecs of the dataset: image arrays to compressed self-describing blobs, small fixed arrays to raw bytes,
and the per-row checksum. No I/O, no SQLite.

Image blob layout (little-endian)::

    b"VTA" | version u8 | codec u8 | level u8 | dtype len u8 | dtype str (numpy ``str``, e.g. "<f4") | ndim u8 |
    shape u32 * ndim | payload

Codecs: ``RAW`` (payload = C-order bytes), ``ZLIB`` (zlib of the bytes), ``ZLIB_SHUFFLE`` (the bytes split into one plane per
byte of the item, then zlib: float32 depth compresses 2-3x better than plain zlib because the exponent bytes of neighbouring
pixels are nearly constant; the same trick as Blosc's shuffle filter), ``BITS`` (bool arrays packed 8 per byte, then zlib).
All of them are lossless: the dataset keeps raw sensor data.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Sequence
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

MAGIC = b"VTA"
BLOB_VERSION = 1
_HEAD = struct.Struct("<3sBBBB")  # magic, version, codec, level, dtype length


class Codec(IntEnum):
    RAW = 0
    ZLIB = 1
    ZLIB_SHUFFLE = 2
    BITS = 3


class BlobError(ValueError):
    """A blob is truncated, has a bad header, or its payload does not decode to the declared shape."""


def encode_array(arr: NDArray[Any], *, level: int = 3, codec: Codec | None = None) -> bytes:
    """Encode ``arr`` losslessly. The codec is picked from the dtype unless given: bool -> BITS, multi-byte -> ZLIB_SHUFFLE,
    single-byte -> ZLIB; ``level`` 0 stores RAW."""
    a = np.asarray(arr)
    if not a.flags.c_contiguous:
        a = a.copy(order="C")  # not ascontiguousarray: it turns 0-d arrays into 1-d
    if a.dtype.byteorder == ">" or (a.dtype.byteorder == "=" and not _little()):
        a = a.astype(a.dtype.newbyteorder("<"))
    if codec is None:
        if level == 0:
            codec = Codec.RAW
        elif a.dtype == np.bool_:
            codec = Codec.BITS
        elif a.dtype.itemsize > 1:
            codec = Codec.ZLIB_SHUFFLE
        else:
            codec = Codec.ZLIB
    dtype = a.dtype.str.encode("ascii")
    if a.ndim > 255 or len(dtype) > 255:
        raise BlobError(f"cannot encode an array of {a.ndim} dimensions and dtype {a.dtype}")
    head = _HEAD.pack(MAGIC, BLOB_VERSION, int(codec), level, len(dtype)) + dtype
    head += struct.pack(f"<B{a.ndim}I", a.ndim, *a.shape)
    if codec == Codec.RAW:
        payload = a.tobytes()
    elif codec == Codec.ZLIB:
        payload = zlib.compress(a.tobytes(), level)
    elif codec == Codec.ZLIB_SHUFFLE:
        planes = a.reshape(-1).view(np.uint8).reshape(-1, a.dtype.itemsize).T
        payload = zlib.compress(np.ascontiguousarray(planes).tobytes(), level)
    elif codec == Codec.BITS:
        if a.dtype != np.bool_:
            raise BlobError(f"the BITS codec takes bool arrays, got {a.dtype}")
        payload = zlib.compress(np.packbits(a.reshape(-1)).tobytes(), level)
    else:  # pragma: no cover - IntEnum exhausts the cases
        raise BlobError(f"unknown codec {codec!r}")
    return head + payload


def decode_array(blob: bytes) -> NDArray[Any]:
    """Decode a blob made by :func:`encode_array`. Raises :class:`BlobError` on any damage the header can reveal."""
    try:
        magic, version, codec_id, _level, dlen = _HEAD.unpack_from(blob, 0)
        if magic != MAGIC:
            raise BlobError("not an array blob (bad magic)")
        if version != BLOB_VERSION:
            raise BlobError(f"array blob version {version} is not supported (this code reads {BLOB_VERSION})")
        off = _HEAD.size
        dtype = np.dtype(blob[off : off + dlen].decode("ascii"))
        off += dlen
        (ndim,) = struct.unpack_from("<B", blob, off)
        off += 1
        shape = struct.unpack_from(f"<{ndim}I", blob, off)
        off += 4 * ndim
        codec = Codec(codec_id)
    except (struct.error, UnicodeDecodeError, TypeError, ValueError) as exc:
        if isinstance(exc, BlobError):
            raise
        raise BlobError(f"bad array blob header: {exc}") from exc
    if dtype.hasobject:
        raise BlobError("object arrays are never stored")
    n = math.prod(shape)
    payload = memoryview(blob)[off:]
    try:
        raw = bytes(payload) if codec == Codec.RAW else zlib.decompress(payload)
    except zlib.error as exc:
        raise BlobError(f"compressed payload is damaged: {exc}") from exc
    if codec == Codec.BITS:
        if len(raw) != (n + 7) // 8:
            raise BlobError(f"bit payload holds {len(raw)} bytes, expected {(n + 7) // 8}")
        return np.unpackbits(np.frombuffer(raw, np.uint8), count=n).astype(np.bool_).reshape(shape)
    if len(raw) != n * dtype.itemsize:
        raise BlobError(f"payload holds {len(raw)} bytes, expected {n * dtype.itemsize} for {dtype} {tuple(shape)}")
    if codec == Codec.ZLIB_SHUFFLE:
        planes = np.frombuffer(raw, np.uint8).reshape(dtype.itemsize, n)
        out = np.empty((n, dtype.itemsize), np.uint8)
        for k in range(dtype.itemsize):  # one strided copy per plane: ~3x faster than a transposing ascontiguousarray
            out[:, k] = planes[k]
        return out.reshape(-1).view(dtype).reshape(shape)
    return np.frombuffer(raw, dtype).reshape(shape).copy()


def _little() -> bool:
    return bool(np.little_endian)


# --- small fixed arrays (per attempt): raw little-endian bytes, dtype and length fixed by the schema --------------------------


def pack_fixed(arr: NDArray[Any], dtype: str) -> bytes:
    return np.ascontiguousarray(arr, dtype=np.dtype(dtype)).tobytes()


def unpack_fixed(blob: bytes, dtype: str, shape: tuple[int, ...]) -> NDArray[Any]:
    dt = np.dtype(dtype)
    expected = math.prod(shape) * dt.itemsize
    if len(blob) != expected:
        raise BlobError(f"fixed array holds {len(blob)} bytes, expected {expected} for {dt} {shape}")
    return np.frombuffer(blob, dt).reshape(shape).copy()


# --- row checksum --------------------------------------------------------------------------------------------------------


def row_checksum(values: Sequence[object]) -> int:
    """CRC-32 over a canonical, type-tagged, length-prefixed serialisation of a row's values (in schema column order).

    Values must already be normalised to what SQLite returns for the declared column type (see ``schema.normalise``):
    ``None``, ``int``, ``float``, ``str`` or ``bytes``. The checksum never covers row ids (they change when shards merge).
    """
    parts: list[bytes] = []
    add = parts.append
    for v in values:  # one crc32 over the joined parts equals the chained crc32 of each part
        if v is None:
            add(b"N;")
        elif isinstance(v, bytes):
            add(b"B%d;" % len(v))
            add(v)
        elif isinstance(v, str):
            b = v.encode("utf-8")
            add(b"S%d;" % len(b))
            add(b)
        elif isinstance(v, int):  # bool included: True is I1
            add(b"I%d;" % v)
        elif isinstance(v, float):
            add(b"F%s;" % v.hex().encode("ascii"))
        else:
            raise TypeError(f"cannot checksum a {type(v).__name__}")
    return zlib.crc32(b"".join(parts))
