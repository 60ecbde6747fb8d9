"""ROS 2 bags as they come: any storage, any type-name style, definitions checked.

A robot team's bags are recorded by whatever their stack runs — ``ros2 bag record`` of
some distribution, Foxglove, a custom logger — so this module reads them without
assuming rosbags wrote them:

* a rosbag2 folder (``metadata.yaml``, storage ``mcap`` or ``sqlite3``), through
  ``rosbags.rosbag2.Reader``;
* a single MCAP file, whatever its name or suffix (``.mcap``, ``.bag``, none), through
  the ``mcap`` library directly. rosbags' Reader picks a single file's storage by its
  suffix (``.mcap``, ``.db3``) and refuses any other; and it cannot read a truncated
  file, which is what a recorder that lost power leaves. A file without a valid
  summary is read record by record: every complete chunk's messages come out, sorted
  by log time, and reading stops at the cut without an error;
* a single SQLite3 file (``.db3`` or any name), read with the standard library from
  rosbag2's documented tables (``topics``, ``messages`` and, when present,
  ``message_definitions``): rosbags can read a lone ``.db3``, but only under that suffix
  and only for the definition encodings it knows.

Type names are normalised to ``pkg/msg/Type`` (:func:`full_type_name`): ROS 1 style
``pkg/Type`` names are common in MCAP schemas written by other tools.

A bag carries the definitions its publishers used. :meth:`BagSource.decoder` compares
them, field by field, with the engine's (:func:`adapters.robot.messages.typestore`):
identical definitions decode with the engine's types; compatible ones (another integer
width, a bounded sequence, an extra field, ...) decode with a typestore built from the
bag's own definitions, so the bytes are read the way they were written; incompatible ones
raise :class:`DefinitionError` naming the topic, the field and both types, instead of
decoding garbage or crashing mid-ingest.
"""

from __future__ import annotations

import io
import os
import re
import sqlite3
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"

#: ``rosbags.interfaces.Nodetype`` (an IntEnum) by value, so that this module imports
#: without the robot extra; tests check they agree
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4

_IDENT = r"[A-Za-z][A-Za-z0-9_]*"
_SHORT = re.compile(rf"({_IDENT})/({_IDENT})")
_FULL = re.compile(rf"({_IDENT})/(msg|srv|action)/({_IDENT})")
_SEPARATOR = re.compile(r"={3,}[ \t]*")
_MSG_HEADER = re.compile(r"MSG:[ \t]*(\S+)[ \t]*")

#: primitive families: a field may change width or signedness inside its family and still
#: be read by consumers that go through ``int()``, ``float()`` or ``np.asarray``
_FAMILY = {
    **{t: "integer" for t in ("bool", "byte", "char", "int8", "uint8", "int16", "uint16",
                              "int32", "uint32", "int64", "uint64")},
    **{t: "float" for t in ("float32", "float64", "float128")},
    **{t: "string" for t in ("string", "wstring")},
}

#: types the empty rosbags store already holds (fixed by ROS 2 itself)
_BUILTIN_TYPES = ("builtin_interfaces/msg/Time", "builtin_interfaces/msg/Duration")


class BagError(ValueError):
    """A bag that cannot be read at all; the message is one line naming the path and the problem."""


class DefinitionError(BagError):
    """A topic whose embedded definition the engine cannot decode its messages with.

    The message is one line naming the topic, the field path and both types, so that
    whoever recorded the bag knows which publisher's message changed and how.
    """


def full_type_name(name: str) -> str:
    """``pkg/msg/Type`` for ``pkg/Type`` (ROS 1 style) or ``pkg/msg/Type``.

    ``pkg/srv/Type`` and ``pkg/action/Type`` are kept as they are; anything else (no
    package, more parts, characters ROS names cannot have) is a ``ValueError``, so a
    type name is never silently guessed.
    """
    if _FULL.fullmatch(name):
        return name
    m = _SHORT.fullmatch(name)
    if m:
        return f"{m.group(1)}/msg/{m.group(2)}"
    raise ValueError(f"not a ROS type name: {name!r} (expected pkg/Type or pkg/msg/Type)")


def _full_or_raw(name: str) -> str:
    """The full name where ``name`` is a ROS type name, else ``name`` (then no decoder matches it)."""
    try:
        return full_type_name(name)
    except ValueError:
        return name


def _head(path: Path) -> bytes:
    with path.open("rb") as f:
        return f.read(len(SQLITE_MAGIC))


def is_bag(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` looks like a bag :func:`open_bag` reads: a folder with
    ``metadata.yaml``, or a file starting with the MCAP or SQLite3 magic (its name and
    suffix do not matter: recorders and people name bags freely)."""
    p = Path(path)
    try:
        if p.is_dir():
            return (p / "metadata.yaml").is_file()
        head = _head(p)
    except OSError:
        return False
    return head.startswith(MCAP_MAGIC) or head == SQLITE_MAGIC


@dataclass(frozen=True)
class BagConnection:
    """One topic of a bag as it was recorded.

    ``msgtype`` is always the full name (``pkg/msg/Type``) whatever style the bag wrote;
    ``definition`` and ``encoding`` are the embedded definition and its format
    (``ros2msg``, ``ros2idl``), both ``''`` when the bag has none.
    """

    topic: str
    msgtype: str
    definition: str
    encoding: str


#: ``(connection, log_time_ns, raw CDR bytes)``, what :meth:`BagSource.messages` yields
RawMessage = tuple[BagConnection, int, bytes]


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


class BagSource:
    """An open bag: its connections and its messages as raw CDR bytes, in log-time order.

    Messages stay bytes until a caller decodes them with :meth:`decoder`, so a bag can be
    read and its definitions checked topic by topic before any payload is trusted. Use it
    as a context manager (or call :meth:`close`).
    """

    def __init__(self, path: Path, connections: list[BagConnection]):
        self.path = path
        self.connections = connections
        self._closed = False

    def messages(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        """``(connection, log_time_ns, raw CDR bytes)`` of ``topics`` (every topic when
        ``None``), in log-time order. A storage failure while reading is a :class:`BagError`."""
        if self._closed:
            raise BagError(f"{self.path}: bag is closed")
        try:
            yield from self._raw(topics)
        except BagError:
            raise
        except Exception as e:  # the storage library's own errors, at this I/O boundary
            raise BagError(f"{self.path}: cannot read messages ({_one_line(e)})") from e

    def _raw(self, topics: set[str] | None) -> Iterator[RawMessage]:
        raise NotImplementedError

    def decoder(self, conn: BagConnection, expected: str) -> Callable[[bytes], Any]:
        """A function decoding ``conn``'s raw messages as ``expected``, the full type the
        engine wants on that topic.

        :class:`DefinitionError` when the bag's type is another, or its embedded definition
        is incompatible with the engine's (one line: topic, field path, both types). A
        definition identical to the engine's, or none, decodes with the engine's types; a
        compatible but different one with the bag's own definition, so the bytes are read
        as they were written. Decoders are cached per definition text.
        """
        return _decoder(conn, expected)

    def close(self) -> None:
        self._closed = True

    def __enter__(self) -> BagSource:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


# ----------------------------------------------------------------------------- rosbag2 folder


class _FolderBag(BagSource):
    """A rosbag2 folder, read by rosbags (metadata, split files, compression)."""

    _FORMATS = {0: "", 1: "ros2msg", 2: "ros2idl"}  # rosbags' MessageDefinitionFormat values

    def __init__(self, path: Path):
        from rosbags.rosbag2 import Reader

        try:
            reader = Reader(path)
            reader.open()
        except Exception as e:  # rosbags raises ReaderError, KeyError, YAML errors ...
            raise BagError(f"{path}: cannot open rosbag2 folder ({_one_line(e)})") from None
        self._reader = reader
        self._by_id: dict[int, BagConnection] = {}
        self._rosbags: dict[int, Any] = {}
        for c in reader.connections:
            fmt = self._FORMATS.get(int(c.msgdef.format.value), "")
            self._by_id[c.id] = BagConnection(c.topic, _full_or_raw(c.msgtype), c.msgdef.data if fmt else "", fmt)
            self._rosbags[c.id] = c
        super().__init__(path, list(self._by_id.values()))

    def _raw(self, topics: set[str] | None) -> Iterator[RawMessage]:
        ids = [i for i, c in self._by_id.items() if topics is None or c.topic in topics]
        if not ids:  # rosbags reads every connection when given none
            return
        for rc, t_ns, data in self._reader.messages(connections=[self._rosbags[i] for i in ids]):
            yield self._by_id[rc.id], int(t_ns), bytes(data)

    def close(self) -> None:
        if not self._closed:
            self._reader.close()
        super().close()


# ----------------------------------------------------------------------------- SQLite3 file


class _SqliteBag(BagSource):
    """A lone rosbag2 SQLite3 file, read from its tables with the standard library.

    Only CDR topics are kept: other serialization formats are not ROS 2 messages the
    engine could decode.
    """

    def __init__(self, path: Path):
        try:
            con = sqlite3.connect(path.resolve().as_uri() + "?mode=ro&immutable=1", uri=True)
        except sqlite3.Error as e:
            raise BagError(f"{path}: cannot open SQLite3 file ({_one_line(e)})") from None
        try:
            conns = self._connections(path, con)
        except sqlite3.Error as e:
            con.close()
            raise BagError(f"{path}: not a readable rosbag2 SQLite3 bag ({_one_line(e)})") from None
        except BagError:
            con.close()
            raise
        self._con = con
        super().__init__(path, list(conns.values()))
        self._by_id = conns

    @staticmethod
    def _connections(path: Path, con: sqlite3.Connection) -> dict[int, BagConnection]:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if not {"topics", "messages"} <= tables:
            raise BagError(f"{path}: a SQLite3 file without rosbag2's topics and messages tables")
        defs: dict[str, tuple[str, str]] = {}
        if "message_definitions" in tables:
            for typ, enc, text in con.execute(
                    "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions ORDER BY id"):
                known = str(enc) in ("ros2msg", "ros2idl") and bool(text)  # rosbag2 writes 'unknown', ''
                defs.setdefault(_full_or_raw(str(typ)), (str(text), str(enc)) if known else ("", ""))
        out: dict[int, BagConnection] = {}
        for tid, name, typ, fmt in con.execute(
                "SELECT id, name, type, serialization_format FROM topics ORDER BY id"):
            if str(fmt) != "cdr":
                continue
            full = _full_or_raw(str(typ))
            text, enc = defs.get(full, ("", ""))
            out[int(tid)] = BagConnection(str(name), full, text, enc)
        return out

    def _raw(self, topics: set[str] | None) -> Iterator[RawMessage]:
        ids = [i for i, c in self._by_id.items() if topics is None or c.topic in topics]
        if not ids:
            return
        marks = ",".join("?" * len(ids))
        rows = self._con.execute(
            f"SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({marks}) ORDER BY timestamp, id", ids)
        for tid, t_ns, data in rows:
            yield self._by_id[int(tid)], int(t_ns), bytes(data)

    def close(self) -> None:
        if not self._closed:
            self._con.close()
        super().close()


# ----------------------------------------------------------------------------- MCAP file


def _records(path: Path, f: io.BufferedReader) -> Iterator[Any]:
    """Every record of an MCAP file in file order (chunks opened), stopping quietly where a
    truncated file ends inside a record; an error anywhere else is a :class:`BagError`."""
    size = os.fstat(f.fileno()).st_size
    try:
        yield from StreamReader(f).records
    except Exception as e:  # EndOfFile, struct.error at a cut; zstd, CRC ... errors inside
        if f.tell() >= size:
            return  # the file ends inside this record: it was cut, what came before is complete
        raise BagError(f"{path}: corrupt MCAP at byte {f.tell()} ({_one_line(e)})") from None


class _McapBag(BagSource):
    """A lone MCAP file, read with the ``mcap`` library.

    A file that ends with the MCAP magic and has a summary is read through its chunk
    index (the seeking reader, in log-time order, chunk by chunk); any other (truncated,
    or written without a summary) is read record by record and its messages sorted by
    log time, holding raw bytes only. Channels that are not CDR are left out.
    """

    def __init__(self, path: Path):
        self._indexed = False
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        try:
            with path.open("rb") as f:
                summary = self._summary(f)
                if summary is not None:
                    self._indexed = True
                    schemas, channels = dict(summary.schemas), dict(summary.channels)
                else:
                    f.seek(0)
                    for rec in _records(path, f):
                        if isinstance(rec, Schema):
                            schemas.setdefault(rec.id, rec)
                        elif isinstance(rec, Channel):
                            channels.setdefault(rec.id, rec)
        except OSError as e:
            raise BagError(f"{path}: cannot read ({e.strerror or _one_line(e)})") from None
        self._by_id: dict[int, BagConnection] = {}
        for cid, ch in sorted(channels.items()):
            if ch.message_encoding != "cdr":
                continue
            schema = schemas.get(ch.schema_id)
            if schema is None:
                self._by_id[cid] = BagConnection(ch.topic, "", "", "")
                continue
            text = schema.data.decode("utf-8", errors="replace") if schema.encoding else ""
            self._by_id[cid] = BagConnection(ch.topic, _full_or_raw(schema.name), text, schema.encoding if text else "")
        super().__init__(path, list(self._by_id.values()))

    @staticmethod
    def _summary(f: io.BufferedReader) -> Any:
        """The file's summary, or ``None`` when it has none or the file does not end with
        the magic (cut: the bytes at the end are not a footer and must not be trusted)."""
        f.seek(0, io.SEEK_END)
        if f.tell() < 2 * len(MCAP_MAGIC):
            return None
        f.seek(-len(MCAP_MAGIC), io.SEEK_END)
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            return None
        f.seek(0)
        try:
            summary = SeekingReader(f).get_summary()
        except Exception:  # a damaged summary: fall back to reading the records
            return None
        return summary if summary is not None and summary.channels else None

    def _raw(self, topics: set[str] | None) -> Iterator[RawMessage]:
        ids = {i for i, c in self._by_id.items() if topics is None or c.topic in topics}
        if not ids:
            return
        with self.path.open("rb") as f:
            if self._indexed:
                names = sorted({self._by_id[i].topic for i in ids})
                for _schema, ch, msg in SeekingReader(f).iter_messages(topics=names, log_time_order=True):
                    if ch.id in ids:
                        yield self._by_id[ch.id], int(msg.log_time), bytes(msg.data)
                return
            found = [(int(rec.log_time), k, rec.channel_id, rec.data) for k, rec in enumerate(_records(self.path, f))
                     if isinstance(rec, Message) and rec.channel_id in ids]
        found.sort(reverse=True)  # (log time, file order); popped from the end, freed as yielded
        while found:
            t_ns, _, cid, data = found.pop()
            yield self._by_id[cid], t_ns, bytes(data)


def open_bag(path: str | os.PathLike[str]) -> BagSource:
    """Open a rosbag2 folder, a single MCAP file or a single SQLite3 file.

    Raises :class:`BagError` (one line naming the path) for a missing path, an
    unreadable file, a folder without ``metadata.yaml`` and a file that is none of these.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f"{path}: no such file or folder")
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            raise BagError(f"{path}: a folder without metadata.yaml is not a rosbag2 bag")
        return _FolderBag(p)
    try:
        head = _head(p)
    except OSError as e:
        raise BagError(f"{path}: cannot read ({e.strerror or _one_line(e)})") from None
    if head.startswith(MCAP_MAGIC):
        return _McapBag(p)
    if head == SQLITE_MAGIC:
        return _SqliteBag(p)
    raise BagError(f"{path}: not a bag (neither a rosbag2 folder, an MCAP file nor a SQLite3 file)")


# ----------------------------------------------------------------------------- definitions

Typesdict = dict[str, tuple[list[Any], list[tuple[str, Any]]]]


def parse_definition(topic: str, text: str, typename: str) -> Typesdict:
    """The types of a concatenated ROS 2 ``.msg`` definition, by full name.

    The text is ``typename``'s definition followed by its dependencies, each after a line
    of ``=`` and a ``MSG: pkg/Type`` line (what rosbag2 and the MCAP ``ros2msg`` profile
    embed). rosbags parses each section and normalises the names inside (``pkg/Type``,
    a bare type of the same package, ``Header``). The first definition of a type wins.
    """
    from rosbags.typesys import TypesysError, get_types_from_msg

    sections: list[list[str]] = [[]]
    for line in text.replace("\r\n", "\n").split("\n"):
        if _SEPARATOR.fullmatch(line.strip()):
            sections.append([])
        else:
            sections[-1].append(line)
    out: Typesdict = {}
    for k, lines in enumerate(sections):
        while lines and not lines[0].strip():
            lines = lines[1:]
        if not lines:
            continue
        name = typename
        header = _MSG_HEADER.fullmatch(lines[0].strip())
        if header:
            name, lines = header.group(1), lines[1:]
        elif k > 0:
            raise DefinitionError(f"{topic}: section {k + 1} of the bag's definition of {typename} has no 'MSG: pkg/Type' line")
        try:
            name = full_type_name(name)
            types = get_types_from_msg("\n".join(lines) + "\n", name)
        except (TypesysError, ValueError) as e:
            raise DefinitionError(f"{topic}: the bag's definition of {name} does not parse "
                                  f"(section {k + 1}: {_one_line(e)})") from None
        for n, d in types.items():
            out.setdefault(n, (list(d[0]), list(d[1])))
    return out


def ros_type(desc: Any) -> str:
    """A rosbags field descriptor written the ROS way: ``uint16[]``, ``float64[9]``,
    ``string<=8``, ``geometry_msgs/msg/Pose``."""
    kind, rest = desc
    if kind == _BASE:
        name, bound = rest
        return f"{name}<={bound}" if bound else str(name)
    if kind == _NAME:
        return str(rest)
    inner, size = rest
    if kind == _ARRAY:
        return f"{ros_type(inner)}[{size}]"
    return f"{ros_type(inner)}[<={size}]" if size else f"{ros_type(inner)}[]"


class _Comparison:
    """Compares a bag's definition of a type with the engine's, field by field.

    Each check returns whether the two are identical (then the engine's types decode the
    bytes) and raises :class:`DefinitionError` at the first incompatible field; what is
    merely different (widths, bounds, extra fields, field order, constants ignored) is
    compatible, because the bag's own definition then decodes the bytes.
    """

    def __init__(self, topic: str, bag: Typesdict, engine: Typesdict):
        self.topic = topic
        self.bag = bag
        self.engine = engine
        self._done: dict[tuple[str, str], bool] = {}

    def _bad(self, path: str, bag: Any, eng: Any) -> DefinitionError:
        return DefinitionError(f"{self.topic}: field {path} is {ros_type(bag)} in the bag, "
                               f"the engine expects {ros_type(eng)}")

    def message(self, path: str, bag_name: str, eng_name: str) -> bool:
        key = (bag_name, eng_name)
        if key in self._done:
            return self._done[key]
        # a dependency the bag does not carry: the engine's definition of that name
        bag_def = self.bag.get(bag_name) or self.engine.get(bag_name)
        if bag_def is None:
            where = f"field {path}" if path else "the message"
            raise DefinitionError(f"{self.topic}: {where} is {bag_name} in the bag, which carries no definition of it")
        eng_fields = self.engine[eng_name][1]
        bag_fields = dict(bag_def[1])
        same = bag_name == eng_name and [n for n, _ in bag_def[1]] == [n for n, _ in eng_fields]
        for name, eng in eng_fields:
            sub = f"{path}.{name}" if path else name
            if name not in bag_fields:
                raise DefinitionError(f"{self.topic}: field {sub} is missing in the bag, the engine expects {ros_type(eng)}")
            same = self.field(sub, bag_fields[name], eng) and same
        self._done[key] = same
        return same

    def field(self, path: str, bag: Any, eng: Any) -> bool:
        if bag[0] != eng[0]:  # scalar / fixed array / sequence, primitive / message
            raise self._bad(path, bag, eng)
        if eng[0] == _BASE:
            return self._primitive(path, bag, eng, bag, eng)
        if eng[0] == _NAME:
            return self.message(path, bag[1], eng[1])
        (b_inner, b_size), (e_inner, e_size) = bag[1], eng[1]
        if eng[0] == _ARRAY and b_size != e_size:
            raise self._bad(path, bag, eng)
        if b_inner[0] != e_inner[0] or e_inner[0] not in (_BASE, _NAME):
            raise self._bad(path, bag, eng)
        if e_inner[0] == _BASE:
            same = self._primitive(path, b_inner, e_inner, bag, eng)
        else:
            same = self.message(path, b_inner[1], e_inner[1])
        return same and b_size == e_size

    def _primitive(self, path: str, bag: Any, eng: Any, bag_outer: Any, eng_outer: Any) -> bool:
        family = _FAMILY.get(eng[1][0])
        if family is None or _FAMILY.get(bag[1][0]) != family:
            raise self._bad(path, bag_outer, eng_outer)
        return bool(bag[1] == eng[1])


def _references(desc: Any) -> Iterator[str]:
    if desc[0] == _NAME:
        yield desc[1]
    elif desc[0] in (_ARRAY, _SEQUENCE):
        yield from _references(desc[1][0])


def _bag_store(bag: Typesdict, engine: Typesdict) -> Typestore:
    """A fresh typestore holding the bag's definitions (and, for dependencies the bag
    does not carry, the engine's): never the engine's store, which stays as the engine
    defines it whatever bags it reads."""
    from rosbags.typesys import Stores, get_typestore

    types = dict(bag)
    pending = list(types)
    while pending:
        for _, desc in types[pending.pop()][1]:
            for ref in _references(desc):
                if ref not in types and ref in engine:
                    types[ref] = engine[ref]
                    pending.append(ref)
    store = get_typestore(Stores.EMPTY)
    store.register({k: v for k, v in types.items() if k not in _BUILTIN_TYPES})
    return store


#: decoders by (expected type, embedded definition text): a typestore per distinct text
_DECODERS: dict[tuple[str, str], Callable[[bytes], Any]] = {}
_MAX_DECODERS = 64


def _engine_decoder(expected: str) -> Callable[[bytes], Any]:
    from adapters.robot import messages as rm

    def decode(data: bytes) -> Any:
        return rm.decode(data, expected)

    return decode


def _store_decoder(store: Typestore, expected: str) -> Callable[[bytes], Any]:
    def decode(data: bytes) -> Any:
        return store.deserialize_cdr(data, expected)

    return decode


def _decoder(conn: BagConnection, expected: str) -> Callable[[bytes], Any]:
    """A decoder for ``conn``'s messages as ``expected``.

    The bag's type must be ``expected``. Without an embedded ``ros2msg`` definition
    (none, or IDL, which is not parsed here) the engine's definition is assumed. With one,
    the definitions are compared (:class:`_Comparison`): identical → the engine's types;
    compatible → a typestore built from the bag's text (cached per text); incompatible
    → :class:`DefinitionError`.
    """
    from adapters.robot import messages as rm

    expected = full_type_name(expected)
    if conn.msgtype != expected:
        raise DefinitionError(f"{conn.topic}: type {conn.msgtype}, expected {expected}")
    engine: Typesdict = rm.typestore().fielddefs
    if expected not in engine:
        raise ValueError(f"the engine has no definition of {expected}")
    if conn.encoding != "ros2msg" or not conn.definition.strip():
        return _engine_decoder(expected)
    key = (expected, conn.definition)
    cached = _DECODERS.get(key)
    if cached is not None:
        return cached
    bag = parse_definition(conn.topic, conn.definition, expected)
    if _Comparison(conn.topic, bag, engine).message("", expected, expected):
        decode = _engine_decoder(expected)
    else:
        try:
            decode = _store_decoder(_bag_store(bag, engine), expected)
        except Exception as e:  # rosbags refuses a definition it cannot generate code for
            raise DefinitionError(f"{conn.topic}: cannot build a decoder from the bag's definition "
                                  f"of {expected} ({_one_line(e)})") from None
    if len(_DECODERS) >= _MAX_DECODERS:
        _DECODERS.pop(next(iter(_DECODERS)))
    _DECODERS[key] = decode
    return decode
