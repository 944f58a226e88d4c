from __future__ import annotations

import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from policy.dataset import codec
from policy.dataset.codec import BlobError, Codec, decode_array, encode_array, pack_fixed, row_checksum, unpack_fixed

from .helpers import assert_arrays_equal

DTYPES = [np.float32, np.float64, np.uint16, np.uint8, np.int32, np.bool_]


@settings(max_examples=60, deadline=None)
@given(
    arr=st.sampled_from(DTYPES).flatmap(
        lambda dt: hnp.arrays(dt, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=9))
    ),
    level=st.integers(0, 9),
)
def test_every_array_round_trips_bit_exactly(arr: np.ndarray, level: int) -> None:
    out = decode_array(encode_array(arr, level=level))
    assert_arrays_equal(out, arr)  # NaN, -0.0 and inf included


def test_codec_follows_the_dtype_and_shuffle_beats_plain_zlib_on_depth() -> None:
    v, u = np.mgrid[0:120, 0:160]
    depth = (0.8 + 0.001 * v + 0.0005 * u).astype(np.float32)
    assert encode_array(depth)[4] == Codec.ZLIB_SHUFFLE
    assert encode_array(depth > 0.85)[4] == Codec.BITS
    assert encode_array(np.zeros((4, 4, 3), np.uint8))[4] == Codec.ZLIB
    assert encode_array(depth, level=0)[4] == Codec.RAW
    shuffled = len(encode_array(depth, codec=Codec.ZLIB_SHUFFLE))
    plain = len(encode_array(depth, codec=Codec.ZLIB))
    assert shuffled < plain < depth.nbytes


def test_big_endian_input_is_stored_little_endian() -> None:
    a = np.arange(6, dtype=">f4").reshape(2, 3)
    out = decode_array(encode_array(a))
    assert out.dtype == np.dtype("<f4")
    np.testing.assert_array_equal(out, a)


@pytest.mark.parametrize("damage", ["truncate_head", "magic", "truncate_payload", "flip_payload", "version"])
def test_damaged_blobs_are_refused(damage: str) -> None:
    blob = bytearray(encode_array(np.linspace(0, 1, 500, dtype=np.float32)))
    if damage == "truncate_head":
        blob = blob[:6]
    elif damage == "magic":
        blob[0] ^= 0xFF
    elif damage == "truncate_payload":
        blob = blob[:-10]
    elif damage == "flip_payload":
        blob[len(blob) // 2] ^= 0x01
    elif damage == "version":
        blob[3] = 99
    with pytest.raises(BlobError):
        decode_array(bytes(blob))


def test_a_payload_of_the_wrong_size_is_refused() -> None:
    good = encode_array(np.zeros(10, np.float32), codec=Codec.ZLIB)
    head_len = len(good) - len(zlib.compress(np.zeros(10, np.float32).tobytes(), 3))
    bad = good[:head_len] + zlib.compress(b"\0" * 36)
    with pytest.raises(BlobError, match="expected 40"):
        decode_array(bad)


def test_fixed_arrays() -> None:
    a = np.array([1.5, np.nan, -2.0], np.float32)
    assert_arrays_equal(unpack_fixed(pack_fixed(a, "<f4"), "<f4", (3,)), a)
    with pytest.raises(BlobError):
        unpack_fixed(pack_fixed(a, "<f4"), "<f4", (4,))


def test_checksum_sees_every_value_and_its_type() -> None:
    base = [1, 2.5, "x", b"\x00\x01", None]
    c = row_checksum(base)
    variants = [
        [2, 2.5, "x", b"\x00\x01", None],
        [1, 2.5000001, "x", b"\x00\x01", None],
        [1, 2.5, "y", b"\x00\x01", None],
        [1, 2.5, "x", b"\x00\x02", None],
        [1, 2.5, "x", b"\x00\x01", ""],
        [1.0, 2.5, "x", b"\x00\x01", None],  # int vs float
        ["1", 2.5, "x", b"\x00\x01", None],  # int vs str
        [1, 2.5, "x\x00", b"\x01", None],  # boundaries move
    ]
    assert len({row_checksum(v) for v in variants} | {c}) == len(variants) + 1
    assert row_checksum(list(base)) == c
    with pytest.raises(TypeError):
        codec.row_checksum([np.float32(1)])
