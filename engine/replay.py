"""Strict replay: fold a log and re-run the policy at every recorded decision.

At every ``PolicyInvoked`` the policy runs on the state as it was (everything before
it folded, the marker included) and its output is compared, in canonical form, with
the decisions recorded right after the marker. The first difference is reported with
tick, event and both values. Recorded events — not recomputed ones — are what gets
folded, so replay never calls a model: ``ModelResponded`` events come from the log.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from engine.events.base import Event
from engine.events.codec import canonical_json, content_digest
from engine.events.types import PolicyInvoked

if TYPE_CHECKING:  # the reducers load in replay(): ``corelnav diff`` imports _short only
    from engine.policies.base import Policy
    from engine.reducers.state import MissionState


@dataclass
class Divergence:
    tick: int
    seq: int
    event: str
    expected: Any
    actual: Any

    def to_dict(self) -> dict[str, Any]:
        return {"tick": self.tick, "seq": self.seq, "event": self.event, "expected": self.expected, "actual": self.actual}


@dataclass
class ReplayResult:
    digest: str
    divergence: Divergence | None
    decisions_checked: int
    state: MissionState
    tick_hashes: list[str] = field(default_factory=list)
    #: wall seconds spent folding events (reducers and digest) and in the policy's
    #: ``decide`` (the check); not part of any digest
    fold_s: float = 0.0
    policy_s: float = 0.0


def _short(e: Event | None) -> Any:
    if e is None:
        return None
    d = e.decision_content()
    text = canonical_json(_jsonable(d))
    return text if len(text) <= 4000 else text[:4000] + "…"


def _jsonable(value: Any) -> Any:
    import numpy as np

    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return {"dtype": str(value.dtype), "shape": list(value.shape), "sha256": hashlib.sha256(value.tobytes()).hexdigest()}
    return value


def _same(a: Event, b: Event) -> bool:
    return bool(content_digest(a.decision_content()).digest() == content_digest(b.decision_content()).digest())


def _recorded_batch(events: Sequence[Event], start: int) -> list[Event]:
    out = []
    i = start
    while i < len(events) and type(events[i]).DECISION and not isinstance(events[i], PolicyInvoked):
        out.append(events[i])
        i += 1
    return out


def replay(
    events: Sequence[Event],
    policy: Policy | None,
    keep_tick_hashes: bool = False,
    stop_at_divergence: bool = True,
    until_tick: int | None = None,
    on_event: Callable[[MissionState, Event], None] | None = None,
    parent_policy: Policy | None = None,
    fork_tick: int = 0,
) -> ReplayResult:
    """Fold ``events``; with a policy, check every recorded decision batch.

    A what-if fork's decisions before ``fork_tick`` were made by ``parent_policy``, on a
    state folded with the parent's rules; from the fork's first decision round on, the
    state folds with the fork's (:func:`engine.reducers.mission.with_policy_rules`).
    """
    from engine.hashing import state_hash
    from engine.reducers import reduce
    from engine.reducers.mission import with_policy_rules
    from engine.reducers.state import MissionState

    state = MissionState()
    h = hashlib.sha256()
    divergence: Divergence | None = None
    checked = 0
    hashes: list[str] = []
    current_tick = 0
    forked = parent_policy is None
    fold_s = policy_s = 0.0
    for i, e in enumerate(events):
        t0 = time.perf_counter()
        if until_tick is not None and e.tick > until_tick:
            break
        if keep_tick_hashes and e.tick > current_tick:
            hashes.append(state_hash(state))
            current_tick = e.tick
        if not forked and isinstance(e, PolicyInvoked) and e.tick >= fork_tick and policy is not None:
            state = with_policy_rules(state, policy.config.model_dump(mode="json"))
            forked = True
        state = reduce(state, e)
        if not forked and i == 0 and parent_policy is not None:
            state = with_policy_rules(state, parent_policy.config.model_dump(mode="json"))
        h.update(e.content_digest())  # the run's hash list (engine.events.log.log_digest)
        fold_s += time.perf_counter() - t0
        if on_event is not None:
            on_event(state, e)
        if policy is None or divergence is not None or not isinstance(e, PolicyInvoked):
            continue
        recorded = _recorded_batch(events, i + 1)
        decider = parent_policy if (parent_policy is not None and e.tick < fork_tick) else policy
        t1 = time.perf_counter()
        expected = list(decider.decide(state).events)
        policy_s += time.perf_counter() - t1
        checked += 1
        for k in range(max(len(recorded), len(expected))):
            rec = recorded[k] if k < len(recorded) else None
            exp = expected[k] if k < len(expected) else None
            if rec is None or exp is None or not _same(rec, exp):
                divergence = Divergence(
                    tick=e.tick,
                    seq=rec.seq if rec is not None else e.seq,
                    event=type(rec or exp).__name__,
                    expected=_short(rec),
                    actual=_short(exp),
                )
                break
        if divergence is not None and stop_at_divergence:
            break
    if keep_tick_hashes:
        hashes.append(state_hash(state))
    return ReplayResult(digest=h.hexdigest(), divergence=divergence, decisions_checked=checked, state=state, tick_hashes=hashes,
                        fold_s=fold_s, policy_s=policy_s)
