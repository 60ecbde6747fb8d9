"""The policy interface and helpers every policy uses.

A policy is a pure function of the mission state and its config: ``decide(state)``
returns a :class:`Decision` — its decision events (``ModelRequested``,
``GoalsAssigned``, ``CommandIssued`` …), stamped with the state's tick, and the state
with those events folded in. A policy folds its own decisions anyway (a later stage
must see what an earlier one decided), so the runtime adopts that state instead of
folding every decision a second time; replay folds the *recorded* decisions and so
checks that the two agree. The runtime calls the policy in rounds within a tick: while
a round asks models something, the answers are recorded and the policy is called again
(``state.round`` tells which round it is, ``state.last_round`` whether it is the last).
Randomness, where needed, comes from ``policy_rng(seed, tick, salt)``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from engine.events.base import Event
from engine.events.codec import canonical_json, sha256_hex
from engine.events.types import ModelRequested, RequestKind
from engine.policies.config import PolicyConfig
from engine.reducers import reduce
from engine.reducers.state import MissionState


@dataclass(frozen=True)
class Decision:
    """One policy call: the decisions in order, and ``state`` with each folded in."""

    events: tuple[Event, ...]
    state: MissionState


def stamp(state: MissionState, event: Event) -> Event:
    """A decision as the log will hold it: the state's tick, the engine as source, and
    the next sequence number (the runtime records decisions right after the state's
    last event, so ``state.seq + 1``) — the fold of a stamped decision is the fold of
    the logged one, field for field."""
    seq = state.seq + 1
    if event.tick == state.tick and event.source == "engine" and event.seq == seq:
        return event
    return event.model_copy(update={"tick": state.tick, "source": "engine", "seq": seq})


def decided(state: MissionState, events: Sequence[Event]) -> Decision:
    """Stamp and fold ``events`` in order: the :class:`Decision` of a simple policy."""
    out = []
    for e in events:
        e = stamp(state, e)
        out.append(e)
        state = reduce(state, e)
    return Decision(tuple(out), state)


@runtime_checkable
class Policy(Protocol):
    preset: str
    config: PolicyConfig

    def decide(self, state: MissionState) -> Decision: ...


def request_key(kind: str, payload: dict[str, Any]) -> str:
    """SHA-256 of the canonical request: what the gateway records and replays by."""
    return sha256_hex(canonical_json({"kind": kind, "payload": payload}))


def model_request(
    state: MissionState,
    kind: RequestKind,
    payload: dict[str, Any],
    refs: dict[str, Any] | None = None,
    index: int = 0,
    attempt: int = 0,
) -> ModelRequested:
    """A ``ModelRequested`` decision with a fresh, deterministic id.

    The id is the kind and the number of requests recorded before it (``index`` counts
    requests built from the same state; in a robot's own view, its requests, and the id
    names the robot): unique within a log and never parsed —
    ``attempt`` and ``kind`` are fields of their own.
    """
    n = state.models.n_requests + index
    # a robot's own view counts only its own requests: its ids carry its name
    rid = f"{kind}-{state.view_of}-{n}" if state.view_of is not None else f"{kind}-{n}"
    return ModelRequested(
        tick=state.tick,
        request_id=rid,
        kind=kind,
        payload=payload,
        key=request_key(kind, payload),
        attempt=attempt,
        refs=refs or {},
    )


def observed_box(state: MissionState, instance: int) -> tuple[float, float, float, float, float, float] | None:
    """The instance's observed box, rounded to millimetres (recorded with verdicts and
    closings, so scoring can tell which physical object the engine meant)."""
    inst = state.instances.get(instance)
    if inst is None:
        return None
    b = inst.bbox
    return (round(b[0], 3), round(b[1], 3), round(b[2], 3), round(b[3], 3), round(b[4], 3), round(b[5], 3))


def policy_rng(seed: int, tick: int, salt: str = "") -> np.random.Generator:
    """A generator seeded from the mission seed, the tick and a purpose string."""
    digest = hashlib.sha256(f"{seed}:{tick}:{salt}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))
