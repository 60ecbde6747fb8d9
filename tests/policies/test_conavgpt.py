"""The Co-NavGPT baseline and the paper's protocol for external baselines, as specifications.

* a planner model assigns the frontiers: one ``assign_frontiers`` request per plan,
  describing at most ``planner_frontiers`` of the largest frontiers, each with every
  robot's path distance; its answer is applied in the next round;
* a robot the answer leaves without a usable frontier goes to its nearest one (Greedy's
  rule), and ``PlannerAnswerApplied.fallbacks`` says why;
* under ``tasks.protocol = sequential`` the next task is issued only after the previous
  one closed; ``pool`` (CoRelNav) issues every task at once.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from adapters.models.embedders import HashingEmbedder
from adapters.models.planner import StandInPlanner
from adapters.sim.episodes import generate_episode
from corelnav.backends import make_adapter
from corelnav.providers import build_gateway, models_info
from engine.events.base import Event
from engine.events.log import read_log
from engine.events.types import (
    GoalsAssigned,
    ModelRequested,
    PlannerAnswerApplied,
    TaskClosed,
    TasksRegistered,
)
from engine.gateway import Gateway, ProviderAnswer
from engine.mission import Mission
from engine.policies.allocation import greedy_assignment
from engine.policies.conavgpt import described_frontiers
from engine.policies.exploration import planning_robots
from engine.policies.presets import make_policy, policy_from_log
from engine.policies.shortlists import build_context
from engine.reducers import fold, reduce
from engine.reducers.state import MissionState
from engine.replay import replay
from engine.runtime import run_mission


def _episode() -> Mission:
    m = generate_episode("objnav2", 0, 0)
    return m.model_copy(update={"models": m.models.model_copy(update={"embedder": "hash"})})


def _run(tmp_path: Path, preset: str, gateway: Gateway | None = None, ticks: int = 120, overrides: dict[str, Any] | None = None
         ) -> list[Event]:
    m = _episode()
    policy = make_policy(preset, overrides)
    out = tmp_path / f"{preset}.mcap"
    run_mission(m, make_adapter(m), policy, gateway or build_gateway(m.models), out=out, ticks=ticks, models_info=models_info(m.models))
    events, report = read_log(out)
    assert not report.truncated
    return events


def test_external_baselines_get_the_next_task_only_after_the_previous_one_closed(tmp_path: Path) -> None:
    events = _run(tmp_path, "co-navgpt")
    assert events[0].policy["tasks"]["protocol"] == "sequential"  # recorded in the log
    regs = [(i, e) for i, e in enumerate(events) if isinstance(e, TasksRegistered)]
    closes = {e.task: i for i, e in enumerate(events) if isinstance(e, TaskClosed)}
    assert [[t.id for t in e.tasks] for _, e in regs] == [["t0"], ["t1"]]
    assert regs[0][1].tick == 0
    assert "t0" in closes and regs[1][0] > closes["t0"], "t1 was issued before t0 closed"
    assert "t1" in closes  # and the episode goes on to finish it
    for i, e in enumerate(events):  # nothing works on t1 before it is issued
        if getattr(e, "task", None) == "t1":
            assert i > regs[1][0]


def test_corelnav_keeps_every_task_in_one_pool_unless_told_otherwise(tmp_path: Path) -> None:
    pool = [e for e in _run(tmp_path, "corelnav", ticks=3) if isinstance(e, TasksRegistered)]
    assert [[t.id for t in e.tasks] for e in pool] == [["t0", "t1"]]
    seq = [e for e in _run(tmp_path, "corelnav", ticks=3, overrides={"tasks.protocol": "sequential"}) if isinstance(e, TasksRegistered)]
    assert [[t.id for t in e.tasks] for e in seq] == [["t0"]]


def test_the_planner_is_asked_with_the_largest_frontiers_and_every_robots_distance_and_its_answer_is_followed(tmp_path: Path) -> None:
    events = _run(tmp_path, "co-navgpt", ticks=40)
    policy = policy_from_log(events[0].preset, events[0].policy)
    cfg = policy.config
    asked = 0
    state = MissionState()
    for req in events:  # every event; the planner requests are checked against the state they were made in
        if not (isinstance(req, ModelRequested) and req.kind == "assign_frontiers"):
            state = reduce(state, req)
            continue
        asked += 1
        ids = planning_robots(state, cfg, req.refs["robots"])
        ctx = build_context(state, cfg, ids)
        assert ctx is not None
        shown = described_frontiers(ctx, cfg.exploration.planner_frontiers)
        fr = req.payload["frontiers"]
        assert len(fr) == len(shown) <= cfg.exploration.planner_frontiers
        sizes = [f["cells"] for f in fr]
        assert sizes == sorted(sizes, reverse=True)  # the largest first, as Co-NavGPT lists them
        assert all(set(f["distance_m"]) == set(ids) for f in fr)
        assert [r["id"] for r in req.payload["robots"]] == ids
        assert req.payload["tasks"] == [t.spec.text for t in state.tasks if t.status in ("open", "verified")]
        state = reduce(state, req)
    assert asked >= 2
    # each answer is applied once, by the round after it, and the goals are the planner's
    applied = [e for e in events if isinstance(e, PlannerAnswerApplied)]
    assert applied and len({a.request_id for a in applied}) == len(applied)
    for k, e in enumerate(events):
        if isinstance(e, PlannerAnswerApplied):
            goals = next(g for g in events[k:] if isinstance(g, GoalsAssigned))
            req = next(r for r in events if isinstance(r, ModelRequested) and r.request_id == e.request_id)
            assert req.tick >= e.tick - 1
            answer = next(r for r in events if getattr(r, "request_id", None) == e.request_id and r.type == "ModelResponded")
            picks = {a["robot"]: req.payload["frontiers"][a["frontier"]] for a in answer.payload["assignments"]}
            for a in goals.assignments:
                if a.robot in picks and a.robot not in e.fallbacks:
                    f = picks[a.robot]
                    assert abs(a.frontier.x - f["x"]) + abs(a.frontier.y - f["y"]) <= 2 * cfg.joint.prev_match_m


class ScriptedPlanner:
    """A planner that answers from a script (request k = 0, 1, ...), then like the stand-in."""

    name = "scripted"
    deterministic = True

    def __init__(self, script: list[ProviderAnswer]) -> None:
        self.script = list(script)
        self.standin = StandInPlanner(HashingEmbedder().embed)

    def handles(self, kind: str) -> bool:
        return kind == "assign_frontiers"

    def call(self, kind: str, payload: dict[str, Any]) -> ProviderAnswer:
        return self.script.pop(0) if self.script else self.standin.call(kind, payload)


@pytest.mark.parametrize(
    ("answer", "why_r0", "why_r1"),
    [
        (ProviderAnswer(ok=False, error="schema violation: reply is not JSON"), "the planner's answer failed: schema violation", "the planner's answer failed"),
        (ProviderAnswer(ok=True, payload={"assignments": [{"robot": "r0", "frontier": 99}, {"robot": "r1", "frontier": 0}]}), "frontier 99 is not one of", None),
        (ProviderAnswer(ok=True, payload={"assignments": [{"robot": "r1", "frontier": 0}]}), "the planner named no frontier for it", None),
        (ProviderAnswer(ok=True, payload={"assignments": [{"robot": "r0", "frontier": "zero"}, {"robot": "r1", "frontier": 0}]}), "frontier 'zero' is not", None),
    ],
    ids=["failed", "not-described", "missing", "not-a-number"],
)
def test_a_robot_the_planner_leaves_without_a_usable_frontier_goes_to_its_nearest(
    tmp_path: Path, answer: ProviderAnswer, why_r0: str, why_r1: str | None
) -> None:
    m = _episode()
    gateway = Gateway([HashingEmbedder(), ScriptedPlanner([answer]), *build_gateway(m.models).providers[1:]])
    events = _run(tmp_path, "co-navgpt", gateway=gateway, ticks=2)
    policy = policy_from_log(events[0].preset, events[0].policy)
    k = next(i for i, e in enumerate(events) if isinstance(e, PlannerAnswerApplied))
    applied = events[k]
    assert isinstance(applied, PlannerAnswerApplied)
    assert applied.fallbacks["r0"].startswith(why_r0)
    if why_r1 is None:
        assert "r1" not in applied.fallbacks
    else:
        assert applied.fallbacks["r1"].startswith(why_r1)
    goals = events[k + 1]
    assert isinstance(goals, GoalsAssigned)
    got = {a.robot: (a.frontier.x, a.frontier.y) for a in goals.assignments}
    assert set(got) == {"r0", "r1"}, "every robot still gets a goal"
    # the fallback is Greedy's choice given the planner's usable picks
    state = fold(events[:k])
    ctx = build_context(state, policy.config, ["r0", "r1"])
    assert ctx is not None
    usable = {r: c for r, c in ((r, next(c for c in ctx.feasible[r] if (round(c.frontier.xy[0], 4), round(c.frontier.xy[1], 4)) == got[r])) for r in got)
              if r not in applied.fallbacks}
    from dataclasses import replace

    fixed = replace(ctx, feasible={**ctx.feasible, **{r: (c,) for r, c in usable.items()}})
    greedy = greedy_assignment(fixed, [*usable, *applied.fallbacks], policy.config.joint.min_separation_m)
    for r in applied.fallbacks:
        assert got[r] == (round(greedy[r].frontier.xy[0], 4), round(greedy[r].frontier.xy[1], 4))
    assert replay(events, policy).divergence is None
