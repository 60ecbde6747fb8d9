"""The mission loop of DESIGN.md: adapter events in, policy decisions out, all logged.

```
adapter.start(mission) -> events
loop per tick:
    record(event): log.append(e); state = reduce(state, e)
    round r = 0 .. max_rounds-1: record(PolicyInvoked(r)); decision = policy.decide(state)
        record decision.events (logged, digested; the policy's folded state adopted)
        model requests -> gateway -> ModelResponded (recorded); next round
    commands of the tick -> adapter.execute(commands, tick + 1) -> observation events
```

Every round's decisions carry the tick they were made at. Each event is folded once
and digested once: decisions arrive already folded in ``Decision.state``. The round
limit ``MAX_ROUNDS`` is logged in ``MissionStarted.max_rounds`` and read back from the
state (``state.rules.max_rounds``), so replay and policies never copy it. The writer
flushes after the prologue (``MissionStarted`` and the adapter's start events) and once
per tick. ``MissionEnded`` closes the log with the outcome (engine view, plus the
adapter's ground-truth score where it has one).
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from engine.adapter import Adapter, Recording, Scorer, snapshot_of
from engine.events.base import Event
from engine.events.log import LogWriter
from engine.events.rawlog import RawLog
from engine.events.types import (
    EVENT_BY_NAME,
    CommandIssued,
    FrameObserved,
    MissionEnded,
    MissionStarted,
    ModelRequested,
    PanoramaCaptured,
    PolicyInvoked,
)
from engine.gateway import Gateway
from engine.hashing import state_hash
from engine.mission import Mission
from engine.policies.base import Decision, Policy
from engine.reducers import reduce
from engine.reducers.state import MissionState
from engine.snapshots import DEFAULT_EVERY, Snapshot, SnapshotStore
from engine.version import ENGINE_VERSION

#: at most this many policy rounds per tick (each round may ask models something)
MAX_ROUNDS = 4

#: progress lines (``corelnav -v``); never read back, never in the log
log = logging.getLogger("corelnav.runtime")

#: the event types without images (what scoring reads)
LIGHT_TYPES = tuple(n for n in EVENT_BY_NAME if n not in ("FrameObserved", "PanoramaCaptured"))


class _Stops:
    """Stops asked for from outside the loop, by a signal handler (:func:`request_stop`).

    A ``KeyboardInterrupt`` raised wherever a signal lands can tear the event being
    logged (pydantic even turns one inside a serializer into a serialization error); a
    stop asked for here is honoured at the loop's next safe point instead, between
    events: at a policy round, before the adapter executes, after the prologue.
    """

    loops = 0  # mission loops running (sequential: a what-if's dry run, then its run)
    asked = False


def request_stop() -> bool:
    """Ask the running mission loop to stop as by Ctrl-C, at its next safe point.

    For signal handlers (``corelnav.errors.signals_as_interrupt``). False when no loop
    runs or a stop is already pending (a second signal): the handler should then raise
    ``KeyboardInterrupt`` at once.
    """
    if _Stops.loops <= 0 or _Stops.asked:
        return False
    _Stops.asked = True
    return True


def stop_point() -> None:
    """Raise ``KeyboardInterrupt`` if a stop was asked for (a loop's safe point; inside
    :func:`stoppable`, the caller's between its pieces)."""
    if _Stops.asked:
        raise KeyboardInterrupt


def _leave_loop() -> bool:
    """End one loop's (or one :func:`stoppable`'s) count; whether a stop was asked so far.

    The request is read after the count drops: a signal from then on finds no loop and
    raises at once (``request_stop`` is False), so none is lost between reading the
    request and clearing it with the last count.
    """
    _Stops.loops -= 1
    asked = _Stops.asked
    if _Stops.loops <= 0:
        _Stops.loops, _Stops.asked = 0, False
    return asked


@contextmanager
def stoppable() -> Iterator[None]:
    """Work made of mission loops one after another (a bench's episodes in this process),
    during which a signal asks for a stop instead of raising where it lands.

    Why: between two loops no loop runs, and a ``KeyboardInterrupt`` raised there — in
    the next episode's set-up, its log's header — is turned by pydantic into a
    serialization error, which a bench recorded as a failed episode before going on to
    the rest (exit 0: the Ctrl-C was lost). Inside, the caller checks :func:`stop_point`
    between its pieces, the loops stop at their own safe points, and a stop still
    pending at the end raises there.
    """
    _Stops.loops += 1
    try:
        yield
    finally:
        asked = _leave_loop()
    if asked:
        raise KeyboardInterrupt


class Recorder:
    """Stamps ``seq``, appends to the log, folds into the state and the run digest."""

    def __init__(self, writer: LogWriter | None = None, state: MissionState | None = None, seq: int = 0,
                 listeners: Sequence[Callable[[Event], None]] = ()):
        self.writer = writer
        #: called with every recorded event, after the log append (a live viewer, say);
        #: they see exactly what the log holds and cannot change the run
        self.listeners = tuple(listeners)
        self.state = state if state is not None else MissionState()
        self.seq = seq
        #: the run's digest: SHA-256 over each event's content digest (``engine.events.log.log_digest``)
        self.digest = hashlib.sha256()
        #: each event's ``content_digest``, in order (a snapshot keeps them for a fork)
        self.event_digests: list[bytes] = []
        #: light events (no images) kept for scoring and outcomes
        self.light: list[Event] = []
        #: light events of an adopted prefix, decoded only when scoring asks (a fork's)
        self._light_prefix: Callable[[], list[Event]] | None = None
        self.count = 0

    def record(self, event: Event) -> Event:
        e = self._append(event)
        self.state = reduce(self.state, e)
        return e

    def _append(self, event: Event) -> Event:
        """Stamp ``seq``, log, digest and announce one event (its fold is the caller's)."""
        e = event if event.seq == self.seq else event.model_copy(update={"seq": self.seq})
        self.seq += 1
        if self.writer is not None:
            self.writer.append(e)
        d = e.content_digest()
        self.digest.update(d)
        self.event_digests.append(d)
        if not isinstance(e, FrameObserved | PanoramaCaptured):
            self.light.append(e)
        self.count += 1
        for listen in self.listeners:
            listen(e)
        return e

    def record_decision(self, decision: Decision) -> list[Event]:
        """Log and digest a policy's decisions; adopt the state the policy folded them into.

        Decisions stamped by the policy (``engine.policies.base.stamp``: tick, source and
        the next ``seq``) fold in the policy exactly as they would here, so its state is
        the fold of the logged events (``tests/core/test_contract.py`` compares per-tick
        state hashes with replay's). Unstamped decisions are folded here.
        """
        if [e.seq for e in decision.events] != list(range(self.seq, self.seq + len(decision.events))):
            # not stamped by ``engine.policies.base.stamp``: fold them here instead
            return [self.record(e) for e in decision.events]
        out = [self._append(e) for e in decision.events]
        if out:
            self.state = decision.state
        return out

    def adopt(self, events: Sequence[Event], state: MissionState) -> None:
        """Record events whose fold is already known (a snapshot): log and digest them."""
        for event in events:
            self._append(event)
        self.state = state

    def adopt_raw(self, raw: RawLog, lo: int, hi: int, digests: Sequence[bytes], source_seq: dict[str, int],
                  state: MissionState) -> None:
        """Record messages ``lo..hi`` of another log as they are stored (a fork's prefix).

        Their fold (``state``), content digests and the per-source counters after them are
        already known (a snapshot and the few ticks after it), so nothing is decoded here:
        each message is copied byte for byte where it is of this corelnav's schema, and
        re-encoded from its decoded event otherwise (a parent written by an older version).
        Listeners are not told of them (they are the parent's events, not this run's).
        """
        if len(digests) != hi - lo or raw.messages[lo].log_time != self.seq + 1:
            raise ValueError("adopt_raw: the digests or the sequence numbers do not continue this run")
        if self.writer is not None:
            for i in range(lo, hi):
                m = raw.messages[i]
                if self.writer.can_copy(m):
                    self.writer.append_raw(m)
                else:
                    self.writer.append(raw.event(i))
            self.writer.set_source_counters(source_seq)
        for d in digests:
            self.digest.update(d)
        self.event_digests.extend(digests)
        self._light_prefix = lambda: raw.where(LIGHT_TYPES, lo, hi)
        self.seq = raw.messages[hi - 1].log_time if hi > lo else self.seq
        self.count += hi - lo
        self.state = state

    def light_events(self) -> list[Event]:
        """Every recorded event but the images, an adopted prefix's included (for scoring)."""
        if self._light_prefix is None:
            return list(self.light)
        head = self.light[:1]  # MissionStarted, recorded before the prefix
        return head + self._light_prefix() + self.light[1:]

    def source_counters(self) -> dict[str, int]:
        return self.writer.source_counters() if self.writer is not None else {}

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()


@dataclass
class RunResult:
    log_path: str | None
    digest: str
    outcome: dict[str, Any]
    ticks: int
    events: int
    reason: str
    state: MissionState
    tick_hashes: list[str] = field(default_factory=list)


def engine_outcome(state: MissionState) -> dict[str, Any]:
    """What the engine itself knows: per task, who closed it and when."""
    return {
        "tasks": {
            t.spec.id: {
                "status": t.status,
                "closed_by": t.robot if t.status == "closed" else None,
                "tick": t.closed_tick,
                "instance": t.instance,
                "relational": t.spec.relational,
            }
            for t in state.tasks
        },
        "ticks": state.tick,
        "tokens": state.models.tokens,
    }


def decide_rounds(
    recorder: Recorder, policy: Policy, gateway: Gateway, tick: int
) -> list[CommandIssued]:
    """Run the policy's rounds for one tick; return the commands for the adapter."""
    commands: list[CommandIssued] = []
    for rnd in range(recorder.state.rules.max_rounds):
        stop_point()
        recorder.record(PolicyInvoked(tick=tick, round=rnd))
        decision = policy.decide(recorder.state)
        requests: list[ModelRequested] = []
        for d in recorder.record_decision(decision):
            if isinstance(d, ModelRequested):
                requests.append(d)
            elif isinstance(d, CommandIssued):
                commands.append(d)
        if not requests:
            break
        for req in requests:
            recorder.record(gateway.resolve(req, tick))
    return commands


def mission_done(state: MissionState) -> bool:
    return bool(state.tasks) and all(t.status == "closed" for t in state.tasks)


def parse_failure(state: MissionState) -> str | None:
    """Why the mission cannot go on: a tick ended with the parser's answers but no task.

    A policy retries transport failures within the tick's rounds; when a tick ends with
    answers and still no task, the policy has given up on the instruction.
    """
    if state.tasks or state.mission_tasks:
        return None
    answers = state.models.answers_of("parse_instruction")
    if not answers:
        return None
    return f"the instruction could not be parsed: {answers[-1].error or 'no tasks in the answer'}"


def open_writer(out: str | Path | None, mission: Mission, preset: str, extra: dict[str, str] | None = None,
                inputs: Sequence[str | Path] = ()) -> LogWriter | None:
    """The run's log writer; ``inputs`` (mission file, parent log) are never overwritten."""
    if out is None:
        return None
    meta = {"engine_version": ENGINE_VERSION, "mission": mission.name, "seed": str(mission.seed), "preset": preset}
    meta.update(extra or {})
    return LogWriter(out, metadata=meta, inputs=inputs)


def mission_started(mission: Mission, policy: Policy, models_info: dict[str, Any] | None = None) -> MissionStarted:
    return MissionStarted(
        tick=0,
        mission=mission.model_dump(mode="json"),
        policy=policy.config.model_dump(mode="json"),
        preset=policy.preset,
        engine_version=ENGINE_VERSION,
        seed=mission.seed,
        max_rounds=MAX_ROUNDS,
        models=models_info or {},
    )


def run_mission(
    mission: Mission,
    adapter: Adapter,
    policy: Policy,
    gateway: Gateway,
    out: str | Path | None = None,
    ticks: int | None = None,
    on_tick: Callable[[MissionState], None] | None = None,
    keep_tick_hashes: bool = False,
    models_info: dict[str, Any] | None = None,
    listeners: Sequence[Callable[[Event], None]] = (),
    inputs: Sequence[str | Path] = (),
    snapshots: SnapshotStore | None = None,
    snapshot_every: int = DEFAULT_EVERY,
) -> RunResult:
    """Run a mission closed-loop; the log (if ``out``) alone suffices to replay it.

    A ``ticks`` cap is written into the logged mission's budget, so that a replay or a
    fork of the log knows where the run was meant to stop. ``listeners`` see every
    recorded event as it is logged (a live viewer); they are outputs, never inputs.
    ``inputs`` are files ``out`` must not be (``engine.outputs.OutputError``).
    ``snapshots``: where to write the state (and the adapter's) every ``snapshot_every``
    ticks, so that a what-if fork of the log starts fast (``engine.snapshots``).
    """
    if ticks is not None and ticks < mission.budget_ticks:
        mission = mission.model_copy(update={"budget_ticks": max(1, ticks)})
    rec = Recorder(open_writer(out, mission, policy.preset, inputs=inputs), listeners=listeners)
    if snapshots is not None and rec.writer is not None:
        # an earlier run's, keyed by another file's bytes: never used, only in the way (the
        # writer holds the output's lock now, so a second run of the same --out, refused, clears nothing)
        snapshots.clear()

    def prologue() -> None:
        rec.record(mission_started(mission, policy, models_info))
        for e in adapter.start(mission):
            rec.record(e)

    return run_loop(rec, mission, adapter, policy, gateway, out, 0, ticks, prologue, on_tick, keep_tick_hashes,
                    snapshots, snapshot_every)


def run_loop(
    rec: Recorder,
    mission: Mission,
    adapter: Adapter,
    policy: Policy,
    gateway: Gateway,
    out: str | Path | None,
    start_tick: int,
    ticks: int | None,
    prologue: Callable[[], None],
    on_tick: Callable[[MissionState], None] | None = None,
    keep_tick_hashes: bool = False,
    snapshots: SnapshotStore | None = None,
    snapshot_every: int = DEFAULT_EVERY,
) -> RunResult:
    """The loop from ``start_tick`` on; ``prologue`` records what precedes it."""
    if rec.writer is None:
        snapshots = None  # a snapshot is keyed by the log's bytes: no log, no snapshot
    budget = min(ticks, mission.budget_ticks) if ticks is not None else mission.budget_ticks
    hashes: list[str] = []
    reason = "budget"
    error: str | None = None
    tick = start_tick
    log.info("mission %s: starting at tick %d, budget %d ticks, %d robot(s), policy %s, log %s",
             mission.name, start_tick, budget, len(mission.robots), policy.preset, out if out is not None else "-")
    _Stops.loops += 1  # until _close
    try:
        prologue()
        # MissionStarted and the start observations in a chunk of their own, on disk
        # before tick 0 runs: a crash in tick 0 (even a hard one) keeps them
        rec.flush()
        while True:
            if snapshots is not None and snapshot_every > 0 and tick > start_tick and tick % snapshot_every == 0:
                _snapshot(rec, snapshots, adapter, tick)
            commands = decide_rounds(rec, policy, gateway, tick)
            rec.flush()
            if keep_tick_hashes:
                hashes.append(state_hash(rec.state))
            if on_tick is not None:
                on_tick(rec.state)
            if mission_done(rec.state):
                reason = "tasks_closed"
                break
            error = parse_failure(rec.state)
            if error is not None:
                reason = "fault"
                break
            if isinstance(adapter, Recording) and tick >= adapter.last_tick:
                reason = "input_ended"
                break
            if tick + 1 >= budget:
                reason = "budget"
                break
            tick += 1
            stop_point()
            for e in adapter.execute(commands, tick):
                rec.record(e)
    except KeyboardInterrupt:
        reason = "interrupted"
        _end(rec, mission, adapter, reason, tick, error="interrupted by user")
        _close(rec, adapter)
        raise
    except Exception as exc:
        reason = "fault"
        _end(rec, mission, adapter, reason, tick, error=f"{type(exc).__name__}: {exc}")
        _close(rec, adapter)
        raise
    outcome = _end(rec, mission, adapter, reason, tick, error=error)
    if snapshots is not None:  # the whole run's event digests: a fork's parent digest without decoding it
        _snapshot(rec, snapshots, None, tick)
    # A stop asked for after the loop's last safe point (during the final policy round,
    # or while the adapter and the log close) still stops the caller: the mission ended
    # on its own and its log says so, but a bench or a what-if must not go on to the
    # next run (a Ctrl-C was lost so).
    if _close(rec, adapter):
        raise KeyboardInterrupt
    log.info("mission %s: ended (%s) at tick %d after %d events; digest %s",
             mission.name, reason, tick, rec.count, rec.digest.hexdigest())
    return RunResult(
        log_path=str(out) if out is not None else None,
        digest=rec.digest.hexdigest(),
        outcome=outcome,
        ticks=tick,
        events=rec.count,
        reason=reason,
        state=rec.state,
        tick_hashes=hashes,
    )


def _snapshot(rec: Recorder, store: SnapshotStore, adapter: Adapter | None, tick: int) -> None:
    """The state after the events so far (at the top of a tick: a fork's start point)."""
    assert rec.writer is not None
    adapter_snap = snapshot_of(adapter) if adapter is not None else None
    store.save(rec.writer.raw_key(), Snapshot(rec.count, tick, rec.state, tuple(rec.event_digests), rec.source_counters(),
                                              adapter_snap))


def _end(rec: Recorder, mission: Mission, adapter: Adapter, reason: str, tick: int, error: str | None = None) -> dict[str, Any]:
    outcome = engine_outcome(rec.state)
    if error:
        outcome["error"] = error
    if isinstance(adapter, Scorer) and mission.ground_truth is not None:
        try:
            outcome["score"] = adapter.score(mission, rec.light_events(), state=rec.state)
        except Exception as e:  # scoring must not lose the log
            outcome["score_error"] = f"{type(e).__name__}: {e}"
    try:
        rec.record(MissionEnded(tick=tick, reason=reason, outcome=outcome))
    except Exception:
        pass
    return outcome


def _close(rec: Recorder, adapter: Adapter) -> bool:
    """Close the adapter and the log, and end this loop's count; whether a stop was asked
    (up to the moment this loop stopped counting as running)."""
    try:
        adapter.close()
    finally:
        try:
            if rec.writer is not None:
                rec.writer.close()
        finally:
            asked = _leave_loop()
    return asked
