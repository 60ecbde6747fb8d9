"""Canonical JSON and lossless array payloads.

Why this module exists: a run's identity must not depend on dict order, on the
platform's float formatting, or on which PNG/zlib build encoded an image. So:

* ``canonical_json`` sorts keys, uses no whitespace, normalizes ``-0.0`` to ``0.0``,
  rejects NaN/inf and formats floats with Python's shortest round-trip ``repr``
  (identical on every IEEE-754 platform).
* Arrays travel as ``{"dtype", "shape", "encoding", "data"}`` with ``data`` in base64:
  ``png`` (lossless) for uint8 ``HxW``/``HxWx3`` and uint16 ``HxW`` images, ``raw``
  little-endian bytes for everything else.
* ``content_digest`` hashes *decoded* content (arrays by dtype, shape and raw bytes),
  never encoder output.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
from typing import Annotated, Any

import numpy as np
from pydantic import PlainSerializer, PlainValidator, WithJsonSchema

_PNG_DTYPES = {np.dtype(np.uint8), np.dtype(np.uint16)}


def _normalize(value: Any) -> Any:
    """Turn a JSON-able tree into plain Python with canonical floats."""
    if isinstance(value, dict):
        return {str(k): _normalize(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_normalize(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"non-finite float {value!r} cannot be stored canonically")
        return 0.0 if value == 0.0 else value
    if isinstance(value, np.ndarray):
        return encode_array(value)
    raise TypeError(f"cannot canonicalize {type(value).__name__}")


def canonical_json(value: Any) -> str:
    """Canonical JSON text: sorted keys, compact separators, canonical floats."""
    return json.dumps(_normalize(value), sort_keys=True, separators=(",", ":"), allow_nan=False)


def sha256_hex(text: str | bytes) -> str:
    data = text.encode() if isinstance(text, str) else text
    return hashlib.sha256(data).hexdigest()


# --------------------------------------------------------------------------- arrays


def _png_encodable(arr: np.ndarray) -> bool:
    if arr.dtype not in _PNG_DTYPES or arr.size == 0:
        return False
    if arr.ndim == 2:
        return True
    return arr.ndim == 3 and arr.shape[2] == 3 and arr.dtype == np.uint8


def encode_array(arr: np.ndarray) -> dict[str, Any]:
    """Encode an array losslessly as a JSON object (PNG for images, raw otherwise)."""
    import cv2  # local: cv2 import is slow and only needed for image payloads

    arr = np.asarray(arr)
    if _png_encodable(arr):
        img = arr[:, :, ::-1] if arr.ndim == 3 else arr  # stored RGB, cv2 writes BGR
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(img), [cv2.IMWRITE_PNG_COMPRESSION, 3])
        if not ok:  # pragma: no cover - cv2 never fails on these dtypes
            raise ValueError("PNG encoding failed")
        encoding, payload = "png", buf.tobytes()
    else:
        encoding, payload = "raw", np.ascontiguousarray(arr).astype(arr.dtype.newbyteorder("<")).tobytes()
    return {
        "dtype": arr.dtype.str.lstrip("<>|="),
        "shape": list(arr.shape),
        "encoding": encoding,
        "data": base64.b64encode(payload).decode("ascii"),
    }


def decode_array(obj: Any) -> np.ndarray:
    """Inverse of :func:`encode_array`; also accepts an ndarray (already decoded)."""
    if isinstance(obj, np.ndarray):
        return obj
    if not isinstance(obj, dict) or not {"dtype", "shape", "encoding", "data"} <= obj.keys():
        raise ValueError("array payload must be an object with dtype, shape, encoding and data")
    dtype = np.dtype(obj["dtype"]).newbyteorder("<")
    shape = tuple(int(s) for s in obj["shape"])
    raw = base64.b64decode(obj["data"], validate=True)
    if obj["encoding"] == "png":
        import cv2

        flag = cv2.IMREAD_UNCHANGED
        img = cv2.imdecode(np.frombuffer(raw, np.uint8), flag)
        if img is None:
            raise ValueError("corrupt PNG array payload")
        if img.ndim == 3:
            img = img[:, :, ::-1]
        arr = np.ascontiguousarray(img).astype(dtype.newbyteorder("="), copy=False)
    elif obj["encoding"] == "raw":
        arr = np.frombuffer(raw, dtype=dtype).astype(dtype.newbyteorder("="))
    else:
        raise ValueError(f"unknown array encoding {obj['encoding']!r}")
    if arr.size != int(np.prod(shape)):
        raise ValueError(f"array payload has {arr.size} elements, shape {shape} needs {int(np.prod(shape))}")
    arr = arr.reshape(shape)
    arr.flags.writeable = False
    return arr


def _serialize_array(arr: np.ndarray) -> dict[str, Any]:
    return encode_array(arr)


def _validate_array(obj: Any) -> np.ndarray:
    arr = decode_array(obj) if not isinstance(obj, np.ndarray) else obj
    if arr.flags.writeable:
        arr = arr.copy()
        arr.flags.writeable = False
    return arr


ARRAY_JSON_SCHEMA: dict[str, Any] = {
    "type": "object",
    "description": "Lossless array: PNG for uint8/uint16 images, raw little-endian bytes otherwise; data is base64.",
    "properties": {
        "dtype": {"type": "string"},
        "shape": {"type": "array", "items": {"type": "integer"}},
        "encoding": {"type": "string", "enum": ["png", "raw"]},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
    "required": ["dtype", "shape", "encoding", "data"],
}

#: A numpy array field of an event: decoded in Python, base64 PNG/raw in JSON, read-only.
Array = Annotated[
    np.ndarray,
    PlainValidator(_validate_array),
    PlainSerializer(_serialize_array, when_used="json"),
    WithJsonSchema(ARRAY_JSON_SCHEMA),
]


# --------------------------------------------------------------------------- digests


def _digest_update(h: Any, value: Any) -> None:
    """Feed decoded content into a hash: arrays by dtype/shape/bytes, the rest canonically.

    Scalars take a fast path with exactly the bytes ``canonical_json`` would give them.
    """
    if value is None:
        h.update(b"null")
    elif value is True:
        h.update(b"true")
    elif value is False:
        h.update(b"false")
    elif type(value) is int:
        h.update(str(value).encode())
    elif type(value) is float:
        if not math.isfinite(value):
            raise ValueError(f"non-finite float {value!r} cannot be stored canonically")
        h.update(repr(0.0 if value == 0.0 else value).encode())
    elif type(value) is str:
        h.update(json.dumps(value).encode())
    elif isinstance(value, np.ndarray):
        h.update(b"A")
        h.update(value.dtype.str.lstrip("<>|=").encode())
        h.update(repr(tuple(value.shape)).encode())
        h.update(np.ascontiguousarray(value).astype(value.dtype.newbyteorder("<")).tobytes())
    elif isinstance(value, dict):
        h.update(b"{")
        for k in sorted(value):
            h.update(json.dumps(str(k)).encode())  # = canonical_json of a string key
            h.update(b":")
            _digest_update(h, value[k])
        h.update(b"}")
    elif isinstance(value, list | tuple):
        h.update(b"[")
        for v in value:
            _digest_update(h, v)
            h.update(b",")
        h.update(b"]")
    else:
        h.update(canonical_json(value).encode())


def content_digest(values: Any, h: Any = None) -> Any:
    """Return an updated sha256 over decoded content (see module docstring)."""
    h = h if h is not None else hashlib.sha256()
    _digest_update(h, values)
    return h
