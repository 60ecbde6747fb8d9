"""A log's messages as stored, without decoding them: the fast path of a what-if fork.

Why: a fork needs the parent's events up to its tick *as they are in the file* (they are
copied into the fork's log byte for byte), but decodes only the few ticks after the
snapshot it starts from. ``read_log`` decodes every PNG frame and validates every
model (seconds for a 600-tick log); this module walks the MCAP records directly
(``struct`` over the file's bytes, chunks decompressed with zstd or lz4), which takes
milliseconds.

It reads only what CoRelNav writes, and only intact files: any record it does not
expect, a bad chunk CRC, or a file without its ``DataEnd`` record raises
``RawLogUnavailable``, and the caller falls back to ``read_log`` (which recovers what a
damaged file still holds). The record layout is the MCAP specification's
(https://mcap.dev/spec): ``opcode u8, length u64, body``; strings and byte arrays are
length-prefixed little-endian.
"""

from __future__ import annotations

import hashlib
import json
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache, cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from engine.events.base import Event

MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _CHUNK_INDEX, _METADATA, _DATA_END = 2, 3, 4, 5, 6, 8, 12, 15
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed_size, uncompressed_crc
_FOOTER_BODY = struct.Struct("<QQI")  # summary_start, summary_offset_start, summary_crc
#: the Footer record (opcode, length, body) before the closing magic
_FOOTER_SIZE = 1 + 8 + _FOOTER_BODY.size


class RawLogUnavailable(ValueError):
    """The file is not an intact CoRelNav MCAP log this fast path can read (use ``read_log``)."""


@dataclass(frozen=True)
class RawMessage:
    """One stored message: its channel's topic and schema, and its bytes unchanged."""

    topic: str
    schema_name: str
    schema: bytes
    data: bytes
    log_time: int
    publish_time: int
    sequence: int

    @cached_property
    def header(self) -> dict[str, Any]:
        """The message's JSON, parsed (no array decoding, no validation)."""
        obj = json.loads(self.data)
        if not isinstance(obj, dict):
            raise RawLogUnavailable(f"{self.topic}: a message is not a JSON object")
        return obj

    @cached_property
    def type_name(self) -> str:
        return self.topic.rsplit("/", 1)[-1]

    @property
    def tick(self) -> int:
        return int(self.header["tick"])


@dataclass
class RawLog:
    """The event messages of an intact log, in file (= sequence) order."""

    path: str
    messages: list[RawMessage]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    _decoded: dict[int, Event] = field(default_factory=dict, repr=False)
    _keys: dict[int, str] = field(default_factory=dict, repr=False)

    def event(self, i: int) -> Event:
        """Message ``i`` decoded (and upcast) exactly as ``read_log`` decodes it; cached."""
        e = self._decoded.get(i)
        if e is None:
            from engine.events.log import decode_event

            try:
                e = self._decoded[i] = decode_event(self.messages[i].data)
            except ValueError as why:  # JSON, validation, a schema version this corelnav does not know
                first = str(why).splitlines()[0] if str(why) else type(why).__name__
                raise RawLogUnavailable(f"message {i} ({self.messages[i].type_name}) does not decode: {first}") from None
        return e

    def events(self, lo: int, hi: int) -> list[Event]:
        return [self.event(i) for i in range(lo, hi)]

    def where(self, types: Sequence[str], lo: int = 0, hi: int | None = None) -> list[Event]:
        """The decoded events of the named types among messages ``lo..hi`` (others untouched)."""
        names = set(types)
        end = len(self.messages) if hi is None else hi
        return [self.event(i) for i in range(lo, end) if self.messages[i].type_name in names]

    def recorded_answers(self) -> list[RecordedAnswer]:
        """The log's ``ModelResponded`` messages for a gateway, each decoded when served."""
        return [RecordedAnswer(self, i) for i, m in enumerate(self.messages) if m.type_name == "ModelResponded"]

    def raw_key(self, n: int) -> str:
        """SHA-256 of the first ``n`` messages as stored (``raw_digest_update``)."""
        return self.raw_keys([n])[n]

    def raw_keys(self, points: Sequence[int]) -> dict[int, str]:
        """``raw_key(n)`` for every ``n`` in ``points``, in one pass (remembered for the next call)."""
        want = set(points) - set(self._keys)
        if want:
            h = hashlib.sha256()
            self._keys.setdefault(0, h.hexdigest())
            for i, m in enumerate(self.messages[: max(want)]):
                raw_digest_update(h, m.topic, m.data)
                if i + 1 in want:
                    self._keys[i + 1] = h.hexdigest()
        return {n: self._keys[n] for n in points}

    @staticmethod
    def from_events(path: str, events: Sequence[Event]) -> RawLog:
        """A log read by ``read_log`` (a damaged file), its events re-encoded as a writer would."""
        from engine.events.log import schema_for

        counters: dict[str, int] = {}
        msgs: list[RawMessage] = []
        for e in events:
            n = counters.get(e.source, 0)
            counters[e.source] = n + 1
            msgs.append(RawMessage(f"/corelnav/{type(e).__name__}", f"corelnav.{type(e).__name__}", schema_for(type(e)),
                                   e.model_dump_json().encode(), e.seq + 1, e.stamp_ns if e.stamp_ns is not None else e.seq + 1,
                                   n % (2**32)))
        raw = RawLog(path, msgs)
        raw._decoded.update(enumerate(events))
        return raw


@dataclass(frozen=True, eq=False)
class RecordedAnswer:
    """Message ``index`` of ``raw``, a ``ModelResponded``: its request key from the message's
    JSON, the event itself decoded on :meth:`answer` (``engine.gateway.RecordedAnswer``)."""

    raw: RawLog
    index: int

    @property
    def key(self) -> str:
        return str(self.raw.messages[self.index].header["key"])

    def answer(self) -> Any:
        return self.raw.event(self.index)


def raw_digest_update(h: Any, topic: str, data: bytes) -> None:
    """Feed one stored message into a hash of the file's bytes (what binds a snapshot to a log).

    Unlike the run's digest (decoded content), this changes with the encoding: a cache
    keyed on it is never used for a file whose bytes differ, which is what a cache needs.
    """
    t = topic.encode()
    h.update(_U32.pack(len(t)) + t + _U64.pack(len(data)))
    h.update(data)


def _string(buf: memoryview, at: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, at)
    return bytes(buf[at + 4: at + 4 + n]).decode(), at + 4 + n


def _string_map(buf: memoryview, at: int, end: int) -> dict[str, str]:
    """A ``Map<string, string>``: its byte length, then key and value strings."""
    (n,) = _U32.unpack_from(buf, at)
    at, stop = at + 4, at + 4 + n
    if stop > end:
        raise RawLogUnavailable("a metadata record is cut off")
    out: dict[str, str] = {}
    while at < stop:
        key, at = _string(buf, at)
        out[key], at = _string(buf, at)
    if at != stop:
        raise RawLogUnavailable("a metadata record's map overruns it")
    return out


def _check_summary(buf: memoryview, data_end: int, chunks: list[int]) -> None:
    """The file's Footer follows ``DataEnd`` and points at a summary section whose CRC
    holds and whose chunk index names exactly the chunks read (``chunks``: their offsets).

    The mcap library's indexed reader reads the summary before any message, and reads
    the chunks its index names, where the index says they are: a log whose summary is
    missing or damaged, or whose chunks are not those the index names, is one it reads
    otherwise than a walk of the records does, so this reader refuses it (the caller
    falls back to the library).
    """
    at = len(buf) - len(MCAP_MAGIC) - _FOOTER_SIZE
    if at < data_end or buf[at] != _FOOTER or _U64.unpack_from(buf, at + 1)[0] != _FOOTER_BODY.size:
        raise RawLogUnavailable("no Footer record before the closing magic")
    start, _offsets, crc = _FOOTER_BODY.unpack_from(buf, at + 9)
    if crc and zlib.crc32(buf[start: at + 9 + 16]) != crc:
        raise RawLogUnavailable("the summary section fails its CRC")
    indexed, pos = [], start
    while pos < at:
        op = buf[pos]
        (length,) = _U64.unpack_from(buf, pos + 1)
        if op == _CHUNK_INDEX:
            indexed.append(_U64.unpack_from(buf, pos + 9 + 16)[0])  # after message_start_time, message_end_time
        pos += 9 + length
    if pos != at or indexed != chunks:
        raise RawLogUnavailable("the chunk index does not name the chunks the file holds")


@cache
def _zstd() -> Any:
    import zstandard

    return zstandard.ZstdDecompressor()


def _decompress(kind: str, data: bytes, size: int) -> bytes:
    if kind == "":
        return data
    if kind == "zstd":
        out: bytes = _zstd().decompress(data, max_output_size=size)
        return out
    if kind == "lz4":
        import lz4.frame

        out = lz4.frame.decompress(data)
        return out
    raise RawLogUnavailable(f"chunk compression {kind!r}")


class _Scanner:
    """Walks records, keeping schemas, channels and the event messages in order."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.schemas: dict[int, tuple[str, bytes]] = {}
        self.channels: dict[int, tuple[str, int]] = {}
        self.messages: list[RawMessage] = []
        self.metadata: dict[str, dict[str, str]] = {}
        #: where each chunk record starts, in file order (``_check_summary`` holds them to the index)
        self.chunks: list[int] = []

    def records(self, buf: memoryview, at: int, end: int, top: bool) -> int:
        """Parse records in ``buf[at:end]``; returns the offset after ``DataEnd`` (top level) or ``end``."""
        while at < end:
            if at + 9 > end:
                raise RawLogUnavailable("a record is cut off")
            op = buf[at]
            (length,) = _U64.unpack_from(buf, at + 1)
            body, at = at + 9, at + 9 + length
            if at > end:
                raise RawLogUnavailable("a record is cut off")
            if op == _MESSAGE:
                self._message(buf, body, at)
            elif op == _CHUNK and top:
                self._chunk(buf, body, at)
            elif op == _SCHEMA:
                (sid,) = _U16.unpack_from(buf, body)
                name, p = _string(buf, body + 2)
                _enc, p = _string(buf, p)
                (n,) = _U32.unpack_from(buf, p)
                self.schemas[sid] = (name, bytes(buf[p + 4: p + 4 + n]))
            elif op == _CHANNEL:
                cid, sid = struct.unpack_from("<HH", buf, body)
                topic, _p = _string(buf, body + 4)
                self.channels[cid] = (topic, sid)
            elif op == _METADATA and top:
                name, p = _string(buf, body)
                self.metadata[name] = _string_map(buf, p, at)
            elif op == _DATA_END and top:
                return at
        if top:
            raise RawLogUnavailable("no DataEnd record (the file was cut off)")
        return at

    def _message(self, buf: memoryview, body: int, end: int) -> None:
        cid, seq, log_time, publish_time = _MSG_HEAD.unpack_from(buf, body)
        ch = self.channels.get(cid)
        if ch is None:
            raise RawLogUnavailable("a message before its channel")
        topic, sid = ch
        if not topic.startswith(self.prefix):
            return  # not an event (e.g. a channel another tool added)
        name, schema = self.schemas.get(sid, ("", b""))
        self.messages.append(RawMessage(topic, name, schema, bytes(buf[body + _MSG_HEAD.size: end]), log_time, publish_time, seq))

    def _chunk(self, buf: memoryview, body: int, end: int) -> None:
        _start, _stop, size, crc = _CHUNK_HEAD.unpack_from(buf, body)
        kind, p = _string(buf, body + _CHUNK_HEAD.size)
        (n,) = _U64.unpack_from(buf, p)
        if p + 8 + n != end:
            raise RawLogUnavailable("a chunk's records do not fill it")
        self.chunks.append(body - 9)
        data = _decompress(kind, bytes(buf[p + 8: p + 8 + n]), size)
        if len(data) != size or (crc and zlib.crc32(data) != crc):
            raise RawLogUnavailable("a chunk fails its CRC")
        inner = memoryview(data)
        self.records(inner, 0, len(inner), top=False)


def read_raw(path: str | Path, topic_prefix: str = "/corelnav/") -> RawLog:
    """The event messages of an intact log, undecoded; ``RawLogUnavailable`` otherwise."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise RawLogUnavailable(f"{p}: {e.strerror or e}") from None
    if not data.startswith(MCAP_MAGIC) or not data.endswith(MCAP_MAGIC):
        raise RawLogUnavailable(f"{p}: not a complete MCAP file")
    buf = memoryview(data)
    scan = _Scanner(topic_prefix)
    try:
        _check_summary(buf, scan.records(buf, len(MCAP_MAGIC), len(buf) - len(MCAP_MAGIC), top=True), scan.chunks)
    except (struct.error, UnicodeDecodeError, zlib.error, ValueError) as e:
        if isinstance(e, RawLogUnavailable):
            raise
        raise RawLogUnavailable(f"{p}: {type(e).__name__}: {e}") from None
    except Exception as e:  # a decompressor's own error type
        raise RawLogUnavailable(f"{p}: {type(e).__name__}: {e}") from None
    msgs = scan.messages
    if any(b.log_time <= a.log_time for a, b in zip(msgs, msgs[1:], strict=False)):
        raise RawLogUnavailable(f"{p}: messages are not in log-time order")
    return RawLog(str(p), msgs, scan.metadata)


__all__ = ["RawLog", "RawLogUnavailable", "RawMessage", "RecordedAnswer", "raw_digest_update", "read_raw"]
