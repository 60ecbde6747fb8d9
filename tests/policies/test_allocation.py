"""Eq. 4: G_union, hysteresis, subset fallback, bounded search, baselines (hand-made candidates)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.events.base import Pose
from engine.events.types import Assignment, Waypoint
from engine.policies.allocation import (
    JointProblem,
    cost_utility_assignment,
    greedy_assignment,
    no_joint_assignment,
    optimality_gap,
)
from engine.policies.config import JointConfig, PolicyConfig
from engine.policies.exploration import joint_plan
from engine.policies.frontiers import Frontier
from engine.policies.shortlists import Candidate, FrontierContext
from engine.policies.visibility import vis_grid
from engine.reducers.state import UNKNOWN, MissionState, OccupancyMap, RobotState, frozen_array

RES = 0.1
N = 60


def ctx_with(cands: dict[str, list[Candidate]]) -> FrontierContext:
    g = np.full((N, N), UNKNOWN, dtype=np.int8)
    occ = OccupancyMap(0.0, 0.0, RES, frozen_array(g), frozen_array(np.zeros(g.shape, np.uint8)))
    ctx = FrontierContext(occ, np.ones((N, N), bool), None, (), vis_grid(occ, 1), 0.5)
    for r, cs in cands.items():
        ctx.feasible[r] = tuple(sorted(cs, key=lambda c: (-c.P, c.frontier.id)))
        ctx.shortlists[r] = ctx.feasible[r][:4]
    return ctx


def cand(robot: str, fid: int, cell: tuple[int, int], unk: range, P: float = 1.0, A: int = 0, length: float = 1.0, G: float | None = None) -> Candidate:
    f = Frontier(fid, cell, ((cell[1] + 0.5) * RES, (cell[0] + 0.5) * RES), 10, (1.0, 0.0))
    cells = np.array(list(unk), dtype=np.int64)
    path = np.array([cell[0] * N + cell[1]], dtype=np.int64)
    g = float(cells.size) if G is None else G
    return Candidate(robot, f, None, P, g, 0.0, 0.0, 0.0, A, 0.0, length, path, (f.xy,), cells, np.zeros(0, np.int64))


CFG = JointConfig(w_s=0.0, w_c=0.0, w_a=0.0, w_h=0.0, scale_gain_cells=100.0)


def test_g_union_counts_shared_cells_once() -> None:
    a = cand("r0", 0, (10, 10), range(0, 100))
    b = cand("r1", 1, (40, 40), range(50, 150))
    prob = JointProblem(ctx_with({"r0": [a], "r1": [b]}), CFG, {"r0": [a], "r1": [b]})
    t = prob.terms([0, 1])
    assert t["G_union"] == 150.0  # 100 + 100 - 50 shared
    assert np.isclose(t["Q"], 1.5)


def test_duplicates_and_close_goals_are_invalid_and_subset_keeps_previous_goal() -> None:
    shared0 = cand("r0", 0, (10, 10), range(0, 100))
    shared1 = cand("r1", 0, (10, 10), range(0, 100))
    near = cand("r1", 1, (10, 12), range(200, 300))  # 0.2 m away: not separated
    ctx = ctx_with({"r0": [shared0], "r1": [shared1, near]})
    prob = JointProblem(ctx, CFG, {"r0": [shared0], "r1": [shared1, near]})
    assert prob.exhaustive(["r0", "r1"]) is None
    sol = prob.solve_largest(["r0", "r1"])
    assert sol is not None and len(sol.robots) == 1
    # joint plan: r1 is the one kept (its subset has larger Q? both 1.0: the first subset, r0, wins ties)
    robots = (RobotState(id="r0", index=0, pose=Pose(x=0, y=0)), RobotState(id="r1", index=1, pose=Pose(x=0, y=0)))
    prev = (Assignment(robot="r1", frontier=Waypoint(x=near.frontier.xy[0], y=near.frontier.xy[1])),)
    state = MissionState(robots=robots, assignments=prev)
    plan = joint_plan(state, PolicyConfig(joint=CFG), ctx, ["r0", "r1"])
    got = {a.robot: (a.frontier.x, a.frontier.y) for a in plan.assignments}
    assert set(got) == {"r0", "r1"}
    assert got["r1"] == (round(near.frontier.xy[0], 4), round(near.frontier.xy[1], 4))  # omitted robot keeps its valid goal


def _two_robot_ctx(gain_new: int) -> tuple[FrontierContext, Candidate, Candidate]:
    old0 = cand("r0", 0, (10, 10), range(0, 100), P=1.0)
    old1 = cand("r1", 1, (10, 40), range(100, 200), P=1.0)
    new0 = cand("r0", 2, (40, 10), range(1000, 1000 + gain_new), P=2.0)
    new1 = cand("r1", 3, (40, 40), range(2000, 2000 + gain_new), P=2.0)
    return ctx_with({"r0": [old0, new0], "r1": [old1, new1]}), old0, old1


def _state_prev(old0: Candidate, old1: Candidate) -> MissionState:
    robots = (RobotState(id="r0", index=0, pose=Pose(x=0, y=0)), RobotState(id="r1", index=1, pose=Pose(x=0, y=0)))
    prev = tuple(Assignment(robot=c.robot, frontier=Waypoint(x=c.frontier.xy[0], y=c.frontier.xy[1])) for c in (old0, old1))
    return MissionState(robots=robots, assignments=prev)


def test_hysteresis_keeps_previous_tuple_below_delta_h() -> None:
    ctx, old0, old1 = _two_robot_ctx(gain_new=190)  # Q_new = 3.8, Q_prev = 2.0: dQ = 1.8 < 2
    plan = joint_plan(_state_prev(old0, old1), PolicyConfig(joint=CFG), ctx, ["r0", "r1"])
    assert plan.kept_previous and np.isclose(plan.q_value, 2.0)
    assert [(a.frontier.x, a.frontier.y) for a in plan.assignments] == [(round(old0.frontier.xy[0], 4), round(old0.frontier.xy[1], 4)), (round(old1.frontier.xy[0], 4), round(old1.frontier.xy[1], 4))]


def test_hysteresis_switches_at_delta_h() -> None:
    ctx, old0, old1 = _two_robot_ctx(gain_new=200)  # Q_new = 4.0: dQ = 2.0 >= 2
    plan = joint_plan(_state_prev(old0, old1), PolicyConfig(joint=CFG), ctx, ["r0", "r1"])
    assert not plan.kept_previous and np.isclose(plan.q_value, 4.0)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_beam_matches_exhaustive_on_small_problems(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pool: dict[str, list[Candidate]] = {}
    fid = 0
    for r in ("r0", "r1", "r2"):
        pool[r] = []
        for _ in range(3):
            start = int(rng.integers(0, 300))
            cell = (int(rng.integers(0, N)), int(rng.integers(0, N)))
            pool[r].append(cand(r, int(rng.integers(0, 6)), cell, range(start, start + int(rng.integers(10, 120))), A=int(rng.integers(0, 50))))
            fid += 1
    ctx = ctx_with(pool)
    prob = JointProblem(ctx, JointConfig(scale_gain_cells=100.0), pool)
    wide = optimality_gap(prob, ["r0", "r1", "r2"], width=27)
    assert wide["gap"] == 0.0 or (np.isinf(wide["exact"]) and np.isinf(wide["bounded"]))
    narrow = optimality_gap(prob, ["r0", "r1", "r2"], width=1)
    if np.isfinite(narrow["exact"]) and np.isfinite(narrow["bounded"]):
        assert narrow["gap"] >= -1e-12 and narrow["exact"] >= narrow["bounded"] - 1e-12


def test_baselines_follow_their_definitions() -> None:
    near = cand("r0", 0, (10, 10), range(0, 10), length=1.0)
    far_big = cand("r0", 1, (50, 50), range(100, 400), length=8.0)
    mid = cand("r0", 2, (30, 30), range(500, 700), length=3.0)
    near1 = cand("r1", 0, (10, 10), range(0, 10), length=1.0, P=5.0)
    other1 = cand("r1", 2, (30, 30), range(500, 700), length=2.0, P=1.0)
    ctx = ctx_with({"r0": [near, far_big, mid], "r1": [near1, other1]})
    g = greedy_assignment(ctx, ["r0", "r1"], 1.0)
    assert g["r0"] is near and g["r1"] is other1  # r1's nearest is taken by r0
    cu = cost_utility_assignment(ctx, ["r0"], beta=1.0)
    # scores: near 10/300-1/8=-0.09, far 1-1=0, mid 200/300-3/8=0.29
    assert cu["r0"] is mid
    assert cost_utility_assignment(ctx, ["r0"], beta=0.0)["r0"] is far_big
    nj = no_joint_assignment(ctx, ["r0", "r1"])
    assert nj["r1"] is near1 and nj["r1"].frontier.id == 0  # duplicates allowed
