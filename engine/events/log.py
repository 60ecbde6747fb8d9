"""The MCAP event log: one message per event, one channel per event type.

Writer
    Each event type gets a ``jsonschema`` schema generated from its model and a
    ``json``-encoded channel ``/corelnav/<Type>``, so any MCAP reader (Foxglove,
    ``@mcap/core``, ``rerun mcap convert``) decodes every message without our code.
    ``log_time`` is the logical clock (``seq + 1``, strictly increasing), ``publish_time``
    the source clock where one exists, ``sequence`` a per-source counter. The caller
    ``flush()``-es once per tick, which closes the chunk: a crash loses at most the
    tick in flight. Engine version, mission name, seed and preset go into a metadata
    record; the full mission and policy config are in ``MissionStarted``.

Reader
    ``read_log`` reads an intact file with ``engine.events.rawlog`` (the records walked
    with ``struct``, every chunk's CRC and the summary's checked: the mcap library is
    not imported, a fifteenth of a first ``corelnav inspect``, issue 12). Any other file
    goes to the mcap library: its indexed reader, and where that fails a streaming
    recovery path for files cut off by a crash (or corrupted), which returns every event
    of the complete chunks and a ``LogReport`` saying how many bytes were lost. It
    raises ``LogError`` (one clear line) only when nothing of the file is an MCAP log
    (missing, empty, wrong magic).
"""

from __future__ import annotations

import hashlib
import json
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ValidationError

from engine.events.base import Event
from engine.events.codec import PackedArray
from engine.events.rawlog import RawMessage, raw_digest_update, read_raw
from engine.events.types import EVENT_BY_NAME, validate_event
from engine.events.upcast import SchemaVersionError, upcast
from engine.outputs import AtomicOutput

if TYPE_CHECKING:
    from mcap.records import Channel, Message

MCAP_MAGIC = b"\x89MCAP0\r\n"
TOPIC_PREFIX = "/corelnav/"
PROFILE = "corelnav"


class LogError(ValueError):
    """A file that is not a readable CoRelNav log (message: one line naming the file)."""


@dataclass
class LogReport:
    path: str
    events: int = 0
    truncated: bool = False
    recovered: bool = False
    bytes_total: int = 0
    bytes_discarded: int = 0
    error: str | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    #: what is wrong with the file, if anything: ``cut`` (it ends mid-record: a crash),
    #: ``corrupt`` (a bad CRC or an undecodable message with data after it), ``newer``
    #: (an event of a schema version this corelnav does not know: upgrade), or
    #: ``unknown_type`` (an event type this corelnav does not know)
    damage: Literal["none", "cut", "corrupt", "newer", "unknown_type"] = "none"
    #: sequence problems among the events read (``check_sequence``)
    integrity: list[str] = field(default_factory=list)

    @property
    def intact(self) -> bool:
        return self.damage == "none" and not self.truncated and not self.integrity

    def to_dict(self) -> dict[str, Any]:
        return {
            "events": self.events,
            "truncated": self.truncated,
            "recovered_events": self.events if self.recovered else 0,
            "bytes_total": self.bytes_total,
            "bytes_discarded": self.bytes_discarded,
            "error": self.error,
            "damage": self.damage,
            "integrity": list(self.integrity),
        }


@cache
def schema_for(cls: type[Event]) -> bytes:
    schema = cls.model_json_schema(mode="serialization")
    schema["$comment"] = f"corelnav event {cls.__name__} schema v{cls.SCHEMA_VERSION}"
    return json.dumps(schema, sort_keys=True).encode()


class LogWriter:
    """Append-only MCAP writer for events (strictly increasing ``seq``).

    The log is written through :class:`engine.outputs.AtomicOutput`: ``PATH.partial``
    under an exclusive lock, renamed to ``PATH`` by ``close()``; ``inputs`` are files the
    log must never overwrite (the mission, a parent log). Raises ``OutputError``.
    """

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, chunk_size: int = 4 * 1024 * 1024,
                 inputs: Iterable[str | Path] = ()):
        from mcap.writer import CompressionType, Writer  # here: reading a log needs no writer

        self._out = AtomicOutput(path, inputs)
        self.path = self._out.path
        self._file: IO[bytes] = self._out.file
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="corelnav")
        self._channels: dict[str, int] = {}
        self._source_seq: dict[str, int] = {}
        self._last_seq = -1
        self._closed = False
        #: SHA-256 of the messages as written (``raw_digest_update``): the key of a snapshot
        self._raw = hashlib.sha256()
        self._copyable: dict[str, tuple[bytes, bool]] = {}
        if metadata:
            self._writer.add_metadata("corelnav", {k: str(v) for k, v in metadata.items()})

    def _channel(self, cls: type[Event]) -> int:
        name = cls.__name__
        ch = self._channels.get(name)
        if ch is None:
            sid = self._writer.register_schema(name=f"corelnav.{name}", encoding="jsonschema", data=schema_for(cls))
            ch = self._writer.register_channel(
                topic=TOPIC_PREFIX + name, message_encoding="json", schema_id=sid, metadata={"schema_version": str(cls.SCHEMA_VERSION)}
            )
            self._channels[name] = ch
        return ch

    def append(self, event: Event) -> None:
        if self._closed:
            raise LogError(f"{self.path}: log already closed")
        if event.seq <= self._last_seq:
            raise ValueError(f"event seq {event.seq} not after {self._last_seq}")
        self._last_seq = event.seq
        n = self._source_seq.get(event.source, 0)
        self._source_seq[event.source] = n + 1
        log_time = event.seq + 1
        data = event.model_dump_json().encode()
        self._writer.add_message(
            self._channel(type(event)),
            log_time=log_time,
            data=data,
            publish_time=event.stamp_ns if event.stamp_ns is not None else log_time,
            sequence=n % (2**32),
        )
        raw_digest_update(self._raw, TOPIC_PREFIX + type(event).__name__, data)

    def can_copy(self, message: RawMessage) -> bool:
        """Whether a stored message is an event of this corelnav's schema (then ``append_raw`` takes it)."""
        known = self._copyable.get(message.topic)
        if known is not None and known[0] is message.schema:  # the messages of one channel share their schema's bytes
            return known[1]
        cls = EVENT_BY_NAME.get(message.type_name)
        ok = cls is not None and message.topic == TOPIC_PREFIX + cls.__name__ and message.schema == schema_for(cls)
        self._copyable[message.topic] = (message.schema, ok)
        return ok

    def append_raw(self, message: RawMessage) -> None:
        """Append a message already encoded by a writer (a fork's prefix, copied byte for byte).

        Its ``log_time`` (``seq + 1``), ``publish_time`` and ``sequence`` are kept, so the
        copy reads back as the same event in the same place; ``set_source_counters`` must
        follow a run of copies (the writer does not parse them to learn their sources).
        """
        if self._closed:
            raise LogError(f"{self.path}: log already closed")
        if not self.can_copy(message):
            raise ValueError(f"{message.topic}: not an event of this corelnav's schema; decode and append it instead")
        seq = message.log_time - 1
        if seq <= self._last_seq:
            raise ValueError(f"event seq {seq} not after {self._last_seq}")
        self._last_seq = seq
        self._writer.add_message(self._channel(EVENT_BY_NAME[message.type_name]), log_time=message.log_time, data=message.data,
                                 publish_time=message.publish_time, sequence=message.sequence)
        raw_digest_update(self._raw, message.topic, message.data)

    def set_source_counters(self, counters: dict[str, int]) -> None:
        """The per-source message counts so far (after ``append_raw``)."""
        self._source_seq = dict(counters)

    def source_counters(self) -> dict[str, int]:
        return dict(self._source_seq)

    def raw_key(self) -> str:
        """SHA-256 of every message written so far, as stored (``RawLog.raw_key`` of the file)."""
        return self._raw.copy().hexdigest()

    def flush(self) -> None:
        """Close the open chunk and push it to disk (once per tick)."""
        if not self._closed:
            self._writer.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._out.commit()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: the validation context of a read with packed arrays (``read_log(packed_arrays=True)``)
_PACKED = {"packed_arrays": True}


def decode_event(data: bytes, packed_arrays: bool = False) -> Event:
    """Decode one message (JSON) into the current event model, upcasting old versions
    (``packed_arrays``: its arrays as ``PackedArray``, see ``read_log``)."""
    obj = json.loads(data)
    if not isinstance(obj, dict):
        raise ValueError("event message is not a JSON object")
    obj = upcast(obj)
    return validate_event(obj, _PACKED if packed_arrays else None)


def unpacked(event: Event) -> Event:
    """``event`` with every ``PackedArray`` in it, at any depth, made the array it stands for
    (a read with packed arrays, then folded: the same event ``read_log`` gives without them)."""
    out: Event = _unpacked(event)
    return out


def _unpacked(value: Any) -> Any:
    """``value`` with its ``PackedArray``s unpacked; the very object where it holds none."""
    if isinstance(value, PackedArray):
        return value.unpack()
    if isinstance(value, BaseModel):
        update = {name: new for name, old in value if (new := _unpacked(old)) is not old}
        return value.model_copy(update=update) if update else value
    if isinstance(value, list | tuple):
        items = [_unpacked(v) for v in value]
        if all(a is b for a, b in zip(items, value, strict=True)):
            return value
        return items if isinstance(value, list) else tuple(items)
    if isinstance(value, dict):
        entries = {k: _unpacked(v) for k, v in value.items()}
        return entries if any(entries[k] is not v for k, v in value.items()) else value
    return value


def _check_header(path: Path) -> int:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise LogError(f"{path}: log file not found") from None
    if path.is_dir():
        raise LogError(f"{path}: is a directory, expected an .mcap log")
    if size == 0:
        raise LogError(f"{path}: log file is empty")
    with open(path, "rb") as f:
        magic = f.read(len(MCAP_MAGIC))
    if magic != MCAP_MAGIC[: len(magic)] or len(magic) < len(MCAP_MAGIC):
        raise LogError(f"{path}: not an MCAP file (bad magic bytes)")
    return size


#: (event, MCAP log_time, MCAP per-source sequence) in file order
Stamped = tuple[Event, int, int]


def _intact(path: Path, report: LogReport, packed: bool) -> list[Stamped] | None:
    """The events of an intact file (``rawlog.read_raw``), or None: then the mcap library
    reads it and says what is wrong (a file this reader refuses, or a message that does
    not decode, is read again there, so the report is the one it always was)."""
    try:
        raw = read_raw(path, TOPIC_PREFIX)
        stamped = [(decode_event(m.data, packed), m.log_time, m.sequence) for m in raw.messages]
    except Exception:
        return None
    report.metadata.update(raw.metadata)
    return stamped


def _indexed(path: Path, report: LogReport, packed: bool) -> list[Stamped]:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    events: list[Stamped] = []
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)  # a flipped bit is damage, never data
        summary = reader.get_summary()
        if summary is None:
            raise McapError("no summary")
        for name, md in _metadata(reader):
            report.metadata[name] = md
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.topic.startswith(TOPIC_PREFIX):  # other channels (e.g. a Foxglove export) are not events
                events.append((decode_event(message.data, packed), message.log_time, message.sequence))
    return events


def _metadata(reader: Any) -> Iterator[tuple[str, dict[str, str]]]:
    try:
        for md in reader.iter_metadata():
            yield md.name, dict(md.metadata)
    except Exception:  # metadata is a convenience; events are the truth
        return


def _classify(e: BaseException, path: Path, offset: int) -> Literal["cut", "corrupt", "newer", "unknown_type"]:
    """Why reading stopped: a cut file, damaged bytes, or events from a newer corelnav."""
    if isinstance(e, SchemaVersionError):
        return "newer" if "newer" in str(e) else "unknown_type"
    if isinstance(e, EOFError | struct.error) or type(e).__name__ == "EndOfFile":
        return "cut"
    text = str(e).lower()
    if "crc" in text or isinstance(e, ValidationError | json.JSONDecodeError | UnicodeDecodeError):
        return "corrupt"
    try:
        remaining = path.stat().st_size - offset
    except OSError:
        remaining = 0
    # a record that cannot be parsed with plenty of file after it is damage, not a cut
    return "corrupt" if remaining > 64 else "cut"


def _recover(path: Path, report: LogReport, packed: bool) -> list[Stamped]:
    """Stream records; keep every complete, CRC-valid chunk; stop at the first bad byte."""
    from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    events: list[Stamped] = []
    channels: dict[int, Channel] = {}
    good_offset = 0
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    pending: list[Stamped] = []
                    for sub in breakup_chunk(record, validate_crc=True):
                        if isinstance(sub, Channel):
                            channels[sub.id] = sub
                        elif isinstance(sub, Message) and _is_event(channels, sub):
                            pending.append((decode_event(sub.data, packed), sub.log_time, sub.sequence))
                    events.extend(pending)
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and _is_event(channels, record):
                    events.append((decode_event(record.data, packed), record.log_time, record.sequence))
                elif isinstance(record, Schema):
                    pass
                elif isinstance(record, DataEnd | Footer):
                    good_offset = report.bytes_total  # the summary after DataEnd is not lost data
                    break
                good_offset = f.tell()
        except Exception as e:  # whatever stopped the stream: classified, never raised
            report.error = f"{type(e).__name__}: {e}".splitlines()[0][:200]
            report.damage = _classify(e, path, good_offset)
    report.bytes_discarded = max(0, report.bytes_total - good_offset)
    return events


def check_sequence(stamped: list[Stamped]) -> list[str]:
    """Sequence problems among events in file order (at most 20 named).

    A CoRelNav log numbers its events ``seq = 0, 1, 2, ...`` in file order, with MCAP
    ``log_time = seq + 1`` and a per-source MCAP ``sequence`` counting 0, 1, 2, ... per
    ``source``. A duplicated, missing or swapped event, or one copied from another log,
    breaks at least one of these.
    """
    problems: list[str] = []
    per_source: dict[str, int] = {}
    expected = stamped[0][0].seq if stamped else 0
    for event, log_time, sequence in stamped:
        name = type(event).__name__
        if event.seq != expected:
            kind = "duplicated" if event.seq < expected else "missing"
            problems.append(f"seq {event.seq} ({name}, tick {event.tick}) where seq {expected} was expected: "
                            f"{'an event is ' + kind if kind == 'duplicated' else 'events are missing or out of order'}")
            expected = max(expected, event.seq)
        if log_time != event.seq + 1:
            problems.append(f"seq {event.seq} ({name}): MCAP log_time {log_time} is not seq + 1")
        want = per_source.get(event.source, 0)
        if sequence != want % (2**32):
            problems.append(f"seq {event.seq} ({name}): source {event.source!r} message {sequence} where {want} was expected")
        per_source[event.source] = sequence + 1
        expected += 1
        if len(problems) >= 20:
            problems.append("… (more problems not listed)")
            break
    return problems


def _is_event(channels: dict[int, Channel], msg: Message) -> bool:
    ch = channels.get(msg.channel_id)
    return ch is None or ch.topic.startswith(TOPIC_PREFIX)


def read_log(path: str | Path, packed_arrays: bool = False) -> tuple[list[Event], LogReport]:
    """Every event of the log in sequence order, and a report of what was recovered.

    ``packed_arrays``: leave each array a ``PackedArray`` (``engine.events.codec``), its
    decoded bytes, where numpy is not needed to have them: the events then digest,
    compare and summarize as ever, but hold no array to compute with (``unpacked``
    makes them). ``corelnav inspect`` reads so: no numpy for a log this version wrote.
    """
    p = Path(path)
    size = _check_header(p)
    report = LogReport(path=str(p), bytes_total=size)
    intact = _intact(p, report, packed_arrays)
    try:
        stamped = intact if intact is not None else _indexed(p, report, packed_arrays)
    except Exception:
        report.truncated = True
        report.recovered = True
        stamped = _recover(p, report, packed_arrays)
        if report.damage == "none":
            report.damage = "cut"
    report.integrity = check_sequence(stamped)
    events = [e for e, _, _ in stamped]
    events.sort(key=lambda e: e.seq)
    report.events = len(events)
    return events, report


def log_digest(events: Iterable[Event]) -> str:
    """The run's identity: SHA-256 over the SHA-256 of every event's decoded content, in order.

    A hash list rather than one hash over the whole stream, so that a run's digest can be
    resumed from the per-event digests a snapshot keeps (a what-if fork copies its
    parent's prefix without decoding it) and still be a digest of decoded content.
    """
    return digest_of(e.content_digest() for e in events)


def digest_of(event_digests: Iterable[bytes]) -> str:
    """The run's digest from its events' content digests (``Event.content_digest``)."""
    h = hashlib.sha256()
    for d in event_digests:
        h.update(d)
    return h.hexdigest()
