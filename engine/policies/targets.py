"""Final robot-target assignment (Sec. III-E, "Final robot–target assignment").

For each verified instance ``iota_j`` the approach set ``A_j`` holds up to
``cfg.target.samples`` known-free traversable cells whose distance to the observed
footprint lies in ``[approach_min_m, approach_max_m]``; the footprint is the cells of
``P_live_j`` plus, when the target stands on a carrier (``relations.on`` holds and the
target's bottom is at least ``CARRIER_MIN_Z`` above the floor, e.g. a lamp on a table),
the carrier's cells. One sample per angular sector around the target (``samples``
sectors), the one closest to the middle of the band. Then::

    C_ij = min_{a in A_j} cost_path(x_i, a)         (planning.distance_field, metres)

over the poses the robot can reach, preferring a pose *inside the success distance* of
the target (its distance to the target's own footprint at most ``SUCCESS_M`` less two
cells and ``success_margin_m`` for the localization error, what ``arrivals`` accepts) whenever one is reachable, on the ``clearance_m`` grid
or else on the ``clearance_min_m`` one; when none is, the pose nearest the target (to
the cell), then the cheapest (:func:`_choose`). The Hungarian algorithm
(``engine.lsap``: scipy's ``linear_sum_assignment``, exactly) minimizes the total cost over reachable
pairs, for tasks with status ``verified`` and robots not already holding a target. An unreachable target gets no robot this time; the task
stays ``verified`` and the team keeps exploring, so the next call tries again on the
grown map. A task closes (``arrivals``) when its robot is within ``arrive_m`` of the
approach pose.

Defaults: the band is ``0.3..0.6`` m and ``arrive_m`` 0.25 m, so that a robot that
arrives is within ~0.85 m of the target's footprint (the simulator's success test is
1.0 m from the true footprint with a line of sight); poses with a line of sight to
the target centre (no occupied cell outside the footprints) are preferred, and among
them, for a flat target whose detections were all made from one side
(``InstanceRecord.seen_side``: a mirror or a picture on a wall), poses on that side
(:func:`in_front`): without it a robot closed on a mirror from the next room, the wall
between.

A target on a carrier (a pillow on a bed) is judged by its own footprint: the band cells
within ``SUCCESS_M - arrive_m`` (less two cells and the margin) of the target; else the traversable
cells that close to it however near the carrier, where the map has the carrier as an
obstacle (the traversability grid keeps the robot clear of it; ``approach_min_m`` still
holds from footprint cells the map has as free); else the cells nearest the target (per
sector the nearest one). Without the second tier, and without trying ``clearance_min_m``
when ``clearance_m`` reaches only poses outside the success distance, a pillow at the
head of a bed beside a narrow gap got an approach pose 1.7 m away although a pose 0.4 m
away was reachable (``tests/verification/test_targets.py``; issue 16's held-out failure:
1.4 m, with success viewpoints within 0.9 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from engine.events.base import Pose
from engine.events.types import CommandIssued, TargetAssigned, TaskClosed, Waypoint
from engine.lsap import linear_sum_assignment
from engine.policies.base import observed_box
from engine.policies.config import PolicyConfig, TargetConfig
from engine.policies.planning import PlanCache, traversable
from engine.policies.raster import distance_to_zero
from engine.reducers.association import surface_bounds
from engine.reducers.state import (
    OCCUPIED,
    InstanceRecord,
    MissionState,
    OccupancyMap,
    RobotState,
    TaskState,
)
from engine.relations import Box, on

CARRIER_MIN_Z = 0.2
#: the success distance of a navigation goal (the paper's success viewpoints: within
#: 1.0 m of the target's footprint); with a carrier (a pillow on a bed) the approach pose
#: must stay close enough to the target itself that stopping anywhere within arrive_m of
#: it, with two cells of rasterization error, is still inside this distance
SUCCESS_M = 1.0
#: the primitives (the simulator's and the bridge's): a final step is one of them; a final
#: step turns while the bearing is more than ``target.final_heading_tol_deg`` off
STEP_M = 0.25
UNREACHABLE = 1e9


def _box(inst: InstanceRecord) -> Box:
    return Box(*inst.bbox)


def carrier_of(state: MissionState, target_id: int) -> int | None:
    """The instance the target stands on (``relations.on``), if it is off the floor."""
    t = state.instances[target_id]
    tb = _box(t)
    if tb.zmin < CARRIER_MIN_Z:
        return None
    best: tuple[float, int] | None = None
    for iid in sorted(state.instances):
        inst = state.instances[iid]
        if iid == target_id or inst.points.shape[0] == 0:
            continue
        cb = _box(inst)
        if on(tb, cb):
            key = (abs(tb.zmin - cb.zmax), iid)
            best = key if best is None or key < best else best
    return best[1] if best else None


def standing_points(inst: InstanceRecord, floor_z: float | None) -> np.ndarray:
    """The instance's points (``core_points``) above the floor band, or all for a flat object.

    A mask that bleeds onto the floor (the rug under a bed, the floor before a table) adds
    points at floor height that the depth filter keeps, for they lie at the object's own
    depth; they stretch the footprint toward the robot. In a realistic-noise episode a
    bed's footprint reached 0.45 m past its edge over the rug beneath it, and the robot
    closed 1.07 m from the bed believing itself 0.68 m away. An object stands where its
    sides and top are: voxel centres from ``floor_z`` (the map's ``obstacle_z_min_m``) up.
    A rug, with nothing above it, keeps all; ``None`` (logs before it) keeps all.
    """
    core = inst.core_points
    if floor_z is None or core.shape[0] == 0:
        return core
    above = core[:, 2] >= floor_z
    if bool(above.all()) or not bool(above.any()):
        return core
    return core[above]


def _floor_z(state: MissionState, cfg: TargetConfig) -> float | None:
    return state.rules.obstacle_z_min_m if cfg.footprint_above_floor else None


def footprint_cells(occ: OccupancyMap, insts: list[InstanceRecord], floor_z: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the cells covered by the instances' point caches (inside their boxes:
    ``InstanceRecord.core_points``; above ``floor_z``: :func:`standing_points`)."""
    pts = np.concatenate([standing_points(i, floor_z)[:, :2].astype(np.float64) for i in insts])
    rows = np.floor((pts[:, 1] - occ.origin_y) / occ.resolution).astype(np.int64)
    cols = np.floor((pts[:, 0] - occ.origin_x) / occ.resolution).astype(np.int64)
    ok = (rows >= 0) & (rows < occ.shape[0]) & (cols >= 0) & (cols < occ.shape[1])
    return rows[ok], cols[ok]


@dataclass(frozen=True)
class Approach:
    cells: tuple[tuple[int, int], ...]
    poses: tuple[Waypoint, ...]
    #: per pose, its distance (m, between cell centres) to the target's own footprint
    gaps: tuple[float, ...] = ()


def approach_set(state: MissionState, target_id: int, trav: np.ndarray, cfg: TargetConfig) -> Approach:
    """``A_j``: traversable cells at ``approach_min..max`` m from the (carrier-grown) footprint."""
    occ = state.occupancy
    if occ is None or target_id not in state.instances:
        return Approach((), ())
    insts = [state.instances[target_id]]
    carrier = carrier_of(state, target_id)
    if carrier is not None:
        insts.append(state.instances[carrier])
    floor_z = _floor_z(state, cfg)
    fr, fc = footprint_cells(occ, insts, floor_z)
    if fr.size == 0:
        return Approach((), ())
    pad = int(math.ceil(cfg.approach_max_m / occ.resolution)) + 2
    r0, r1 = max(0, int(fr.min()) - pad), min(occ.shape[0], int(fr.max()) + pad + 1)
    c0, c1 = max(0, int(fc.min()) - pad), min(occ.shape[1], int(fc.max()) + pad + 1)
    foot = np.zeros((r1 - r0, c1 - c0), dtype=bool)
    foot[fr - r0, fc - c0] = True
    dist = distance_to_zero(~foot) * occ.resolution
    free = trav[r0:r1, c0:c1] & ~foot
    band = free & (dist >= cfg.approach_min_m) & (dist <= cfg.approach_max_m)
    own_dist = dist
    nearest_first = False  # per sector, the cell nearest the target rather than the band's middle
    if carrier is not None:
        # the pose must also be near the target itself (the success test is the target's)
        own = np.zeros_like(foot)
        tr, tc = footprint_cells(occ, insts[:1], floor_z)
        own[tr - r0, tc - c0] = True
        reach = SUCCESS_M - cfg.arrive_m - 2.0 * occ.resolution - cfg.success_margin_m
        own_dist = distance_to_zero(~own) * occ.resolution
        # the band without its lower bound where the footprint is an obstacle on the map
        # (trav keeps the robot clear of it); approach_min_m still holds from footprint
        # cells the map has as free (a robot could drive into them)
        open_foot = foot & (occ.grid[r0:r1, c0:c1] != OCCUPIED)
        open_dist = distance_to_zero(~open_foot) * occ.resolution if open_foot.any() else np.full(foot.shape, np.inf)
        near = free & (dist <= cfg.approach_max_m) & (open_dist >= cfg.approach_min_m)
        pick = band & (own_dist <= reach)
        if not pick.any():
            # nearer an occupied carrier than approach_min_m
            pick = near & (own_dist <= reach)
        if not pick.any() and near.any():
            # a large carrier keeps every pose far: take the cells closest to the target
            pick = near & (own_dist <= own_dist[near].min() + 2.0 * occ.resolution)
            nearest_first = True
        band = pick if pick.any() else band
    rr, cc = np.nonzero(band)
    if rr.size == 0:
        return Approach((), ())
    tx, ty = state.instances[target_id].center[:2]
    xs = occ.origin_x + (cc + c0 + 0.5) * occ.resolution
    ys = occ.origin_y + (rr + r0 + 0.5) * occ.resolution
    # line of sight to the target centre: no occupied cell outside the footprint(s)
    t = np.linspace(0.0, 1.0, 24)[None, :]
    prow = np.floor((ys[:, None] + (ty - ys[:, None]) * t - occ.origin_y) / occ.resolution).astype(np.int64) - r0
    pcol = np.floor((xs[:, None] + (tx - xs[:, None]) * t - occ.origin_x) / occ.resolution).astype(np.int64) - c0
    prow = np.clip(prow, 0, foot.shape[0] - 1)
    pcol = np.clip(pcol, 0, foot.shape[1] - 1)
    sub = occ.grid[r0:r1, c0:c1] == OCCUPIED
    los = ~(sub[prow, pcol] & ~foot[prow, pcol]).any(axis=1)
    if los.any():
        rr, cc, xs, ys = rr[los], cc[los], xs[los], ys[los]
    if state.refused_goals:
        # not where a robot's navigation stack already rejected or aborted a goal
        refused = np.asarray(state.refused_goals, np.float64)
        far = (np.hypot(xs[:, None] - refused[None, :, 0], ys[:, None] - refused[None, :, 1]) > REFUSED_GOAL_M).all(axis=1)
        rr, cc, xs, ys = rr[far], cc[far], xs[far], ys[far]
        if rr.size == 0:
            return Approach((), ())
    # ... and on the side it was seen from: a wall-mounted target's footprint takes in the
    # wall, so the ray test above passes from the next room too
    front = in_front(state.instances[target_id], xs, ys)
    if front.any():
        rr, cc, xs, ys = rr[front], cc[front], xs[front], ys[front]
    ang = np.arctan2(ys - ty, xs - tx)
    sector = np.floor((ang + math.pi) / (2 * math.pi) * cfg.samples).astype(np.int64) % cfg.samples
    mid = 0.5 * (cfg.approach_min_m + cfg.approach_max_m)
    off = np.round(own_dist[rr, cc] if nearest_first else np.abs(dist[rr, cc] - mid), 9)
    order = np.lexsort((cc, rr, off, sector))
    first = np.ones(order.size, dtype=bool)
    first[1:] = sector[order][1:] != sector[order][:-1]
    pick = order[first]
    cells = tuple((int(rr[i] + r0), int(cc[i] + c0)) for i in pick)
    poses = tuple(
        Waypoint(x=round(float(xs[i]), 4), y=round(float(ys[i]), 4), yaw=round(math.atan2(ty - float(ys[i]), tx - float(xs[i])), 6))
        for i in pick
    )
    gaps = tuple(round(float(own_dist[rr[i], cc[i]]), 4) for i in pick)
    return Approach(cells, poses, gaps)


#: no approach pose within this of a goal a navigation stack refused (``MissionState.refused_goals``)
REFUSED_GOAL_M = 0.3

#: how a reachable pose ranks (smaller is better): see :func:`_choose`
PoseKey = tuple[float, ...]


def _choose(a: Approach, d: np.ndarray, tier: int, inside_m: float, res: float) -> tuple[PoseKey, int] | None:
    """The best reachable pose of ``a`` (path costs ``d``, on clearance tier ``tier``), with its key.

    Inside the success distance (``gap <= inside_m``): ``(0, tier, cost, k)``, so any such
    pose beats every pose outside it, the ``clearance_m`` grid beats the fallback and the
    cheapest path wins. Outside: ``(1, gap in cells, tier, cost, k)``: the nearest first.
    """
    out: tuple[PoseKey, int] | None = None
    for k in range(len(a.cells)):
        if not np.isfinite(d[k]):
            continue
        g = a.gaps[k] if k < len(a.gaps) else 0.0
        cost = float(d[k])
        key: PoseKey = (0.0, float(tier), cost, float(k)) if g <= inside_m else (1.0, float(round(g / res)), float(tier), cost, float(k))
        if out is None or key < out[0]:
            out = (key, k)
    return out


def _inside_m(state: MissionState, cfg: TargetConfig) -> float:
    """How near the target's observed footprint counts as inside the success distance.

    ``SUCCESS_M`` less two cells (the footprint is rasterized) and less
    ``success_margin_m``, for the map may be off the world by the localization error.
    """
    res = state.occupancy.resolution if state.occupancy is not None else 0.075
    return SUCCESS_M - 2.0 * res - cfg.success_margin_m


def _holding(state: MissionState) -> set[str]:
    return {t.robot for t in state.tasks if t.status == "assigned" and t.robot is not None}


def cost_matrix(
    state: MissionState, cfg: PolicyConfig, cache: PlanCache | None = None
) -> tuple[list[str], list[str], np.ndarray, dict[tuple[int, int], Waypoint]]:
    """(task ids, robot ids, ``C_ij`` (inf = unreachable), best approach per pair (i, j))."""
    occ = state.occupancy
    tasks = [t for t in state.tasks if t.status == "verified" and t.instance is not None and t.instance in state.instances]
    busy = _holding(state)
    robots = [r for r in state.robots if r.status == "active" and r.id not in busy]
    cost = np.full((len(robots), len(tasks)), np.inf)
    best: dict[tuple[int, int], Waypoint] = {}
    if occ is None or not tasks or not robots:
        return [t.spec.id for t in tasks], [r.id for r in robots], cost, best
    cache = cache if cache is not None else PlanCache()
    pc = cfg.planning
    keys: dict[tuple[int, int], PoseKey] = {}
    _fill(state, cfg, cache, pc.clearance_m, 0, tasks, robots, cost, best, keys)
    if not np.isfinite(cost).any():  # nothing reachable with clearance_m: the fallback grid for every pair
        _fill(state, cfg, cache, pc.clearance_min_m, 1, tasks, robots, cost, best, keys)
    elif pc.clearance_min_m < pc.clearance_m:
        # pairs that reach only poses outside the success distance: a pose inside it on the fallback grid wins
        outside = {p for p, k in keys.items() if k[0] > 0}
        if outside:
            _fill(state, cfg, cache, pc.clearance_min_m, 1, tasks, robots, cost, best, keys, only=outside)
    return [t.spec.id for t in tasks], [r.id for r in robots], cost, best


def _fill(
    state: MissionState,
    cfg: PolicyConfig,
    cache: PlanCache,
    clearance: float,
    tier: int,
    tasks: list[TaskState],
    robots: list[RobotState],
    cost: np.ndarray,
    best: dict[tuple[int, int], Waypoint],
    keys: dict[tuple[int, int], PoseKey],
    only: set[tuple[int, int]] | None = None,
) -> None:
    """``C_ij`` and the best approach per pair on one traversability grid (in place).

    A pair keeps what it has unless this grid offers a better pose (:func:`_choose`);
    ``only`` limits the pass to those (robot, task) pairs.
    """
    occ = state.occupancy
    assert occ is not None
    trav = cache.traversable(occ, clearance)
    inside_m = _inside_m(state, cfg.target)
    sets = {
        j: approach_set(state, int(t.instance), trav, cfg.target)
        for j, t in enumerate(tasks)
        if t.instance is not None and (only is None or any(q == j for _, q in only))
    }
    for i, r in enumerate(robots):
        if only is not None and not any(p == i for p, _ in only):
            continue
        at = occ.to_cell(r.pose.x, r.pose.y)
        for j, a in sets.items():
            if not a.cells or (only is not None and (i, j) not in only):
                continue
            d = cache.distances_at(occ, clearance, at, a.cells)
            choice = _choose(a, d, tier, inside_m, occ.resolution)
            if choice is not None and ((i, j) not in keys or choice[0] < keys[(i, j)]):
                keys[(i, j)] = choice[0]
                cost[i, j] = float(d[choice[1]])
                best[(i, j)] = a.poses[choice[1]]


def hungarian(cost: np.ndarray) -> list[tuple[int, int]]:
    """Min-cost assignment over finite (reachable) pairs of a (robots x tasks) matrix."""
    if cost.size == 0:
        return []
    finite = np.where(np.isfinite(cost), cost, UNREACHABLE)
    rows, cols = linear_sum_assignment(finite)
    return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if np.isfinite(cost[i, j])]


def assign_targets(state: MissionState, cfg: PolicyConfig, cache: PlanCache | None = None) -> list[TargetAssigned]:
    """``TargetAssigned`` for the Hungarian-optimal reachable (robot, verified task) pairs."""
    if not any(t.status == "verified" for t in state.tasks):
        return []
    task_ids, robot_ids, cost, best = cost_matrix(state, cfg, cache)
    out = []
    for i, j in hungarian(cost):
        inst = state.task(task_ids[j]).instance
        assert inst is not None
        out.append(
            TargetAssigned(tick=state.tick, task=task_ids[j], robot=robot_ids[i], instance=inst, approach=best[(i, j)], cost=round(float(cost[i, j]), 4))
        )
    return out


def reapproach(state: MissionState, cfg: PolicyConfig, task_id: str, robot_id: str, cache: PlanCache | None = None) -> TargetAssigned | None:
    """A new approach pose for an assigned target whose current one the robot cannot reach.

    The reachable pose of ``A_j`` that ``cost_matrix`` would pick for this robot (inside
    the success distance first, then the least path cost), as a ``TargetAssigned`` to
    the same robot; ``None`` when none is reachable or it is the current one.
    """
    occ = state.occupancy
    task = state.task(task_id)
    if occ is None or task.instance is None or task.instance not in state.instances:
        return None
    robot = state.robot(robot_id)
    cache = cache if cache is not None else PlanCache()
    pc = cfg.planning
    inside_m = _inside_m(state, cfg.target)
    found: tuple[PoseKey, Waypoint, float] | None = None
    for tier, clearance in enumerate((pc.clearance_m, pc.clearance_min_m)):
        if found is not None and (found[0][0] == 0 or clearance >= pc.clearance_m):
            break  # inside the success distance already (or no other grid to try)
        trav = cache.traversable(occ, clearance)
        a = approach_set(state, int(task.instance), trav, cfg.target)
        if not a.cells:
            continue
        d = cache.distances_at(occ, clearance, occ.to_cell(robot.pose.x, robot.pose.y), a.cells)
        choice = _choose(a, d, tier, inside_m, occ.resolution)
        if choice is not None and (found is None or choice[0] < found[0]):
            found = (choice[0], a.poses[choice[1]], float(d[choice[1]]))
    if found is None or found[1] == task.approach:
        return None
    return TargetAssigned(tick=state.tick, task=task_id, robot=robot_id, instance=int(task.instance), approach=found[1], cost=round(found[2], 4))


def target_gap(state: MissionState, robot: RobotState, instance: int, floor_z: float | None = None) -> float:
    """Planar distance from the robot to the observed footprint of ``instance`` (its box;
    with ``floor_z``, the box of its :func:`standing_points`)."""
    inst = state.instances[instance]
    b = inst.bbox
    if floor_z is not None:
        pts = standing_points(inst, floor_z)
        if pts.shape[0] != inst.core_points.shape[0]:
            b = surface_bounds(pts, state.rules.voxel_m)
    dx = max(b[0] - robot.pose.x, 0.0, robot.pose.x - b[3])
    dy = max(b[1] - robot.pose.y, 0.0, robot.pose.y - b[4])
    return math.hypot(dx, dy)


def in_front(inst: InstanceRecord, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
    """Where ``(x, y)`` lies on the side a flat ``inst`` was seen from (everywhere, when it has none).

    Near is not enough: 0.7 m from a mirror, through the wall it hangs on, is not a view
    of the mirror (``InstanceRecord.seen_side``)."""
    xa, ya = np.asarray(x, np.float64), np.asarray(y, np.float64)
    side = inst.seen_side
    if side is None:
        return np.ones(np.broadcast(xa, ya).shape, dtype=bool)
    cx, cy = inst.center[:2]
    return np.asarray((xa - cx) * side[0] + (ya - cy) * side[1] > 0.0)


def on_seen_side(state: MissionState, robot: RobotState, instance: int) -> bool:
    """The robot stands on the side ``instance`` was seen from (:func:`in_front`)."""
    return bool(in_front(state.instances[instance], robot.pose.x, robot.pose.y))


def _step_toward(state: MissionState, cfg: PolicyConfig, robot: RobotState, instance: int) -> CommandIssued | None:
    """One primitive toward the target (turn, else a 0.25 m forward into traversable space)."""
    occ = state.occupancy
    if occ is None:
        return None
    tx, ty = state.instances[instance].center[:2]
    bearing = math.atan2(ty - robot.pose.y, tx - robot.pose.x)
    fx, fy = robot.pose.x + STEP_M * math.cos(bearing), robot.pose.y + STEP_M * math.sin(bearing)
    r, c = occ.to_cell(fx, fy)
    trav = traversable(occ, cfg.planning.clearance_min_m)
    if not occ.inside(r, c) or not trav[r, c]:
        return None
    err = math.atan2(math.sin(bearing - robot.pose.yaw), math.cos(bearing - robot.pose.yaw))
    if abs(err) > math.radians(cfg.target.final_heading_tol_deg):
        action = "turn_left" if err > 0 else "turn_right"
    else:
        action = "forward"
    return CommandIssued(robot=robot.id, kind="action", action=action, purpose="final", note="final step toward the target")


def _near_approach(robot: RobotState, approach: Waypoint, cfg: PolicyConfig) -> bool:
    return math.hypot(robot.pose.x - approach.x, robot.pose.y - approach.y) <= cfg.target.arrive_m + 2 * STEP_M


def arrivals(state: MissionState, cfg: PolicyConfig) -> list[TaskClosed]:
    """``TaskClosed`` when the assigned robot stands within the success distance of its target.

    That is: within ``arrive_m`` of the approach pose with the target's observed footprint
    inside ``SUCCESS_M`` (less two cells) and the robot on the side the target was seen
    from (:func:`on_seen_side`; or its approach pose on that side, ``target.seen_side_at_approach``:
    the follower stops up to its reach radius short of it), or anywhere near the approach once that holds
    after final steps (:func:`final_steps`), or at the approach pose when no step toward
    the target is possible (the closest the robot can get).
    """
    out = []
    reach = _inside_m(state, cfg.target)
    for t in state.tasks:
        if t.status != "assigned" or t.robot is None or t.approach is None or t.instance is None:
            continue
        r = state.robot(t.robot)
        at_approach = math.hypot(r.pose.x - t.approach.x, r.pose.y - t.approach.y) <= cfg.target.arrive_m
        close_enough = (
            t.instance in state.instances
            and target_gap(state, r, t.instance, _floor_z(state, cfg.target)) <= reach
            and (on_seen_side(state, r, t.instance) or (cfg.target.seen_side_at_approach and at_approach
                                                         and bool(in_front(state.instances[t.instance], t.approach.x, t.approach.y))))
        )
        if (close_enough and (at_approach or _near_approach(r, t.approach, cfg))) or (
            at_approach and (t.instance not in state.instances or _step_toward(state, cfg, r, t.instance) is None)
        ):
            out.append(TaskClosed(tick=state.tick, task=t.spec.id, robot=r.id, instance=t.instance, reason="arrived",
                                  target_box=observed_box(state, t.instance),
                                  robot_pose=Pose(x=round(r.pose.x, 4), y=round(r.pose.y, 4), yaw=round(r.pose.yaw, 6))))
    return out


def final_steps(state: MissionState, cfg: PolicyConfig) -> list[CommandIssued]:
    """Primitives for a robot at its approach pose but still outside the success distance.

    The simulator's (and Nav2's) follower stops up to its reach radius short of a goal;
    for a target on a large carrier the approach pose itself may sit near the edge of the
    success distance. A turn or a 0.25 m step straight toward the target closes the gap.
    """
    out = []
    reach = _inside_m(state, cfg.target)
    for t in state.tasks:
        if t.status != "assigned" or t.robot is None or t.approach is None or t.instance not in state.instances:
            continue
        assert t.instance is not None
        r = state.robot(t.robot)
        if not _near_approach(r, t.approach, cfg) or target_gap(state, r, t.instance, _floor_z(state, cfg.target)) <= reach:
            continue
        step = _step_toward(state, cfg, r, t.instance)
        if step is not None:
            out.append(step.model_copy(update={"task": t.spec.id}))
    return out
