"""The exploration façade the composed CoRelNav policy calls (Sec. III-D, Eqs. 3-4).

``plan_exploration`` builds the frontier context once (traversability, frontiers,
rollouts, shortlists ``P_i``), then dispatches on ``cfg.exploration.strategy``:

* ``corelnav``: joint assignment ``argmax Q_A`` (Eq. 4) over the shortlists, full active
  set when feasible, else the best of all largest feasible subsets (omitted robots keep
  their previous goal while it is still valid, else take their own best shortlist goal);
  hysteresis keeps the previous ordered tuple unless ``Delta Q >= delta_h``. With
  ``joint.enabled = False`` it is the "w/o Joint Allocation" ablation (= ``no_joint``).
* ``greedy`` (Visser et al.), ``cost_utility`` (Juliá et al.), ``no_joint``: see
  ``engine.policies.allocation``.
* ``vln_game``: VLN-Game's own frontier choice, robot by robot (``engine.policies.vlngame``).
* ``co_navgpt`` is not planned here: a planner model assigns the frontiers, one model
  round trip per plan (``engine.policies.conavgpt``; the policy asks and applies).

A previous goal is still valid when one of the robot's currently feasible frontiers
lies within ``joint.prev_match_m`` of it (the same frontier, re-extracted on the grown
map); that frontier's candidate then stands for the previous goal.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from engine.events.types import Assignment, Purpose, Waypoint
from engine.policies.allocation import (
    cost_utility_assignment,
    greedy_assignment,
    no_joint_assignment,
    problem_for,
)
from engine.policies.config import PolicyConfig
from engine.policies.planning import PlanCache
from engine.policies.shortlists import Candidate, FrontierContext, build_context, shortlist_logs
from engine.policies.vlngame import vln_game_assignment
from engine.reducers.state import MissionState


@dataclass(frozen=True)
class ExplorationPlan:
    """One tick's exploration decision (what ``GoalsAssigned`` records)."""

    assignments: tuple[Assignment, ...] = ()
    paths: dict[str, tuple[tuple[float, float], ...]] = field(default_factory=dict)
    q_value: float = 0.0
    kept_previous: bool = False
    shortlists: dict[str, list[dict[str, float | str | None]]] = field(default_factory=dict)
    #: ``CommandIssued.purpose`` per robot: ``explore`` for a frontier, ``view`` for a
    #: complementary viewpoint of an UNCERTAIN target, ``cover`` for a new panorama place
    #: once nothing else is left (the task is the assignment's)
    purposes: dict[str, Purpose] = field(default_factory=dict)


def planning_robots(state: MissionState, cfg: PolicyConfig, robots: Sequence[str]) -> list[str]:
    """Active robots among ``robots`` in index order, at most ``planning.max_robots`` (0 = all)."""
    active = sorted((state.robot(r) for r in robots if state.robot(r).status == "active"), key=lambda r: (r.index, r.id))
    if cfg.planning.max_robots > 0:
        active = active[: cfg.planning.max_robots]
    return [r.id for r in active]


def previous_candidates(state: MissionState, ctx: FrontierContext, radius: float) -> dict[str, Candidate]:
    """For each previous assignment still valid, the feasible candidate that stands for it."""
    out: dict[str, Candidate] = {}
    for a in state.assignments:
        best: tuple[float, int, Candidate] | None = None
        for c in ctx.feasible.get(a.robot, ()):
            d = math.hypot(c.frontier.xy[0] - a.frontier.x, c.frontier.xy[1] - a.frontier.y)
            if d <= radius + 1e-9 and (best is None or (d, c.frontier.id) < best[:2]):
                best = (d, c.frontier.id, c)
        if best is not None:
            out[a.robot] = best[2]
    return out


def plan_from(chosen: dict[str, Candidate], q: float, kept: bool, ctx: FrontierContext) -> ExplorationPlan:
    rids = sorted(chosen)
    assignments = tuple(
        Assignment(robot=r, frontier=Waypoint(x=round(chosen[r].frontier.xy[0], 4), y=round(chosen[r].frontier.xy[1], 4)), task=chosen[r].task, score=round(chosen[r].P, 6))
        for r in rids
    )
    paths = {r: tuple((round(x, 4), round(y, 4)) for x, y in chosen[r].waypoints) for r in rids}
    label: dict[str, Purpose] = {"frontier": "explore", "view": "view", "cover": "cover"}
    purposes = {r: label[chosen[r].frontier.kind] for r in rids}
    return ExplorationPlan(assignments, paths, round(float(q), 6), kept, shortlist_logs(ctx), purposes)


def _tuple_q(ctx: FrontierContext, cfg: PolicyConfig, chosen: dict[str, Candidate]) -> float:
    if not chosen:
        return 0.0
    prob = problem_for(ctx, cfg, chosen)
    picks = np.array([[prob.index_of(chosen[r]) for r in sorted(chosen)]])
    return float(prob.score(picks)[0])


def joint_plan(state: MissionState, cfg: PolicyConfig, ctx: FrontierContext, robots: Sequence[str]) -> ExplorationPlan:
    """CoRelNav's Eq. 4 assignment with subset fallback and hysteresis."""
    prev = previous_candidates(state, ctx, cfg.joint.prev_match_m)
    prob = problem_for(ctx, cfg, prev)
    best = prob.solve_largest(robots)
    if best is None:
        return ExplorationPlan(shortlists=shortlist_logs(ctx))
    chosen = {r: prob.cands[i] for r, i in zip(best.robots, best.picks, strict=True)}
    q, kept = best.q, False
    prev_robots = tuple(sorted(a.robot for a in state.assignments))
    if prev_robots == tuple(sorted(best.robots)) and all(r in prev for r in best.robots):
        picks = np.array([[prob.index_of(prev[r]) for r in best.robots]])
        if bool(prob.is_valid(picks)[0]):
            q_prev = float(prob.score(picks)[0])
            if best.q - q_prev < cfg.joint.delta_h:
                chosen = {r: prev[r] for r in best.robots}
                q, kept = q_prev, True
    for r in robots:
        if r not in chosen and ctx.shortlists.get(r):
            chosen[r] = prev.get(r, ctx.shortlists[r][0])
    return plan_from(chosen, q, kept, ctx)


def plan_exploration(state: MissionState, cfg: PolicyConfig, robots: Sequence[str], cache: PlanCache | None = None) -> ExplorationPlan:
    """Frontier goals for ``robots`` under ``cfg.exploration.strategy`` (pure, deterministic).

    ``cache`` shares traversability and distance fields with the other stages of one
    policy call (``planning.PlanCache``); it changes no result.
    """
    strategy = cfg.exploration.strategy
    if strategy == "co_navgpt":
        raise ValueError("co_navgpt goals come from a planner model (engine.policies.conavgpt), not from plan_exploration")
    ids = planning_robots(state, cfg, robots)
    ctx = build_context(state, cfg, ids, cache) if ids else None
    if ctx is None or not ctx.frontiers:
        return ExplorationPlan(shortlists=shortlist_logs(ctx) if ctx is not None else {})
    if strategy == "corelnav" and cfg.joint.enabled:
        return joint_plan(state, cfg, ctx, ids)
    if strategy == "greedy":
        chosen = greedy_assignment(ctx, ids, cfg.joint.min_separation_m)
    elif strategy == "cost_utility":
        chosen = cost_utility_assignment(ctx, ids, cfg.exploration.cost_utility_beta)
    elif strategy == "vln_game":
        chosen = vln_game_assignment(state, cfg, ctx, ids)
    else:
        chosen = no_joint_assignment(ctx, ids)
    return plan_from(chosen, _tuple_q(ctx, cfg, chosen), False, ctx)
