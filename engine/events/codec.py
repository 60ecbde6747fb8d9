"""Canonical JSON and lossless array payloads.

Why this module exists: a run's identity must not depend on dict order, on the
platform's float formatting, or on which PNG/zlib build encoded an image. So:

* ``canonical_json`` sorts keys, uses no whitespace, normalizes ``-0.0`` to ``0.0``,
  rejects NaN/inf and formats floats with Python's shortest round-trip ``repr``
  (identical on every IEEE-754 platform).
* Arrays travel as ``{"dtype", "shape", "encoding", "data"}`` with ``data`` in base64:
  ``png`` (lossless, DESIGN.md) for uint8 ``HxW``/``HxWx3`` and uint16 ``HxW`` images,
  ``raw`` little-endian bytes for everything else. PNG is written with zlib level 1 and
  no row filter (``PNG_OPTIONS``): on these flat synthetic images that is as small as
  level 3 with filters and about four times faster to encode (a millisecond an image was
  a tenth of a bench tick, issue 12); any PNG decodes, so logs written before read as ever.
  An unfiltered PNG is read with ``zlib`` alone (``decode_plain_png``): reading a log of
  this version imports no cv2; older logs' filtered PNGs still go through libpng.
* ``content_digest`` hashes *decoded* content (arrays by dtype, shape and raw bytes),
  never encoder output.
* numpy is imported where an array is made, never by importing this module: reading
  a log with ``packed_arrays`` in the validation context (``corelnav inspect``) leaves
  every array as a :class:`PackedArray`, its decoded little-endian bytes, which digests
  as the array would, so a first ``inspect`` of a log this version wrote imports no
  numpy (a quarter of its imports, issue 12).
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import sys
import zlib
from array import array
from functools import lru_cache
from typing import TYPE_CHECKING, Annotated, Any

from pydantic import PlainSerializer, PlainValidator, ValidationInfo, WithJsonSchema

if TYPE_CHECKING:
    import numpy as np
#: cv2.imencode options of image payloads: IMWRITE_PNG_COMPRESSION 1, IMWRITE_PNG_FILTER
#: PNG_FILTER_NONE (the literal values, so the module does not import cv2 to define them);
#: they change the bytes stored, never what decodes
PNG_OPTIONS = (16, 1, 19, 8)
ENCODINGS = ("png", "raw")


def _numpy() -> Any:
    """numpy if something imported it, else None (then no value is a numpy one)."""
    return sys.modules.get("numpy")


def _normalize(value: Any) -> Any:
    """Turn a JSON-able tree into plain Python with canonical floats."""
    if isinstance(value, dict):
        return {str(k): _normalize(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_normalize(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    np_ = _numpy()
    if np_ is not None and isinstance(value, np_.generic):
        value = value.item()
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"non-finite float {value!r} cannot be stored canonically")
        return 0.0 if value == 0.0 else value
    if np_ is not None and isinstance(value, np_.ndarray):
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
    import numpy as np

    if arr.dtype not in (np.dtype(np.uint8), np.dtype(np.uint16)) or arr.size == 0:
        return False
    if arr.ndim == 2:
        return True
    return arr.ndim == 3 and arr.shape[2] == 3 and arr.dtype == np.uint8


def _le_bytes(arr: np.ndarray) -> bytes:
    import numpy as np

    return np.ascontiguousarray(arr).astype(arr.dtype.newbyteorder("<"), copy=False).tobytes()


def encode_png(arr: np.ndarray, options: tuple[int, ...] = PNG_OPTIONS) -> bytes:
    """The PNG bytes of an image (``options``: cv2.imencode's; tests write older settings)."""
    import cv2  # local: cv2 import is slow and only needed for image payloads
    import numpy as np

    img = arr[:, :, ::-1] if arr.ndim == 3 else arr  # stored RGB, cv2 writes BGR
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img), list(options))
    if not ok:  # pragma: no cover - cv2 never fails on these dtypes
        raise ValueError("PNG encoding failed")
    return bytes(buf.tobytes())


def encode_array(arr: np.ndarray, encoding: str | None = None) -> dict[str, Any]:
    """Encode an array losslessly as a JSON object (PNG for images, raw otherwise).

    ``encoding`` forces one of :data:`ENCODINGS` (``png`` only for images).
    """
    import numpy as np

    arr = np.asarray(arr)
    image = _png_encodable(arr)
    encoding = encoding or ("png" if image else "raw")
    if encoding == "png" and image:
        payload = encode_png(arr)
    elif encoding == "raw":
        payload = _le_bytes(arr)
    else:
        raise ValueError(f"cannot encode a {arr.dtype} array of shape {arr.shape} as {encoding!r}")
    return {
        "dtype": arr.dtype.str.lstrip("<>|="),
        "shape": list(arr.shape),
        "encoding": encoding,
        "data": base64.b64encode(payload).decode("ascii"),
    }


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: PNG colour type -> channels: grey and RGB, the two ``encode_png`` writes
_PNG_CHANNELS = {0: 1, 2: 3}
#: rows inflated at a time by ``decode_plain_png`` before their filter bytes are checked
_PNG_ROWS_PER_BLOCK = 8


class PlainPng:
    """An unfiltered PNG inflated: its rows, each after its filter byte (0), and its header."""

    __slots__ = ("channels", "depth", "height", "rows", "width")

    def __init__(self, rows: bytes, width: int, height: int, channels: int, depth: int) -> None:
        self.rows, self.width, self.height, self.channels, self.depth = rows, width, height, channels, depth

    @property
    def stride(self) -> int:
        """Bytes of one row's pixels (its filter byte not counted)."""
        return self.width * self.channels * self.depth // 8

    def pixel_bytes(self) -> bytes:
        """The pixels row after row, without filter bytes; 16-bit samples little-endian."""
        stride, row = self.stride, self.stride + 1
        rows = self.rows
        data = b"".join([rows[at + 1 : at + row] for at in range(0, len(rows), row)])
        if self.depth == 16:  # PNG stores samples big-endian: swap each pair
            samples = array("H")
            samples.frombytes(data)
            samples.byteswap()
            data = samples.tobytes()
        assert len(data) == stride * self.height
        return data


def decode_plain_png(raw: bytes) -> np.ndarray | None:
    """The pixels (RGB order) of a PNG as ``encode_png`` writes it, with ``zlib`` alone
    (``inflate_plain_png``; None for any other PNG, ``ValueError`` for a damaged one)."""
    plain = inflate_plain_png(raw)
    if plain is None:
        return None
    import numpy as np

    pixels = np.frombuffer(plain.rows, np.uint8).reshape(plain.height, plain.stride + 1)[:, 1:]
    pixels = np.ascontiguousarray(pixels)
    out = pixels.view(">u2").astype(np.uint16) if plain.depth == 16 else pixels
    return out.reshape((plain.height, plain.width, plain.channels) if plain.channels > 1 else (plain.height, plain.width))


def inflate_plain_png(raw: bytes) -> PlainPng | None:
    """A PNG as ``encode_png`` writes it, inflated with ``zlib`` alone.

    Why: reading a log decodes every image payload, and importing cv2 for it was a tenth
    of a first ``corelnav inspect`` (issue 12). Images are written without row filters, so
    a PNG's pixels are its inflated IDAT data less one filter byte per row. Returns
    ``None`` for any other PNG (a row filter, interlacing, a palette, another bit depth:
    libpng reads those), at once for one whose zlib stream was not compressed at the
    fastest level (older logs' PNGs: level 3, with filters); raises ``ValueError`` for a
    damaged one (a chunk CRC, the zlib stream's checksum or its length disagrees).
    """
    if raw[:8] != _PNG_SIGNATURE:
        return None
    if raw[37:41] == b"IDAT" and len(raw) > 42 and raw[42] & 0xC0:
        # the zlib stream after IHDR says it was not compressed at the fastest level, as
        # encode_png compresses: an older log's PNG, with row filters; libpng reads it
        return None
    pos, idat, header = 8, [], None
    while True:
        if pos + 12 > len(raw):
            raise ValueError("corrupt PNG array payload (truncated)")
        length = int.from_bytes(raw[pos : pos + 4], "big")
        kind = raw[pos + 4 : pos + 8]
        end = pos + 8 + length
        if end + 4 > len(raw) or zlib.crc32(raw[pos + 4 : end]) != int.from_bytes(raw[end : end + 4], "big"):
            raise ValueError("corrupt PNG array payload (chunk CRC)")
        if kind == b"IHDR":
            header = raw[pos + 8 : end]
        elif kind == b"IDAT":
            idat.append(raw[pos + 8 : end])
        elif kind == b"IEND":
            break
        pos = end + 4
    if header is None or len(header) != 13:
        return None
    width, height = int.from_bytes(header[0:4], "big"), int.from_bytes(header[4:8], "big")
    depth, colour, method, filtering, interlace = header[8:13]
    channels = _PNG_CHANNELS.get(colour)
    if channels is None or depth not in (8, 16) or method or filtering or interlace:
        return None
    stride = width * channels * depth // 8
    row = stride + 1
    parts: list[bytes] = []
    try:
        inflate = zlib.decompressobj()
        tail = b"".join(idat)
        # a few rows at a time, each block's filter bytes checked: a PNG with row filters
        # (older logs) leaves at its first filtered row, before inflating the rest, which
        # libpng then inflates again
        for first in range(0, height, _PNG_ROWS_PER_BLOCK):
            block = inflate.decompress(tail, min(_PNG_ROWS_PER_BLOCK, height - first) * row)
            tail = inflate.unconsumed_tail
            if len(block) % row:
                raise ValueError("corrupt PNG array payload (size)")
            if block[::row].strip(b"\x00"):  # a row filter byte other than 0 (None)
                return None
            parts.append(block)
        rest = inflate.decompress(tail) + inflate.flush()
    except zlib.error:
        raise ValueError("corrupt PNG array payload (zlib)") from None
    if rest or not inflate.eof or sum(len(p) for p in parts) != height * row:
        raise ValueError("corrupt PNG array payload (size)")
    return PlainPng(b"".join(parts), width, height, channels, depth)


def decode_array(obj: Any) -> np.ndarray:
    """Inverse of :func:`encode_array`; also accepts an ndarray (already decoded)."""
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj
    if isinstance(obj, PackedArray):
        return obj.unpack()
    if not isinstance(obj, dict) or not {"dtype", "shape", "encoding", "data"} <= obj.keys():
        raise ValueError("array payload must be an object with dtype, shape, encoding and data")
    dtype = np.dtype(obj["dtype"]).newbyteorder("<")
    shape = tuple(int(s) for s in obj["shape"])
    raw = base64.b64decode(obj["data"], validate=True)
    if obj["encoding"] == "png":
        img = decode_plain_png(raw)
        if img is None:  # a PNG with row filters (or of another kind): libpng reads it
            import cv2

            img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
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
    return encode_array(arr.unpack() if isinstance(arr, PackedArray) else arr)


#: dtypes a payload may name for :func:`packed_array` (as ``dtype.str`` writes them, less
#: the byte order) -> item size; any other goes to numpy, which knows what it means
_PACKABLE = {f"{kind}{size}": size for kind in "ui" for size in (1, 2, 4, 8)} | {f"f{size}": size for size in (2, 4, 8)}
#: the PNG bit depth of the two image dtypes
_PNG_DEPTH = {"u1": 8, "u2": 16}
assert array("H").itemsize == 2  # PlainPng.pixel_bytes swaps 16-bit samples as "H" items


class PackedArray:
    """An array payload decoded to its little-endian bytes, without numpy: what
    ``content_digest`` hashes of the array it stands for (dtype, shape, bytes), and
    nothing else. Events read with ``packed_arrays`` (``corelnav inspect``) hold these;
    :meth:`unpack` makes the array (``engine.events.log.unpacked`` an event's)."""

    __slots__ = ("data", "dtype", "shape")

    def __init__(self, dtype: str, shape: tuple[int, ...], data: bytes) -> None:
        self.dtype, self.shape, self.data = dtype, shape, data

    def unpack(self) -> np.ndarray:
        """The array, exactly as :func:`decode_array` decodes the payload (read-only)."""
        import numpy as np

        dtype = np.dtype(self.dtype)
        arr = np.frombuffer(self.data, dtype.newbyteorder("<")).astype(dtype.newbyteorder("=")).reshape(self.shape)
        arr.flags.writeable = False
        return arr

    def __repr__(self) -> str:
        return f"PackedArray({self.dtype!r}, {self.shape!r}, {len(self.data)} bytes)"


def packed_array(obj: Any) -> Any:
    """A payload as a :class:`PackedArray`, where it is one ``encode_array`` writes (a dtype
    of :data:`_PACKABLE`; raw bytes, or an unfiltered PNG of its image's dtype and shape).
    Anything else, damage included, goes to :func:`decode_array` (numpy, cv2): its array,
    or its error, is the answer then, so reading packed refuses and digests what reading
    unpacked does."""
    if isinstance(obj, dict) and type(obj.get("shape")) is list and isinstance(obj.get("data"), str):
        dtype, shape = obj.get("dtype"), obj["shape"]
        size = _PACKABLE.get(dtype) if isinstance(dtype, str) else None
        if isinstance(dtype, str) and size is not None and all(type(n) is int and n >= 0 for n in shape):
            raw = base64.b64decode(obj["data"], validate=True)
            count = math.prod(shape)
            if obj.get("encoding") == "raw" and len(raw) == count * size:
                return PackedArray(dtype, tuple(shape), raw)
            if obj.get("encoding") == "png" and dtype in _PNG_DEPTH:
                plain = inflate_plain_png(raw)
                if (plain is not None and plain.depth == _PNG_DEPTH[dtype]
                        and list(shape) == ([plain.height, plain.width] + ([plain.channels] if plain.channels > 1 else []))):
                    return PackedArray(dtype, tuple(shape), plain.pixel_bytes())
    return decode_array(obj)


def _validate_array(obj: Any, info: ValidationInfo) -> Any:
    """An Array field's value: decoded (read-only), or packed where the validation context asks."""
    if isinstance(obj, PackedArray):
        return obj
    if isinstance(obj, dict) and info.context is not None and info.context.get("packed_arrays"):
        return packed_array(obj)
    import numpy as np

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
        "encoding": {"type": "string", "enum": list(ENCODINGS)},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
    "required": ["dtype", "shape", "encoding", "data"],
}

#: A numpy array field of an event: decoded in Python, base64 PNG/raw in JSON, read-only
#: (a :class:`PackedArray` where read with ``packed_arrays``). Its runtime annotation is
#: ``Any`` so that defining the events imports no numpy; the validator and the schema
#: are what pydantic uses of it.
if TYPE_CHECKING:
    Array = Annotated[
        np.ndarray,
        PlainValidator(_validate_array),
        PlainSerializer(_serialize_array, when_used="json"),
        WithJsonSchema(ARRAY_JSON_SCHEMA),
    ]
else:
    Array = Annotated[
        Any,
        PlainValidator(_validate_array),
        PlainSerializer(_serialize_array, when_used="json"),
        WithJsonSchema(ARRAY_JSON_SCHEMA),
    ]


# --------------------------------------------------------------------------- digests


@lru_cache(maxsize=4096)
def _key_bytes(key: str) -> bytes:
    """``canonical_json`` of a dict key and the colon after it (keys are mostly field names)."""
    return json.dumps(key).encode() + b":"


def _str_bytes(value: str) -> bytes:
    """``json.dumps(value)`` as bytes; printable ASCII without quotes or backslashes (nearly
    every string of an event) is quoted as it is, which is exactly what ``json.dumps`` writes."""
    if value.isascii() and value.isprintable() and '"' not in value and "\\" not in value:
        return b'"' + value.encode("ascii") + b'"'
    return json.dumps(value).encode()


def _array_bytes(arr: np.ndarray) -> np.ndarray:
    """The array's little-endian bytes as a contiguous array (hashlib reads its buffer: no copy
    where it is already contiguous and little-endian, as every decoded array is)."""
    import numpy as np

    data = np.ascontiguousarray(arr)
    return data if data.dtype.byteorder != ">" else data.astype(data.dtype.newbyteorder("<"))


def _digest_parts(value: Any, out: list[Any]) -> None:
    """The bytes decoded content is hashed as, in order, appended to ``out``: arrays by
    dtype/shape/bytes, the rest canonically (scalars: exactly the bytes ``canonical_json``
    gives them). Collected, not hashed one by one: an event's hundreds of small pieces
    go to the hash in a few calls (a frame's digest took a millisecond, issue 12)."""
    if value is None:
        out.append(b"null")
    elif value is True:
        out.append(b"true")
    elif value is False:
        out.append(b"false")
    elif type(value) is int:
        out.append(str(value).encode())
    elif type(value) is float:
        if not math.isfinite(value):
            raise ValueError(f"non-finite float {value!r} cannot be stored canonically")
        out.append(repr(0.0 if value == 0.0 else value).encode())
    elif type(value) is str:
        out.append(_str_bytes(value))
    elif isinstance(value, dict):  # (an array is never a dict, list or tuple: their order does not matter)
        out.append(b"{")
        for k in sorted(value):
            out.append(_key_bytes(str(k)))  # = canonical_json of a string key, then ":"
            _digest_parts(value[k], out)
        out.append(b"}")
    elif isinstance(value, list | tuple):
        out.append(b"[")
        for v in value:
            _digest_parts(v, out)
            out.append(b",")
        out.append(b"]")
    elif type(value) is PackedArray:  # hashed as the array it stands for
        out.append(b"A" + value.dtype.encode() + repr(value.shape).encode())
        out.append(value.data)
    elif (np_ := _numpy()) is not None and isinstance(value, np_.ndarray):
        out.append(b"A" + value.dtype.str.lstrip("<>|=").encode() + repr(tuple(value.shape)).encode())
        out.append(_array_bytes(value))
    else:
        out.append(canonical_json(value).encode())


def content_digest(values: Any, h: Any = None) -> Any:
    """Return an updated sha256 over decoded content (see module docstring)."""
    h = h if h is not None else hashlib.sha256()
    parts: list[Any] = []
    _digest_parts(values, parts)
    small: list[bytes] = []
    for part in parts:
        if type(part) is bytes:
            small.append(part)
            continue
        if small:  # the bytes before an array, in one call
            h.update(b"".join(small))
            small.clear()
        h.update(part)
    if small:
        h.update(b"".join(small))
    return h
