"""What-if forks: continue a logged mission from tick K with another policy.

The fork's log holds the parent's events up to the observations of tick K (the state
*at* tick K, before any decision of that tick), then the new policy's run. The adapter
is brought to tick K by replaying the parent's commands into a fresh adapter built
from the logged mission — for the simulator that rebuilds the world and moves every
robot exactly as recorded; the observations it returns are checked against the log, so
a simulator that no longer reproduces the parent is reported, not silently forked.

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
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from engine.adapter import Adapter
from engine.events.base import Event
from engine.events.log import log_digest
from engine.events.types import CommandIssued, MissionEnded, MissionStarted, ModelResponded
from engine.gateway import Gateway
from engine.mission import Mission, mission_from_dict
from engine.policies.base import Policy
from engine.policies.config import logged_config
from engine.reducers.mission import with_policy_rules
from engine.runtime import Recorder, RunResult, open_writer, run_loop
from engine.snapshots import rebuild_at

FORK_METADATA = "corelnav.fork"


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


def whatif(
    events: Sequence[Event],
    from_tick: int,
    policy: Policy,
    make_adapter: Callable[[Mission], Adapter],
    gateway: Gateway,
    out: str | Path | None,
    parent_path: str = "",
    models_info: dict[str, Any] | None = None,
    snapshots: str | Path | None = None,
    parent_digest: str | None = None,
) -> RunResult:
    """Fork ``events`` at ``from_tick`` with ``policy``; ``snapshots`` is a state cache dir."""
    if not events or not isinstance(events[0], MissionStarted):
        raise ForkError("the parent log does not start with MissionStarted")
    start: MissionStarted = events[0]
    end_tick = last_tick(events)
    if from_tick < 0 or from_tick > end_tick:
        raise ForkError(f"--from-tick {from_tick}: the log has ticks 0..{end_tick}")
    parent_sharing = logged_config(start.policy).team.sharing
    if policy.config.team.sharing != parent_sharing:
        # the prefix was folded with per-robot views or without them; a fork cannot switch
        raise ForkError(f"team.sharing: the fork's is {policy.config.team.sharing}, the parent's {parent_sharing} (its prefix was "
                        "folded so): fork with a preset of the same sharing, or run the other preset from the start")
    mission = mission_from_dict(start.mission, "MissionStarted.mission")
    prefix = fork_prefix(events, from_tick)
    fork_meta = {
        "parent": parent_path,
        "parent_digest": parent_digest or log_digest(list(events)),
        "from_tick": str(from_tick),
        "parent_preset": start.preset,
        "parent_policy": json.dumps(start.policy, sort_keys=True),
    }
    inputs = [parent_path] if parent_path else []
    rec = Recorder(open_writer(out, mission, policy.preset, {FORK_METADATA: json.dumps(fork_meta, sort_keys=True)}, inputs))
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
        rebuilt = rebuild_at(events, from_tick, snapshots)
        observed = [e for e in prefix[1:] if e.source == adapter.name or e.source.startswith(adapter.name)]
        produced = list(adapter.start(mission))
        commands: dict[int, list[CommandIssued]] = {}
        for e in prefix:
            if isinstance(e, CommandIssued):
                commands.setdefault(e.tick, []).append(e)
        for t in range(1, from_tick + 1):
            produced.extend(adapter.execute(commands.get(t - 1, []), t))
        _check_reproduced(observed, produced)
        # The parent's folded prefix is the fork's state at from_tick; from the fork's
        # first decision on, the reducers fold with the fork's thresholds (replay does
        # the same switch at the same place).
        rec.adopt(prefix[1:], with_policy_rules(rebuilt.state, new_start.policy))

    return run_loop(rec, mission, adapter, policy, gateway, out, from_tick, None, prologue)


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
