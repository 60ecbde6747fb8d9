"""The MCAP log: round trip, digests, truncation recovery, schemas, upcasting."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from engine.events.base import CameraIntrinsics, Pose
from engine.events.log import LogError, LogWriter, decode_event, log_digest, read_log
from engine.events.types import (
    EVENT_TYPES,
    ActionExecuted,
    Detection,
    FrameObserved,
    ModelResponded,
)

GOLDEN = Path(__file__).parent.parent / "golden"


def _events(n: int) -> list:
    cam = CameraIntrinsics.from_hfov(32, 24)
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        if i % 3 == 0:
            out.append(ActionExecuted(seq=i, tick=i // 3, source="sim", robot="r0", action="forward", distance=0.25))
        elif i % 3 == 1:
            depth = rng.integers(500, 5000, (24, 32)).astype(np.uint16)
            inst = np.zeros((24, 32), np.uint16)
            inst[4:9, 3:7] = 5
            out.append(FrameObserved(seq=i, tick=i // 3, source="sim", robot="r0", pose=Pose(x=i / 7, y=0.1, yaw=0.3), camera=cam, depth=depth, mask=inst, detections=(Detection(id=5, category="bed"),)))
        else:
            out.append(ModelResponded(seq=i, tick=i // 3, source="model:hash", request_id=f"q{i}", key="k", kind="embed_text", provider="hash", ok=True, vectors=rng.standard_normal((2, 8)).astype(np.float32)))
    return out


def _write(path: Path, events: list, flush_every: int = 3) -> LogWriter:
    w = LogWriter(path, metadata={"engine_version": "test"})
    for i, e in enumerate(events):
        w.append(e)
        if i % flush_every == flush_every - 1:
            w.flush()
    w.close()
    return w


def test_round_trip_preserves_every_event_and_the_digest(tmp_path: Path) -> None:
    events = _events(30)
    _write(tmp_path / "a.mcap", events)
    back, report = read_log(tmp_path / "a.mcap")
    assert not report.truncated and report.events == 30
    assert [type(e) for e in back] == [type(e) for e in events]
    assert log_digest(back) == log_digest(events)
    assert np.array_equal(back[1].depth, events[1].depth)


def test_log_time_is_logical_and_channels_carry_json_schemas(tmp_path: Path) -> None:
    _write(tmp_path / "a.mcap", _events(12))
    with open(tmp_path / "a.mcap", "rb") as f:
        reader = make_reader(f)
        times = []
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            assert channel.topic == "/corelnav/" + json.loads(msg.data)["type"]
            json.loads(schema.data)  # a valid JSON Schema document
            times.append(msg.log_time)
    assert times == sorted(times) and len(set(times)) == len(times)


def test_truncated_log_recovers_complete_chunks_at_every_offset(tmp_path: Path) -> None:
    events = _events(60)
    path = tmp_path / "full.mcap"
    _write(path, events, flush_every=4)
    data = path.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    offsets = sorted(set(np.linspace(8, len(data) - 1, 220).astype(int).tolist()))
    assert len(offsets) >= 200
    prev = -1
    for off in offsets:
        cut_path.write_bytes(data[:off])
        got, report = read_log(cut_path)  # never raises
        assert report.truncated
        assert report.bytes_discarded >= 0 and report.bytes_discarded <= off
        # a prefix of the original, in order, and complete chunks only (multiples of 4)
        assert [e.seq for e in got] == list(range(len(got)))
        assert len(got) % 4 == 0 or len(got) == len(events)
        assert len(got) >= prev  # more bytes never lose events
        prev = len(got)
        assert log_digest(got) == log_digest(events[: len(got)])


def test_corrupted_chunk_keeps_what_came_before(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    _write(path, _events(40), flush_every=4)
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = b"\xff" * 64
    path.write_bytes(bytes(data))
    got, report = read_log(path)
    assert 0 < len(got) < 40
    assert report.truncated and report.error


@pytest.mark.parametrize(
    ("content", "message"),
    [(None, "not found"), (b"", "empty"), (b"hello world, not mcap", "not an MCAP file")],
)
def test_bad_files_give_one_clear_error(tmp_path: Path, content: bytes | None, message: str) -> None:
    path = tmp_path / "x.mcap"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(LogError, match=message):
        read_log(path)


def test_a_stored_version_1_event_reads_with_current_code() -> None:
    """tests/golden/action_executed_v1.json was written by schema v1 (moved_m, bumped)."""
    raw = (GOLDEN / "action_executed_v1.json").read_bytes()
    assert json.loads(raw)["v"] == 1
    e = decode_event(raw)
    assert isinstance(e, ActionExecuted)
    assert e.v == ActionExecuted.SCHEMA_VERSION == 2
    assert e.distance == 0.25 and e.collided is True


def test_newer_schema_than_engine_is_refused() -> None:
    with pytest.raises(ValueError, match="newer"):
        decode_event(json.dumps({"type": "ActionExecuted", "v": 99, "robot": "r0", "action": "stop"}).encode())


def test_every_event_type_has_a_json_schema() -> None:
    from engine.events.log import schema_for

    for cls in EVENT_TYPES:
        schema = json.loads(schema_for(cls))
        assert schema["type"] == "object" and "type" in schema["properties"]


# --------------------------------------------------------------------------- the intact path


def _read_both(path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[object, object]:
    """read_log's answer, and the mcap library's (the intact path switched off): each
    as the events' content digests, the report and the metadata, or the error raised."""
    from engine.events import log as log_module

    def answer() -> object:
        try:
            events, report = read_log(path)
        except Exception as e:  # noqa: BLE001 - an error is an answer to compare too
            return repr(e)
        return [e.content_digest() for e in events], report.to_dict(), report.metadata

    ours = answer()
    with monkeypatch.context() as m:
        m.setattr(log_module, "_intact", lambda *_: None)
        library = answer()
    return ours, library


def _record_heads(data: bytes) -> list[int]:
    """Offsets of every record's opcode, length and leading fields (a chunk's up to its records' length)."""
    import struct

    out, at = [], 8
    while at < len(data) - 8:
        op = data[at]
        (length,) = struct.unpack_from("<Q", data, at + 1)
        out.extend(range(at, min(at + (53 if op == 6 else 24), len(data) - 8)))
        at += 9 + length
    return out


def test_an_intact_log_reads_as_the_mcap_library_reads_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _write(tmp_path / "a.mcap", _events(12), flush_every=4)
    for path in (tmp_path / "a.mcap", *sorted(GOLDEN.glob("*.mcap"))):
        ours, library = _read_both(path, monkeypatch)
        assert ours == library, path
        assert isinstance(ours, tuple) and ours[2]["corelnav"]["engine_version"]  # metadata read


def test_a_damaged_byte_reads_as_the_mcap_library_reads_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The intact path refuses every file the library reads otherwise (it then reads it):
    a byte of any record's head flipped every way, a sample of bytes everywhere else
    (chunk contents, the summary, the footer)."""
    _write(tmp_path / "a.mcap", _events(12), flush_every=4)
    data = (tmp_path / "a.mcap").read_bytes()
    damaged = tmp_path / "d.mcap"
    heads = _record_heads(data)
    assert len(heads) > 600
    cases = [(off, 0xFF) for off in heads] + [(off, 0x01) for off in range(8, len(data) - 8, 41)]
    intact = _read_both(tmp_path / "a.mcap", monkeypatch)[0]
    refused = 0
    for off, mask in cases:
        b = bytearray(data)
        b[off] ^= mask
        damaged.write_bytes(bytes(b))
        ours, library = _read_both(damaged, monkeypatch)
        assert ours == library, (off, mask)
        refused += ours != intact
    assert refused > len(cases) // 4  # most damage shows


def test_reading_an_intact_log_imports_no_mcap_library() -> None:
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from engine.events.log import read_log\n"
        "events, report = read_log(sys.argv[1])\n"
        "print(len(events), report.intact, sorted(m for m in sys.modules if m == 'mcap' or m.startswith('mcap.')))\n"
    )
    p = subprocess.run([sys.executable, "-c", code, str(GOLDEN / "relational-4-no-crossnode.mcap")], capture_output=True, text=True,
                       timeout=120)
    assert p.stdout.split() == ["262", "True", "[]"], p.stderr[-2000:]
