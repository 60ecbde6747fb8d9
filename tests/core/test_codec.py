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


# --------------------------------------------------------------------------- packed arrays


def _decoded_and_packed(payload: dict) -> tuple[object, object]:
    from engine.events.codec import packed_array

    def answer(read: object) -> object:
        try:
            return read(json.loads(json.dumps(payload)))  # type: ignore[operator]
        except Exception as e:  # noqa: BLE001 - the error is the answer to compare
            return f"{type(e).__name__}: {e}"

    return answer(decode_array), answer(packed_array)


def _same_array(decoded: object, packed: object) -> None:
    """``packed`` stands for ``decoded``: it digests as it does and unpacks to it."""
    from engine.events.codec import PackedArray

    assert isinstance(decoded, np.ndarray), decoded
    assert content_digest({"a": packed, "n": 1}).hexdigest() == content_digest({"a": decoded, "n": 1}).hexdigest()
    back = packed.unpack() if isinstance(packed, PackedArray) else packed
    assert isinstance(back, np.ndarray) and not back.flags.writeable
    assert back.dtype == decoded.dtype and back.shape == decoded.shape and np.array_equal(back, decoded, equal_nan=True)


IMAGES = st.one_of(
    hnp.arrays(np.uint16, hnp.array_shapes(min_dims=2, max_dims=2, max_side=12)),
    hnp.arrays(np.uint8, hnp.array_shapes(min_dims=2, max_dims=2, max_side=12)),
    hnp.arrays(np.uint8, st.tuples(st.integers(1, 9), st.integers(1, 9), st.just(3))),
)
RAW = hnp.arrays(st.sampled_from([np.float16, np.float32, np.float64, np.int8, np.int16, np.int32, np.int64, np.uint32, np.uint64]),
                 hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=6))


@settings(max_examples=150, deadline=None)
@given(st.one_of(IMAGES, RAW))
def test_a_packed_array_digests_and_unpacks_as_the_decoded_one(arr: np.ndarray) -> None:
    from engine.events.codec import PackedArray

    decoded, packed = _decoded_and_packed(encode_array(arr))
    assert isinstance(packed, PackedArray)  # every payload this version writes packs
    _same_array(decoded, packed)


def test_payloads_that_do_not_pack_decode_as_ever_or_fail_alike() -> None:
    """Anything but what encode_array writes goes to numpy (and cv2): its array, or its error."""
    import base64

    import cv2

    from engine.events.codec import PackedArray, encode_png

    img = np.random.default_rng(3).integers(0, 65535, (6, 4)).astype(np.uint16)
    png = encode_array(img)
    filtered = {**png, "data": base64.b64encode(encode_png(img, (cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_PAETH))).decode()}
    grey = encode_array(img.astype(np.uint8))
    floats = encode_array(np.arange(6, dtype=np.float32))
    reshaped = [
        {**png, "shape": [4, 6]},  # the same pixels in another shape: numpy reshapes them
        {**png, "shape": [6, 4, 1]},
        {**grey, "dtype": "u2"},  # an 8-bit image named 16-bit: numpy widens it
        {**floats, "dtype": "float32"},  # a dtype by name
        {**encode_array(np.array([True, False])), "shape": [2]},  # bool: not packed
        filtered,  # row filters: libpng
    ]
    for payload in reshaped:
        decoded, packed = _decoded_and_packed(payload)
        assert not isinstance(packed, PackedArray), payload
        _same_array(decoded, packed)
    decoded, packed = _decoded_and_packed({**floats, "shape": [2, 3]})  # raw bytes in any shape of their size pack
    assert isinstance(packed, PackedArray)
    _same_array(decoded, packed)
    broken = [
        {**png, "shape": [5, 4]},
        {**floats, "shape": [7]},
        {**floats, "data": floats["data"][:-4]},
        {**png, "data": base64.b64encode(base64.b64decode(png["data"])[:-12]).decode()},
        {**png, "data": "not base64!"},
        {**png, "encoding": "jpeg"},
        {**png, "shape": [6, -4]},
        {"dtype": "u2", "shape": [1]},
    ]
    for payload in broken:
        decoded, packed = _decoded_and_packed(payload)
        assert isinstance(decoded, str) and decoded == packed, payload


def test_an_event_read_with_packed_arrays_is_the_same_event_unpacked() -> None:
    """Every golden log, legacy ones too: same digest, same JSON, and ``unpacked`` gives
    the arrays ``read_log`` decodes, nested ones (a panorama's views) included."""
    from pydantic import BaseModel

    from engine.events.codec import PackedArray
    from engine.events.log import log_digest, read_log, unpacked

    def arrays(value: object) -> list[object]:
        if isinstance(value, np.ndarray | PackedArray):
            return [value]
        if isinstance(value, BaseModel):
            return [a for _, v in value for a in arrays(v)]
        if isinstance(value, list | tuple):
            return [a for v in value for a in arrays(v)]
        return []

    root = Path(__file__).resolve().parents[1] / "golden"
    nested = packed_count = 0
    for path in sorted(root.glob("*.mcap")) + sorted(root.glob("legacy/*.mcap")):
        decoded, report = read_log(path)
        packed, packed_report = read_log(path, packed_arrays=True)
        assert packed_report.to_dict() == report.to_dict()
        assert log_digest(packed) == log_digest(decoded)
        assert [e.model_dump_json() for e in packed] == [e.model_dump_json() for e in decoded]
        for d, p in zip(decoded, packed, strict=True):
            u = unpacked(p)
            assert type(u) is type(d) and u.model_dump_json() == d.model_dump_json()
            got, want = arrays(u), arrays(d)
            assert len(got) == len(want)
            for a, b in zip(got, want, strict=True):
                assert isinstance(a, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b) and not a.flags.writeable
            packed_count += sum(isinstance(a, PackedArray) for a in arrays(p))
            nested += sum(isinstance(a, PackedArray) for _, v in p if isinstance(v, list | tuple) for a in arrays(v))
    assert packed_count > 1000 and nested > 0


def test_a_read_with_packed_arrays_imports_no_numpy_for_a_log_of_this_version() -> None:
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    code = ("import sys; from engine.events.log import read_log, log_digest; events, _ = read_log(sys.argv[1], packed_arrays=True); "
            "print(log_digest(events), sorted(m for m in ('numpy', 'cv2') if m in sys.modules))")
    for log, loaded in (("relational-4-no-crossnode.mcap", "[]"), ("legacy/v1-mixed-2-corelnav.mcap", "['cv2', 'numpy']")):
        path = root / "tests" / "golden" / log
        out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True, cwd=root)
        digest = (root / "tests" / "golden" / (log.removesuffix(".mcap") + ".digest")).read_text().strip()
        assert out.stdout.split(" ", 1) == [digest, loaded + "\n"], out.stdout
