"""Bags that rosbags did not write are read as they come (adapters/robot/bagread.py).

The MCAP files here are written with the ``mcap`` library's own Writer (ros2msg schemas,
CDR channels), the way other recorders write them: ROS 1 style type names, any file
name, definitions that differ from the engine's, files cut mid-chunk. Payloads of engine
types come from the engine's encoder; payloads of a deliberately different definition
from a separate rosbags typestore that has that definition, never from the engine's.
"""

from __future__ import annotations

import shutil
import sqlite3
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rosbags")

from mcap.reader import make_reader  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402
from rosbags.interfaces import Nodetype  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from adapters.robot import bagread  # noqa: E402
from adapters.robot import messages as rm  # noqa: E402
from adapters.robot.bagread import (  # noqa: E402
    BagConnection,
    BagError,
    DefinitionError,
    full_type_name,
    is_bag,
    open_bag,
)
from engine.events.base import CameraIntrinsics, Pose  # noqa: E402

DET = rm.INSTANCE_DETECTIONS
TOPIC = "/r0/detections"
T0 = 1_700_000_000 * 1_000_000_000

#: (topic, schema name, definition text, log time ns, CDR bytes)
Entry = tuple[str, str, str, int, bytes]


def engine_definition(typename: str) -> str:
    """The concatenated ros2msg text of an engine type (dependencies as ``MSG: pkg/Type``)."""
    return str(rm.typestore().generate_msgdef(typename, ros_version=2)[0])


def write_mcap(path: Path, entries: Sequence[Entry], chunk_size: int = 1024 * 1024,
               compression: CompressionType = CompressionType.ZSTD, encoding: str = "ros2msg") -> Path:
    with path.open("wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=compression)
        w.start(profile="ros2", library="test_foreign_bags")
        schemas: dict[tuple[str, str], int] = {}
        channels: dict[str, int] = {}
        for topic, name, text, t_ns, data in entries:
            if (name, text) not in schemas:
                schemas[name, text] = w.register_schema(name, encoding, text.encode())
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "cdr", schemas[name, text])
            w.add_message(channels[topic], t_ns, data, t_ns)
        w.finish()
    return path


def odom(i: int) -> bytes:
    return rm.encode(rm.odometry(T0 + i, "map", "base_link", Pose(x=float(i), y=0.5, yaw=0.1)), rm.ODOMETRY)


def mask_and_cats() -> tuple[np.ndarray, dict[int, str]]:
    mask = np.zeros((4, 6), np.uint16)
    mask[1:3, 1:3] = 7
    mask[0, 5] = 300
    return mask, {7: "chair", 300: "table"}


def variant_store(text: str, extra: dict[str, str] | None = None) -> Any:
    """A fresh Humble store (not the engine's) with ``InstanceDetections`` defined by ``text``
    (and ``extra`` types, name -> .msg text)."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, body in (extra or {}).items():
        types.update(get_types_from_msg(body, name))
    types.update(get_types_from_msg(text, DET))
    ts.register(types)
    return ts


def variant_detections(ts: Any, **fields: Any) -> tuple[str, bytes]:
    """``(definition, CDR bytes)`` of an ``InstanceDetections`` built and encoded by ``ts``."""
    mask, cats = mask_and_cats()
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Image = ts.types["sensor_msgs/msg/Image"]
    hdr = fields.get("header") or Header(stamp=Time(sec=1, nanosec=2), frame_id="cam")
    values: dict[str, Any] = {
        "header": hdr,
        "mask": Image(header=hdr, height=4, width=6, encoding="16UC1", is_bigendian=0, step=12,
                      data=np.frombuffer(mask.astype("<u2").tobytes(), np.uint8)),
        "ids": np.array(sorted(cats), np.uint16),
        "categories": [cats[i] for i in sorted(cats)],
        "scores": np.array([0.9, 0.8], np.float32),
    }
    values.update(fields)
    fieldnames = [n for n, _ in ts.fielddefs[DET][1]]
    msg = ts.types[DET](**{n: values[n] for n in fieldnames})
    return str(ts.generate_msgdef(DET, ros_version=2)[0]), bytes(ts.serialize_cdr(msg, DET))


def one_connection(path: Path) -> tuple[BagConnection, list[tuple[BagConnection, int, bytes]]]:
    with open_bag(path) as bag:
        assert len(bag.connections) == 1
        return bag.connections[0], list(bag.messages())


# ----------------------------------------------------------------------------- names


def test_nodetype_values_match_rosbags() -> None:
    assert (bagread._BASE, bagread._NAME, bagread._ARRAY, bagread._SEQUENCE) == (
        Nodetype.BASE, Nodetype.NAME, Nodetype.ARRAY, Nodetype.SEQUENCE)


@pytest.mark.parametrize(("name", "full"), [
    ("nav_msgs/Odometry", "nav_msgs/msg/Odometry"),
    ("nav_msgs/msg/Odometry", "nav_msgs/msg/Odometry"),
    ("pkg/srv/X", "pkg/srv/X"),
    ("pkg/action/Fibonacci", "pkg/action/Fibonacci"),
])
def test_full_type_name(name: str, full: str) -> None:
    assert full_type_name(name) == full


@pytest.mark.parametrize("name", ["", "Odometry", "nav_msgs/", "/Odometry", "a/b/c/d", "nav_msgs/foo/Odometry",
                                  "nav msgs/Odometry", "nav_msgs/msg/"])
def test_full_type_name_refuses_anything_else(name: str) -> None:
    with pytest.raises(ValueError):
        full_type_name(name)


def test_short_type_names_are_read_and_decode(tmp_path: Path) -> None:
    # a schema named ROS 1 style, dependencies as "MSG: std_msgs/Header" etc.
    bag = write_mcap(tmp_path / "short.mcap", [("/r0/odom", "nav_msgs/Odometry", engine_definition(rm.ODOMETRY), T0 + i, odom(i))
                                               for i in range(3)])
    with open_bag(bag) as src:
        (conn,) = src.connections
        assert conn.msgtype == rm.ODOMETRY and conn.encoding == "ros2msg" and "MSG: std_msgs/Header" in conn.definition
        decode = src.decoder(conn, rm.ODOMETRY)
        msgs = [decode(data) for _, _, data in src.messages()]
    assert [m.pose.pose.position.x for m in msgs] == [0.0, 1.0, 2.0]
    assert type(msgs[0]) is rm.typestore().types[rm.ODOMETRY]  # identical definition: the engine's types


def test_bare_names_and_header_inside_a_definition_are_normalised(tmp_path: Path) -> None:
    # "Header" means std_msgs/msg/Header, a bare type its own package's, pkg/Type pkg/msg/Type
    text = engine_definition(rm.PANORAMA)
    main, rest = text.split("=" * 80, 1)
    main = main.replace("std_msgs/Header header", "Header header").replace(
        "corelnav_msgs/InstanceDetections[] detections", "InstanceDetections[] detections")
    assert "Header header" in main and "InstanceDetections[] detections" in main
    cam = CameraIntrinsics.from_hfov(6, 4)
    mask, cats = mask_and_cats()
    pan = rm.panorama(Pose(x=1.0, y=2.0, yaw=0.5), cam, [(0.25, np.full((4, 6), 1500, np.uint16), mask, cats, None)],
                      T0, "map", "cam")
    bag = write_mcap(tmp_path / "pan", [("/r0/panorama", "corelnav_msgs/Panorama", main + "=" * 80 + rest, T0,
                                         rm.encode(pan, rm.PANORAMA))])
    conn, msgs = one_connection(bag)
    msg = bagread.open_bag(bag).decoder(conn, rm.PANORAMA)(msgs[0][2])
    assert type(msg) is rm.typestore().types[rm.PANORAMA]
    assert list(msg.detections[0].ids) == [7, 300] and msg.pose.position.y == 2.0


@pytest.mark.parametrize("name", ["recording", "x.bag", "x.mcap"])
def test_mcap_is_read_whatever_its_name(tmp_path: Path, name: str) -> None:
    times = [5, 1, 4, 2, 3]  # written out of order: messages come out in log-time order
    entries: list[Entry] = [("/r0/odom", "nav_msgs/msg/Odometry", engine_definition(rm.ODOMETRY), T0 + t, odom(t)) for t in times]
    entries.append(("/r0/goal", "geometry_msgs/PoseStamped", engine_definition(rm.POSE_STAMPED), T0 + 10,
                    rm.encode(rm.pose_stamped(T0, "map", 1.0, 2.0, 0.0), rm.POSE_STAMPED)))
    bag = write_mcap(tmp_path / name, entries, chunk_size=200)
    assert is_bag(bag)
    with open_bag(bag) as src:
        assert {(c.topic, c.msgtype) for c in src.connections} == {
            ("/r0/odom", rm.ODOMETRY), ("/r0/goal", rm.POSE_STAMPED)}
        got = list(src.messages())
        assert [t - T0 for _, t, _ in got] == [1, 2, 3, 4, 5, 10]
        odoms = list(src.messages({"/r0/odom"}))
        decode = src.decoder(odoms[0][0], rm.ODOMETRY)
        assert [decode(d).pose.pose.position.x for _, _, d in odoms] == [1.0, 2.0, 3.0, 4.0, 5.0]
        assert list(src.messages({"/elsewhere"})) == []


def test_idl_definition_is_not_checked_and_decodes_with_the_engine_type(tmp_path: Path) -> None:
    bag = write_mcap(tmp_path / "idl.mcap", [("/r0/odom", "nav_msgs/msg/Odometry", "module nav_msgs { };", T0, odom(3))],
                     encoding="ros2idl")
    conn, msgs = one_connection(bag)
    assert conn.encoding == "ros2idl"
    msg = open_bag(bag).decoder(conn, rm.ODOMETRY)(msgs[0][2])
    assert msg.pose.pose.position.x == 3.0


# ----------------------------------------------------------------------------- definitions


def test_compatible_width_difference_decodes_with_the_bags_definition(tmp_path: Path) -> None:
    ts = variant_store(rm.INSTANCE_DETECTIONS_MSG.replace("uint16[] ids", "int32[] ids"))
    text, data = variant_detections(ts, ids=np.array([7, 300], np.int32))
    assert "int32[] ids" in text
    bag = write_mcap(tmp_path / "int32", [(TOPIC, "corelnav_msgs/InstanceDetections", text, T0, data)])
    conn, msgs = one_connection(bag)
    with pytest.raises(Exception):  # noqa: B017 - the engine's own definition cannot read these bytes
        rm.decode(msgs[0][2], DET)
    msg = open_bag(bag).decoder(conn, DET)(msgs[0][2])
    assert type(msg) is not rm.typestore().types[DET]
    assert list(msg.ids) == [7, 300] and np.asarray(msg.ids).dtype == np.int32
    det = rm.detections_of(msg)  # what the bridge does with it
    assert det.categories == {7: "chair", 300: "table"} and det.scores == pytest.approx({7: 0.9, 300: 0.8})
    assert det.mask[0, 5] == 300
    # the engine's typestore is untouched
    assert dict(rm.typestore().fielddefs[DET][1])["ids"] == (Nodetype.SEQUENCE, ((Nodetype.BASE, ("uint16", 0)), 0))


def test_extra_field_in_a_nested_type_is_ignored(tmp_path: Path) -> None:
    # a ROS 1 style header (uint32 seq first) under the same name, in a store of its own
    humble = get_typestore(Stores.ROS2_HUMBLE)
    ts = get_typestore(Stores.EMPTY)
    types: dict[str, Any] = {"sensor_msgs/msg/Image": humble.fielddefs["sensor_msgs/msg/Image"]}
    types.update(get_types_from_msg("uint32 seq\nbuiltin_interfaces/Time stamp\nstring frame_id\n", "std_msgs/msg/Header"))
    types.update(get_types_from_msg(rm.INSTANCE_DETECTIONS_MSG.replace("uint16[] ids", "uint16[<=64] ids")
                                    + "uint8 VERSION=2\n", DET))
    ts.register(types)
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    text, data = variant_detections(ts, header=Header(seq=9, stamp=Time(sec=3, nanosec=4), frame_id="cam"),
                                    ids=np.array([7, 300], np.uint16))
    assert "uint32 seq" in text
    bag = write_mcap(tmp_path / "seq.mcap", [(TOPIC, DET, text, T0, data)])
    conn, msgs = one_connection(bag)
    msg = open_bag(bag).decoder(conn, DET)(msgs[0][2])
    assert rm.stamp_of(msg.header) == 3_000_000_004 and msg.header.seq == 9
    assert list(msg.ids) == [7, 300] and list(msg.categories) == ["chair", "table"]


OTHER_IMAGE = "std_msgs/Header header\nuint32 height\nuint32 width\nuint32 encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n"


@pytest.mark.parametrize(("change", "extra", "fields", "path", "bag_type", "engine_type"), [
    (("uint16[] ids", "string ids"), None, {"ids": "7"}, "ids", "string", "uint16[]"),
    (("uint16[] ids", "string[] ids"), None, {"ids": ["7"]}, "ids", "string[]", "uint16[]"),
    (("uint16[] ids", "uint16[2] ids"), None, {}, "ids", "uint16[2]", "uint16[]"),
    (("uint16[] ids", "float32[] ids"), None, {"ids": np.array([7, 300], np.float32)}, "ids", "float32[]", "uint16[]"),
    (("float32[] scores\n", ""), None, {}, "scores", "missing", "float32[]"),
    (("sensor_msgs/Image mask", "string mask"), None, {"mask": "none"}, "mask", "string", "sensor_msgs/msg/Image"),
    (("sensor_msgs/Image mask", "other_msgs/Image mask"), {"other_msgs/msg/Image": OTHER_IMAGE}, "other",
     "mask.encoding", "uint32", "string"),
])
def test_incompatible_definition_raises_naming_topic_field_and_types(
        tmp_path: Path, change: tuple[str, str], extra: dict[str, str] | None, fields: Any,
        path: str, bag_type: str, engine_type: str) -> None:
    old, new = change
    assert old in rm.INSTANCE_DETECTIONS_MSG
    ts = variant_store(rm.INSTANCE_DETECTIONS_MSG.replace(old, new), extra)
    if fields == "other":
        hdr = ts.types["std_msgs/msg/Header"](stamp=ts.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="")
        fields = {"mask": ts.types["other_msgs/msg/Image"](header=hdr, height=0, width=0, encoding=5, is_bigendian=0,
                                                           step=0, data=np.zeros(0, np.uint8))}
    text, data = variant_detections(ts, **fields)
    bag = write_mcap(tmp_path / "bad.mcap", [(TOPIC, DET, text, T0, data)])
    conn, _ = one_connection(bag)
    with pytest.raises(DefinitionError) as err:
        open_bag(bag).decoder(conn, DET)
    expected = f"{TOPIC}: field {path} is {bag_type} in the bag, the engine expects {engine_type}"
    if bag_type == "missing":
        expected = f"{TOPIC}: field {path} is missing in the bag, the engine expects {engine_type}"
    assert str(err.value) == expected
    assert isinstance(err.value, BagError)


def test_other_type_on_a_topic_raises(tmp_path: Path) -> None:
    bag = write_mcap(tmp_path / "odom.mcap", [("/r0/odom", "nav_msgs/Odometry", engine_definition(rm.ODOMETRY), T0, odom(0))])
    conn, _ = one_connection(bag)
    with pytest.raises(DefinitionError, match=r"^/r0/odom: type nav_msgs/msg/Odometry, expected geometry_msgs/msg/PoseStamped$"):
        open_bag(bag).decoder(conn, rm.POSE_STAMPED)


def test_definition_that_does_not_parse_raises(tmp_path: Path) -> None:
    bag = write_mcap(tmp_path / "junk.mcap", [("/r0/odom", "nav_msgs/Odometry", "int32[ broken\n", T0, odom(0))])
    conn, _ = one_connection(bag)
    with pytest.raises(DefinitionError, match=r"^/r0/odom: the bag's definition of nav_msgs/msg/Odometry does not parse"):
        open_bag(bag).decoder(conn, rm.ODOMETRY)


# ----------------------------------------------------------------------------- truncation


def chunk_layout(path: Path) -> list[tuple[int, int]]:
    """``(end offset, message log time)`` of every chunk (one message per chunk here)."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    out = [(c.chunk_start_offset + c.chunk_length, c.message_start_time) for c in summary.chunk_indexes]
    assert all(c.message_start_time == c.message_end_time for c in summary.chunk_indexes)
    return sorted(out)


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.NONE])
@pytest.mark.parametrize("where", ["mid-chunk", "after-data"])
def test_truncated_mcap_yields_the_complete_chunks_in_log_time_order(tmp_path: Path, compression: CompressionType,
                                                                     where: str) -> None:
    times = [9, 3, 7, 1, 8, 2, 6, 0, 5, 4]
    full = write_mcap(tmp_path / "full.mcap", [("/r0/odom", "nav_msgs/Odometry", engine_definition(rm.ODOMETRY), T0 + t, odom(t))
                                               for t in times], chunk_size=1, compression=compression)
    chunks = chunk_layout(full)
    assert len(chunks) == len(times)
    cut = (chunks[5][0] + chunks[6][0]) // 2 if where == "mid-chunk" else chunks[-1][0] + 3
    kept = sorted(t - T0 for end, t in chunks if end <= cut)
    assert len(kept) == (6 if where == "mid-chunk" else 10)
    bag = tmp_path / "cut"
    bag.write_bytes(full.read_bytes()[:cut])
    with bag.open("rb") as f, pytest.raises(Exception):  # noqa: B017 - the library's reader gives up
        list(make_reader(f).iter_messages())
    assert is_bag(bag)
    with open_bag(bag) as src:
        assert [c.msgtype for c in src.connections] == [rm.ODOMETRY]
        got = list(src.messages())
        decode = src.decoder(src.connections[0], rm.ODOMETRY)
    assert [t - T0 for _, t, _ in got] == kept
    assert [decode(d).pose.pose.position.x for _, _, d in got] == [float(t) for t in kept]


def test_mcap_cut_inside_the_first_chunk_has_no_messages(tmp_path: Path) -> None:
    full = write_mcap(tmp_path / "full.mcap", [("/r0/odom", "nav_msgs/Odometry", engine_definition(rm.ODOMETRY), T0, odom(0))])
    bag = tmp_path / "cut.mcap"
    bag.write_bytes(full.read_bytes()[:40])
    with open_bag(bag) as src:
        assert src.connections == [] and list(src.messages()) == []


# ----------------------------------------------------------------------------- rosbag2 / SQLite3


def rosbags_folder(path: Path, storage: str) -> Path:
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Rosbag2Writer

    w = Rosbag2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
    w.open()
    c = w.add_connection("/r0/odom", rm.ODOMETRY, typestore=rm.typestore())
    for t in (2, 0, 1):
        w.write(c, T0 + t, odom(t))
    w.close()
    return path


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_rosbag2_folder_is_read(tmp_path: Path, storage: str) -> None:
    bag = rosbags_folder(tmp_path / "folder", storage)
    assert is_bag(bag)
    with open_bag(bag) as src:
        (conn,) = src.connections
        assert conn.msgtype == rm.ODOMETRY and conn.encoding == "ros2msg" and conn.definition
        decode = src.decoder(conn, rm.ODOMETRY)
        got = [(t - T0, decode(d).pose.pose.position.x) for _, t, d in src.messages()]
    assert got == [(0, 0.0), (1, 1.0), (2, 2.0)]


@pytest.mark.parametrize("name", ["alone.db3", "alone"])
def test_lone_sqlite3_file_is_read(tmp_path: Path, name: str) -> None:
    folder = rosbags_folder(tmp_path / "folder", "sqlite3")
    bag = tmp_path / name
    shutil.copy(folder / "folder.db3", bag)
    assert is_bag(bag)
    with open_bag(bag) as src:
        (conn,) = src.connections
        assert conn.msgtype == rm.ODOMETRY and conn.encoding == "ros2msg"  # from message_definitions
        decode = src.decoder(conn, rm.ODOMETRY)
        assert [decode(d).pose.pose.position.x for _, _, d in src.messages()] == [0.0, 1.0, 2.0]


def handmade_db3(path: Path, definitions: bool) -> Path:
    """A rosbag2 SQLite3 file written with the standard library: short type names, one
    topic with a variant definition (or none), one with an 'unknown' definition."""
    ts = variant_store(rm.INSTANCE_DETECTIONS_MSG.replace("uint16[] ids", "int64[] ids"))
    text, det = variant_detections(ts, ids=np.array([7, 300], np.int64))
    con = sqlite3.connect(path)
    con.executescript("""
        CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                            serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
        CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL,
                              data BLOB NOT NULL);
    """)
    con.executemany("INSERT INTO topics VALUES (?, ?, ?, 'cdr', '')",
                    [(1, "/r0/odom", "nav_msgs/Odometry"), (2, TOPIC, "corelnav_msgs/InstanceDetections")])
    con.execute("INSERT INTO topics VALUES (3, '/r0/json', 'std_msgs/String', 'json', '')")
    rows = [(1, T0 + 2, odom(2)), (2, T0 + 1, det), (1, T0 + 0, odom(0)), (3, T0, b"{}")]
    con.executemany("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)", rows)
    if definitions:
        con.executescript("""
            CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL, encoding TEXT NOT NULL,
                                             encoded_message_definition TEXT NOT NULL, type_description_hash TEXT NOT NULL);
        """)
        con.executemany("INSERT INTO message_definitions (topic_type, encoding, encoded_message_definition, "
                        "type_description_hash) VALUES (?, ?, ?, '')",
                        [("nav_msgs/msg/Odometry", "unknown", ""), (DET, "ros2msg", text)])
    con.commit()
    con.close()
    return path


def test_handmade_sqlite3_file_with_definitions(tmp_path: Path) -> None:
    bag = handmade_db3(tmp_path / "hand.db3", definitions=True)
    with open_bag(bag) as src:
        conns = {c.topic: c for c in src.connections}
        assert set(conns) == {"/r0/odom", TOPIC}  # the JSON topic is not a ROS 2 message
        assert conns["/r0/odom"].msgtype == rm.ODOMETRY and conns["/r0/odom"].encoding == ""
        assert conns[TOPIC].msgtype == DET and "int64[] ids" in conns[TOPIC].definition
        decoders = {t: src.decoder(c, rm.ODOMETRY if t == "/r0/odom" else DET) for t, c in conns.items()}
        got = [(c.topic, t - T0, decoders[c.topic](d)) for c, t, d in src.messages()]
    assert [(topic, t) for topic, t, _ in got] == [("/r0/odom", 0), (TOPIC, 1), ("/r0/odom", 2)]
    assert list(got[1][2].ids) == [7, 300] and got[2][2].pose.pose.position.x == 2.0


def test_handmade_sqlite3_file_without_definitions(tmp_path: Path) -> None:
    bag = handmade_db3(tmp_path / "old", definitions=False)
    with open_bag(bag) as src:
        conn = next(c for c in src.connections if c.topic == TOPIC)
        assert conn.definition == "" and conn.encoding == ""
        decode = src.decoder(conn, DET)  # no definition: the engine's is assumed
        (_, _, data), = src.messages({TOPIC})
    with pytest.raises(Exception):  # noqa: B017 - int64 bytes do not read as uint16
        decode(data)


# ----------------------------------------------------------------------------- not bags


def test_what_is_not_a_bag_raises_bag_error_naming_it(tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not a bag\n")
    empty_dir = tmp_path / "folder"
    empty_dir.mkdir()
    nosql = tmp_path / "other.db3"
    con = sqlite3.connect(nosql)
    con.execute("CREATE TABLE t(x)")
    con.commit()
    con.close()
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 5}\n")
    for path in (text, empty_dir, nosql, broken, tmp_path / "missing.mcap"):
        with pytest.raises(BagError) as err:
            open_bag(path)
        assert str(path) in str(err.value) and "\n" not in str(err.value)
        assert not isinstance(err.value, DefinitionError)


def test_is_bag(tmp_path: Path) -> None:
    mcap = write_mcap(tmp_path / "anything.txt", [("/r0/odom", "nav_msgs/Odometry", engine_definition(rm.ODOMETRY), T0, odom(0))])
    folder = rosbags_folder(tmp_path / "folder", "mcap")
    db3 = handmade_db3(tmp_path / "bag.sqlite", definitions=False)
    text = tmp_path / "x.mcap"
    text.write_text("hello")
    plain_dir = tmp_path / "plain"
    plain_dir.mkdir()
    assert is_bag(mcap) and is_bag(folder) and is_bag(db3)
    assert not is_bag(text) and not is_bag(plain_dir) and not is_bag(tmp_path / "missing")
    assert is_bag(str(mcap))  # a str path too
