"""State snapshots: a cache beside a log so that the state at tick K is had in milliseconds.

Why: folding a 600-tick two-robot log from scratch takes seconds (every frame updates
the occupancy map and the instance point caches), and ``whatif`` needs the state at its
fork tick. ``corelnav run`` writes a snapshot every ``DEFAULT_EVERY`` ticks while it runs
(``engine.runtime``), and a fork that had to fold writes them as it goes, so that every
later fork loads the nearest one and folds at most a few ticks.

What a snapshot holds, at the point a fork at tick K starts from (the events before tick
K and the observations of tick K, no decision of tick K: ``prefix_end``):

* the ``MissionState`` in arrays and JSON (:mod:`engine.statecodec`),
* the content digest of every event before that point (``Event.content_digest``: the
  run's digest is a hash list over them, so a fork resumes it without decoding its
  parent's frames),
* the per-source MCAP sequence counters of the log there (a fork's log continues them),
* the adapter's own snapshot where the run had one (``engine.adapter.Snapshottable``:
  the simulator's robots, paths and the perception model's tracks), so that a fork
  restores the simulator instead of re-simulating the prefix.

A snapshot is *only* a cache (DESIGN.md): deleting the directory changes nothing but
speed. So that a stale or foreign one is never used, each is keyed by the SHA-256 of

* the first n messages of the log *as stored* (``engine.events.rawlog.raw_digest_update``:
  a cache must not be used for a file whose bytes differ), and
* a fingerprint of the code that folds them (engine version plus the source of the
  reducers, the state and the event models), so a reducer change invalidates every
  snapshot even without a version bump.

Format and trust: ``TICK-N-KEY.json`` is a manifest: its MAC on the first line, then
JSON naming its arrays (and the array of event digests) by their SHA-256, with their
dtype and shape; the arrays are ``objects/SHA.z`` files (the raw little-endian bytes,
zlib-compressed, read with ``numpy.frombuffer``), shared by every snapshot that holds the same array,
so the point caches of instances not seen since the last snapshot are stored once.
Nothing in it can execute code when loaded. Before use it is verified: the key must be
the one computed from *this* log's bytes and *this* code, the MAC (HMAC-SHA256 under a
secret only this user can read, ``engine.usercache.secret``, mode 0600) over the
manifest's bytes must match, so a file planted or altered by anyone else is refused, and
every array must hash to its name. (The decoded state is not hashed again on load, which
would cost a tenth of a second a fork: the MAC and the array hashes already say it is
the one this user's corelnav encoded, and the codec's round trip is pinned by
``tests/viz/test_snapshots_cache.py``.) A snapshot that fails any check is ignored with
a warning (and rewritten by the next fold).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from engine import usercache
from engine.events.base import Event
from engine.events.rawlog import RawLog
from engine.events.types import EVENT_BY_NAME, MissionEnded, ModelResponded
from engine.reducers import reduce
from engine.reducers.state import MissionState
from engine.statecodec import DTYPES, EncodeMemo, StateCodecError, array_id, decode, encode
from engine.version import ENGINE_VERSION

log = logging.getLogger("corelnav.snapshots")

#: bump when the file layout changes
FORMAT = 3
EXT = ".json"
OBJECTS = "objects"
OBJECT_EXT = ".z"
#: ticks between snapshots: a fork folds (and re-simulates) at most ``DEFAULT_EVERY - 1`` ticks
DEFAULT_EVERY = 10
SUFFIX = ".snap"
#: sources whose change makes every snapshot stale (relative to the ``engine`` package)
_FINGERPRINT_SOURCES = ("reducers", "events/types.py", "events/base.py", "events/codec.py", "events/upcast.py", "statecodec.py")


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


def raw_prefix_end(raw: RawLog, tick: int, start: int = 0) -> int:
    """``prefix_end`` over stored messages, from message ``start`` on (reads only their JSON)."""
    for i in range(start, len(raw.messages)):
        m = raw.messages[i]
        cls = EVENT_BY_NAME.get(m.type_name)
        if cls is MissionEnded or m.tick > tick:
            return i
        if m.tick == tick and (cls is None or cls.DECISION or cls is ModelResponded):
            return i
    return len(raw.messages)


def snapshot_key(raw_key: str) -> str:
    """A snapshot's key: this code's fingerprint and the SHA-256 of the log's first n messages."""
    return hashlib.sha256(f"{code_fingerprint()}:{raw_key}".encode()).hexdigest()


@dataclass(frozen=True)
class Snapshot:
    """What a fork starting after the first ``n`` events needs (see the module docstring)."""

    n: int
    tick: int
    state: MissionState
    #: ``Event.content_digest`` of each of the first ``n`` events
    digests: tuple[bytes, ...]
    #: per-source MCAP ``sequence`` counters after the first ``n`` events
    source_seq: Mapping[str, int]
    #: the adapter's ``snapshot()`` at this point, where the run that wrote it had one
    adapter: Mapping[str, Any] | None = None


class SnapshotRefused(ValueError):
    """A snapshot file that failed verification (says why)."""


@dataclass(frozen=True)
class _Entry:
    tick: int
    n: int
    key: str
    path: Path


class SnapshotStore:
    """The snapshots of one log (its ``LOG.snap/`` directory)."""

    def __init__(self, directory: str | Path) -> None:
        self.dir = Path(directory)
        #: what the previous ``save`` encoded (a run's successive states share most of it)
        self._memo = EncodeMemo()
        #: arrays this store wrote or found on disk (no ``stat`` per array per save)
        self._stored: set[str] = set()

    # -- writing
    def save(self, raw_key: str, snap: Snapshot) -> bool:
        """Write ``snap`` for a log whose first ``snap.n`` messages hash to ``raw_key``.

        A cache that cannot be written is skipped (False), never an error: the run goes on.
        """
        secret = usercache.secret()
        if secret is None:
            return False
        try:
            tree, named = encode(snap.state, self._memo)
        except StateCodecError as e:
            log.warning("snapshot not written: %s", e)
            return False
        key = snapshot_key(raw_key)
        digests = np.frombuffer(b"".join(snap.digests), dtype=np.uint8).reshape(-1, 32)
        ids = [*sorted(named), array_id(digests)]
        arrays = [*(named[i] for i in ids[:-1]), digests]
        described = [[aid, a.dtype.newbyteorder("<").str, list(a.shape)] for aid, a in zip(ids, arrays, strict=True)]
        manifest: dict[str, Any] = {
            "format": FORMAT,
            "key": key,
            "events": snap.n,
            "tick": snap.tick,
            "arrays": described[:-1],
            "digests": described[-1],
            "source_seq": dict(sorted(snap.source_seq.items())),
            "adapter": snap.adapter,
            "state": tree,
        }
        try:
            body = json.dumps(manifest, sort_keys=True, separators=(",", ":")).encode()
            text = usercache.mac(secret, body) + b"\n" + body
            objects = self.dir / OBJECTS
            objects.mkdir(parents=True, exist_ok=True)
            for a, aid in zip(arrays, ids, strict=True):
                if aid in self._stored:
                    continue
                path = objects / f"{aid}{OBJECT_EXT}"
                if not path.exists():  # content-addressed: the same array is stored once
                    data = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<")).tobytes()
                    usercache.write_atomic(path, zlib.compress(data, 1))
                self._stored.add(aid)
            usercache.write_atomic(self.dir / f"{snap.tick:06d}-{snap.n}-{key}{EXT}", text)
        except (OSError, TypeError, ValueError) as e:
            log.warning("snapshot not written: %s", e)
            return False
        return True

    def clear(self) -> None:
        """Remove every snapshot and array of this store (files of this module's naming only)."""
        for e in self.entries():
            e.path.unlink(missing_ok=True)
        try:
            objects = list((self.dir / OBJECTS).glob(f"*{OBJECT_EXT}"))
        except OSError:
            return
        for p in objects:
            p.unlink(missing_ok=True)
        self._stored.clear()

    # -- reading
    def entries(self) -> list[_Entry]:
        """Snapshot files by name (unverified), newest first."""
        out: list[_Entry] = []
        try:
            paths = list(self.dir.glob(f"*{EXT}"))
        except OSError:
            return out
        for p in paths:
            parts = p.name[: -len(EXT)].split("-")
            if len(parts) == 3 and parts[0].isdigit() and parts[1].isdigit() and len(parts[2]) == 64:
                out.append(_Entry(int(parts[0]), int(parts[1]), parts[2], p))
        return sorted(out, key=lambda e: (e.n, e.tick), reverse=True)

    def _matching(self, raw: RawLog, entries: list[_Entry]) -> list[tuple[_Entry, str]]:
        """The entries whose name is the key of ``raw``'s bytes and this code (unverified yet)."""
        entries = [e for e in entries if 0 < e.n <= len(raw.messages)]
        raw_keys = raw.raw_keys(sorted({e.n for e in entries})) if entries else {}
        out = []
        for e in entries:
            key = snapshot_key(raw_keys[e.n])
            if e.key == key:  # else another log's, or another version of the code's
                out.append((e, key))
        return out

    def best(self, raw: RawLog, n_max: int, max_tick: int | None = None) -> Snapshot | None:
        """The newest verified snapshot of ``raw`` covering at most ``n_max`` events.

        With ``max_tick``: only snapshots a fork at ``max_tick`` can start from (taken at
        the top of a tick no later than it, not the one a run writes at its end).
        """
        entries = [e for e in self.entries() if e.n <= n_max]
        if max_tick is not None:
            entries = [e for e in entries if e.tick <= max_tick and e.n < len(raw.messages)
                       and raw_prefix_end(raw, e.tick, e.n - 1) == e.n]
        for e, key in self._matching(raw, entries):
            try:
                return self.load(e.path, key, e.n)
            except SnapshotRefused as why:
                log.warning("ignoring snapshot %s: %s; it will be rebuilt", e.path, why)
                try:
                    e.path.unlink(missing_ok=True)  # not what its name says: useless as a cache
                except OSError:
                    pass
        return None

    def digests(self, raw: RawLog) -> list[bytes]:
        """Every event's content digest: the newest verified snapshot's, then the rest decoded.

        Reads only manifests (no state is decoded): the parent digest a fork records.
        """
        for e, key in self._matching(raw, self.entries()):
            try:
                blob = self._digest_blob(self._manifest(e.path, key, e.n), e.n)
            except SnapshotRefused as why:
                log.warning("ignoring snapshot %s: %s", e.path, why)
                continue
            out = [blob[i: i + 32] for i in range(0, len(blob), 32)]
            return out + [raw.event(i).content_digest() for i in range(e.n, len(raw.messages))]
        return [raw.event(i).content_digest() for i in range(len(raw.messages))]

    def _manifest(self, path: Path, key: str, n: int) -> dict[str, Any]:
        """The manifest in ``path`` if its format, key and MAC verify (else ``SnapshotRefused``)."""
        secret = usercache.secret()
        if secret is None:
            raise SnapshotRefused("no snapshot secret available")
        try:
            mac, _, body = path.read_bytes().partition(b"\n")
        except OSError as e:
            raise SnapshotRefused(f"unreadable ({type(e).__name__})") from None
        if not hmac.compare_digest(mac, usercache.mac(secret, body)):
            raise SnapshotRefused("its MAC does not verify (not written by this user's corelnav, or altered)")
        try:
            manifest = json.loads(body)
        except (ValueError, UnicodeDecodeError) as e:
            raise SnapshotRefused(f"unreadable ({type(e).__name__})") from None
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            raise SnapshotRefused("not a snapshot of this format")
        if manifest.get("key") != key or manifest.get("events") != n:
            raise SnapshotRefused("folds other events or other code than this log's")
        return manifest

    def load(self, path: Path, key: str, n: int) -> Snapshot:
        """The verified snapshot in ``path``; raises ``SnapshotRefused`` naming the failed check."""
        manifest = self._manifest(path, key, n)
        arrays: dict[str, np.ndarray] = {}
        for entry in manifest.get("arrays") or []:
            a = self._array(entry)
            arrays[str(entry[0])] = a
        try:
            state = decode(manifest.get("state"), arrays)
        except StateCodecError as e:
            raise SnapshotRefused(f"malformed state: {e}") from None
        blob = self._digest_blob(manifest, n)
        seqs = manifest.get("source_seq")
        adapter = manifest.get("adapter")
        if not isinstance(seqs, dict) or not all(isinstance(v, int) for v in seqs.values()):
            raise SnapshotRefused("malformed sequence counters")
        return Snapshot(n, int(manifest.get("tick", 0)), state, tuple(blob[i: i + 32] for i in range(0, len(blob), 32)),
                        {str(k): int(v) for k, v in seqs.items()}, adapter if isinstance(adapter, dict) else None)

    def _array(self, entry: Any) -> np.ndarray:
        """The array a manifest entry ``[id, dtype, shape]`` names, checked against its id."""
        if not (isinstance(entry, list) and len(entry) == 3 and isinstance(entry[0], str) and isinstance(entry[1], str)
                and isinstance(entry[2], list) and all(type(d) is int and d >= 0 for d in entry[2])):
            raise SnapshotRefused("malformed array entry")
        aid, dtype, shape = entry
        if len(aid) != 64 or not all(c in "0123456789abcdef" for c in aid):
            raise SnapshotRefused("malformed array name")
        try:
            dt = np.dtype(dtype)
        except TypeError:
            raise SnapshotRefused(f"array {aid[:12]}: dtype {dtype!r}") from None
        if dt.name not in DTYPES:
            raise SnapshotRefused(f"array {aid[:12]}: dtype {dtype!r} is not a state dtype")
        try:
            data = zlib.decompress((self.dir / OBJECTS / f"{aid}{OBJECT_EXT}").read_bytes())
            a = np.frombuffer(data, dtype=dt).reshape(shape)
        except (OSError, ValueError, zlib.error) as e:
            raise SnapshotRefused(f"array {aid[:12]} unreadable ({type(e).__name__})") from None
        a = a.astype(dt.newbyteorder("="), copy=False)
        if array_id(a) != aid:
            raise SnapshotRefused(f"array {aid[:12]} does not hash to its name")
        return a

    def _digest_blob(self, manifest: Mapping[str, Any], n: int) -> bytes:
        a = self._array(manifest.get("digests"))
        if a.dtype != np.uint8 or a.shape != (n, 32):
            raise SnapshotRefused("its event digests do not cover its events")
        return a.tobytes()


# --------------------------------------------------------------------------- resuming a fold


@dataclass
class Resumed:
    """The fold of a log's first ``n`` events, its events' digests, and where it started."""

    state: MissionState
    n: int
    digests: list[bytes]
    source_seq: dict[str, int]
    #: the snapshot it started from (None: folded from the first event)
    snapshot: Snapshot | None
    folded: int

    @property
    def from_snapshot(self) -> int:
        return self.snapshot.n if self.snapshot is not None else 0


def checkpoint_ticks(last: int, every: int) -> list[int]:
    """The ticks a snapshot is taken at: every ``every``-th after tick 0."""
    return list(range(every, last + 1, every)) if every > 0 else []


def resume(raw: RawLog, n: int, store: SnapshotStore | None = None, every: int = DEFAULT_EVERY,
           write: bool = True, snapshot: Snapshot | None = None,
           adapter_at: Callable[[int], Mapping[str, Any] | None] | None = None) -> Resumed:
    """``fold(events[:n])`` of ``raw``, from its newest valid snapshot, writing new ones as it folds.

    Without ``store`` it is a plain fold. The result is identical either way (the tests
    compare state hashes and digests). ``snapshot``: start from this one (already chosen
    and verified). ``adapter_at(tick)``: the adapter's snapshot at each tick a snapshot
    is written at (a fork re-simulating its prefix passes its adapter's).
    """
    if not 0 <= n <= len(raw.messages):
        raise ValueError(f"prefix length {n} outside 0..{len(raw.messages)}")
    snap = snapshot if snapshot is not None else store.best(raw, n) if store is not None else None
    if snap is not None:
        state, digests, seqs, start = snap.state, list(snap.digests), dict(snap.source_seq), snap.n
    else:
        state, digests, seqs, start = MissionState(), [], {}, 0
    points: dict[int, int] = {}
    if store is not None and write and n > start:
        last = raw.event(n - 1).tick
        for t in checkpoint_ticks(last, max(1, every)):
            p = raw_prefix_end(raw, t, start)
            if start < p <= n:
                points[p] = t
        existing = {e.n for e in store.entries()}
        points = {p: t for p, t in points.items() if p not in existing}
    raw_keys = raw.raw_keys(sorted(points)) if points else {}
    for i in range(start, n):
        e = raw.event(i)
        state = reduce(state, e)
        digests.append(e.content_digest())
        seqs[e.source] = seqs.get(e.source, 0) + 1
        if store is not None and i + 1 in points:
            t = points[i + 1]
            store.save(raw_keys[i + 1], Snapshot(i + 1, t, state, tuple(digests), dict(seqs), adapter_at(t) if adapter_at else None))
    return Resumed(state, n, digests, seqs, snap, n - start)


__all__ = ["DEFAULT_EVERY", "Resumed", "Snapshot", "SnapshotRefused", "SnapshotStore", "checkpoint_ticks", "code_fingerprint",
           "prefix_end", "raw_prefix_end", "resume", "snapshot_dir", "snapshot_key"]
