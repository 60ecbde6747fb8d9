"""Canonical JSON and lossless arrays: the ground the digests stand on."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from engine.events.codec import canonical_json, content_digest, decode_array, encode_array


def test_canonical_json_sorts_keys_and_normalizes_zero() -> None:
    assert canonical_json({"b": 1, "a": [-0.0, 1.5]}) == '{"a":[0.0,1.5],"b":1}'


def test_canonical_json_rejects_nan() -> None:
    with pytest.raises(ValueError, match="non-finite"):
        canonical_json({"x": float("nan")})


@pytest.mark.parametrize(
    "arr",
    [
        np.arange(120 * 160, dtype=np.uint16).reshape(120, 160),
        np.random.default_rng(0).integers(0, 255, (24, 32, 3)).astype(np.uint8),
        np.random.default_rng(1).standard_normal((5, 384)).astype(np.float32),
        np.array([[1, -2], [3, 4]], dtype=np.int32),
    ],
)
def test_arrays_round_trip_losslessly(arr: np.ndarray) -> None:
    enc = encode_array(arr)
    assert enc["encoding"] == ("png" if arr.dtype in (np.uint8, np.uint16) and arr.ndim in (2, 3) else "raw")
    back = decode_array(json.loads(json.dumps(enc)))
    assert back.dtype == arr.dtype and back.shape == arr.shape
    assert np.array_equal(back, arr)
    assert not back.flags.writeable


@settings(max_examples=30, deadline=None)
@given(hnp.arrays(dtype=st.sampled_from([np.uint8, np.uint16, np.float32, np.int64]), shape=hnp.array_shapes(min_dims=1, max_dims=3, max_side=9)))
def test_any_array_round_trips(arr: np.ndarray) -> None:
    back = decode_array(encode_array(arr))
    assert np.array_equal(back, arr, equal_nan=True)


def test_digest_hashes_decoded_content_not_encoding() -> None:
    img = np.random.default_rng(2).integers(0, 65535, (12, 16)).astype(np.uint16)
    a = content_digest({"img": img, "n": 1}).hexdigest()
    b = content_digest({"n": 1, "img": decode_array(encode_array(img))}).hexdigest()
    c = content_digest({"n": 1, "img": img.astype(np.int32)}).hexdigest()
    assert a == b
    assert a != c  # dtype is part of the identity


def test_corrupt_png_payload_is_an_error() -> None:
    enc = encode_array(np.zeros((4, 4), np.uint8))
    enc["data"] = enc["data"][:10] + "AAAA" + enc["data"][14:]
    with pytest.raises(ValueError):
        decode_array(enc)
