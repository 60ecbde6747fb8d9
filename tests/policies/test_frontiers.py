"""Eq. 3: frontier extraction, visibility, rollouts and the shortlist terms."""

from __future__ import annotations

import math

import numpy as np

from engine.events.base import Pose
from engine.events.types import TaskSpec
from engine.policies.config import PolicyConfig, ShortlistConfig
from engine.policies.field import field_at
from engine.policies.frontiers import extract_frontiers
from engine.policies.planning import action_count, traversable
from engine.policies.shortlists import build_context
from engine.policies.visibility import vis_grid, visible_sets
from engine.reducers.state import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    Hypothesis,
    InstanceRecord,
    MissionState,
    ModelCache,
    OccupancyMap,
    RobotState,
    TaskState,
    frozen_array,
)

RES = 0.075


def half_known(seen: int = 0) -> OccupancyMap:
    g = np.full((80, 80), UNKNOWN, dtype=np.int8)
    g[:, :40] = FREE
    g[0, :40] = g[-1, :40] = OCCUPIED
    g[:, 0] = OCCUPIED
    g[40:42, 10:40] = OCCUPIED  # a wall splits the boundary in two
    s = np.zeros(g.shape, np.uint8)
    s[g != UNKNOWN] = seen
    return OccupancyMap(0.0, 0.0, RES, frozen_array(g), frozen_array(s))


def state_with(occ: OccupancyMap, robots: tuple[RobotState, ...], **kw: object) -> MissionState:
    task = TaskState(TaskSpec(id="t0", text="find the bed", target="bed"))
    return MissionState(occupancy=occ, robots=robots, tasks=(task,), **kw)  # type: ignore[arg-type]


def test_frontier_segments_sizes_and_representatives() -> None:
    occ = half_known()
    tr = traversable(occ, 0.2)
    fs = extract_frontiers(occ, tr, ShortlistConfig(frontier_segment_m=10.0, min_frontier_cells=6))
    assert len(fs) == 2  # the wall splits the boundary column into two clusters
    assert fs[0].size >= fs[1].size
    for f in fs:
        assert tr[f.cell]  # representative is traversable
        assert f.cell[1] == 39  # on the boundary column
        assert f.normal[0] > 0.9  # unknown lies to the +x side
    tiny = extract_frontiers(occ, tr, ShortlistConfig(frontier_segment_m=10.0, min_frontier_cells=45))
    assert len(tiny) == 0  # both clusters (38 cells each) are dropped below 45 cells
    split = extract_frontiers(occ, tr, ShortlistConfig(frontier_segment_m=1.0))
    assert len(split) > 2


def test_visibility_blocked_by_occupied_not_by_unknown() -> None:
    g = np.full((100, 100), UNKNOWN, dtype=np.int8)
    g[:, 60] = OCCUPIED
    occ = OccupancyMap(0.0, 0.0, RES, frozen_array(g), frozen_array(np.zeros(g.shape, np.uint8)))
    vis = vis_grid(occ, 1)
    (cells,) = visible_sets(vis, np.array([[0.0 + 50 * RES, 50 * RES, 0.0]]), 79.0, 5.0)
    cols = cells % 100
    assert cols.max() == 59  # stops at the wall (the wall itself is not unknown)
    assert cols.min() >= 50 and (cols > 55).any()  # unknown in between did not block
    (behind,) = visible_sets(vis, np.array([[0.0 + 50 * RES, 50 * RES, math.pi]]), 79.0, 5.0)
    assert (behind % 100).min() < 10  # looking away: 5 m = 66 cells free of walls


def test_shortlist_terms_are_pinned() -> None:
    occ = half_known(seen=0b10)  # everything was seen by robot 1
    r0 = RobotState(id="r0", index=0, pose=Pose(x=1.0, y=1.5, yaw=0.0))
    bed = InstanceRecord(7, "bed", np.array([[2.9, 4.4, 0.2], [3.1, 4.6, 0.5]], np.float32), 1, 0, 0, frozenset({"r0"}))
    hyp = Hypothesis(task="t0", target_id=7, status="uncertain")
    emb = {"find the bed": np.array([1.0, 0.0]), "bed": np.array([1.0, 0.0])}
    s = state_with(occ, (r0,), instances={7: bed}, hypotheses=(hyp,), models=ModelCache(embeddings=emb))
    cfg = PolicyConfig()
    ctx = build_context(s, cfg, ["r0"])
    assert ctx is not None
    cands = ctx.feasible["r0"]
    assert len(cands) == len(ctx.frontiers) and ctx.shortlists["r0"] == cands[: cfg.shortlist.K]
    short = ctx.shortlists["r0"]
    assert [c.P for c in short] == sorted((c.P for c in short), reverse=True)
    # the rest may be scored lazily, but none of it outranks the shortlist
    assert all((-c.P, c.frontier.id) > (-short[-1].P, short[-1].frontier.id) for c in cands[len(short) :])
    sc = cfg.shortlist
    for c in cands:
        assert c.R == 1.0  # every path cell seen by the teammate
        assert c.A == action_count([(1.0, 1.5), *c.waypoints], 0.0)
        assert c.waypoints[-1] == c.frontier.xy
        near = math.dist(c.frontier.xy, (3.0, 4.5)) <= sc.bonus_radius_m
        assert c.B == (1.0 if near else 0.0)  # no observed sectors yet: any view is missing
        assert math.isclose(c.O, float(field_at(s, s.tasks[0], np.array([c.frontier.xy]), cfg.field)[0]))
        assert c.G == ctx.vis.count(c.unk) + sc.eta * ctx.vis.count(c.end) and c.G > 0
        expect = sc.w_u * c.G / sc.scale_gain_cells + sc.w_o * c.O / sc.scale_o + sc.w_b * c.B - sc.w_a * c.A / sc.scale_actions - sc.w_h * c.R
        assert math.isclose(c.P, expect, rel_tol=1e-9, abs_tol=1e-12)
        assert c.task == "t0"
    log = cands[0].as_log()
    assert set(log) == {"x", "y", "task", "P", "G", "D", "O", "B", "A", "R"}


def test_reuse_is_zero_for_own_history() -> None:
    occ = half_known(seen=0b01)
    r0 = RobotState(id="r0", index=0, pose=Pose(x=1.0, y=1.5))
    ctx = build_context(state_with(occ, (r0,)), PolicyConfig(), ["r0"])
    assert ctx is not None and all(c.R == 0.0 for c in ctx.feasible["r0"])


def test_unreachable_frontiers_are_infeasible() -> None:
    g = np.array(half_known().grid)
    g[:, 20] = OCCUPIED  # robot boxed in on the left of column 20
    occ = OccupancyMap(0.0, 0.0, RES, frozen_array(g), frozen_array(np.zeros(g.shape, np.uint8)))
    r0 = RobotState(id="r0", index=0, pose=Pose(x=0.5, y=1.5))
    ctx = build_context(state_with(occ, (r0,)), PolicyConfig(), ["r0"])
    # the frontier is not offered; the fallback is new panorama places on the robot's side
    assert ctx is not None and all(f.kind == "cover" for f in ctx.frontiers)
    assert all(c.frontier.xy[0] < 20 * RES for c in ctx.feasible["r0"])

