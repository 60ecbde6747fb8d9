"""The exploration façade: dispatch, end-to-end joint plans, determinism, latency."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.events.base import Pose
from engine.events.types import TaskSpec
from engine.policies.config import ExplorationConfig, PlanningConfig, PolicyConfig
from engine.policies.exploration import plan_exploration
from engine.reducers.state import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    MissionState,
    OccupancyMap,
    RobotState,
    TaskState,
    frozen_array,
)

RES = 0.075


def corridor_state(p0: tuple[float, float] = (3.0, 1.5), p1: tuple[float, float] = (3.0, 4.5)) -> MissionState:
    g = np.full((100, 100), UNKNOWN, dtype=np.int8)
    g[5:95, 5:60] = FREE
    g[5, 5:60] = g[94, 5:60] = OCCUPIED
    g[5:95, 5] = OCCUPIED
    g[48:52, 5:45] = OCCUPIED
    occ = OccupancyMap(0.0, 0.0, RES, frozen_array(g), frozen_array(np.zeros(g.shape, np.uint8)))
    robots = (RobotState(id="r0", index=0, pose=Pose(x=p0[0], y=p0[1])), RobotState(id="r1", index=1, pose=Pose(x=p1[0], y=p1[1])))
    tasks = (TaskState(TaskSpec(id="t0", text="find the bed", target="bed")),)
    return MissionState(tick=3, occupancy=occ, robots=robots, tasks=tasks)


def test_joint_plan_assigns_distinct_separated_goals() -> None:
    s = corridor_state()
    plan = plan_exploration(s, PolicyConfig(), ["r0", "r1"])
    assert [a.robot for a in plan.assignments] == ["r0", "r1"]
    a, b = plan.assignments
    assert math.dist((a.frontier.x, a.frontier.y), (b.frontier.x, b.frontier.y)) >= 1.0
    for asg in plan.assignments:
        assert plan.paths[asg.robot][-1] == (asg.frontier.x, asg.frontier.y)
        assert asg.task == "t0"
    assert plan.q_value > 0 and set(plan.shortlists) == {"r0", "r1"}


@pytest.mark.parametrize("strategy", ["greedy", "cost_utility", "no_joint"])
def test_baseline_strategies_dispatch(strategy: str) -> None:
    cfg = PolicyConfig(exploration=ExplorationConfig(strategy=strategy))
    plan = plan_exploration(corridor_state(), cfg, ["r0", "r1"])
    assert {a.robot for a in plan.assignments} == {"r0", "r1"} and not plan.kept_previous


def test_an_llm_frontier_strategy_is_not_offered_rather_than_faked() -> None:
    from engine.policies.config import ConfigKeyError, apply_overrides

    with pytest.raises(ConfigKeyError, match="exploration.strategy"):
        apply_overrides(PolicyConfig(), {"exploration.strategy": "llm_frontiers"})


def test_single_agent_and_no_map() -> None:
    cfg = PolicyConfig(planning=PlanningConfig(max_robots=1))
    plan = plan_exploration(corridor_state(), cfg, ["r0", "r1"])
    assert [a.robot for a in plan.assignments] == ["r0"]
    empty = MissionState(robots=corridor_state().robots)
    assert plan_exploration(empty, PolicyConfig(), ["r0", "r1"]).assignments == ()


def test_robot_with_no_feasible_frontier_gets_none() -> None:
    s = corridor_state(p1=(6.5, 6.5))  # outside known space, nothing to snap to
    plan = plan_exploration(s, PolicyConfig(), ["r0", "r1"])
    assert [a.robot for a in plan.assignments] == ["r0"]


def test_replanning_keeps_previous_tuple_on_same_state() -> None:
    s = corridor_state()
    cfg = PolicyConfig()
    first = plan_exploration(s, cfg, ["r0", "r1"])
    from dataclasses import replace

    again = plan_exploration(replace(s, assignments=first.assignments), cfg, ["r0", "r1"])
    assert again.kept_previous and again.assignments == first.assignments


@settings(max_examples=10, deadline=None)
@given(st.floats(1.0, 4.0), st.floats(1.0, 3.0), st.floats(4.5, 6.5))
def test_same_state_same_plan(x0: float, y0: float, y1: float) -> None:
    s = corridor_state((x0, y0), (x0, y1))
    a = plan_exploration(s, PolicyConfig(), ["r0", "r1"])
    b = plan_exploration(s, PolicyConfig(), ["r1", "r0"])
    assert a == b


def test_four_robots_on_a_20m_map_get_four_goals_and_the_same_plan_again() -> None:
    # (its latency is benchmarks/planning.py's figure, not a timed test)
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from planning import explored_state

    s = explored_state(0, 4)
    ids = [r.id for r in s.robots]
    first = plan_exploration(s, PolicyConfig(), ids)
    plan = plan_exploration(s, PolicyConfig(), ids)
    assert len(plan.assignments) == 4 and plan == first
