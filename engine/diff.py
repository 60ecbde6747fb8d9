"""Comparing two runs: outcomes, the first differing decision, per-task timelines."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from engine.events.base import Event
from engine.events.codec import content_digest
from engine.events.types import (
    CandidateProposed,
    MissionEnded,
    PolicyInvoked,
    TargetAssigned,
    TaskClosed,
    VerificationJudged,
)

if TYPE_CHECKING:  # ``inspect`` imports this module: the reducers and the replay (policies) only when used
    from engine.reducers.state import InstanceRecord


@dataclass
class FirstDifference:
    index: int
    tick_a: int | None
    tick_b: int | None
    event_a: str | None
    event_b: str | None
    a: Any
    b: Any

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "tick_a": self.tick_a,
            "tick_b": self.tick_b,
            "event_a": self.event_a,
            "event_b": self.event_b,
            "a": self.a,
            "b": self.b,
        }


def decisions(events: Sequence[Event]) -> list[Event]:
    return [e for e in events if type(e).DECISION and not isinstance(e, PolicyInvoked)]


def first_difference(a: Sequence[Event], b: Sequence[Event]) -> FirstDifference | None:
    """The first decision (in order) where the two runs differ, or None."""
    from engine.replay import _short

    da, db = decisions(a), decisions(b)
    for i in range(max(len(da), len(db))):
        ea = da[i] if i < len(da) else None
        eb = db[i] if i < len(db) else None
        if ea is not None and eb is not None:
            if content_digest(ea.decision_content()).digest() == content_digest(eb.decision_content()).digest():
                continue
        return FirstDifference(
            index=i,
            tick_a=ea.tick if ea else None,
            tick_b=eb.tick if eb else None,
            event_a=type(ea).__name__ if ea else None,
            event_b=type(eb).__name__ if eb else None,
            a=_short(ea),
            b=_short(eb),
        )
    return None


def instance_story(inst: InstanceRecord) -> dict[str, Any]:
    """What an instance of ``I_t`` is made of and why (association provenance).

    ``sources``: each robot track (robot, local detection id, first and last tick) it
    absorbed; ``merged``: instances later found to be it; ``why``: how each track joined
    ("new", "overlap 0.62", "track, overlap 0.08", "merged #7: overlap 0.71").
    """
    return {
        "id": inst.id,
        "category": inst.category,
        "votes": {c: w for c, w in inst.votes},
        "sources": [{"robot": r, "local_id": lid, "first_tick": f, "last_tick": la} for r, lid, f, la in inst.sources],
        "merged": list(inst.merged),
        "why": [{"tick": t, "robot": r, "local_id": lid, "how": how} for t, r, lid, how in inst.why],
    }


def task_timeline(events: Sequence[Event], score: Mapping[str, Any] | None = None) -> dict[str, list[dict[str, Any]]]:
    """Per task: candidate proposals, verdicts, assignment and closing, in order.

    With an adapter's ``score`` (``MissionEnded.outcome["score"]`` or a scorer's result;
    plain data, read only where present): the task's first closing carries ``success``
    and, when it failed, the scorer's one-line ``reason``; a verdict carries ``correct``
    (True/False: its target is/is not a right object; None: unknown) and ``object`` (the
    world object it matched) where the score judged it (``verification.verdicts``, by seq).
    """
    tasks_score: Mapping[str, Any] = (score or {}).get("tasks") or {}
    truth: dict[int, Mapping[str, Any]] = {
        int(v["seq"]): v for v in ((score or {}).get("verification") or {}).get("verdicts") or [] if int(v.get("seq", -1)) >= 0
    }
    closed: set[str] = set()
    out: dict[str, list[dict[str, Any]]] = {}
    for e in events:
        if isinstance(e, CandidateProposed):
            out.setdefault(e.task, []).append({"tick": e.tick, "what": "candidate", "instance": e.target_id, "node": e.node})
        elif isinstance(e, VerificationJudged):
            out.setdefault(e.task, []).append(
                {
                    "tick": e.tick,
                    "what": "verdict",
                    "instance": e.target_id,
                    "answer": e.answer,
                    "gate": e.gate,
                    "why": e.gate_reason,
                    "nodes": list(e.nodes),
                    "aggregated": e.aggregated,
                    "clauses": [dict(c) for c in e.clauses],
                    **({"correct": truth[e.seq].get("correct"), "object": truth[e.seq].get("object")} if e.seq in truth else {}),
                }
            )
        elif isinstance(e, TargetAssigned):
            out.setdefault(e.task, []).append({"tick": e.tick, "what": "assigned", "instance": e.instance, "robot": e.robot})
        elif isinstance(e, TaskClosed):
            step: dict[str, Any] = {"tick": e.tick, "what": "closed", "instance": e.instance, "robot": e.robot}
            t = tasks_score.get(e.task)
            if t is not None and e.task not in closed:  # the first closing is the one scored
                step["success"] = bool(t.get("success"))
                if t.get("reason"):
                    step["reason"] = t["reason"]
            closed.add(e.task)
            out.setdefault(e.task, []).append(step)
    return out


def outcome_of(events: Sequence[Event]) -> dict[str, Any]:
    end = next((e for e in reversed(events) if isinstance(e, MissionEnded)), None)
    return dict(end.outcome) if end is not None else {}
