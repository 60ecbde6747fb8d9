"""Behaviours added with the policy tuning and the safety net, pinned on small hand-made maps.

Straightened paths, goals already reached, enclosed unknown pockets, complementary
viewpoints of UNCERTAIN hypotheses, collision recovery, the fallback clearance and
approach poses inside the success distance.
"""

from __future__ import annotations

import math

import numpy as np

from engine.events.base import Pose
from engine.events.types import CommandIssued, TaskSpec
from engine.policies.config import PolicyConfig, ShortlistConfig, TargetConfig
from engine.policies.corelnav import ESCAPE_M, ESCAPE_WINDOW_M, CoRelNavPolicy, _Emitter, _free_run
from engine.policies.frontiers import extract_frontiers, open_unknown, view_points
from engine.policies.planning import distance_field, extract_path, path_waypoints, traversable
from engine.policies.shortlists import build_context
from engine.policies.targets import approach_set, footprint_cells
from engine.reducers.state import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    Hypothesis,
    InstanceRecord,
    MissionState,
    OccupancyMap,
    RobotState,
    TaskState,
    Topology,
    TopoNode,
    frozen_array,
)

RES = 0.075


def occ_of(g: np.ndarray) -> OccupancyMap:
    return OccupancyMap(0.0, 0.0, RES, frozen_array(g.astype(np.int8)), frozen_array(np.zeros(g.shape, np.uint8)))


def cell_xy(r: int, c: int) -> tuple[float, float]:
    return ((c + 0.5) * RES, (r + 0.5) * RES)


def boxed(h: int, w: int) -> np.ndarray:
    """A known free room of h x w cells with occupied walls on its border."""
    g = np.full((h, w), FREE, dtype=np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = OCCUPIED
    return g


def state_of(occ: OccupancyMap, robots: tuple[RobotState, ...], **kw: object) -> MissionState:
    tasks = kw.pop("tasks", (TaskState(TaskSpec(id="t0", text="find the bed", target="bed")),))
    return MissionState(tick=5, occupancy=occ, robots=robots, tasks=tasks, **kw)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- straightened paths


def test_straightened_path_stays_in_traversable_cells_with_short_spacing() -> None:
    g = boxed(90, 90)
    g[30:33, 1:60] = OCCUPIED  # a wall to go around: the path bends at its end
    g[55:75, 40:50] = OCCUPIED  # furniture
    occ = occ_of(g)
    trav = traversable(occ, 0.3)
    start, goal = (10, 10), (80, 20)
    assert trav[start] and trav[goal]
    _dist, pred = distance_field(trav, start, RES)
    cells = extract_path(pred, start, goal)
    assert len(cells) > 40
    wps = path_waypoints(occ, trav, np.asarray(cells, dtype=np.int64))
    assert wps[-1] == cell_xy(*goal)
    pts = [cell_xy(*start), *wps]
    for (x0, y0), (x1, y1) in zip(pts[:-1], pts[1:], strict=True):
        length = math.hypot(x1 - x0, y1 - y0)
        assert length <= 0.5 + 1e-9  # spacing: no two consecutive points more than 0.5 m apart
        for t in np.linspace(0.0, 1.0, max(2, int(length / 0.005) + 1)):
            x, y = x0 + (x1 - x0) * t, y0 + (y1 - y0) * t
            r, c = int(math.floor(y / RES)), int(math.floor(x / RES))
            assert trav[r, c], f"segment ({x0:.3f},{y0:.3f})->({x1:.3f},{y1:.3f}) leaves traversable space at ({x:.3f},{y:.3f})"
    # straightened: far fewer heading changes than the staircase of grid cells
    heads = [round(math.atan2(y1 - y0, x1 - x0), 6) for (x0, y0), (x1, y1) in zip(pts[:-1], pts[1:], strict=True)]
    changes = sum(1 for a, b in zip(heads[:-1], heads[1:], strict=True) if a != b)
    steps = [(b[0] - a[0], b[1] - a[1]) for a, b in zip(cells[:-1], cells[1:], strict=True)]
    raw = sum(1 for a, b in zip(steps[:-1], steps[1:], strict=True) if a != b)
    assert changes < raw
    poly = sum(math.dist(a, b) for a, b in zip(pts[:-1], pts[1:], strict=True))
    grid = sum(math.dist(cell_xy(*a), cell_xy(*b)) for a, b in zip(cells[:-1], cells[1:], strict=True))
    assert poly < grid - 1e-6  # shortcuts taken, never a detour


# --------------------------------------------------------------------------- reached goals


def two_frontiers() -> OccupancyMap:
    g = np.full((60, 120), UNKNOWN, dtype=np.int8)
    g[:, :50] = FREE
    g[0, :50] = g[-1, :50] = OCCUPIED
    g[:, 0] = OCCUPIED
    g[28:32, 10:50] = OCCUPIED  # splits the boundary at column 50 in two segments
    return occ_of(g)


def test_reached_goals_remove_frontiers_within_half_a_metre() -> None:
    occ = two_frontiers()
    trav = traversable(occ, 0.3)
    cfg = ShortlistConfig()
    found = extract_frontiers(occ, trav, cfg)
    assert len(found) >= 2
    f = found[0]
    gone = extract_frontiers(occ, trav, cfg, visited=[(f.xy[0] - 0.45, f.xy[1])])
    assert all(math.dist(k.xy, f.xy) > 1e-9 for k in gone) and len(gone) == len(found) - 1
    kept = extract_frontiers(occ, trav, cfg, visited=[(f.xy[0] - 0.6, f.xy[1])])
    assert len(kept) == len(found)
    # the same through RobotState.reached of any robot, in the full context
    r0 = RobotState(id="r0", index=0, pose=Pose(x=1.0, y=1.0))
    r1 = RobotState(id="r1", index=1, pose=Pose(x=1.0, y=3.5), reached=((f.xy[0] - 0.2, f.xy[1] + 0.1),))
    ctx = build_context(state_of(occ, (r0, r1)), PolicyConfig(), ["r0"])
    assert ctx is not None and ctx.frontiers
    assert all(math.dist(k.xy, (f.xy[0] - 0.2, f.xy[1] + 0.1)) > 0.5 for k in ctx.frontiers)


# --------------------------------------------------------------------------- enclosed pockets


def test_enclosed_unknown_pockets_up_to_one_square_metre_are_not_frontiers() -> None:
    g = boxed(100, 100)
    g[20:28, 20:28] = UNKNOWN  # 0.6 x 0.6 m = 0.36 m^2: the inside of a wardrobe
    g[60:73, 60:73] = UNKNOWN  # 0.975 x 0.975 m = 0.95 m^2: still a pocket
    occ = occ_of(g)
    trav = traversable(occ, 0.22)
    assert extract_frontiers(occ, trav, ShortlistConfig()) == ()
    assert not open_unknown(np.asarray(occ.grid), RES, 1.0).any()
    g[60:75, 60:75] = UNKNOWN  # 1.125 x 1.125 m = 1.27 m^2: space to explore
    occ = occ_of(g)
    found = extract_frontiers(occ, traversable(occ, 0.22), ShortlistConfig())
    assert found and all(math.dist(f.xy, cell_xy(67, 67)) < 1.5 for f in found)
    # the pocket threshold is the setting
    assert extract_frontiers(occ, traversable(occ, 0.22), ShortlistConfig(pocket_max_m2=2.0)) == ()


# --------------------------------------------------------------------------- complementary viewpoints


def viewpoint_state(wall: bool) -> tuple[MissionState, tuple[float, float]]:
    g = boxed(100, 100)
    if wall:
        g[68:70, 25:75] = OCCUPIED  # a wall north of the target, 1.3 m away
    occ = occ_of(g)
    tx, ty = 3.75, 3.75
    pts = np.array([[tx - 0.2, ty - 0.2, 0.1], [tx + 0.2, ty + 0.2, 0.6]], np.float32)
    bed = InstanceRecord(3, "bed", pts, 1, 0, 0, frozenset({"r0"}))
    node = TopoNode(0, "r0", 1, Pose(x=tx - 2.5, y=ty), frozenset({3}), ("bed",), ((3, (0,)),), "")
    hyp = Hypothesis(task="t0", target_id=3, nodes=(0,), sectors=((0, 0),), status="uncertain")
    r0 = RobotState(id="r0", index=0, pose=Pose(x=1.0, y=1.0))
    s = state_of(occ, (r0,), instances={3: bed}, hypotheses=(hyp,), topology=Topology(nodes=(node,)))
    return s, (tx, ty)


def test_complementary_viewpoints_are_in_band_from_new_directions_with_line_of_sight() -> None:
    cfg = ShortlistConfig()
    for wall in (False, True):
        s, (tx, ty) = viewpoint_state(wall)
        occ = s.occupancy
        assert occ is not None
        trav = traversable(occ, 0.3)
        views = view_points(s, trav, cfg, (), first_id=7)
        assert views and [v.id for v in views] == list(range(7, 7 + len(views)))
        seen_from = math.atan2(0.0, -2.5)  # the node west of the target
        for v in views:
            assert v.kind == "view" and trav[v.cell]
            d = math.dist(v.xy, (tx, ty))
            assert cfg.view_min_m - 1e-9 <= d <= cfg.view_max_m + 1e-9
            b = math.atan2(v.xy[1] - ty, v.xy[0] - tx)
            diff = abs(math.atan2(math.sin(b - seen_from), math.cos(b - seen_from)))
            assert diff >= math.radians(cfg.bonus_min_angle_deg) - 1e-9
            for t in np.linspace(0.0, 1.0, 200):  # no occupied cell on the line to the target
                x, y = v.xy[0] + (tx - v.xy[0]) * t, v.xy[1] + (ty - v.xy[1]) * t
                assert occ.grid[occ.to_cell(x, y)] != OCCUPIED
            assert math.isclose(math.hypot(*v.normal), 1.0) and v.normal[0] * (tx - v.xy[0]) + v.normal[1] * (ty - v.xy[1]) > 0
        # one per 45-degree sector at most, none from the observed (western) side
        assert all(v.xy[0] > tx - 0.5 * cfg.view_max_m for v in views)
        if wall:
            assert all(v.xy[1] < 68 * RES for v in views)  # nothing behind the wall
        else:
            assert any(v.xy[1] > ty + 1.0 for v in views)
    # a viewpoint already reached is not offered again
    s, _ = viewpoint_state(False)
    assert s.occupancy is not None
    trav = traversable(s.occupancy, 0.3)
    views = view_points(s, trav, cfg, (), 0)
    again = view_points(s, trav, cfg, [views[0].xy], 0)
    assert all(math.dist(v.xy, views[0].xy) > cfg.visited_m for v in again)
    # only UNCERTAIN hypotheses of open tasks get viewpoints
    assert view_points(s.__class__(**{**s.__dict__, "hypotheses": (Hypothesis(task="t0", target_id=3, status="candidate"),)}), trav, cfg, (), 0) == ()


# --------------------------------------------------------------------------- collision recovery


def dead_end() -> MissionState:
    g = np.full((40, 80), OCCUPIED, dtype=np.int8)
    g[16:24, 2:60] = FREE  # a 0.6 m wide corridor running west, closed at column 60
    occ = occ_of(g)
    x, y = cell_xy(20, 57)  # 0.15 m before the end wall, facing it (east)
    r0 = RobotState(id="r0", index=0, pose=Pose(x=x, y=y - 0.5 * RES, yaw=0.0), bumps=1)
    return state_of(occ, (r0,))


def escape_of(s: MissionState) -> CommandIssued:
    em = _Emitter(s)
    CoRelNavPolicy()._escape(em)
    (cmd,) = [e for e in em.out if isinstance(e, CommandIssued)]
    assert cmd.purpose == "escape" and cmd.waypoint is not None
    return cmd


def test_collision_recovery_backs_off_along_the_freest_heading() -> None:
    s = dead_end()
    r = s.robots[0]
    occ = s.occupancy
    assert occ is not None
    blocked = np.asarray(occ.grid) == OCCUPIED
    cmd = escape_of(s)
    assert cmd.waypoint is not None
    heading = math.atan2(cmd.waypoint.y - r.pose.y, cmd.waypoint.x - r.pose.x)
    assert math.isclose(math.hypot(cmd.waypoint.x - r.pose.x, cmd.waypoint.y - r.pose.y), ESCAPE_M, abs_tol=2e-4)
    assert abs(abs(heading) - math.pi) < 1e-3  # straight back, down the corridor
    runs = [_free_run(occ, blocked, r.pose.x, r.pose.y, r.pose.yaw + math.radians(30 * k)) for k in range(12)]
    assert _free_run(occ, blocked, r.pose.x, r.pose.y, heading) == max(runs) == ESCAPE_WINDOW_M
    assert _free_run(occ, blocked, r.pose.x, r.pose.y, 0.0) < 0.2  # the wall it bumped
    # a robot that did not collide gets no escape
    calm = s.with_robot(RobotState(id="r0", index=0, pose=r.pose, bumps=0))
    em = _Emitter(calm)
    CoRelNavPolicy()._escape(em)
    assert em.out == []


def test_collision_while_escaping_picks_anew_without_the_current_heading() -> None:
    g = boxed(60, 60)
    occ = occ_of(g)
    x, y = cell_xy(30, 30)
    r0 = RobotState(id="r0", index=0, pose=Pose(x=x, y=y, yaw=0.0), bumps=2)
    cmd = escape_of(state_of(occ, (r0,)))
    assert cmd.waypoint is not None
    heading = math.atan2(cmd.waypoint.y - y, cmd.waypoint.x - x)
    # everything is free: the fewest turns win, but not the heading that keeps colliding
    assert math.isclose(abs(heading), math.radians(30.0), abs_tol=1e-3)


# --------------------------------------------------------------------------- fallback clearance


def gap_map(gap_cells: int) -> MissionState:
    """A 1.5 m room (robot, and a topology node so no cover place is left) behind a gap."""
    g = np.full((60, 120), UNKNOWN, dtype=np.int8)
    g[:, :90] = FREE
    g[0, :90] = g[-1, :90] = g[:, 0] = OCCUPIED
    g[:, 22:24] = OCCUPIED  # the room's east wall ...
    g[22:60, 0:24] = OCCUPIED  # ... and the rest below it is solid
    g[10 - gap_cells // 2 : 10 - gap_cells // 2 + gap_cells, 22:24] = FREE  # ... with a gap
    occ = occ_of(g)
    x, y = cell_xy(10, 11)
    node = TopoNode(0, "r0", 1, Pose(x=x, y=y), frozenset(), (), (), "")
    r0 = RobotState(id="r0", index=0, pose=Pose(x=x, y=y))
    return state_of(occ, (r0,), topology=Topology(nodes=(node,)))


def test_fallback_clearance_only_when_nothing_is_reachable_at_clearance_m() -> None:
    cfg = PolicyConfig()
    pc = cfg.planning
    narrow = gap_map(7)  # 0.525 m: passable with 0.22 m clearance, not with 0.3 m
    occ = narrow.occupancy
    assert occ is not None
    ctx = build_context(narrow, cfg, ["r0"])
    assert ctx is not None and ctx.frontiers and ctx.shortlists["r0"]
    assert np.array_equal(ctx.trav, traversable(occ, pc.clearance_min_m))
    assert not np.array_equal(ctx.trav, traversable(occ, pc.clearance_m))
    assert all(f.xy[0] > 24 * RES for f in ctx.frontiers)  # the goals are beyond the gap
    wide = gap_map(16)  # 1.2 m: clearance_m suffices, the fallback is not used
    assert wide.occupancy is not None
    ctx = build_context(wide, cfg, ["r0"])
    assert ctx is not None and ctx.frontiers
    assert np.array_equal(ctx.trav, traversable(wide.occupancy, pc.clearance_m))
    # without a fallback tier (clearance_min_m = clearance_m) the narrow room has nothing
    same = cfg.model_copy(update={"planning": pc.model_copy(update={"clearance_min_m": pc.clearance_m})})
    ctx = build_context(narrow, same, ["r0"])
    assert ctx is None or not ctx.frontiers


# --------------------------------------------------------------------------- approach poses


def test_approach_poses_lie_within_the_success_distance() -> None:
    tc = TargetConfig()
    assert tc.approach_max_m + tc.arrive_m < 1.0
    g = boxed(80, 80)
    occ = occ_of(g)
    pts = np.array([[2.8, 2.9, 0.0], [3.2, 3.1, 0.5], [3.0, 3.0, 0.3]], np.float32)
    bed = InstanceRecord(1, "bed", pts, 1, 0, 0, frozenset({"r0"}))
    s = state_of(occ, (RobotState(id="r0", index=0, pose=Pose(x=1.0, y=1.0)),), instances={1: bed})
    trav = traversable(occ, 0.3)
    a = approach_set(s, 1, trav, tc)
    assert a.poses and len(a.poses) == len(a.cells) <= tc.samples
    fr, fc = footprint_cells(occ, [bed], s.rules.obstacle_z_min_m)  # the footprint approach_set uses
    foot = np.stack([(fc + 0.5) * RES, (fr + 0.5) * RES], axis=1)
    for cell, p in zip(a.cells, a.poses, strict=True):
        assert trav[cell]
        d = float(np.min(np.hypot(foot[:, 0] - p.x, foot[:, 1] - p.y)))
        assert tc.approach_min_m - RES <= d <= tc.approach_max_m + 1e-6
        # a robot that counts as arrived (within arrive_m of the pose) is within 1 m of the footprint
        assert d + tc.arrive_m < 1.0
        assert p.yaw is not None and abs(math.atan2(3.0 - p.y, 3.0 - p.x) - p.yaw) < 1e-3  # faces the target


def _slab(x0: float, y0: float, x1: float, y1: float, z: float, step: float = 0.05) -> np.ndarray:
    xs, ys = np.arange(x0 + step / 2, x1, step), np.arange(y0 + step / 2, y1, step)
    g = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    return np.column_stack([g, np.full(len(g), z)]).astype(np.float32)


def test_a_mask_bled_onto_the_rug_under_a_bed_does_not_stretch_the_beds_footprint() -> None:
    """The footprint a robot closes on is where the bed stands above the floor band.

    A realistic episode: the bed's detections bled onto the rug beneath it, whose points
    (at floor height, at the bed's depth) stretched the footprint 0.45 m toward the robot;
    it closed 1.07 m from the bed believing itself 0.68 m away.
    """
    from engine.policies.targets import standing_points, target_gap

    bed_pts = np.concatenate([_slab(3.0, 2.0, 5.0, 3.6, z) for z in (0.125, 0.275, 0.475)])
    bled = _slab(2.55, 2.0, 3.0, 3.6, 0.025)  # the rug before the bed, 0.45 m
    bed = InstanceRecord(1, "bed", frozen_array(np.concatenate([bed_pts, bled])), 2, 0, 0, frozenset({"r0"}))
    rug = InstanceRecord(2, "rug", frozen_array(_slab(2.0, 1.5, 5.5, 4.0, 0.025)), 2, 0, 0, frozenset({"r0"}))
    g = boxed(80, 100)
    robot = RobotState(id="r0", index=0, pose=Pose(x=2.0, y=2.8))
    s = state_of(occ_of(g), (robot,), instances={1: bed, 2: rug})
    floor_z = s.rules.obstacle_z_min_m
    assert target_gap(s, robot, 1) < 0.6  # to the bled rug's edge
    assert math.isclose(target_gap(s, robot, 1, floor_z), 1.0, abs_tol=1e-6)  # to the bed's own side (a surface box)
    assert standing_points(bed, floor_z).shape[0] == bed_pts.shape[0]
    assert standing_points(rug, floor_z).shape[0] == rug.points.shape[0]  # nothing above the floor: all of it
    fr, fc = footprint_cells(s.occupancy, [bed], floor_z)
    assert (fc + 0.5).min() * RES >= 3.0 - RES  # the footprint starts at the bed
    a = approach_set(s, 1, traversable(s.occupancy, 0.3), TargetConfig())
    b = approach_set(s, 1, traversable(s.occupancy, 0.3), TargetConfig(footprint_above_floor=False))
    assert min(p.x for p in a.poses) > min(p.x for p in b.poses) + 0.3  # the robot's poses come closer to the bed
