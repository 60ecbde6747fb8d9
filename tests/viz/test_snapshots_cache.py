"""``engine.snapshots``: a cache that changes nothing but speed, and is never stale or foreign."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

from engine.events.base import Event
from engine.events.log import read_log
from engine.events.types import ActionExecuted
from engine.hashing import state_hash
from engine.reducers import fold
from engine.snapshots import prefix_end, rebuild, rebuild_at, snapshot_dir, state_at
from engine.whatif import fork_prefix


@pytest.fixture(scope="module")
def events(viz_log: Path) -> list[Event]:
    evs, _ = read_log(viz_log)
    return evs


def test_prefix_is_the_fork_prefix(events: list[Event]) -> None:
    for k in (0, 1, 13, 40, events[-1].tick):
        assert events[: prefix_end(events, k)] == fork_prefix(events, k)


def test_cached_state_equals_the_fold_and_is_reused(events: list[Event], tmp_path: Path) -> None:
    k = 37
    want = state_hash(fold(fork_prefix(events, k)))
    cold = rebuild_at(events, k, tmp_path, every=10)
    assert cold.from_snapshot == 0 and state_hash(cold.state) == want
    names = sorted(p.name for p in tmp_path.glob("*.pkl"))
    assert [n.split("-")[0] for n in names] == ["000010", "000020", "000030", "000037"]
    warm = rebuild_at(events, k, tmp_path, every=10)
    assert warm.from_snapshot == cold.n_events and warm.folded == 0
    assert state_hash(warm.state) == want
    assert warm.next_seq == events[warm.n_events - 1].seq + 1
    # a later tick starts from the nearest earlier snapshot
    later = rebuild_at(events, 41, tmp_path, every=10)
    assert later.from_snapshot == cold.n_events and state_hash(later.state) == state_hash(fold(fork_prefix(events, 41)))
    # arrays of a loaded state are read-only again, as reducers expect
    assert not warm.state.occupancy.grid.flags.writeable  # type: ignore[union-attr]


def test_deleting_the_cache_changes_nothing_but_speed(events: list[Event], tmp_path: Path) -> None:
    a = state_at(events, 20, tmp_path)
    for p in tmp_path.glob("*.pkl"):
        p.unlink()
    b = state_at(events, 20, tmp_path)
    assert state_hash(a) == state_hash(b) == state_hash(state_at(events, 20, None))


def test_a_foreign_log_never_uses_the_snapshot(events: list[Event], tmp_path: Path) -> None:
    rebuild_at(events, 25, tmp_path, every=1000)
    # the same log with one observation changed: same ticks and lengths, other content
    i = next(i for i, e in enumerate(events) if isinstance(e, ActionExecuted) and e.tick == 10)
    other = list(events)
    other[i] = events[i].model_copy(update={"collided": not events[i].collided})  # type: ignore[attr-defined]
    r = rebuild_at(other, 25, tmp_path, every=1000)
    assert r.from_snapshot == 0
    assert state_hash(r.state) == state_hash(fold(fork_prefix(other, 25)))


def test_a_corrupt_or_tampered_snapshot_is_ignored(events: list[Event], tmp_path: Path) -> None:
    n = prefix_end(events, 25)
    want = state_hash(fold(events[:n]))
    rebuild(events, n, tmp_path, every=1000)
    (snap,) = tmp_path.glob("*.pkl")
    snap.write_bytes(b"garbage")
    assert rebuild(events, n, tmp_path, every=1000).from_snapshot == 0
    # a well-formed file under the right name but for another prefix is refused too
    blob = pickle.loads(snap.read_bytes())
    blob["events"] = n - 1
    snap.write_bytes(pickle.dumps(blob))
    r = rebuild(events, n, tmp_path, every=1000)
    assert r.from_snapshot == 0 and state_hash(r.state) == want


def test_unwritable_cache_is_not_an_error(events: list[Event], tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    r = rebuild_at(events, 12, blocker / "cache")
    assert r.from_snapshot == 0 and r.state.tick == 12


def test_snapshot_dir_is_beside_the_log() -> None:
    assert snapshot_dir("/runs/a.mcap") == Path("/runs/a.mcap.snap")
