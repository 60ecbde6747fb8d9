"""State snapshots: a cache beside a log so that the state at tick K is rebuilt fast.

Why: folding a 600-tick two-robot log from scratch takes seconds (every frame updates
the occupancy map and the instance point caches), and ``whatif`` needs the state at
its fork tick. A snapshot is a pickled ``MissionState`` written the first time a
prefix is folded; later rebuilds load the nearest one and fold only the rest.

A snapshot is *only* a cache (DESIGN.md): it is never the source of truth, and deleting
the directory changes nothing but speed. So that a stale or foreign snapshot is never
used, each file is named by its tick and a key that is the SHA-256 of

* the decoded content of every event up to that point (``engine.events.codec.content_digest``,
  the same digest that identifies a run), and
* a fingerprint of the code that folds them (engine version plus the source of the
  reducers, the state and the event models), so a reducer change invalidates every
  snapshot even without a version bump.

Which state: ``state_at(events, K)`` is the state a fork at tick K starts from — the
events before tick K and the observations of tick K, no decision of tick K (exactly
``engine.whatif.fork_prefix``). Snapshots are taken at those points every ``every``
ticks and at every point asked for.

Trust: pickles execute code when loaded, so a snapshot directory has the trust of the
directory the log is in; the key check guards against staleness, not against an
attacker who can write there.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, fields, is_dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from engine.events.base import Event
from engine.events.types import MissionEnded, ModelResponded
from engine.reducers import reduce
from engine.reducers.state import MissionState
from engine.version import ENGINE_VERSION

#: bump when the file layout changes
FORMAT = 1
DEFAULT_EVERY = 25
SUFFIX = ".snap"
#: sources whose change makes every snapshot stale (relative to the ``engine`` package)
_FINGERPRINT_SOURCES = ("reducers", "events/types.py", "events/base.py", "events/codec.py", "events/upcast.py")


def snapshot_dir(log_path: str | Path) -> Path:
    """The conventional cache directory of a log: ``LOG.snap/`` beside it."""
    p = Path(log_path)
    return p.with_name(p.name + SUFFIX)


@cache
def code_fingerprint() -> str:
    """SHA-256 of the engine version and the folding code's source (computed once per process)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256(f"corelnav-snapshot/{FORMAT}/{ENGINE_VERSION}".encode())
    for rel in _FINGERPRINT_SOURCES:
        p = root / rel
        files = sorted(p.rglob("*.py")) if p.is_dir() else [p]
        for f in files:
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def prefix_end(events: Sequence[Event], tick: int) -> int:
    """Length of the prefix a fork at ``tick`` starts from (see the module docstring)."""
    for i, e in enumerate(events):
        if isinstance(e, MissionEnded) or e.tick > tick:
            return i
        if e.tick == tick and (type(e).DECISION or isinstance(e, ModelResponded)):
            return i
    return len(events)


def _checkpoints(events: Sequence[Event], n: int, every: int) -> list[int]:
    """Prefix lengths <= n worth a snapshot: the fork point of every ``every``-th tick, and n."""
    points = {n}
    last = events[n - 1].tick if n else 0
    for t in range(every, last + 1, every):
        p = prefix_end(events, t)
        if 0 < p <= n:
            points.add(p)
    return sorted(p for p in points if p > 0)


def _digests(events: Sequence[Event], points: Sequence[int]) -> dict[int, str]:
    """Snapshot keys at each prefix length in ``points`` (one pass over the events)."""
    fp = code_fingerprint()
    h = hashlib.sha256()
    out: dict[int, str] = {}
    want = set(points)
    end = max(points, default=0)
    for i in range(end):
        events[i].digest_into(h)
        if i + 1 in want:
            out[i + 1] = hashlib.sha256(f"{fp}:{h.hexdigest()}".encode()).hexdigest()
    return out


def _name(events: Sequence[Event], n: int, key: str) -> str:
    return f"{events[n - 1].tick:06d}-{n}-{key}.pkl"


def _existing(cache_dir: Path, n: int) -> set[int]:
    """Prefix lengths <= n of snapshots already in the cache (e.g. earlier fork points)."""
    out: set[int] = set()
    try:
        names = [p.name for p in cache_dir.glob("*.pkl")]
    except OSError:
        return out
    for name in names:
        parts = name.split("-")
        if len(parts) == 3 and parts[1].isdigit() and 0 < int(parts[1]) <= n:
            out.add(int(parts[1]))
    return out


def _freeze(value: Any) -> Any:
    """Mark every array of a loaded state read-only again (reducers rely on it)."""
    if isinstance(value, np.ndarray):
        value.flags.writeable = False
    elif is_dataclass(value) and not isinstance(value, type):
        for f in fields(value):
            _freeze(getattr(value, f.name))
    elif isinstance(value, dict):
        for v in value.values():
            _freeze(v)
    elif isinstance(value, list | tuple | frozenset):
        for v in value:
            _freeze(v)
    return value


def _load(path: Path, key: str, n: int) -> MissionState | None:
    try:
        with open(path, "rb") as f:
            blob = pickle.load(f)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError, ValueError, TypeError):
        return None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT or blob.get("key") != key or blob.get("events") != n:
        return None
    state = blob.get("state")
    return _freeze(state) if isinstance(state, MissionState) else None


def _save(cache_dir: Path, name: str, key: str, n: int, state: MissionState) -> None:
    """Write atomically; a cache that cannot be written is skipped, never an error."""
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=cache_dir, prefix=".tmp-", suffix=".pkl")
        with os.fdopen(fd, "wb") as f:
            pickle.dump({"format": FORMAT, "key": key, "events": n, "state": state}, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, cache_dir / name)
    except OSError:
        return


@dataclass(frozen=True)
class Rebuilt:
    """The state after the first ``n_events`` events, how it was obtained, and the next seq."""

    state: MissionState
    n_events: int
    #: the seq the next recorded event gets (events are numbered 0, 1, ... in a log)
    next_seq: int
    #: prefix length of the snapshot it started from (0: folded from scratch)
    from_snapshot: int
    folded: int


def rebuild(events: Sequence[Event], n: int, cache_dir: str | Path | None = None, every: int = DEFAULT_EVERY,
            write: bool = True) -> Rebuilt:
    """``fold(events[:n])``, starting from the newest valid snapshot and writing new ones.

    Without ``cache_dir`` it is a plain fold. The result is identical either way (the
    tests compare state hashes).
    """
    if not 0 <= n <= len(events):
        raise ValueError(f"prefix length {n} outside 0..{len(events)}")
    next_seq = events[n - 1].seq + 1 if n else 0
    if cache_dir is None or n == 0:
        state = MissionState()
        for e in events[:n]:
            state = reduce(state, e)
        return Rebuilt(state, n, next_seq, 0, n)
    cdir = Path(cache_dir)
    points = sorted(set(_checkpoints(events, n, max(1, every))) | _existing(cdir, n))
    keys = _digests(events, points)
    start, state = 0, MissionState()
    for p in reversed(points):
        path = cdir / _name(events, p, keys[p])
        if not path.exists():
            continue
        loaded = _load(path, keys[p], p)
        if loaded is not None:
            start, state = p, loaded
            break
        try:
            path.unlink(missing_ok=True)  # unreadable or not what its name says: useless as a cache
        except OSError:
            pass
    todo = [p for p in points if p > start]
    for i in range(start, n):
        state = reduce(state, events[i])
        if todo and i + 1 == todo[0]:
            todo.pop(0)
            name = _name(events, i + 1, keys[i + 1])
            if write and not (cdir / name).exists():
                _save(cdir, name, keys[i + 1], i + 1, state)
    return Rebuilt(state, n, next_seq, start, n - start)


def rebuild_at(events: Sequence[Event], tick: int, cache_dir: str | Path | None = None, every: int = DEFAULT_EVERY) -> Rebuilt:
    """The state a fork at ``tick`` starts from (``fold(fork_prefix(events, tick))``)."""
    return rebuild(events, prefix_end(events, tick), cache_dir, every)


def state_at(events: Sequence[Event], tick: int, cache_dir: str | Path | None = None) -> MissionState:
    """The state at ``tick`` (before its decisions), using and filling the snapshot cache."""
    return rebuild_at(events, tick, cache_dir).state


__all__ = ["DEFAULT_EVERY", "Rebuilt", "code_fingerprint", "prefix_end", "rebuild", "rebuild_at", "snapshot_dir", "state_at"]
