"""Robots are obstacles to each other (issue 13): the simulator blocks a step into a
teammate, the policy's paths go round teammates in their way (``corelnav.detour``), and
where there is no way round (a doorway) the robot with the higher index gives way
(``corelnav.yield_to``)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from sim_scenes import box_world

from adapters.sim import SimAdapter
from adapters.sim.motion import Collider, State, forward
from adapters.sim.world import Rect
from engine.events.base import Pose
from engine.events.types import ActionExecuted, CommandIssued, Waypoint
from engine.mission import Mission, RobotSpec
from engine.policies.config import PlanningConfig, logged_config
from engine.policies.corelnav import detour, teammates_in_way
from engine.policies.planning import PlanCache, astar, path_waypoints, snap_to_traversable
from engine.reducers.state import (
    FREE,
    OCCUPIED,
    MissionState,
    OccupancyMap,
    RobotState,
    frozen_array,
)

#: a 10 m corridor, 2.1 m between its walls; the robots start at its two ends
WALLS = (Rect(0.0, 3.85, 10.0, 3.95), Rect(0.0, 6.05, 10.0, 6.15))
STARTS = {"r0": Pose(x=1.0, y=5.0, yaw=0.0), "r1": Pose(x=9.0, y=5.0, yaw=math.pi)}
GOALS = {"r0": (9.0, 5.3), "r1": (1.0, 4.7)}
D_MIN = 2 * 0.18  # two robot radii


#: a wall across a 10 m room at x = 5 m with a 0.9 m doorway in the middle
DOOR_WALLS = (Rect(4.95, 0.0, 5.05, 4.55), Rect(4.95, 5.45, 5.05, 10.0))
DOOR_STARTS = {"r0": Pose(x=3.0, y=5.0, yaw=0.0), "r1": Pose(x=7.0, y=5.0, yaw=math.pi)}
DOOR_GOALS = {"r0": (8.5, 5.2), "r1": (1.5, 4.8)}


def _mission(walls: tuple[Rect, ...], starts: dict[str, Pose]) -> Mission:
    return Mission(
        name="meeting",
        instruction="pass each other",
        world=box_world([], walls=walls).to_dict(),
        robots=tuple(RobotSpec(id=k, start=p) for k, p in starts.items()),
    )


def _known_map(walls: tuple[Rect, ...]) -> OccupancyMap:
    """The room fully known: free inside, occupied on its border and the given walls."""
    occ = OccupancyMap.empty(-1.0, -1.0, 12.0, 0.075)
    n = occ.grid.shape[0]
    c = occ.origin_x + (np.arange(n) + 0.5) * occ.resolution
    x, y = np.meshgrid(c, c)
    grid = np.full((n, n), OCCUPIED, np.int8)
    grid[(x > 0.05) & (x < 9.95) & (y > 0.05) & (y < 9.95)] = FREE
    for w in walls:
        grid[(x >= w.xmin) & (x <= w.xmax) & (y >= w.ymin) & (y <= w.ymax)] = OCCUPIED
    return replace(occ, grid=frozen_array(grid))


def _drive(
    planning: PlanningConfig,
    walls: tuple[Rect, ...] = WALLS,
    starts: dict[str, Pose] = STARTS,
    goals: dict[str, tuple[float, float]] = GOALS,
    ticks: int = 200,
) -> tuple[set[str], float, int, list[CommandIssued]]:
    """Both robots head for their goals, replanning every 3 ticks through ``detour``.

    Returns the robots that arrived, the smallest distance between them, the count of
    blocked steps and every command sent.
    """
    a = SimAdapter()
    a.start(_mission(walls, starts))
    occ = _known_map(walls)
    poses = dict(starts)
    d_min, blocked, done, sent = math.inf, 0, set(), []
    last: dict[str, CommandIssued] = {}
    for tick in range(1, ticks):
        cmds = []
        if tick % 3 == 1:
            # the robots' goals and paths as the engine's state holds them: their last commands
            robots = tuple(
                RobotState(id=k, index=i, pose=p, goal=last[k].waypoint if k in last else None, path=last[k].path if k in last else ())
                for i, (k, p) in enumerate(poses.items())
            )
            state = MissionState(robots=robots, occupancy=occ)
            cache = PlanCache()
            trav = cache.traversable(occ, planning.clearance_m)
            for k, p in poses.items():
                start = snap_to_traversable(trav, occ.to_cell(p.x, p.y), occ.resolution)
                end = snap_to_traversable(trav, occ.to_cell(*goals[k]), occ.resolution)
                assert start is not None and end is not None
                found = astar(trav, start, end, occ.resolution)
                assert found is not None
                path = path_waypoints(occ, trav, np.asarray(found[0], dtype=np.int64))
                cmd = CommandIssued(robot=k, kind="waypoint", waypoint=Waypoint(x=goals[k][0], y=goals[k][1]), path=path)
                cmds.append(detour(state, cmd, planning, cache))
        last.update({c.robot: c for c in cmds})
        sent += cmds
        for e in a.execute(cmds, tick):
            if isinstance(e, ActionExecuted):
                assert e.pose_gt is not None
                poses[e.robot] = e.pose_gt
                blocked += int(e.collided)
        d_min = min(d_min, math.hypot(poses["r0"].x - poses["r1"].x, poses["r0"].y - poses["r1"].y))
        done |= {k for k, p in poses.items() if math.hypot(p.x - goals[k][0], p.y - goals[k][1]) <= 0.25}
        if len(done) == 2:
            break
    return done, d_min, blocked, sent


def test_a_step_into_a_teammate_is_not_executed() -> None:
    col = Collider.of(box_world([], walls=WALLS))
    s = State(1.0, 5.0, 0.0)
    # 0.5 m apart: a 0.25 m step would bring the discs closer than two radii
    assert forward(col, s, others=[(1.5, 5.0, D_MIN)]) == (s, 0.0, True)
    # a step away from a teammate (even an overlapping one) or past a far one goes the whole way
    assert forward(col, s, others=[(0.9, 5.0, D_MIN)])[1:] == (0.25, False)
    assert forward(col, s, others=[(2.0, 5.0, D_MIN)])[1:] == (0.25, False)


def test_robots_meeting_head_on_never_pass_through_each_other() -> None:
    """Straight paths through each other, no replanning: both end blocked, discs apart."""
    a = SimAdapter()
    a.start(_mission(WALLS, STARTS))
    cmds = [
        CommandIssued(robot=k, kind="waypoint", waypoint=Waypoint(x=g[0], y=5.0), path=((g[0], 5.0),))
        for k, g in GOALS.items()
    ]
    gaps, blocked = [], []
    for tick in range(1, 60):
        out = a.execute(cmds if tick == 1 else [], tick)
        acts = {e.robot: e for e in out if isinstance(e, ActionExecuted)}
        p0, p1 = acts["r0"].pose_gt, acts["r1"].pose_gt
        assert p0 is not None and p1 is not None
        gaps.append(math.hypot(p0.x - p1.x, p0.y - p1.y))
        blocked += [e for e in acts.values() if e.action == "forward" and e.collided]
    assert min(gaps) >= D_MIN - 1e-9
    assert blocked and all(e.distance == 0.0 for e in blocked)  # recorded as blocked steps
    assert gaps[-1] < 1.0  # they met in the middle and stayed there


def test_paths_round_teammates_let_both_get_on() -> None:
    done, d_min, blocked, _ = _drive(PlanningConfig())
    assert done == {"r0", "r1"} and d_min >= D_MIN and blocked == 0
    # without the detour the same two robots block each other for good
    done, d_min, blocked, _ = _drive(PlanningConfig(teammate_clearance_m=0.0))
    assert done == set() and d_min >= D_MIN - 1e-9 and blocked > 100


def test_in_a_doorway_the_second_robot_gives_way() -> None:
    done, d_min, _blocked, sent = _drive(PlanningConfig(), DOOR_WALLS, DOOR_STARTS, DOOR_GOALS, ticks=300)
    assert done == {"r0", "r1"} and d_min >= D_MIN - 1e-9
    aside = [c for c in sent if c.purpose == "escape"]
    assert aside and {c.robot for c in aside} == {"r1"} and all("giving way to r0" in c.note for c in aside)
    # r1 stood aside off r0's way: beside the doorway, not in it
    assert all(c.waypoint is not None and abs(c.waypoint.y - 5.0) >= 0.5 for c in aside)
    # without giving way, neither gets through the door
    done, *_ = _drive(PlanningConfig(teammate_clearance_m=0.0), DOOR_WALLS, DOOR_STARTS, DOOR_GOALS, ticks=300)
    assert done != {"r0", "r1"}


def test_only_teammates_in_the_way_count() -> None:
    occ = _known_map(WALLS)
    me = RobotState(id="r0", index=0, pose=STARTS["r0"])
    mate = RobotState(id="r1", index=1, pose=Pose(x=2.5, y=5.0, yaw=0.0))
    state = MissionState(robots=(me, mate), occupancy=occ)
    cmd = CommandIssued(robot="r0", kind="waypoint", waypoint=Waypoint(x=4.0, y=5.0), path=((4.0, 5.0),))
    assert [r.id for r in teammates_in_way(state, cmd, 0.5, 3.0)] == ["r1"]
    assert teammates_in_way(state, cmd, 0.0, 3.0) == []  # off
    assert teammates_in_way(state, cmd, 0.5, 1.0) == []  # beyond the horizon
    parked = replace(mate, status="faulted")
    assert teammates_in_way(replace(state, robots=(me, parked)), cmd, 0.5, 3.0) == []
    at_goal = CommandIssued(robot="r0", kind="waypoint", waypoint=Waypoint(x=2.6, y=5.0), path=((2.6, 5.0),))
    assert teammates_in_way(state, at_goal, 0.5, 3.0) == []  # the goal is the teammate's cell: wait instead
    new = detour(state, cmd, PlanningConfig(), PlanCache())
    assert new.path != cmd.path and new.waypoint == cmd.waypoint
    assert all(math.hypot(x - 2.5, y - 5.0) >= 0.5 - 0.08 for x, y in new.path)


def test_logs_recorded_before_the_rule_replay_without_it() -> None:
    assert logged_config({}).planning.teammate_clearance_m == 0.0
    assert PlanningConfig().teammate_clearance_m > 0.0
