"""The mission state: immutable values rebuilt from events by the reducers.

Nothing here is a source of truth; everything is derivable from the log. Arrays are
read-only (``flags.writeable = False``) so a policy or reducer that tries to mutate
state in place fails loudly instead of corrupting replay.

Paper names: occupancy map ``M_geo`` with ``X_free``/``X_unk``; instance set ``I_t``
with point caches ``P_live_j``; topology ``G_t = (V_t, E_t)`` whose nodes keep pose,
panorama evidence and visible instances ``I_n``; hypotheses ``h = (tau, id_tar, V_h, D_h)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, Literal

import numpy as np

from engine.events.base import CameraIntrinsics, Pose
from engine.events.types import Assignment, ModelRequested, Purpose, RequestKind, TaskSpec, Waypoint
from engine.reducers.rules import FoldRules

#: a robot's goal purpose: a command's purpose, or what the reducers set without one
#: (``stop`` after a stop command, ``lost`` after a fault)
GoalPurpose = Purpose | Literal["stop", "lost"]

UNKNOWN, FREE, OCCUPIED = -1, 0, 1


def frozen_array(a: np.ndarray) -> np.ndarray:
    """Mark an array read-only (copying only when it is someone else's writeable buffer)."""
    if a.flags.writeable:
        a.flags.writeable = False
    return a


@dataclass(frozen=True)
class OccupancyMap:
    """``M_geo``: int8 grid (-1 unknown, 0 free, 1 occupied); row = y, column = x.

    ``seen_by`` is a uint8 bitmask per cell: bit ``i`` set once robot ``i`` observed it;
    it is the teammate exploration history behind the reuse term ``R_i`` (Eq. 3).
    """

    origin_x: float
    origin_y: float
    resolution: float
    grid: np.ndarray
    seen_by: np.ndarray

    @staticmethod
    def empty(origin_x: float, origin_y: float, size_m: float, resolution: float) -> OccupancyMap:
        n = int(math.ceil(size_m / resolution))
        return OccupancyMap(
            origin_x,
            origin_y,
            resolution,
            frozen_array(np.full((n, n), UNKNOWN, dtype=np.int8)),
            frozen_array(np.zeros((n, n), dtype=np.uint8)),
        )

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.grid.shape[0]), int(self.grid.shape[1]))

    def to_cell(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of a map-frame point (may lie outside the grid)."""
        return (int(math.floor((y - self.origin_y) / self.resolution)), int(math.floor((x - self.origin_x) / self.resolution)))

    def to_xy(self, row: int, col: int) -> tuple[float, float]:
        """Centre of a cell in the map frame."""
        return (self.origin_x + (col + 0.5) * self.resolution, self.origin_y + (row + 0.5) * self.resolution)

    def inside(self, row: int, col: int) -> bool:
        return 0 <= row < self.grid.shape[0] and 0 <= col < self.grid.shape[1]

    def known_bounds(self, margin: int = 2) -> tuple[int, int, int, int]:
        """(r0, r1, c0, c1) bounding box of known cells, grown by ``margin``; whole grid if none."""
        box = self._known_box if not self.grid.flags.writeable else _known_box(self.grid)
        if box is None:
            return (0, self.grid.shape[0], 0, self.grid.shape[1])
        r0, r1, c0, c1 = box
        return (max(0, r0 - margin), min(self.grid.shape[0], r1 + margin), max(0, c0 - margin), min(self.grid.shape[1], c1 + margin))

    @cached_property
    def _known_box(self) -> tuple[int, int, int, int] | None:
        """``_known_box`` of a read-only grid, once per map (a plan asks for it from several
        stages, and each scan reads the whole grid)."""
        return _known_box(self.grid)


def _known_box(grid: np.ndarray) -> tuple[int, int, int, int] | None:
    """The tight (r0, r1, c0, c1) box of the grid's known cells; ``None`` when there is none."""
    known = grid != UNKNOWN
    rows = np.flatnonzero(known.any(axis=1))
    cols = np.flatnonzero(known.any(axis=0))
    if rows.size == 0:
        return None
    return (int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)


#: an object this thin in plan (m) has a front and a back (``InstanceRecord.seen_side``)
THIN_M = 0.25


@dataclass(frozen=True)
class InstanceRecord:
    """One instance ``iota_j`` of ``I_t``: the engine's id, category, geometry, history.

    The id is the engine's own (``MissionState.next_instance`` when it was created),
    never a detector's. ``points`` is ``P_live_j``, the accumulated map-frame point
    cache (voxelized to ``rules.voxel_m`` so it stays bounded), float32 (K, 3).
    ``category`` is the winner of ``votes`` (label -> summed detection score; ties by
    name), so a mislabelled first sighting is corrected by later ones. ``sources`` is
    what it absorbed: (robot, local detection id, first tick, last tick) per track;
    ``merged`` the ids of instances later found to be this one.
    """

    id: int
    category: str
    points: np.ndarray
    n_obs: int
    first_tick: int
    last_tick: int
    observers: frozenset[str]
    pixels: int = 0
    #: axis-aligned bounds of ``points`` (xmin, ymin, zmin, xmax, ymax, zmax), kept
    #: with the cache because every field and verifier query needs them
    bounds: tuple[float, float, float, float, float, float] | None = None
    votes: tuple[tuple[str, float], ...] = ()
    sources: tuple[tuple[str, int, int, int], ...] = ()
    merged: tuple[int, ...] = ()
    #: why detections joined it: (tick, robot, local id, how) for the first few joins
    #: of each track ("new", "track", "overlap 0.62", "merged #7: overlap 0.71")
    why: tuple[tuple[int, str, int, str], ...] = ()
    #: sorted int64 voxel keys of ``points`` (association's overlap test; None: derive)
    keys: np.ndarray | None = None
    #: where it was seen from: the sum over detections of the planar unit vector from the
    #: detection's centroid to the camera, and the number of detections summed. A
    #: wall-mounted mirror is only ever seen from its room; approach poses and arrivals
    #: keep to that side (``seen_side``)
    seen_from: tuple[float, float, int] = (0.0, 0.0, 0)

    @property
    def seen_side(self) -> tuple[float, float] | None:
        """The outward normal of a flat object's seen face, when it has one.

        For an object thin in plan (a mirror, a picture, a tv on a wall: the smaller
        planar extent at most ``THIN_M`` and half the larger) whose views agree on a side
        (mean viewing direction at least 0.5 long, and at least 0.2 along the thin axis):
        the unit axis vector across its thin extent, pointing to where it was seen from.
        ``None`` otherwise: a bulky object can be seen from around it.
        """
        sx, sy, n = self.seen_from
        if n == 0:
            return None
        mx, my = sx / n, sy / n
        if math.hypot(mx, my) < 0.5:
            return None
        b = self.bbox
        ex, ey = b[3] - b[0], b[4] - b[1]
        thin, wide = min(ex, ey), max(ex, ey)
        if thin > THIN_M or thin > 0.5 * wide:
            return None
        along = mx if ex < ey else my
        if abs(along) < 0.2:
            return None
        sign = 1.0 if along > 0 else -1.0
        return (sign, 0.0) if ex < ey else (0.0, sign)

    def __post_init__(self) -> None:
        if self.bounds is None:
            object.__setattr__(self, "bounds", InstanceRecord.bounds_of(self.points))

    @staticmethod
    def bounds_of(points: np.ndarray) -> tuple[float, float, float, float, float, float]:
        lo = points.min(axis=0)
        hi = points.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(lo[2]), float(hi[0]), float(hi[1]), float(hi[2]))

    @property
    def bbox(self) -> tuple[float, float, float, float, float, float]:
        assert self.bounds is not None
        return self.bounds

    @cached_property
    def core_points(self) -> np.ndarray:
        """The points of ``points`` inside ``bounds``: the instance without its stray voxels.

        Association trims the box (``association.robust_bounds``); footprints and
        verification evidence are drawn from these points, so that every consumer sees
        the same object. Read-only, computed once per record.
        """
        if self.points.shape[0] == 0:
            return self.points
        b = np.asarray(self.bbox, np.float64)
        p = self.points.astype(np.float64)
        inside = np.all((p >= b[:3] - 1e-6) & (p <= b[3:] + 1e-6), axis=1)
        if bool(inside.all()):
            return self.points
        return frozen_array(self.points[inside])

    @property
    def center(self) -> tuple[float, float, float]:
        b = self.bbox
        return ((b[0] + b[3]) / 2.0, (b[1] + b[4]) / 2.0, (b[2] + b[5]) / 2.0)


@dataclass(frozen=True)
class TopoNode:
    """A topology node ``v_n``: pose, panorama evidence, visible instance set ``I_n``.

    ``sectors`` maps instance id to the panorama view yaws (degrees, rounded) it was seen
    in: the observed sectors ``D_h`` of hypotheses are drawn from them. ``points`` holds,
    per instance of ``I_n``, its points (``core_points``) as they were when the node was
    made: the single-node evidence ``E_n`` of the paper, which later views, by this robot
    or another, do not enter (``verify.node_points``).
    """

    id: int
    robot: str
    tick: int
    pose: Pose
    visible: frozenset[int]
    categories: tuple[str, ...]
    sectors: tuple[tuple[int, tuple[int, ...]], ...]
    text: str
    points: tuple[tuple[int, np.ndarray], ...] = ()

    def points_of(self, instance: int) -> np.ndarray | None:
        """The instance's points when the node was made (None: not in ``I_n`` then)."""
        for iid, pts in self.points:
            if iid == instance:
                return pts
        return None

    def sector_map(self) -> dict[int, tuple[int, ...]]:
        return dict(self.sectors)


@dataclass(frozen=True)
class Topology:
    nodes: tuple[TopoNode, ...] = ()
    edges: frozenset[tuple[int, int]] = frozenset()

    def node(self, node_id: int) -> TopoNode:
        return self.nodes[node_id]


TaskStatus = Literal["open", "verified", "assigned", "closed"]


@dataclass(frozen=True)
class TaskState:
    spec: TaskSpec
    status: TaskStatus = "open"
    instance: int | None = None
    robot: str | None = None
    approach: Waypoint | None = None
    closed_tick: int | None = None
    verified_tick: int | None = None


HypothesisStatus = Literal["candidate", "uncertain", "verified", "rejected"]


@dataclass(frozen=True)
class Hypothesis:
    """``h = (tau, id_tar, V_h, D_h)``, persistent across nodes and robots (Sec. III-E).

    ``attempts`` counts non-transport verification attempts per node (at most three),
    ``cooldown_until`` is the tick before which this hypothesis is not retried after a
    non-transport failure (eight cycles); a YES is latched in ``status``.
    """

    task: str
    target_id: int
    nodes: tuple[int, ...] = ()
    sectors: tuple[tuple[int, int], ...] = ()
    status: HypothesisStatus = "candidate"
    attempts: tuple[tuple[int, int], ...] = ()
    cooldown_until: int = 0
    last_answer: str | None = None
    rejected_nodes: tuple[int, ...] = ()
    uncertain_count: int = 0
    in_flight: str | None = None

    @property
    def key(self) -> tuple[str, int]:
        return (self.task, self.target_id)

    def attempts_at(self, node: int) -> int:
        return dict(self.attempts).get(node, 0)


@dataclass(frozen=True)
class RobotState:
    id: str
    index: int
    pose: Pose
    camera: CameraIntrinsics | None = None
    status: Literal["active", "faulted", "stopped"] = "active"
    last_obs_tick: int = 0
    goal: Waypoint | None = None
    goal_task: str | None = None
    goal_purpose: GoalPurpose = "none"
    goal_tick: int = -1
    path: tuple[tuple[float, float], ...] = ()
    distance: float = 0.0
    collisions: int = 0
    trail: tuple[tuple[float, float], ...] = ()
    last_panorama_tick: int = -1
    #: exploration goals this robot stood at (within ``rules.goal_reached_m``), in order; a frontier
    #: that is still one after that cannot be resolved by going there again
    reached: tuple[tuple[float, float], ...] = ()
    #: consecutive primitives that collided (0 after any action that did not)
    bumps: int = 0
    #: messages of this robot its adapter refused (``ObservationRejected``)
    rejected: int = 0
    #: what its navigation stack reported about its goals, as (tick, status) (``GoalStatusReported``)
    goal_reports: tuple[tuple[int, str], ...] = ()


@dataclass(frozen=True)
class Answer:
    """One ``ModelResponded``, with the kind and attempt of the request it answers."""

    request_id: str
    kind: RequestKind
    attempt: int
    ok: bool
    payload: dict[str, Any]
    error: str | None = None
    transport_failure: bool = False


@dataclass(frozen=True)
class ModelCache:
    """Answers folded from ``ModelResponded``: text embeddings and pending requests.

    Requests are found by their structured fields (kind, tick, attempt), never by
    parsing a request id: ``answers_of(kind)`` in answer order, ``asked`` per
    (kind, tick), ``n_requests`` for fresh ids.
    """

    embeddings: dict[str, np.ndarray] = field(default_factory=dict)
    pending: dict[str, ModelRequested] = field(default_factory=dict)
    #: answers by request id, in the order they were recorded
    responses: dict[str, Answer] = field(default_factory=dict)
    #: requests recorded so far, per (kind, tick)
    asked: dict[tuple[str, int], int] = field(default_factory=dict)
    #: every request recorded so far (a fresh request id takes this number)
    n_requests: int = 0
    #: answered verification and planner requests, kept so a judgment (or a planner's
    #: frontier numbers) is read against exactly what was asked
    answered: dict[str, ModelRequested] = field(default_factory=dict)
    tokens: int = 0
    failures: int = 0

    def answers_of(self, kind: str) -> tuple[Answer, ...]:
        return tuple(a for a in self.responses.values() if a.kind == kind)


@dataclass(frozen=True)
class MissionState:
    """The whole mission state. Reducers return a new one per event."""

    tick: int = 0
    seq: int = -1
    started: bool = False
    ended: bool = False
    seed: int = 0
    name: str = ""
    instruction: str = ""
    mission_tasks: tuple[TaskSpec, ...] = ()
    budget_ticks: int = 0
    #: ticks a panorama takes after it is asked for: 0 with a panoramic camera
    #: (``sensors.panorama = free``), ``PANORAMA_TURNS`` when the robot turns in place
    panorama_ticks: int = 0
    #: the text embedder named in the mission: part of every embedding request, so that
    #: answers of one model are never served for another
    embedder: str = "minilm"
    robots: tuple[RobotState, ...] = ()
    occupancy: OccupancyMap | None = None
    #: ``I_t``: the confirmed instances, the only ones policies, the field and the
    #: verifier see (association promotes a tentative instance once it is supported)
    instances: dict[int, InstanceRecord] = field(default_factory=dict)
    #: instances seen too few times to count yet (one detection may be a false
    #: positive); association matches detections against them as against ``instances``
    tentative: dict[int, InstanceRecord] = field(default_factory=dict)
    #: the id the next new instance gets (engine ids: 1, 2, ...)
    next_instance: int = 1
    #: (robot, local detection id) -> (instance id, last tick seen): each robot's tracks
    tracks: dict[tuple[str, int], tuple[int, int]] = field(default_factory=dict)
    #: the tick of the last periodic merge pass (association)
    merged_tick: int = -1
    topology: Topology = Topology()
    tasks: tuple[TaskState, ...] = ()
    hypotheses: tuple[Hypothesis, ...] = ()
    models: ModelCache = ModelCache()
    assignments: tuple[Assignment, ...] = ()
    #: goals a robot's navigation stack rejected or aborted while they were its current
    #: goal (``GoalStatusReported``): no target approach is chosen within
    #: ``REFUSED_GOAL_M`` of one (``engine.policies.targets.approach_set``)
    refused_goals: tuple[tuple[float, float], ...] = ()
    assignment_q: float = 0.0
    #: the last planner answer (``assign_frontiers`` request id) that goals were made
    #: from: a newer answer is still to be applied (Co-NavGPT)
    planner_applied: str | None = None
    #: per-tick counter of policy rounds, so a policy knows which round it is in
    round: int = 0
    #: the thresholds reducers fold with, from the logged policy config
    rules: FoldRules = FoldRules()
    #: instance id -> (tick, RGB frame): the first frame the instance was detected in,
    #: kept only under ``rules.keep_rgb`` (VLN-Game's candidate image; merges keep the
    #: earlier frame). The arrays are the frames' own, read-only
    first_rgb: dict[int, tuple[int, np.ndarray]] = field(default_factory=dict)
    #: ``team.sharing = none``: each robot's own view of the mission, folded by these
    #: same reducers from its own events only (``engine/reducers/views.py``); this state
    #: is then the observer's, which no robot has. Empty when the robots share
    views: tuple[MissionState, ...] = ()
    #: in a view: the robot whose view it is
    view_of: str | None = None
    #: the robot whose decisions are being recorded (``RobotTurnBegan``; None: the team's)
    turn: str | None = None

    @property
    def last_round(self) -> bool:
        """The tick's last policy round (``rules.max_rounds - 1``): no more model answers."""
        return self.round >= self.rules.max_rounds - 1

    def first_rgb_of(self, instance: int) -> np.ndarray | None:
        """The first RGB frame ``instance`` was detected in (merges rename the keys to
        their survivor, keeping the earlier frame: ``association.rename``)."""
        seen = self.first_rgb.get(instance)
        return None if seen is None else seen[1]

    def view(self, robot_id: str) -> MissionState:
        """Robot ``robot_id``'s own view of the mission (``views``)."""
        for v in self.views:
            if v.view_of == robot_id:
                return v
        raise KeyError(f"no view of robot '{robot_id}' (the robots share one state)")

    def robot(self, robot_id: str) -> RobotState:
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise KeyError(robot_id)

    def task(self, task_id: str) -> TaskState:
        for t in self.tasks:
            if t.spec.id == task_id:
                return t
        raise KeyError(task_id)

    @property
    def open_tasks(self) -> tuple[TaskState, ...]:
        """``T_act``: tasks not yet closed."""
        return tuple(t for t in self.tasks if t.status != "closed")

    def with_robot(self, robot: RobotState) -> MissionState:
        return replace(self, robots=tuple(robot if r.id == robot.id else r for r in self.robots))

    def with_task(self, task: TaskState) -> MissionState:
        return replace(self, tasks=tuple(task if t.spec.id == task.spec.id else t for t in self.tasks))

    def hypothesis(self, task: str, target_id: int) -> Hypothesis | None:
        for h in self.hypotheses:
            if h.task == task and h.target_id == target_id:
                return h
        return None

    def with_hypothesis(self, h: Hypothesis) -> MissionState:
        found = False
        out = []
        for old in self.hypotheses:
            if old.key == h.key:
                out.append(h)
                found = True
            else:
                out.append(old)
        if not found:
            out.append(h)
        return replace(self, hypotheses=tuple(out))
