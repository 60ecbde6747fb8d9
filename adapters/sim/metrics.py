"""Scoring a simulated run from its events (plus the mission's ground truth and, where
the caller has it, the engine's final state).

The engine never knows world object ids: its instances are its own (``engine/reducers/
association.py`` assigns them). Scoring alone matches an engine instance to a world
object, by geometry (:func:`match_world`):

* **Matching.** The instance's points (its map-frame voxel centres ``P_live_j``), or,
  when only its observed box is known (``TaskClosed.target_box``,
  ``VerificationJudged.target_box``), a 5 x 5 x 5 lattice filling that box, *vote*: each
  point for the world object whose 3-D box is nearest to it (0 inside; ties to the
  smaller box, then the lower id), abstaining when no box is within ``MATCH_MARGIN``
  (0.15 m: half-voxel surface offsets, pose drift). The instance matches the object with
  the most votes (ties: smaller mean distance, then lower id); its *overlap* is that
  object's votes over ``max(voting points, half of all points)``. It counts as that
  object when the overlap is at least ``MATCH_MIN`` (0.5, a majority). Voting per point
  rather than comparing whole boxes keeps a pillow on a bed a pillow: the points inside
  both boxes go to the smaller one. Points near no object abstain, up to half of them:
  depth noise spreads a window's points 0.3 m into the room, which says nothing about
  *which* object the engine meant; an instance mostly off every object matches none.

Success of a subtask (ObjectNav-style, Anderson et al. 2018, "On Evaluation of Embodied
Navigation Agents") stays a property of the world: the engine emitted
``TaskClosed(task, robot, instance)`` with reason ``arrived``; the closed instance —
located by ``TaskClosed.target_box``, else by the engine state's record of that
instance (the final state the runtime passes, else the state folded up to the close),
else, only when the run has no geometry at all (no state, no frames: hand-written
event lists), by taking its id as a world id — matches one of the task's ground-truth
objects; and the closing robot's true pose at that moment (its latest ``ActionExecuted.pose_gt`` at or before the event, else its
start) is a *success viewpoint* of *that* object: navigable for the robot's radius,
within ``SUCCESS_DIST`` (1.0 m) of the object's footprint, and in line of sight at camera
height to some part of it (walls block, furniture does not). Only the first
``TaskClosed`` of a task counts. An episode succeeds when all subtasks do. A failed
subtask says why in one line (``tasks[t]["reason"]``): a wrong instance (and which was
right), outside the success distance (how far, and how far the nearest success
viewpoint was), no line of sight, closed as unreachable / abandoned, never closed (or
verified but never reached).

Per episode also (:func:`verdict_truth`, :func:`association_quality`):

* ``verification`` — every ``VerificationJudged`` with a known box (its
  ``target_box``, else the final state's record of ``target_id``) is judged against the
  truth: its target is *correct* when it matches one of its task's ground-truth
  objects. Counts ``yes_true`` (YES on a correct target), ``yes_false`` (YES on a wrong
  one: a false positive), ``no_true`` (NO on a wrong one), ``no_false`` (NO on a correct
  one), ``uncertain``; ``unscored`` (no box), ``transport_failures`` (never answered;
  not counted). ``precision`` = yes_true / (yes_true + yes_false); ``false_positive_rate``
  = yes_false / (yes_false + no_true) (YES among the decisive verdicts on wrong targets);
  ``verdicts`` lists each one (tick, seq, task, instance, answer, object, correct).
* ``association`` — from the final engine state, every instance of ``I_t`` (confirmed;
  ``tentative`` counts the others) with at least ``ASSOC_MIN_POINTS`` points is matched. ``precision`` = instances that match a world
  object (overlap >= ``MATCH_MIN``, whatever their label: a detector's confusion is not an
  association error) / instances evaluated; ``label_accuracy`` = matched instances whose
  category (the label-vote winner) is the object's. ``recall`` = observed objects that
  some evaluated instance matches / observed objects, where an object is *observed* when
  some engine instance, tentative ones included, matches it (some detections were of
  it; a few points of a neighbour's cloud near it do not make it observed). ``duplicates`` = world objects
  matched by more than one instance (two instances on one object: one duplicate);
  ``duplicate_instances`` = the instances beyond the first on those objects.

Team SPL, the paper's Eq. 7 (adapted from Anderson et al. 2018)::

    SPL = (1/N) * sum_i  S_i * L_i / max(L_i, P_i)

with ``L_i`` the geodesic shortest route from the first robot's start through every
target's success region in the best order (``ground_truth["L"]``) and ``P_i`` the
**sum of every robot's path length** (sum of ``ActionExecuted.distance`` over all
robots). Some published multi-robot code scored robot 0's path only; that undercounts
team effort, so we do not. :func:`score` returns the per-episode term
``S * L / max(L, P)``; a suite's SPL is the mean over episodes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from adapters.sim.generate import generate_world
from adapters.sim.motion import Collider
from adapters.sim.world import Obj, World, footprint_distance, visible_from
from engine.events.base import Event, Pose
from engine.events.types import (
    ActionExecuted,
    FrameObserved,
    ModelResponded,
    PanoramaCaptured,
    TargetAssigned,
    TaskClosed,
    VerificationJudged,
)
from engine.mission import Mission

if TYPE_CHECKING:
    from engine.reducers.state import InstanceRecord, MissionState

SUCCESS_DIST = 1.0
#: a point farther than this from every world box votes for none (m)
MATCH_MARGIN = 0.15
#: an instance is a world object when at least this share of its points vote for it
MATCH_MIN = 0.5
#: association quality counts engine instances with at least this many points
ASSOC_MIN_POINTS = 8
#: a box without points is sampled as an n x n x n lattice
BOX_LATTICE = 5
#: nearest success viewpoints are searched on a grid of this pitch (m)
VIEWPOINT_STEP = 0.05

Box6 = tuple[float, float, float, float, float, float]


def success_viewpoint(world: World, obj: Obj, x: float, y: float, collider: Collider) -> bool:
    """Is (x, y) a success viewpoint of ``obj``: navigable, within 1.0 m, line of sight?"""
    if not collider.free(x, y):
        return False
    xs, ys = np.array([x]), np.array([y])
    if float(footprint_distance(obj.box, xs, ys)[0]) > SUCCESS_DIST:
        return False
    return bool(visible_from(world, obj, xs, ys)[0])


def nearest_viewpoint(
    world: World, obj: Obj, x: float, y: float, collider: Collider
) -> tuple[float, float, float] | None:
    """The success viewpoint of ``obj`` nearest (straight line) to (x, y): (vx, vy, distance).

    Searched on a ``VIEWPOINT_STEP`` grid around the object (navigable for the collider's
    radius, within ``SUCCESS_DIST`` of the footprint, line of sight); None when it has none.
    """
    b = obj.box
    xs = np.arange(b.xmin - SUCCESS_DIST, b.xmax + SUCCESS_DIST + 1e-9, VIEWPOINT_STEP)
    ys = np.arange(b.ymin - SUCCESS_DIST, b.ymax + SUCCESS_DIST + 1e-9, VIEWPOINT_STEP)
    gx, gy = (a.reshape(-1) for a in np.meshgrid(xs, ys, indexing="xy"))
    ok = footprint_distance(b, gx, gy) <= SUCCESS_DIST
    gx, gy = gx[ok], gy[ok]
    ok = collider.clearance(gx, gy) >= collider.radius
    gx, gy = gx[ok], gy[ok]
    if gx.size == 0:
        return None
    d = np.hypot(gx - x, gy - y)
    order = np.lexsort((gy, gx, np.round(d, 9)))
    # line of sight is the costly test: check in order of distance, in chunks
    for lo in range(0, order.size, 256):
        idx = order[lo : lo + 256]
        vis = visible_from(world, obj, gx[idx], gy[idx])
        if vis.any():
            k = int(idx[int(np.argmax(vis))])
            return (float(gx[k]), float(gy[k]), float(d[k]))
    return None


def spl_term(success: bool, L: float, P: float) -> float:
    """One episode's Eq. 7 term ``S * L / max(L, P)`` (1.0 for a success with L = P = 0)."""
    if not success:
        return 0.0
    m = max(L, P)
    return 1.0 if m <= 0 else L / m


def _tokens(ev: ModelResponded) -> int:
    u = ev.usage
    if "prompt_tokens" in u or "completion_tokens" in u:
        return int(u.get("prompt_tokens", 0)) + int(u.get("completion_tokens", 0))
    return int(u.get("total_tokens", 0))


# ----------------------------------------------------------------------------- matching


def box_lattice(box: Sequence[float], n: int = BOX_LATTICE) -> np.ndarray:
    """An ``n`` x ``n`` x ``n`` lattice of points filling ``box`` (cell centres), float64 (n^3, 3)."""
    lo = np.asarray(box[:3], float)
    hi = np.asarray(box[3:6], float)
    t = (np.arange(n) + 0.5) / n
    axes = [lo[i] + (hi[i] - lo[i]) * t for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _object_boxes(world: World) -> tuple[np.ndarray, np.ndarray]:
    """(ids int64 (O,), boxes float64 (O, 6)) of every world object, in id order."""
    objs = sorted(world.objects, key=lambda o: o.id)
    ids = np.array([o.id for o in objs], np.int64)
    boxes = np.array(
        [[o.box.xmin, o.box.ymin, o.box.zmin, o.box.xmax, o.box.ymax, o.box.zmax] for o in objs],
        float,
    ).reshape(-1, 6)
    return ids, boxes


def point_votes(
    world: World, points: np.ndarray, margin: float = MATCH_MARGIN
) -> tuple[np.ndarray, np.ndarray]:
    """Per point, the id of the world object it votes for (0: none within ``margin``) and its distance.

    A point votes for the object whose 3-D box is nearest (0 inside); ties go to the
    smaller box, then the lower id.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    out_id = np.zeros(pts.shape[0], np.int64)
    out_d = np.full(pts.shape[0], np.inf)
    if pts.shape[0] == 0 or not world.objects:
        return out_id, out_d
    ids, boxes = _object_boxes(world)
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    near = np.all(boxes[:, :3] <= hi, axis=1) & np.all(boxes[:, 3:] >= lo, axis=1)
    if not near.any():
        return out_id, out_d
    ids, boxes = ids[near], boxes[near]
    vol = np.prod(np.maximum(boxes[:, 3:] - boxes[:, :3], 0.0), axis=1)
    rank = np.lexsort((ids, vol))  # smaller box first, then lower id: the order ties resolve in
    ids, boxes = ids[rank], boxes[rank]
    gap = np.maximum(
        np.maximum(boxes[None, :, :3] - pts[:, None, :], pts[:, None, :] - boxes[None, :, 3:]), 0.0
    )
    dist = np.sqrt((gap**2).sum(axis=-1))  # (P, O)
    k = np.argmin(np.round(dist, 9), axis=1)  # the first minimum: the tie order above
    d = dist[np.arange(pts.shape[0]), k]
    ok = d <= margin
    out_id[ok] = ids[k[ok]]
    out_d[ok] = d[ok]
    return out_id, out_d


def match_world(
    world: World, box: Sequence[float] | None = None, points: np.ndarray | None = None
) -> tuple[int | None, float]:
    """The world object an engine instance is, by geometry: ``(object id or None, overlap)``.

    ``points`` (K x 3, map frame) when known, else a lattice filling ``box`` (xmin, ymin,
    zmin, xmax, ymax, zmax). See the module docstring for the vote; ``overlap`` is the
    winner's votes over ``max(voting points, half of all points)`` (compare with
    ``MATCH_MIN``). Deterministic.
    """
    if points is not None and np.asarray(points).reshape(-1, 3).shape[0] > 0:
        pts = np.asarray(points, float).reshape(-1, 3)
    elif box is not None:
        pts = box_lattice(box)
    else:
        return (None, 0.0)
    vid, vd = point_votes(world, pts)
    voted = vid != 0
    if not voted.any():
        return (None, 0.0)
    cand, counts = np.unique(vid[voted], return_counts=True)
    mean_d = np.array([float(vd[vid == c].mean()) for c in cand])
    order = np.lexsort((cand, np.round(mean_d, 9), -counts))
    k = int(order[0])
    return (int(cand[k]), float(counts[k]) / max(float(voted.sum()), pts.shape[0] / 2.0))


# ----------------------------------------------------------------------------- geometry of what the engine meant


@dataclass(frozen=True)
class Located:
    """Where an engine instance was, as scoring could tell, and which world object it is."""

    object: int | None  # the matched world object (None: nothing, or overlap below MATCH_MIN)
    overlap: float
    by: str  # target_box | state | log | id | none
    center: tuple[float, float] | None  # the instance's observed box centre (x, y), where known

    def to_dict(self) -> dict[str, Any]:
        return {"object": self.object, "overlap": round(self.overlap, 3), "by": self.by}


def _center(box: Sequence[float]) -> tuple[float, float]:
    return ((float(box[0]) + float(box[3])) / 2.0, (float(box[1]) + float(box[4])) / 2.0)


def _locate_record(world: World, rec: InstanceRecord, by: str) -> Located:
    oid, ov = match_world(world, box=rec.bbox, points=rec.points)
    return Located(oid if ov >= MATCH_MIN else None, ov, by, _center(rec.bbox))


def _record_of(state: MissionState, instance: int) -> InstanceRecord | None:
    """The state's record of ``instance``, or of the instance it was merged into; None if empty."""
    rec = state.instances.get(instance)
    if rec is None:
        rec = next(
            (r for _, r in sorted(state.instances.items()) if instance in getattr(r, "merged", ())),
            None,
        )
    return rec if rec is not None and rec.points.shape[0] > 0 else None


def to_world_frame(box: Box6 | None, believed: Pose | None, true: Pose | None) -> Box6 | None:
    """An engine-frame box moved into the world frame by the closing robot's pose error.

    The engine's map is built from *reported* poses; a robot whose localization is off by
    (dx, dy, dyaw) sees the target box offset the same way. Scoring asks whether the
    engine meant the right physical object, so the box is mapped through the rigid
    transform taking the believed pose onto the true one (``pose_gt``), then re-boxed.
    """
    if box is None or believed is None or true is None:
        return box
    dyaw = true.yaw - believed.yaw
    c, s = math.cos(dyaw), math.sin(dyaw)
    xs, ys = [], []
    for x in (box[0], box[3]):
        for y in (box[1], box[4]):
            rx, ry = x - believed.x, y - believed.y
            xs.append(true.x + c * rx - s * ry)
            ys.append(true.y + s * rx + c * ry)
    return (min(xs), min(ys), box[2], max(xs), max(ys), box[5])


def _locate(
    world: World,
    instance: int,
    box: Box6 | None,
    state: MissionState | None,
    folded: dict[int, InstanceRecord] | None,
    by_id: bool = False,
) -> Located:
    """``box`` (the event's), else the state's record, else the record folded at the event,
    else (``by_id``: the run has no geometry at all) the id as a world id."""
    if box is not None:
        oid, ov = match_world(world, box=box)
        return Located(oid if ov >= MATCH_MIN else None, ov, "target_box", _center(box))
    rec = _record_of(state, instance) if state is not None else None
    if rec is not None:
        return _locate_record(world, rec, "state")
    if folded is not None and instance in folded and folded[instance].points.shape[0] > 0:
        return _locate_record(world, folded[instance], "log")
    if by_id and world.has(instance):  # no state, no frames: the id as a world id
        c = world.obj(instance).box.center_xy
        return Located(instance, 1.0, "id", (float(c[0]), float(c[1])))
    return Located(None, 0.0, "none", None)


def _geometry_free(events: Sequence[Event], state: MissionState | None) -> bool:
    """No state and no frame: nothing says where an instance was (hand-written or frameless logs)."""
    return state is None and not any(
        isinstance(e, (FrameObserved, PanoramaCaptured)) for e in events
    )


def _fold_records(events: Sequence[Event], wanted: dict[int, int]) -> dict[int, InstanceRecord]:
    """The instance records at some events: ``{event index: instance id}`` -> ``{event index: record}``.

    One fold of the log up to the last wanted event; empty when the log has no frames or
    cannot be folded (then the caller falls back to ids).
    """
    if not wanted or not any(isinstance(e, (FrameObserved, PanoramaCaptured)) for e in events):
        return {}
    from engine.reducers import reduce
    from engine.reducers.state import MissionState

    out: dict[int, InstanceRecord] = {}
    state = MissionState()
    last = max(wanted)
    try:
        for i, e in enumerate(events[: last + 1]):
            state = reduce(state, e)
            if i in wanted and wanted[i] in state.instances:
                out[i] = state.instances[wanted[i]]
    except Exception:  # scoring never fails on a log the reducers cannot fold
        return out
    return out


# ----------------------------------------------------------------------------- verdicts and association


def _ratio(num: int, den: int) -> float | None:
    return float(num) / float(den) if den > 0 else None


def verdict_truth(
    world: World,
    gt_tasks: dict[str, Any],
    events: Sequence[Event],
    state: MissionState | None = None,
    folded: dict[int, InstanceRecord] | None = None,
) -> dict[str, Any]:
    """Every ``VerificationJudged`` against the truth (see the module docstring)."""
    by_id = _geometry_free(events, state)
    counts = {
        "judged": 0,
        "yes_true": 0,
        "yes_false": 0,
        "no_true": 0,
        "no_false": 0,
        "uncertain": 0,
        "unscored": 0,
        "transport_failures": 0,
    }
    verdicts: list[dict[str, Any]] = []
    for i, e in enumerate(events):
        if not isinstance(e, VerificationJudged):
            continue
        if e.transport_failure:
            counts["transport_failures"] += 1
            continue
        counts["judged"] += 1
        t = gt_tasks.get(e.task)
        loc = _locate(
            world,
            e.target_id,
            e.target_box,
            state,
            {e.target_id: folded[i]} if folded and i in folded else None,
            by_id,
        )
        correct = (
            None
            if t is None or loc.by == "none"
            else (loc.object is not None and loc.object in t["instances"])
        )
        verdicts.append(
            {
                "tick": e.tick,
                "seq": e.seq,
                "task": e.task,
                "instance": e.target_id,
                "answer": e.answer,
                "object": loc.object,
                "correct": correct,
            }
        )
        if e.answer == "UNCERTAIN":
            counts["uncertain"] += 1
        elif correct is None:
            counts["unscored"] += 1
        elif e.answer == "YES":
            counts["yes_true" if correct else "yes_false"] += 1
        else:
            counts["no_false" if correct else "no_true"] += 1
    return {
        **counts,
        "precision": _ratio(counts["yes_true"], counts["yes_true"] + counts["yes_false"]),
        "false_positive_rate": _ratio(counts["yes_false"], counts["yes_false"] + counts["no_true"]),
        "verdicts": verdicts,
    }


def association_quality(world: World, state: MissionState) -> dict[str, Any]:
    """Precision, recall and duplicates of the engine's final instance set (module docstring)."""
    total = len(state.instances)
    matched_by: dict[int, list[int]] = {}
    evaluated = matched = same_label = 0
    unmatched: list[int] = []
    tentative = state.tentative
    observed_set: set[int] = set()
    for iid in sorted({*state.instances, *tentative}):
        rec = state.instances.get(iid) or tentative[iid]
        pts = np.asarray(rec.points, float).reshape(-1, 3)
        if pts.shape[0] < ASSOC_MIN_POINTS:
            continue
        oid, ov = match_world(world, points=pts)
        if oid is not None and ov >= MATCH_MIN:
            observed_set.add(oid)  # some detections were of this object
        if iid not in state.instances:
            continue
        evaluated += 1
        if oid is None or ov < MATCH_MIN:
            unmatched.append(iid)
            continue
        matched += 1
        matched_by.setdefault(oid, []).append(iid)
        if rec.category == world.obj(oid).category:
            same_label += 1
    observed = sorted(observed_set)
    recalled = sum(1 for o in observed if o in matched_by)
    dups = {o: ids for o, ids in sorted(matched_by.items()) if len(ids) > 1}
    return {
        "instances": total,
        "tentative": len(tentative),
        "evaluated": evaluated,
        "matched": matched,
        "precision": _ratio(matched, evaluated),
        "label_accuracy": _ratio(same_label, matched),
        "observed_objects": len(observed),
        "recalled": recalled,
        "recall": _ratio(recalled, len(observed)),
        "duplicates": len(dups),
        "duplicate_instances": sum(len(v) - 1 for v in dups.values()),
        "duplicated": {str(o): ids for o, ids in dups.items()},
        "unmatched": unmatched,
    }


# ----------------------------------------------------------------------------- failure reasons


def _name(world: World, oid: int) -> str:
    return world.obj(oid).category.replace("_", " ")


def _at(xy: tuple[float, float]) -> str:
    return f"({xy[0]:.1f}, {xy[1]:.1f})"


def _wrong_reason(world: World, loc: Located, right: Sequence[int]) -> str:
    right = [r for r in right if world.has(r)]
    if loc.object is not None:
        where = world.obj(loc.object).box.center_xy
        what = f"closed the {_name(world, loc.object)} at {_at(where)} [world #{loc.object}]"
    elif loc.center is not None:
        where = loc.center
        what = f"closed an instance at {_at(where)} that matches no world object (best overlap {loc.overlap:.0%})"
    else:
        return "wrong instance: closed an instance the log has no geometry for"
    if not right:
        return f"wrong instance: {what}; the task has no right object in this world"
    dist = {
        r: math.hypot(
            world.obj(r).box.center_xy[0] - where[0], world.obj(r).box.center_xy[1] - where[1]
        )
        for r in right
    }
    r = min(right, key=lambda k: (round(dist[k], 9), k))
    rc = world.obj(r).box.center_xy
    which = "the right one" if len(right) == 1 else "the nearest right one"
    return f"wrong instance: {what}, {which} is #{r} at {_at(rc)}, {dist[r]:.1f} m away"


def _distance_reason(world: World, obj: Obj, p: Pose, col: Collider) -> str:
    gap = float(footprint_distance(obj.box, np.array([p.x]), np.array([p.y]))[0])
    name = obj.category.replace("_", " ")
    vp = nearest_viewpoint(world, obj, p.x, p.y, col)
    nearest = (
        f"the nearest success viewpoint is {vp[2]:.2f} m from where the robot stopped"
        if vp is not None
        else f"the {name} has no success viewpoint for this robot"
    )
    if gap > SUCCESS_DIST:
        return f"outside the success distance: {gap:.2f} m from the {name} (needs ≤ {SUCCESS_DIST:.1f} m); {nearest}"
    if not col.free(p.x, p.y):
        return f"stopped where the robot does not fit ({gap:.2f} m from the {name}); {nearest}"
    return f"no line of sight from where it stopped ({gap:.2f} m from the {name}, a wall in between); {nearest}"


# ----------------------------------------------------------------------------- the score


def score(
    mission: Mission,
    events: Sequence[Event],
    world: World | None = None,
    state: MissionState | None = None,
) -> dict[str, Any]:
    """Per-task and episode outcome, team SPL (Eq. 7), SRs, ticks, tokens, verdicts, association.

    ``state`` is the engine's final state (the runtime passes it); without it the closed
    instances are located from the events alone (``target_box``, else a fold of the log)
    and ``association`` is None.
    """
    gt = mission.ground_truth or {}
    gt_tasks: dict[str, Any] = gt.get("tasks", {})
    world = (
        world
        if world is not None
        else (
            World.from_dict(mission.world)
            if mission.world is not None
            else generate_world(mission.seed)
        )
    )
    radius = {r.id: r.radius for r in mission.robots}
    colliders = {rad: Collider.of(world, rad) for rad in set(radius.values())}

    def collider(robot: str) -> Collider:
        rad = radius.get(robot, 0.18)
        return colliders.get(rad) or Collider.of(world, rad)

    # where the box is missing and the final state does not hold the instance, fold the log once
    wanted: dict[int, int] = {}
    first_close: set[str] = set()
    for i, ev in enumerate(events):
        if isinstance(ev, TaskClosed) and ev.task not in first_close:
            first_close.add(ev.task)
            if ev.target_box is None and (state is None or _record_of(state, ev.instance) is None):
                wanted[i] = ev.instance
        elif (
            isinstance(ev, VerificationJudged)
            and ev.target_box is None
            and (state is None or _record_of(state, ev.target_id) is None)
        ):
            wanted[i] = ev.target_id
    folded = _fold_records(events, wanted)
    by_id = _geometry_free(events, state)

    pose: dict[str, Pose] = {r.id: r.start for r in mission.robots}
    path: dict[str, float] = {r.id: 0.0 for r in mission.robots}
    closed: dict[str, dict[str, Any]] = {}
    verified: dict[str, VerificationJudged] = {}
    assigned: dict[str, TargetAssigned] = {}
    ticks, tokens = 0, 0
    for i, ev in enumerate(events):
        ticks = max(ticks, ev.tick)
        if isinstance(ev, ActionExecuted):
            path[ev.robot] = path.get(ev.robot, 0.0) + float(ev.distance)
            if ev.pose_gt is not None:
                pose[ev.robot] = ev.pose_gt
        elif isinstance(ev, ModelResponded):
            tokens += _tokens(ev)
        elif isinstance(ev, VerificationJudged) and ev.answer == "YES" and not ev.transport_failure:
            verified.setdefault(ev.task, ev)
        elif isinstance(ev, TargetAssigned):
            assigned.setdefault(ev.task, ev)
        elif isinstance(ev, TaskClosed) and ev.task not in closed:
            t = gt_tasks.get(ev.task)
            loc = _locate(
                world,
                ev.instance,
                to_world_frame(ev.target_box, ev.robot_pose, pose.get(ev.robot)),
                state,
                {ev.instance: folded[i]} if i in folded else None,
                by_id,
            )
            p = pose.get(ev.robot)
            ok, reason = False, None
            if t is None:
                reason = "no ground truth for this task"
            elif ev.reason != "arrived":
                reason = f"gave up: closed as {ev.reason} by {ev.robot} at tick {ev.tick}"
            elif (
                loc.object is None or loc.object not in t["instances"] or not world.has(loc.object)
            ):
                reason = _wrong_reason(world, loc, t["instances"])
            elif p is None:
                reason = f"no pose of {ev.robot} when it closed"
            else:
                obj = world.obj(loc.object)
                ok = success_viewpoint(world, obj, p.x, p.y, collider(ev.robot))
                if not ok:
                    reason = _distance_reason(world, obj, p, collider(ev.robot))
            closed[ev.task] = {
                "success": ok,
                "closed_by": ev.robot,
                "tick": ev.tick,
                "instance": ev.instance,
                "object": loc.object,
                "match": loc.to_dict(),
                "reason": reason,
            }
    tasks: dict[str, dict[str, Any]] = {}
    # the ground truth's subtasks (an engine that parsed the instruction may have made
    # others, or none); a mission without ground truth is scored by its own tasks
    specs = {s.id: s for s in mission.tasks}
    for tid in list(gt_tasks) or list(specs):
        t = gt_tasks.get(tid, {})
        spec = specs.get(tid)
        c = closed.get(tid)
        if c is None:
            c = {
                "success": False,
                "closed_by": None,
                "tick": None,
                "instance": None,
                "object": None,
                "match": None,
                "reason": _never_reason(
                    world, t, verified.get(tid), assigned.get(tid), state, by_id
                ),
            }
        tasks[tid] = {
            **c,
            "relational": bool(t.get("relational", spec.relational if spec is not None else False)),
            "support_kind": t.get("support_kind", "none"),
        }
    success = bool(tasks) and all(v["success"] for v in tasks.values())
    L = float(gt.get("L", 0.0))
    P = float(sum(path.values()))

    def sr(rel: bool) -> float | None:
        xs = [v["success"] for v in tasks.values() if v["relational"] == rel]
        return float(np.mean(xs)) if xs else None

    return {
        "tasks": tasks,
        "success": success,
        "spl": spl_term(success, L, P),
        "L": L,
        "P": P,
        "path_length": path,
        "region": gt.get("region", "same"),
        "object_sr": sr(False),
        "relational_sr": sr(True),
        "ticks": ticks,
        "tokens": tokens,
        "verification": verdict_truth(world, gt_tasks, events, state, folded),
        "association": association_quality(world, state) if state is not None else None,
    }


def _never_reason(
    world: World,
    t: dict[str, Any],
    yes: VerificationJudged | None,
    assigned: TargetAssigned | None,
    state: MissionState | None,
    by_id: bool = False,
) -> str:
    """Why a task that was never closed failed: ``never closed`` or ``verified at tick T, never reached``."""
    if yes is None:
        return "never closed"
    line = f"verified at tick {yes.tick}, never reached"
    extra = []
    if assigned is not None:
        extra.append(f"assigned to {assigned.robot} at tick {assigned.tick}")
    if t:
        loc = _locate(world, yes.target_id, yes.target_box, state, None, by_id)
        if loc.by != "none" and (loc.object is None or loc.object not in t.get("instances", [])):
            extra.append(
                "the verified instance is "
                + (
                    f"the {_name(world, loc.object)} [world #{loc.object}]"
                    if loc.object is not None
                    else "no world object"
                )
                + ", not a right one"
            )
    return line + (f" ({'; '.join(extra)})" if extra else "")
