"""What-if forks: continue a logged mission from tick K with another policy.

The fork's log holds the parent's events up to the observations of tick K (the state
*at* tick K, before any decision of that tick), then the new policy's run. Those
prefix events are copied from the parent's file as stored (``engine.events.rawlog``),
never decoded and re-encoded; the run's digest is a hash list of content digests, and
the snapshot the fork starts from holds the prefix's, so the fork's digest is that of
its decoded content all the same.

Where the fork starts from (``engine.snapshots``): the newest snapshot at or before
tick K, written by ``corelnav run`` while it ran (or by an earlier fork's fold), then
the few ticks after it folded. The adapter is brought to tick K the same way: restored
from the snapshot's adapter record (``engine.adapter.Snapshottable``) and run through
the parent's commands of those few ticks; without one (an old log, a robot), it is
started afresh and replays every command of the prefix. Either way the observations it
produces are checked against the log, so a simulator that no longer reproduces the
parent is reported, not silently forked.

Model answers come from the parent's log where the request is identical, and from the
configured provider otherwise (gateway mode ``whatif``).

Which policy made which decision is recorded in the MCAP metadata record
``corelnav.fork`` (parent digest, fork tick, parent preset and config), not in an
event: so a fork from tick 0 with the logged policy *is* the original run — same
events, same digest — and ``replay`` checks decisions before K against the parent's
policy and from K on against the fork's.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from engine.adapter import Adapter, snapshot_of
from engine.events.base import Event
from engine.events.log import digest_of
from engine.events.rawlog import RawLog
from engine.events.types import CommandIssued, MissionEnded, MissionStarted, ModelResponded
from engine.gateway import Gateway
from engine.mission import Mission, mission_from_dict
from engine.policies.base import Policy
from engine.policies.config import logged_config
from engine.reducers.mission import with_policy_rules
from engine.reducers.state import MissionState
from engine.runtime import Recorder, RunResult, open_writer, run_loop
from engine.snapshots import DEFAULT_EVERY, Snapshot, SnapshotStore, raw_prefix_end, resume

FORK_METADATA = "corelnav.fork"
log = logging.getLogger("corelnav.whatif")


class ForkError(ValueError):
    """The fork cannot be made (bad tick, or the adapter no longer reproduces the log)."""


def fork_prefix(events: Sequence[Event], from_tick: int) -> list[Event]:
    """Events up to and including the observations of ``from_tick``, no decisions of it."""
    out: list[Event] = []
    for e in events:
        if isinstance(e, MissionEnded):
            break
        if e.tick < from_tick or (e.tick == from_tick and not type(e).DECISION and not isinstance(e, ModelResponded)):
            out.append(e)
        elif e.tick > from_tick:
            break
    return out


def last_tick(events: Sequence[Event]) -> int:
    return max((e.tick for e in events if not isinstance(e, MissionEnded)), default=0)


def raw_last_tick(raw: RawLog) -> int:
    """``last_tick`` of a stored log (ticks never decrease in sequence order)."""
    for m in reversed(raw.messages):
        if m.type_name != "MissionEnded":
            return m.tick
    return 0


@dataclass
class ForkTiming:
    """Where a fork's start went (seconds; ``corelnav whatif --json`` prints it)."""

    snapshot_tick: int | None = None
    folded_events: int = 0
    resimulated_ticks: int = 0
    parts: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"snapshot_tick": self.snapshot_tick, "folded_events": self.folded_events,
                "resimulated_ticks": self.resimulated_ticks, **{k: round(v, 4) for k, v in self.parts.items()}}


class _Resim:
    """The adapter brought along the parent's commands, tick by tick, on demand."""

    def __init__(self, raw: RawLog, adapter: Adapter, lo: int, hi: int, next_tick: int) -> None:
        self.adapter = adapter
        #: the tick the adapter is at before the first ``advance_to`` (0: started afresh)
        self.at_tick = next_tick - 1
        self.next_tick = next_tick
        self.produced: list[Event] = []
        self.commands: dict[int, list[CommandIssued]] = {}
        for e in raw.where(["CommandIssued"], lo, hi):
            assert isinstance(e, CommandIssued)
            self.commands.setdefault(e.tick, []).append(e)

    def advance_to(self, tick: int) -> None:
        for t in range(self.next_tick, tick + 1):
            self.produced.extend(self.adapter.execute(self.commands.get(t - 1, []), t))
        self.next_tick = max(self.next_tick, tick + 1)

    def snapshot_at(self, tick: int) -> Mapping[str, Any] | None:
        self.advance_to(tick)
        return snapshot_of(self.adapter)


def whatif(
    parent: RawLog | Sequence[Event],
    from_tick: int,
    policy: Policy,
    make_adapter: Callable[[Mission], Adapter],
    gateway: Gateway,
    out: str | Path | None,
    parent_path: str = "",
    models_info: dict[str, Any] | None = None,
    snapshots: SnapshotStore | str | Path | None = None,
    parent_digest: str | None = None,
    ticks: int | None = None,
    on_tick: Callable[[MissionState], None] | None = None,
    timing: ForkTiming | None = None,
    snapshot_every: int = DEFAULT_EVERY,
    mission: Mission | None = None,
) -> RunResult:
    """Fork ``parent`` at ``from_tick`` with ``policy``; ``snapshots`` is the parent's snapshot store.

    ``ticks``: continue at most this many ticks after ``from_tick``. The fork's own log
    gets snapshots too (``snapshot_dir(out)``), so a fork of the fork starts fast.
    ``mission``: the logged mission, if the caller has validated it already.
    """
    clock = time.perf_counter
    t0 = clock()
    timing = timing if timing is not None else ForkTiming()
    raw = parent if isinstance(parent, RawLog) else RawLog.from_events(parent_path, list(parent))
    if not raw.messages or raw.messages[0].type_name != "MissionStarted":
        raise ForkError("the parent log does not start with MissionStarted")
    start = raw.event(0)
    assert isinstance(start, MissionStarted)
    end_tick = raw_last_tick(raw)
    if from_tick < 0 or from_tick > end_tick:
        raise ForkError(f"--from-tick {from_tick}: the log has ticks 0..{end_tick}")
    parent_sharing = logged_config(start.policy).team.sharing
    if policy.config.team.sharing != parent_sharing:
        # the prefix was folded with per-robot views or without them; a fork cannot switch
        raise ForkError(f"team.sharing: the fork's is {policy.config.team.sharing}, the parent's {parent_sharing} (its prefix was "
                        "folded so): fork with a preset of the same sharing, or run the other preset from the start")
    mission = mission if mission is not None else mission_from_dict(start.mission, "MissionStarted.mission")
    store = snapshots if isinstance(snapshots, SnapshotStore) else SnapshotStore(snapshots) if snapshots is not None else None
    snap = store.best(raw, len(raw.messages), max_tick=from_tick) if store is not None else None
    timing.parts["snapshot_s"] = clock() - t0
    n = raw_prefix_end(raw, from_tick, snap.n if snap is not None else 0)
    fork_meta = {
        "parent": parent_path,
        "parent_digest": parent_digest or digest_of(store.digests(raw) if store is not None else
                                                    [raw.event(i).content_digest() for i in range(len(raw.messages))]),
        "from_tick": str(from_tick),
        "parent_preset": start.preset,
        "parent_policy": json.dumps(start.policy, sort_keys=True),
    }
    inputs = [parent_path] if parent_path else []
    writer = open_writer(out, mission, policy.preset, {FORK_METADATA: json.dumps(fork_meta, sort_keys=True)}, inputs)
    fork_store = SnapshotStore(f"{out}.snap") if out is not None else None
    if fork_store is not None:
        fork_store.clear()  # an earlier fork's of this --out (the writer holds its lock now)
    rec = Recorder(writer)
    adapter = make_adapter(mission)
    new_start = start.model_copy(
        update={
            "policy": policy.config.model_dump(mode="json"),
            "preset": policy.preset,
            "models": models_info if models_info is not None else start.models,
        }
    )

    def prologue() -> None:
        rec.record(new_start)
        t = clock()
        resim, first = _bring_adapter(raw, adapter, mission, snap, n)
        resumed = resume(raw, n, store, snapshot=snap, adapter_at=resim.snapshot_at)  # new snapshots get the adapter's record too
        resim.advance_to(from_tick)
        timing.parts["fold_and_resimulate_s"] = clock() - t
        timing.snapshot_tick = snap.tick if snap is not None else None
        timing.folded_events, timing.resimulated_ticks = resumed.folded, from_tick - resim.at_tick
        observed = [e for e in raw.events(first, n) if e.source == adapter.name or e.source.startswith(adapter.name)]
        _check_reproduced(observed, resim.produced)
        # The parent's folded prefix is the fork's state at from_tick; from the fork's
        # first decision on, the reducers fold with the fork's thresholds (replay does
        # the same switch at the same place).
        t = clock()
        rec.adopt_raw(raw, 1, n, resumed.digests[1:n], resumed.source_seq, with_policy_rules(resumed.state, new_start.policy))
        timing.parts["copy_prefix_s"] = clock() - t
        timing.parts["start_s"] = clock() - t0

    budget = from_tick + 1 + ticks if ticks is not None else None
    return run_loop(rec, mission, adapter, policy, gateway, out, from_tick, budget, prologue, on_tick,
                    snapshots=fork_store, snapshot_every=snapshot_every)


def _bring_adapter(raw: RawLog, adapter: Adapter, mission: Mission, snap: Snapshot | None, n: int) -> tuple[_Resim, int]:
    """A ``_Resim`` positioned at the snapshot's tick (restored) or at tick 0 (started), and
    the first message whose observations it will reproduce."""
    restore = getattr(adapter, "restore", None)
    if snap is not None and snap.adapter is not None and restore is not None:
        try:
            restore(mission, dict(snap.adapter))
            return _Resim(raw, adapter, snap.n, n, snap.tick + 1), snap.n
        except ValueError as why:  # another version's record: re-simulate instead
            log.warning("the snapshot's adapter record is not usable (%s): re-simulating the prefix", why)
    resim = _Resim(raw, adapter, 0, n, 1)
    resim.produced.extend(adapter.start(mission))
    return resim, 1


def _same_content(a: object, b: object) -> bool:
    """Deep equality of decoded content; arrays compared by dtype, shape and values."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_content(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same_content(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def _check_reproduced(logged: list[Event], produced: list[Event]) -> None:
    if len(logged) != len(produced):
        raise ForkError(f"the adapter produced {len(produced)} observations up to the fork tick, the log has {len(logged)}")
    for a, b in zip(logged, produced, strict=True):
        if not _same_content(a.decision_content(), b.decision_content()):
            raise ForkError(f"the adapter no longer reproduces the log at tick {a.tick} ({type(a).__name__}); fork from an earlier tick")


def fork_info(metadata: dict[str, dict[str, str]]) -> dict[str, Any] | None:
    """The fork record of a log's metadata, decoded; None for an original run."""
    for name, md in metadata.items():
        if name == "corelnav" and FORK_METADATA in md:
            info: dict[str, Any] = json.loads(md[FORK_METADATA])
            info["from_tick"] = int(info["from_tick"])
            info["parent_policy"] = json.loads(info["parent_policy"])
            return info
    return None
