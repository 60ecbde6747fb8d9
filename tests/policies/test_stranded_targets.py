"""A verified target no robot could be sent to is looked at (issue 13).

In a large home a target can be verified from across a room while the floor around it
is still unknown: no approach pose, so the Hungarian stage assigns no robot, and the
exploration goals lead elsewhere. ``shortlist.view_stranded`` gives such a target
viewpoints (any bearing) and ``B = 1`` for goals near it, until the map offers an
approach; logs that predate it replay without it.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from engine.events.base import Pose
from engine.events.types import TaskSpec
from engine.policies.config import PolicyConfig, ShortlistConfig, logged_config
from engine.policies.frontiers import Frontier, stranded_targets, view_points
from engine.policies.planning import PlanCache, traversable
from engine.policies.shortlists import view_bonus
from engine.policies.targets import approach_set, assign_targets
from engine.reducers.state import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    InstanceRecord,
    MissionState,
    OccupancyMap,
    RobotState,
    TaskState,
    frozen_array,
)

RES = 0.075
TX, TY = 2.0, 3.75


def _stranded(status: str = "verified") -> MissionState:
    """A table seen from the east across a room: known free only east of x = 3.0 m."""
    g = np.full((100, 100), UNKNOWN, dtype=np.int8)
    g[:, 40:] = FREE  # x >= 3.0 m
    g[0, :] = g[-1, :] = g[:, -1] = OCCUPIED
    occ = OccupancyMap(0.0, 0.0, RES, frozen_array(g), frozen_array(np.zeros(g.shape, np.uint8)))
    pts = np.array([[TX - 0.3, TY - 0.5, 0.0], [TX + 0.3, TY + 0.5, 0.74]], np.float32)
    table = InstanceRecord(5, "table", pts, 3, 0, 0, frozenset({"r0"}))
    task = TaskState(TaskSpec(id="t0", text="find a table", target="table"), status=status, instance=5)  # type: ignore[arg-type]
    r0 = RobotState(id="r0", index=0, pose=Pose(x=6.0, y=3.75))
    return MissionState(tick=10, occupancy=occ, robots=(r0,), tasks=(task,), instances={5: table})


def test_a_verified_target_without_approach_gets_viewpoints_from_any_side() -> None:
    s = _stranded()
    cfg = PolicyConfig()
    occ = s.occupancy
    assert occ is not None
    trav = traversable(occ, cfg.planning.clearance_m)
    # the situation: verified, but no approach pose, so no robot is assigned
    assert not approach_set(s, 5, trav, cfg.target).cells and assign_targets(s, cfg, PlanCache()) == []
    assert stranded_targets(s, cfg.shortlist) == [5]
    views = view_points(s, trav, cfg.shortlist, (), first_id=0)
    assert views and all(v.kind == "view" and trav[v.cell] for v in views)
    for v in views:
        d = math.dist(v.xy, (TX, TY))
        assert cfg.shortlist.view_min_m - 1e-9 <= d <= cfg.shortlist.view_max_m + 1e-9
    # the bonus: goals near it count as missing views of its task
    near = Frontier(0, occ.to_cell(TX + 1.5, TY), (TX + 1.5, TY), 10, (-1.0, 0.0))
    far = Frontier(1, occ.to_cell(TX + 4.0, TY), (TX + 4.0, TY), 10, (-1.0, 0.0))
    assert view_bonus(s, "t0", (near, far), cfg.shortlist).tolist() == [1.0, 0.0]


def test_only_unassigned_verified_targets_and_only_when_on() -> None:
    cfg = ShortlistConfig()
    occ = _stranded().occupancy
    assert occ is not None
    trav = traversable(occ, 0.3)
    for status in ("open", "assigned", "closed"):
        s = _stranded(status)
        assert stranded_targets(s, cfg) == [] and view_points(s, trav, cfg, (), 0) == ()
    off = ShortlistConfig(view_stranded=False)
    assert stranded_targets(_stranded(), off) == [] and view_points(_stranded(), trav, off, (), 0) == ()
    assert logged_config({}).shortlist.view_stranded is False  # old logs replay without the rule
    # once the floor around it is known the target is approachable and assigned as before
    s = _stranded()
    assert s.occupancy is not None
    g = np.array(s.occupancy.grid)
    g[1:-1, 1:40] = FREE
    known = replace(s, occupancy=replace(s.occupancy, grid=frozen_array(g)))
    assert [a.task for a in assign_targets(known, PolicyConfig(), PlanCache())] == ["t0"]
