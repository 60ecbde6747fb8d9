"""Final robot-target assignment: approach poses, path costs, Hungarian, arrivals."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from verif_scene import inst, make_state, room_map

from engine.events.base import Pose
from engine.events.types import TaskSpec, Waypoint
from engine.policies.config import PolicyConfig
from engine.policies.planning import traversable
from engine.policies.targets import (
    SUCCESS_M,
    approach_set,
    arrivals,
    assign_targets,
    carrier_of,
    cost_matrix,
    final_steps,
    hungarian,
    reapproach,
)
from engine.reducers.state import OCCUPIED, MissionState, OccupancyMap, frozen_array

SOFA = TaskSpec(id="t0", text="find a sofa", target="sofa")
TV = TaskSpec(id="t1", text="find a tv", target="tv")


def verified(state: MissionState, task: str, instance: int) -> MissionState:
    return state.with_task(replace(state.task(task), status="verified", instance=instance))


def two_target_scene() -> MissionState:
    s = make_state(
        [SOFA, TV],
        [inst(5, "sofa", (1.0, 5.5, 0.0, 2.0, 6.5, 0.8)), inst(6, "tv", (6.0, 1.0, 0.0, 6.4, 2.0, 1.2))],
        [],
        robots=[("r0", 6.0, 6.5), ("r1", 1.5, 1.5)],
    )
    return verified(verified(s, "t0", 5), "t1", 6)


def test_hungarian_two_by_two() -> None:
    cost = np.array([[1.0, 2.0], [2.0, 10.0]])
    assert sorted(hungarian(cost)) == [(0, 1), (1, 0)]  # 2 + 2 beats 1 + 10
    assert hungarian(np.array([[np.inf, 3.0], [np.inf, np.inf]])) == [(0, 1)]
    assert hungarian(np.zeros((0, 2))) == []


def test_approach_poses_are_free_outside_footprint_and_in_band() -> None:
    s = two_target_scene()
    cfg = PolicyConfig()
    assert s.occupancy is not None
    trav = traversable(s.occupancy, cfg.planning.clearance_m)
    a = approach_set(s, 5, trav, cfg.target)
    assert 4 <= len(a.cells) <= cfg.target.samples
    box = s.instances[5].bbox
    for (r, c), p in zip(a.cells, a.poses, strict=True):
        assert trav[r, c]
        dx = max(box[0] - p.x, 0.0, p.x - box[3])
        dy = max(box[1] - p.y, 0.0, p.y - box[4])
        gap = math.hypot(dx, dy)
        assert cfg.target.approach_min_m - 0.1 <= gap <= cfg.target.approach_max_m + 0.1
        assert p.yaw is not None and abs(math.atan2(5.95 - p.y, 1.45 - p.x) - p.yaw) < 0.5


def test_assignment_pairs_each_robot_with_the_nearer_target_and_closes_on_arrival() -> None:
    s = two_target_scene()
    cfg = PolicyConfig()
    out = {e.task: e for e in assign_targets(s, cfg)}
    # r1 (1.5, 1.5) is 4.5 m below the sofa and 4.6 m left of the tv; r0 (6, 6.5) the opposite:
    # the Hungarian solution minimizes the total, whatever the greedy order
    _, robots, cost, _ = cost_matrix(s, cfg)
    total = cost[robots.index(out["t0"].robot), 0] + cost[robots.index(out["t1"].robot), 1]
    assert total <= cost[0, 0] + cost[1, 1] + 1e-9 and total <= cost[0, 1] + cost[1, 0] + 1e-9
    assert out["t0"].robot != out["t1"].robot
    for e in out.values():
        s = s.with_task(replace(s.task(e.task), status="assigned", robot=e.robot, approach=e.approach))
    assert assign_targets(s, cfg) == []  # nothing verified left, robots hold targets
    assert arrivals(s, cfg) == []
    e0 = out["t0"]
    s = s.with_robot(replace(s.robot(e0.robot), pose=Pose(x=e0.approach.x + 0.2, y=e0.approach.y)))
    (closed,) = arrivals(s, cfg)
    assert closed.task == "t0" and closed.robot == e0.robot and closed.instance == 5


def test_unreachable_target_is_not_assigned() -> None:
    s = two_target_scene()
    assert s.occupancy is not None
    g = s.occupancy.grid.copy()
    g[:, 40] = OCCUPIED  # a wall at x = 4 m: the tv side is cut off from ...
    s = replace(s, occupancy=replace(s.occupancy, grid=frozen_array(g)))
    s = s.with_robot(replace(s.robot("r0"), pose=Pose(x=1.5, y=3.0)))  # ... both robots
    out = assign_targets(s, PolicyConfig())
    assert [e.task for e in out] == ["t0"]


def test_carrier_footprint_excluded_for_object_on_a_table() -> None:
    lamp = TaskSpec(id="t0", text="find a lamp", target="lamp")
    s = make_state([lamp], [inst(7, "lamp", (3.4, 3.4, 0.75, 3.6, 3.6, 1.2)), inst(8, "table", (3.0, 3.0, 0.0, 4.0, 4.0, 0.75))], [])
    s = verified(s, "t0", 7)
    assert carrier_of(s, 7) == 8
    cfg = PolicyConfig()
    assert s.occupancy is not None
    a = approach_set(s, 7, traversable(s.occupancy, cfg.planning.clearance_m), cfg.target)
    assert a.poses
    for p in a.poses:
        dx = max(3.0 - p.x, 0.0, p.x - 4.0)
        dy = max(3.0 - p.y, 0.0, p.y - 4.0)
        assert math.hypot(dx, dy) >= cfg.target.approach_min_m - 0.1  # outside the table



# --------------------------------------------------------------------------- a small target on a carrier

RES = 0.075  # the default map resolution: a 0.375 m gap is passable with clearance_min_m only
PILLOW = TaskSpec(id="t0", text="find a pillow", target="pillow")
BED = (0.1, 3.0, 0.0, 2.1, 4.8, 0.5)  # head against the wall at x = 0


def _furnished(boxes: list[tuple[float, float, float, float, float, float]], res: float = RES) -> OccupancyMap:
    occ = room_map(8.0, res)
    g = occ.grid.copy()
    for b in boxes:
        g[int(math.floor(b[1] / res + 1e-9)) : int(math.ceil(b[4] / res - 1e-9)), int(math.floor(b[0] / res + 1e-9)) : int(math.ceil(b[3] / res - 1e-9))] = OCCUPIED
    return replace(occ, grid=frozen_array(g))


def pillow_on_bed(pillow: tuple[float, float, float, float, float, float], furniture: list[tuple[float, float, float, float, float, float]]) -> MissionState:
    """A pillow (instance 7) on a bed (8) with other furniture (9, ...), all on the map; r0 in the open."""
    insts = [inst(7, "pillow", pillow), inst(8, "bed", BED)] + [inst(9 + i, "dresser", b) for i, b in enumerate(furniture)]
    s = make_state([PILLOW], insts, [], robots=[("r0", 6.0, 6.0)], occ=_furnished([BED, *furniture]))
    return verified(s, "t0", 7)


def _gap(p: Waypoint, box: tuple[float, ...]) -> float:
    return math.hypot(max(box[0] - p.x, 0.0, p.x - box[3]), max(box[1] - p.y, 0.0, p.y - box[4]))


def test_a_reachable_pose_inside_the_success_distance_is_preferred_for_a_pillow_on_a_bed() -> None:
    # a dresser leaves a 0.375 m gap along the bed's side by the pillow: passable with
    # clearance_min_m (0.22 m), not clearance_m, and closer to the bed than approach_min_m;
    # with clearance_m the nearest poses are on the far side, 1.7 m from the pillow
    s = pillow_on_bed((0.15, 3.05, 0.5, 0.55, 3.55, 0.65), [(0.1, 2.0, 0.0, 2.6, 2.625, 0.8)])
    cfg = PolicyConfig()
    assert carrier_of(s, 7) == 8 and s.occupancy is not None
    wide = approach_set(s, 7, traversable(s.occupancy, cfg.planning.clearance_m), cfg.target)
    assert wide.gaps and min(wide.gaps) > SUCCESS_M  # the failure mode: nothing inside on the clearance_m grid
    pillow = s.instances[7].bbox
    (e,) = assign_targets(s, cfg)
    assert _gap(e.approach, pillow) < 0.6 and 2.625 < e.approach.y < 3.0  # in the gap beside the pillow
    assert math.isfinite(e.cost)
    assigned = s.with_task(replace(s.task("t0"), status="assigned", robot="r0"))
    again = reapproach(assigned, cfg, "t0", "r0")
    assert again is not None and again.approach == e.approach  # the same choice when re-planning
    assert assign_targets(s, cfg) == [e]  # deterministic


def test_without_a_pose_inside_the_nearest_reachable_one_is_taken() -> None:
    # nightstands on both sides of the head: no pose within the success distance (as the
    # engine measures it), but some nearer than others
    s = pillow_on_bed((0.15, 3.6, 0.5, 0.55, 4.2, 0.65), [(0.1, 2.4, 0.0, 0.6, 3.0, 0.6), (0.1, 4.8, 0.0, 0.6, 5.4, 0.6)])
    cfg = PolicyConfig()
    assert s.occupancy is not None
    (e,) = assign_targets(s, cfg)
    sets = [approach_set(s, 7, traversable(s.occupancy, c), cfg.target) for c in (cfg.planning.clearance_m, cfg.planning.clearance_min_m)]
    gaps = {p: g for a in sets for p, g in zip(a.poses, a.gaps, strict=True)}
    assert min(gaps.values()) > SUCCESS_M - 2 * RES  # none inside: the fallback
    assert e.approach in gaps and gaps[e.approach] <= min(gaps.values()) + RES  # the nearest, to the cell
    assert _gap(e.approach, s.instances[7].bbox) < 0.9  # the band's middle per sector gave 1.1 m


def test_a_dead_end_beside_the_pillow_does_not_hide_a_reachable_pose_within_reach() -> None:
    # the gap of the first test, cut by a post at x = 0.6: the cells right below the pillow
    # are a dead end; those past the post, still within reach of the pillow, are reachable.
    # Taking only the cells nearest the target would leave nothing reachable inside.
    s = pillow_on_bed((0.15, 3.05, 0.5, 0.55, 3.55, 0.65), [(0.1, 2.0, 0.0, 2.6, 2.625, 0.8), (0.6, 2.0, 0.0, 0.675, 3.0, 0.8)])
    (e,) = assign_targets(s, PolicyConfig())
    assert e.approach.x > 0.675 and 2.625 < e.approach.y < 3.0  # in the gap, past the post
    assert _gap(e.approach, s.instances[7].bbox) < 0.6


MIRROR = TaskSpec(id="t2", text="find a mirror", target="mirror")


def _wall_with_mirror(seen_from: tuple[float, float, int]) -> MissionState:
    """Two rooms split by a one-cell wall at x = 4.0; a mirror hangs on its west face,
    its footprint (the wall's own cells) reached by the ray test from either room."""
    occ = room_map()
    g = np.array(occ.grid)
    g[:, 40] = OCCUPIED
    occ = replace(occ, grid=frozen_array(g))
    mirror = replace(inst(7, "mirror", (4.0, 3.5, 1.0, 4.09, 4.5, 1.6)), seen_from=seen_from)
    s = make_state([MIRROR], [mirror], [], robots=[("r0", 1.0, 4.0)], occ=occ)
    return verified(s, "t2", 7)


def test_a_wall_mounted_target_is_approached_from_the_side_it_was_seen_from() -> None:
    """Every detection of the mirror was made from the west room (``seen_from`` points
    west): its approach poses are there, never behind the wall it hangs on."""
    cfg = PolicyConfig()
    west = _wall_with_mirror((-3.0, 0.1, 3))
    assert west.occupancy is not None
    trav = traversable(west.occupancy, cfg.planning.clearance_min_m)
    a = approach_set(west, 7, trav, cfg.target)
    assert a.poses and all(p.x < 4.0 for p in a.poses)
    # without the evidence of where it was seen from, the next room's poses pass the ray
    # test too (the footprint takes in the wall): the rule is what keeps them out
    blind = approach_set(_wall_with_mirror((0.0, 0.0, 0)), 7, trav, cfg.target)
    assert any(p.x > 4.0 for p in blind.poses)


def test_only_a_flat_object_seen_from_one_side_has_a_side() -> None:
    """``seen_side`` is the normal of a flat object's seen face; a bulky one has none."""
    mirror = inst(1, "mirror", (4.0, 3.5, 1.0, 4.09, 4.5, 1.6))  # thin across x
    assert replace(mirror, seen_from=(-2.4, 1.2, 3)).seen_side == (-1.0, 0.0)  # seen from the west, obliquely
    assert replace(mirror, seen_from=(0.2, 0.0, 2)).seen_side is None  # east, then west: no agreement
    assert replace(mirror, seen_from=(0.3, 2.9, 3)).seen_side is None  # edge-on: nothing across the thin axis
    assert mirror.seen_side is None  # never seen
    sofa = inst(2, "sofa", (0.0, 0.0, 0.0, 2.0, 0.9, 0.8))
    assert replace(sofa, seen_from=(0.0, -3.0, 3)).seen_side is None  # bulky: it can be seen from around it


def test_a_robot_behind_the_wall_a_target_hangs_on_does_not_close_there() -> None:
    """Within reach of the mirror and near its approach pose, but in the next room: not
    an arrival (a held-out run closed 0.70 m from a mirror through its wall). At the
    approach pose, on the side the mirror was seen from, it closes."""
    cfg = PolicyConfig()
    s = _wall_with_mirror((-3.0, 0.1, 3))
    approach = Waypoint(x=3.7, y=4.0, yaw=0.0)
    s = s.with_task(replace(s.task("t2"), status="assigned", robot="r0", approach=approach))
    behind = s.with_robot(replace(s.robot("r0"), pose=Pose(x=4.3, y=4.0)))  # 0.6 m from the approach pose
    assert arrivals(behind, cfg) == []
    seen = _wall_with_mirror((0.0, 0.0, 0))  # without knowing the side, it would have closed
    seen = seen.with_task(replace(seen.task("t2"), status="assigned", robot="r0", approach=approach))
    assert len(arrivals(seen.with_robot(replace(seen.robot("r0"), pose=Pose(x=4.3, y=4.0))), cfg)) == 1
    there = s.with_robot(replace(s.robot("r0"), pose=Pose(x=3.75, y=4.0)))
    (closed,) = arrivals(there, cfg)
    assert closed.task == "t2" and closed.instance == 7


def test_a_robot_stopped_short_of_its_approach_pose_closes_on_the_seen_side_it_was_sent_to() -> None:
    """A partly seen armchair (a 0.1 m sliver, seen from the east, so it has a side): the
    approach pose is on that side, and the follower stopped 0.16 m short of it, 0.1 m
    behind the sliver's plane and 0.53 m from its box. Not on the seen side, and already
    within reach so no final step: before ``target.seen_side_at_approach`` it stood there
    for 580 ticks. Within ``arrive_m`` of an approach pose on the seen side it closes; 0.6
    m from it, as behind a wall, it still does not."""
    cfg = PolicyConfig()
    chair = replace(inst(7, "armchair", (4.0, 4.0, 0.4, 4.1, 4.5, 0.9)), seen_from=(3.0, 0.2, 3))
    assert chair.seen_side == (1.0, 0.0)
    s = make_state([TaskSpec(id="t3", text="find an armchair", target="armchair")], [chair], [], robots=[("r0", 1.0, 4.0)])
    approach = Waypoint(x=4.09, y=3.45, yaw=1.6)
    s = verified(s, "t3", 7).with_task(replace(s.task("t3"), status="assigned", instance=7, robot="r0", approach=approach))
    short = s.with_robot(replace(s.robot("r0"), pose=Pose(x=3.95, y=3.37, yaw=1.57)))
    (closed,) = arrivals(short, cfg)
    assert closed.task == "t3" and closed.instance == 7
    before = PolicyConfig.model_validate({**cfg.model_dump(), "target": {**cfg.target.model_dump(), "seen_side_at_approach": False}})
    assert arrivals(short, before) == []
    assert final_steps(short, before) == [], "and no step either: the livelock"
    far = s.with_robot(replace(s.robot("r0"), pose=Pose(x=3.6, y=3.9, yaw=0.0)))  # 0.67 m from the approach pose, behind
    assert arrivals(far, cfg) == []
