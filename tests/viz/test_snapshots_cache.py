"""``engine.snapshots``: a cache that changes nothing but speed, and is never stale or foreign."""

from __future__ import annotations

import json
import logging
import os
import pickle
import zlib
from pathlib import Path

import numpy as np
import pytest

from engine.events.base import Event
from engine.events.log import read_log
from engine.events.rawlog import RawLog, read_raw
from engine.events.types import ActionExecuted
from engine.hashing import state_hash
from engine.reducers import fold
from engine.snapshots import (
    OBJECTS,
    SnapshotStore,
    prefix_end,
    raw_prefix_end,
    resume,
    snapshot_dir,
)
from engine.whatif import fork_prefix


@pytest.fixture(autouse=True)
def _own_secret(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test's snapshots are MAC'd under a secret of its own (not the user's)."""
    monkeypatch.setenv("CORELNAV_SNAPSHOT_KEY", str(tmp_path_factory.mktemp("secret") / "snapshot.key"))


@pytest.fixture(scope="module")
def events(viz_log: Path) -> list[Event]:
    evs, _ = read_log(viz_log)
    return evs


@pytest.fixture(scope="module")
def raw(viz_log: Path) -> RawLog:
    return read_raw(viz_log)


def _manifest(path: Path) -> dict:  # type: ignore[type-arg]
    """A snapshot manifest's JSON (its first line is the MAC)."""
    return json.loads(path.read_bytes().partition(b"\n")[2])  # type: ignore[no-any-return]


def _at(raw: RawLog, tick: int, cache: Path | None, every: int = 10) -> tuple[int, object]:
    n = raw_prefix_end(raw, tick)
    r = resume(raw, n, SnapshotStore(cache) if cache is not None else None, every=every)
    return n, r


def test_prefix_is_the_fork_prefix(events: list[Event], raw: RawLog) -> None:
    for k in (0, 1, 13, 40, events[-1].tick):
        assert events[: prefix_end(events, k)] == fork_prefix(events, k)
        assert raw_prefix_end(raw, k) == prefix_end(events, k)


def test_the_raw_reader_reads_what_read_log_reads(events: list[Event], raw: RawLog, viz_log: Path) -> None:
    assert len(raw.messages) == len(events)
    for i in range(0, len(events), 7):
        assert raw.event(i).content_digest() == events[i].content_digest()
    # a file cut off is not for the fast path (read_log recovers what it still holds)
    cut = viz_log.with_name("cut-for-raw.mcap")
    cut.write_bytes(viz_log.read_bytes()[: viz_log.stat().st_size // 2])
    from engine.events.rawlog import RawLogUnavailable

    with pytest.raises(RawLogUnavailable):
        read_raw(cut)


def test_cached_state_equals_the_fold_and_is_reused(events: list[Event], raw: RawLog, tmp_path: Path) -> None:
    k = 37
    want = state_hash(fold(fork_prefix(events, k)))
    n, cold = _at(raw, k, tmp_path)
    assert cold.from_snapshot == 0 and state_hash(cold.state) == want  # type: ignore[attr-defined]
    names = sorted(p.name for p in tmp_path.glob("*.json"))
    assert [name.split("-")[0] for name in names] == ["000010", "000020", "000030"]
    # the fold's digests are the events' own, and a fork resumes the run's digest from them
    assert cold.digests == [e.content_digest() for e in events[:n]]  # type: ignore[attr-defined]
    n, warm = _at(raw, k, tmp_path)
    assert warm.from_snapshot == prefix_end(events, 30) and warm.folded == n - prefix_end(events, 30)  # type: ignore[attr-defined]
    assert state_hash(warm.state) == want and warm.digests == cold.digests  # type: ignore[attr-defined]
    # arrays of a loaded state are read-only again, as reducers expect
    snap = SnapshotStore(tmp_path).best(raw, n)
    assert snap is not None and not snap.state.occupancy.grid.flags.writeable  # type: ignore[union-attr]
    assert dict(snap.source_seq) == {src: sum(1 for e in events[: snap.n] if e.source == src) for src in {e.source for e in events[: snap.n]}}


def test_arrays_are_stored_once_across_snapshots(raw: RawLog, tmp_path: Path) -> None:
    _at(raw, 45, tmp_path, every=5)
    manifests = [_manifest(p) for p in tmp_path.glob("*.json")]
    named = [a[0] for m in manifests for a in [*m["arrays"], m["digests"]]]
    stored = list((tmp_path / OBJECTS).glob("*.z"))
    assert len(manifests) == 9 and len(stored) == len(set(named)) < len(named)


def test_deleting_the_cache_changes_nothing_but_speed(raw: RawLog, tmp_path: Path) -> None:
    _, a = _at(raw, 20, tmp_path)
    SnapshotStore(tmp_path).clear()
    assert not list(tmp_path.glob("*.json")) and not list((tmp_path / OBJECTS).glob("*"))
    _, b = _at(raw, 20, tmp_path)
    _, c = _at(raw, 20, None)
    assert state_hash(a.state) == state_hash(b.state) == state_hash(c.state)  # type: ignore[attr-defined]


def test_a_foreign_log_never_uses_the_snapshot(events: list[Event], raw: RawLog, tmp_path: Path) -> None:
    _at(raw, 25, tmp_path, every=20)
    # the same log with one observation changed: same ticks and lengths, other content
    i = next(i for i, e in enumerate(events) if isinstance(e, ActionExecuted) and e.tick == 10)
    other = list(events)
    other[i] = events[i].model_copy(update={"collided": not events[i].collided})  # type: ignore[attr-defined]
    other_raw = RawLog.from_events("other", other)
    n, r = _at(other_raw, 25, tmp_path, every=1000)
    assert r.from_snapshot == 0  # type: ignore[attr-defined]
    assert state_hash(r.state) == state_hash(fold(fork_prefix(other, 25)))  # type: ignore[attr-defined]


def test_a_corrupt_or_tampered_snapshot_is_ignored_with_a_warning(events: list[Event], raw: RawLog, tmp_path: Path,
                                                                   caplog: pytest.LogCaptureFixture) -> None:
    n = raw_prefix_end(raw, 25)
    want = state_hash(fold(events[:n]))
    _at(raw, 25, tmp_path, every=20)
    (snap,) = tmp_path.glob("*.json")
    good = snap.read_bytes()
    snap.write_bytes(b"garbage")
    with caplog.at_level(logging.WARNING, logger="corelnav.snapshots"):
        assert resume(raw, n, SnapshotStore(tmp_path), every=20).from_snapshot == 0
    assert "ignoring snapshot" in caplog.text and "MAC" in caplog.text
    # the refused file was rewritten by that fold: the next one uses it
    assert resume(raw, n, SnapshotStore(tmp_path), every=20).from_snapshot == prefix_end(events, 20)
    # a well-formed manifest whose state was edited (an instance relabelled) fails the MAC
    text = good.decode().replace('"category":"', '"category":"x', 1)
    assert json.loads(text.partition("\n")[2])  # still JSON: only the MAC tells
    assert text != good.decode()
    snap.write_text(text)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="corelnav.snapshots"):
        r = resume(raw, n, SnapshotStore(tmp_path), every=1000)
    assert r.from_snapshot == 0 and state_hash(r.state) == want
    assert "MAC" in caplog.text
    # an array file changed under its name fails its hash
    resume(raw, n, SnapshotStore(tmp_path), every=20)
    manifest = _manifest(next(tmp_path.glob("*.json")))
    victim = tmp_path / OBJECTS / f"{manifest['arrays'][0][0]}.z"
    data = bytearray(zlib.decompress(victim.read_bytes()))
    data[0] ^= 1
    victim.write_bytes(zlib.compress(bytes(data)))
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="corelnav.snapshots"):
        r = resume(raw, n, SnapshotStore(tmp_path), every=1000)
    assert r.from_snapshot == 0 and state_hash(r.state) == want
    assert "does not hash to its name" in caplog.text


class _Boom:
    """Unpickling this runs ``os.system``: the payload an attacker would plant."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (os.system, (f"touch {self.marker}",))


def test_a_planted_pickle_executes_nothing_and_the_fork_still_works(events: list[Event], raw: RawLog, tmp_path: Path) -> None:
    """Malicious files under every name a snapshot could have: nothing runs, state is right."""
    n = raw_prefix_end(raw, 30)
    cache = tmp_path / "cache"
    resume(raw, n, SnapshotStore(cache), every=30)
    (snap,) = cache.glob("*.json")
    marker = tmp_path / "pwned"
    evil = pickle.dumps(_Boom(marker))
    # 1. a pickle under the snapshot's own name, 2. under the older formats' names (*.pkl, *.npz)
    snap.write_bytes(evil)
    (cache / snap.name.replace(".json", ".pkl")).write_bytes(evil)
    (cache / snap.name.replace(".json", ".npz")).write_bytes(evil)
    r = resume(raw, n, SnapshotStore(cache), every=30)
    assert not marker.exists()
    assert r.from_snapshot == 0 and state_hash(r.state) == state_hash(fold(events[:n]))
    # 3. an array file that is a pickled object array (and a manifest naming an object dtype)
    manifest = _manifest(snap)  # the genuine one that fold rewrote
    buf = __import__("io").BytesIO()
    np.save(buf, np.array([_Boom(marker)], dtype=object), allow_pickle=True)
    (cache / OBJECTS / f"{manifest['arrays'][0][0]}.z").write_bytes(zlib.compress(buf.getvalue()))
    r = resume(raw, n, SnapshotStore(cache), every=1000)
    assert not marker.exists()
    assert r.from_snapshot == 0 and state_hash(r.state) == state_hash(fold(events[:n]))


def test_a_snapshot_written_under_another_users_secret_is_refused(raw: RawLog, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    n = raw_prefix_end(raw, 22)
    cache = tmp_path / "cache"
    monkeypatch.setenv("CORELNAV_SNAPSHOT_KEY", str(tmp_path / "someone-else.key"))
    resume(raw, n, SnapshotStore(cache), every=20)
    monkeypatch.setenv("CORELNAV_SNAPSHOT_KEY", str(tmp_path / "mine.key"))
    assert resume(raw, n, SnapshotStore(cache), every=20).from_snapshot == 0
    assert resume(raw, n, SnapshotStore(cache), every=20).from_snapshot > 0  # rewritten under mine
    assert oct((tmp_path / "mine.key").stat().st_mode & 0o777) == "0o600"


def test_unwritable_cache_is_not_an_error(raw: RawLog, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    _, r = _at(raw, 12, blocker / "cache")
    assert r.from_snapshot == 0 and r.state.tick == 12  # type: ignore[attr-defined]


def test_snapshot_dir_is_beside_the_log() -> None:
    assert snapshot_dir("/runs/a.mcap") == Path("/runs/a.mcap.snap")


def test_a_runs_successive_snapshots_encode_as_if_each_were_the_first(raw: RawLog) -> None:
    """``EncodeMemo`` reuses the subtrees of objects the previous state shared: same result."""
    from engine.reducers import reduce
    from engine.reducers.state import MissionState
    from engine.statecodec import EncodeMemo, decode, encode

    memo = EncodeMemo()
    state = MissionState()
    points = {raw_prefix_end(raw, t) for t in (5, 10, 15, 30)}
    reused = 0
    for i in range(max(points)):
        state = reduce(state, raw.event(i))  # one run's states share what did not change
        if i + 1 not in points:
            continue
        before = dict(memo.nodes)
        with_memo = encode(state, memo)
        reused += sum(1 for k, v in memo.nodes.items() if before.get(k) is v)
        fresh = encode(state)
        assert json.dumps(with_memo[0], sort_keys=True) == json.dumps(fresh[0], sort_keys=True)
        assert sorted(with_memo[1]) == sorted(fresh[1])
        assert state_hash(decode(*with_memo)) == state_hash(state)
    assert reused > 0


def test_an_array_entry_of_a_non_numeric_dtype_is_refused_before_reading(tmp_path: Path) -> None:
    from engine.snapshots import SnapshotRefused

    store = SnapshotStore(tmp_path)
    with pytest.raises(SnapshotRefused, match="not a state dtype"):
        store._array(["0" * 64, "|O", [1]])
    with pytest.raises(SnapshotRefused, match="malformed"):
        store._array(["0" * 64, "<f4", [-1]])
