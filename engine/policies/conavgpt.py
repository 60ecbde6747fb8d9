"""The Co-NavGPT baseline's frontier assignment (Yu et al., 2025), asked of a planner model.

Co-NavGPT describes the shared top view to a language model and asks which frontier each
robot should explore next. Its prompt lists the task ("Locate the <goal>"), each robot's
position, the mapped objects, wall segments, each robot's previous goal and the largest
unexplored frontiers (centroid and size, at most four), and its answer is one line per
robot, ``robot_i: frontier_j``. Here the same description is one ``assign_frontiers``
request through the recorded gateway (:func:`planner_payload`), with positions in map
metres instead of pixels, each frontier's path distance from every robot and the object
categories near it, and no walls (our map has no wall segments; the frontiers' distances
carry what the walls told the model about reachability). The answer has a JSON schema::

    {"assignments": [{"robot": "r0", "frontier": 1}, {"robot": "r1", "frontier": 0}]}

Frontier numbers are the request's. A robot the answer leaves without a usable frontier —
the answer failed (malformed, a timeout), names no frontier for it, or names one that is
not described or that it cannot reach — goes to its nearest frontier instead (Greedy's
rule: nearest by path, another robot's goal avoided), and ``PlannerAnswerApplied.fallbacks``
records why. Co-NavGPT itself crashed on a malformed answer.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from engine.events.types import RequestKind
from engine.policies.allocation import greedy_assignment
from engine.policies.config import PolicyConfig
from engine.policies.shortlists import Candidate, FrontierContext
from engine.reducers.state import Answer, MissionState

KIND: RequestKind = "assign_frontiers"


def described_frontiers(ctx: FrontierContext, most: int) -> list[int]:
    """Ids of the goals described to the planner: the ``most`` largest frontiers (ties by id).

    Co-NavGPT describes frontiers only; a map without any (everything seen, a room left
    only behind a doorway too narrow to plan through) offers its cover places instead,
    so that the planner still has somewhere to send a robot.
    """
    goals = [f for f in ctx.frontiers if f.kind == "frontier"] or list(ctx.frontiers)
    goals.sort(key=lambda f: (-f.size, f.id))
    return [f.id for f in goals[:most]]


def _by_frontier(ctx: FrontierContext, robot: str) -> dict[int, Candidate]:
    return {c.frontier.id: c for c in ctx.feasible.get(robot, ())}


def planner_payload(state: MissionState, cfg: PolicyConfig, ctx: FrontierContext, robots: Sequence[str]) -> dict[str, Any]:
    """The ``assign_frontiers`` request: tasks, robots, frontiers, mapped objects (see module doc)."""
    ec = cfg.exploration
    shown = described_frontiers(ctx, ec.planner_frontiers)
    fmap = {f.id: f for f in ctx.frontiers}
    reach = {r: _by_frontier(ctx, r) for r in robots}
    previous = {a.robot: a.frontier for a in state.assignments}
    poses = [state.robot(r).pose for r in robots]
    objects = sorted(
        (min(math.hypot(i.center[0] - p.x, i.center[1] - p.y) for p in poses), jid)
        for jid, i in state.instances.items()
        if i.bounds is not None
    )[: ec.planner_objects]
    radius = cfg.field.context_radius_m
    frontiers = []
    for k, fid in enumerate(shown):
        f = fmap[fid]
        near = sorted(
            {i.category for i in state.instances.values() if math.hypot(i.center[0] - f.xy[0], i.center[1] - f.xy[1]) <= radius}
        )
        frontiers.append(
            {
                "id": k,
                "x": round(f.xy[0], 2),
                "y": round(f.xy[1], 2),
                "cells": int(f.size),
                "distance_m": {r: round(reach[r][fid].length_m, 2) if fid in reach[r] else None for r in robots},
                "near": near,
            }
        )
    rows = []
    for r, p in zip(robots, poses, strict=True):
        prev = previous.get(r)
        rows.append({"id": r, "x": round(p.x, 2), "y": round(p.y, 2), "previous": None if prev is None else [round(prev.x, 2), round(prev.y, 2)]})
    described = []
    for _d, jid in objects:
        b = state.instances[jid].bounds
        assert b is not None
        described.append({"category": state.instances[jid].category, "box": [round(b[0], 2), round(b[1], 2), round(b[3], 2), round(b[4], 2)]})
    tasks = [t.spec.text for t in state.tasks if t.status in ("open", "verified")]
    return {"tasks": tasks, "robots": rows, "frontiers": frontiers, "objects": described}


def _match(ctx: FrontierContext, robot: str, xy: tuple[float, float], radius: float) -> Candidate | None:
    """The robot's feasible goal at ``xy`` (within ``radius``: the map may have grown since)."""
    best: tuple[float, int, Candidate] | None = None
    for c in ctx.feasible.get(robot, ()):
        d = math.hypot(c.frontier.xy[0] - xy[0], c.frontier.xy[1] - xy[1])
        if d <= radius + 1e-9 and (best is None or (d, c.frontier.id) < best[:2]):
            best = (d, c.frontier.id, c)
    return None if best is None else best[2]


def planner_goals(
    answer: Answer, request: Mapping[str, Any], ctx: FrontierContext, robots: Sequence[str], cfg: PolicyConfig
) -> tuple[dict[str, Candidate], dict[str, str]]:
    """The planner's goal per robot, and for each robot that falls back to its nearest frontier, why."""
    described = request.get("frontiers") or []
    chosen: dict[str, Candidate] = {}
    why: dict[str, str] = {}
    picks: dict[str, Any] = {}
    if not answer.ok:
        reason = f"the planner's answer failed: {answer.error or 'no answer'}"
        why = {r: reason for r in robots}
    else:
        for entry in answer.payload.get("assignments") or []:
            if isinstance(entry, Mapping) and isinstance(entry.get("robot"), str):
                picks.setdefault(entry["robot"], entry.get("frontier"))
    for r in robots:
        if r in why:
            continue
        if r not in picks:
            why[r] = "the planner named no frontier for it"
            continue
        k = picks[r]
        if not isinstance(k, int) or isinstance(k, bool) or not 0 <= k < len(described):
            why[r] = f"frontier {k!r} is not one of the {len(described)} described"
            continue
        f = described[k]
        cand = _match(ctx, r, (float(f["x"]), float(f["y"])), cfg.joint.prev_match_m)
        if cand is None:
            why[r] = f"frontier {k} is not reachable for it"
            continue
        chosen[r] = cand
    fall = [r for r in robots if r in why]
    if fall:
        # Greedy goes robot by robot: the planner's picks first (fixed), then the rest
        fixed = replace(ctx, feasible={**ctx.feasible, **{r: (c,) for r, c in chosen.items()}})
        chosen = greedy_assignment(fixed, [*chosen, *fall], cfg.joint.min_separation_m)
    return {r: chosen[r] for r in robots if r in chosen}, why
