"""Canonical JSON and lossless arrays: the ground the digests stand on."""

from __future__ import annotations

import json
from pathlib import Path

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


IMAGES = [
    np.random.default_rng(3).integers(0, 65535, (120, 160)).astype(np.uint16),  # depth / instance ids
    np.random.default_rng(4).integers(0, 255, (120, 160, 3)).astype(np.uint8),  # RGB
    np.zeros((7, 5), np.uint8),
]


@pytest.mark.parametrize("img", IMAGES, ids=["uint16", "rgb", "flat"])
def test_images_are_stored_as_fast_png_and_decode_to_the_same_content(img: np.ndarray) -> None:
    import base64

    from engine.events.codec import PNG_OPTIONS

    enc = encode_array(img)
    assert enc["encoding"] == "png" and base64.b64decode(enc["data"]).startswith(b"\x89PNG")
    back = decode_array(json.loads(json.dumps(enc)))
    assert back.dtype == img.dtype and back.shape == img.shape and np.array_equal(back, img)
    assert encode_array(img) == enc  # deterministic: the same array always gives the same payload
    assert content_digest({"img": back}).hexdigest() == content_digest({"img": img}).hexdigest()
    # the settings are zlib level 1 and no row filter (the literal cv2 option values)
    import cv2

    assert PNG_OPTIONS == (cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE)


@pytest.mark.parametrize("img", IMAGES, ids=["uint16", "rgb", "flat"])
def test_pngs_of_older_logs_decode_with_the_same_digest(img: np.ndarray) -> None:
    """Logs written before held PNGs at zlib level 3 with filters: other bytes, the same content."""
    import base64

    from engine.events.codec import encode_png

    old = dict(encode_array(img))
    old["data"] = base64.b64encode(encode_png(img, (16, 3))).decode()
    assert old["data"] != encode_array(img)["data"] or img.size < 100
    back = decode_array(json.loads(json.dumps(old)))
    assert np.array_equal(back, img) and back.dtype == img.dtype
    assert content_digest(back).hexdigest() == content_digest(decode_array(encode_array(img))).hexdigest()


def test_a_float_array_cannot_be_forced_into_png() -> None:
    with pytest.raises(ValueError, match="cannot encode"):
        encode_array(np.ones((2, 2), np.float32), encoding="png")


@settings(max_examples=40, deadline=None)
@given(st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(),
                    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=6), kids, max_size=4), max_leaves=20))
def test_the_digest_of_plain_content_is_the_sha256_of_its_canonical_json(value: object) -> None:
    """The digest's byte stream of scalars, lists and dicts is ``canonical_json`` itself (lists
    with a comma after every item): its fast paths (strings, keys) must write exactly that."""
    import hashlib

    def canon(v: object) -> str:
        if isinstance(v, list):
            return "[" + "".join(canon(x) + "," for x in v) + "]"
        if isinstance(v, dict):
            return "{" + "".join(json.dumps(str(k)) + ":" + canon(v[k]) for k in sorted(v)) + "}"
        return canonical_json(v)

    assert content_digest(value).hexdigest() == hashlib.sha256(canon(value).encode()).hexdigest()


PLAIN = [
    np.random.default_rng(5).integers(0, 65535, (33, 47)).astype(np.uint16),
    np.random.default_rng(6).integers(0, 255, (19, 23)).astype(np.uint8),
    np.random.default_rng(7).integers(0, 255, (21, 17, 3)).astype(np.uint8),
    np.full((1, 1), 65535, np.uint16),
]


@pytest.mark.parametrize("img", PLAIN, ids=["uint16", "grey", "rgb", "one-pixel"])
def test_unfiltered_pngs_decode_with_zlib_alone_as_libpng_decodes_them(img: np.ndarray) -> None:
    """A log's images are read without cv2 (a first ``inspect`` would import it for them);
    any PNG with row filters still goes to libpng."""
    import base64

    import cv2

    from engine.events.codec import PNG_OPTIONS, decode_plain_png, encode_png

    plain = encode_png(img, PNG_OPTIONS)
    got = decode_plain_png(plain)
    assert got is not None and got.dtype == img.dtype and got.shape == img.shape and np.array_equal(got, img)
    ref = cv2.imdecode(np.frombuffer(plain, np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(got, ref[:, :, ::-1] if ref.ndim == 3 else ref)
    filtered = encode_png(img, (cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_PAETH))
    if img.size > 1:
        assert decode_plain_png(filtered) is None  # rows with filters: not ours to read
    # compressed at another level (an older log's PNG): left to libpng before any parsing
    older = encode_png(img, (cv2.IMWRITE_PNG_COMPRESSION, 3, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE))
    assert decode_plain_png(older) is None
    for png in (filtered, older):
        back = decode_array({"dtype": img.dtype.str.lstrip("<>|="), "shape": list(img.shape), "encoding": "png",
                             "data": base64.b64encode(png).decode()})
        assert np.array_equal(back, img)
    assert decode_plain_png(b"GIF89a") is None


def test_a_damaged_unfiltered_png_is_an_error_not_other_pixels() -> None:
    from engine.events.codec import PNG_OPTIONS, decode_plain_png, encode_png

    good = encode_png(np.random.default_rng(8).integers(0, 255, (16, 16)).astype(np.uint8), PNG_OPTIONS)
    idat = good.index(b"IDAT")
    flipped = good[: idat + 10] + bytes([good[idat + 10] ^ 0x40]) + good[idat + 11 :]
    crc_at = idat + 4 + int.from_bytes(good[idat - 4 : idat], "big")  # the IDAT chunk's CRC (libpng rejects a wrong one)
    bad_crc = good[:crc_at] + bytes([good[crc_at] ^ 0x01]) + good[crc_at + 1 :]
    for bad in (flipped, bad_crc, good[: idat + 12], good[:-12]):
        with pytest.raises(ValueError, match="corrupt PNG"):
            decode_plain_png(bad)


def test_reading_a_log_of_this_version_imports_no_cv2(tmp_path: Path) -> None:
    """Its images are all unfiltered PNGs (older logs' filtered ones still need libpng)."""
    import subprocess
    import sys

    from click.testing import CliRunner

    from corelnav.cli import main

    root = Path(__file__).resolve().parents[2]
    log = tmp_path / "short.mcap"
    made = CliRunner().invoke(main, ["episodes", "--suite", "mixed", "--episodes", "1", "--seed", "2", "--embedder", "hash", "--out", str(tmp_path)])
    assert made.exit_code == 0, made.output
    (mission,) = tmp_path.glob("*.json")
    assert CliRunner().invoke(main, ["run", str(mission), "--out", str(log), "--ticks", "3"]).exit_code == 0
    code = ("import sys; from engine.events.log import read_log; events, _ = read_log(sys.argv[1]); "
            "assert sum(type(e).__name__ == 'FrameObserved' for e in events) >= 2; print('cv2' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code, str(log)], capture_output=True, text=True, check=True, cwd=root)
    assert out.stdout.strip() == "False"
