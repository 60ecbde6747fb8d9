"""The CoRelNav policy: the paper's pipeline composed from pure stages.

Per tick the runtime calls ``decide`` in rounds. Each call runs the stages in order and
folds its own decisions into a local copy of the state as it goes (``reduce`` is pure),
so that a later stage sees what an earlier one decided:

1. tasks        register the mission's tasks, or parse the instruction (model request);
                under the ``sequential`` protocol one task at a time (``_issue_next``)
2. embeddings   request text embeddings the field and the proposal scores still lack
3. verification candidates, structured verification, the gate (Sec. III-E)
4. targets      arrivals close tasks; Hungarian assignment of verified targets
5. exploration  shortlists and the joint assignment (Sec. III-C/D) for robots
                without a target, on replan ticks (``co_navgpt``: a planner model's
                assignment, asked in one round and applied in the next)
6. panoramas    a new topology node when a robot is far from every node

A stage that asks a model something ends the round early (its answers arrive in the
next round), except in the last round (``state.last_round``: the runtime's logged
``max_rounds``), where everything runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from engine.events.base import Event
from engine.events.types import (
    EXPLORATION_PURPOSES,
    CommandIssued,
    GoalsAssigned,
    ModelRequested,
    PlannerAnswerApplied,
    RobotTurnBegan,
    TaskSpec,
    TasksRegistered,
    Waypoint,
)
from engine.policies.base import Decision, model_request, stamp
from engine.policies.conavgpt import KIND as PLANNER_KIND
from engine.policies.conavgpt import planner_goals, planner_payload
from engine.policies.config import PlanningConfig, PolicyConfig
from engine.policies.exploration import (
    ExplorationPlan,
    plan_exploration,
    plan_from,
    planning_robots,
)
from engine.policies.field import field_texts
from engine.policies.planning import (
    PlanCache,
    astar,
    build_graph,
    fields_from,
    path_waypoints,
    snap_to_traversable,
)
from engine.policies.shortlists import build_context, shortlist_logs
from engine.policies.targets import arrivals, assign_targets, final_steps, reapproach
from engine.policies.verification import verification_step
from engine.reducers import reduce
from engine.reducers.state import FREE, OCCUPIED, UNKNOWN, MissionState, OccupancyMap, RobotState

#: giving way to a teammate (``yield_to``): how far by path at most, margin past the clearance
YIELD_RADIUS_M = 2.0
YIELD_MARGIN_M = 0.2
#: backing off after a collision: distance, how long at most, obstacle window
ESCAPE_M = 0.3
ESCAPE_TICKS = 6
ESCAPE_WINDOW_M = 0.6
#: the robots' disc radius (``RobotSpec.radius``'s default): two of them is the closest robots come
ROBOT_RADIUS_M = 0.18
EMBED_BATCH = 64
#: an instruction whose parse failed in transport is asked again, this many times in all
#: (with the default four rounds: attempts in rounds 0-2 of one tick, registration in 3)
PARSE_ATTEMPTS = 3


def _free_run(
    occ: OccupancyMap, blocked: np.ndarray, x: float, y: float, yaw: float, mates: Sequence[tuple[float, float]] = (), mate_gap: float = 0.0
) -> float:
    """Metres from (x, y) along ``yaw`` before a 0.36 m wide corridor meets an occupied cell
    (or comes within ``mate_gap`` of a teammate at ``mates``)."""
    c, sn = math.cos(yaw), math.sin(yaw)
    step = occ.resolution / 2.0
    n = int(math.ceil(ESCAPE_WINDOW_M / step))
    for i in range(1, n + 1):
        d = i * step
        for off in (-0.18, 0.0, 0.18):
            px, py = x + d * c - off * sn, y + d * sn + off * c
            rr, cc = occ.to_cell(px, py)
            if not occ.inside(rr, cc) or blocked[rr, cc]:
                return d - step
            if any(math.hypot(px - mx, py - my) < mate_gap for mx, my in mates):
                return d - step
    return ESCAPE_WINDOW_M


def unsafe_reason(state: MissionState, cmd: CommandIssued) -> str | None:
    """Why a waypoint command must not be sent: its goal or a path point not known free."""
    occ = state.occupancy
    if cmd.kind != "waypoint" or cmd.waypoint is None:
        return None
    if occ is None:
        return "no map yet"
    for x, y in ((cmd.waypoint.x, cmd.waypoint.y), *cmd.path):
        r, c = occ.to_cell(x, y)
        if not occ.inside(r, c) or occ.grid[r, c] != FREE:
            return f"({x:.2f}, {y:.2f}) is not known free space"
    return None


def _segment_gap(a: tuple[float, float], b: tuple[float, float], p: tuple[float, float]) -> float:
    """Distance from ``p`` to the segment ``a``-``b``."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    n2 = dx * dx + dy * dy
    u = 0.0 if n2 <= 0.0 else min(max(((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / n2, 0.0), 1.0)
    return math.hypot(a[0] + u * dx - p[0], a[1] + u * dy - p[1])


def teammates_in_way(state: MissionState, cmd: CommandIssued, clearance_m: float, horizon_m: float) -> list[RobotState]:
    """Teammates whose current position is within ``clearance_m`` of the first ``horizon_m``
    of a waypoint command's path (from its robot's pose), unless one stands at the goal
    itself (going round it cannot reach the goal; the robot waits behind it instead).
    Escape moves (``purpose = escape``, a few decimetres, their heading already chosen
    clear of teammates) are not looked at."""
    if clearance_m <= 0.0 or cmd.kind != "waypoint" or cmd.waypoint is None or cmd.purpose == "escape":
        return []
    try:
        me = state.robot(cmd.robot)
    except KeyError:
        return []
    others = [r for r in state.robots if r.id != me.id and r.status == "active"]
    goal = (cmd.waypoint.x, cmd.waypoint.y)
    if not others or any(math.hypot(goal[0] - o.pose.x, goal[1] - o.pose.y) < clearance_m for o in others):
        return []
    pts = [(me.pose.x, me.pose.y), *cmd.path]
    if len(pts) == 1 or pts[-1] != goal:
        pts.append(goal)
    hit: list[RobotState] = []
    walked = 0.0
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        if walked + length > horizon_m:  # the part of this segment within the horizon
            u = (horizon_m - walked) / length
            b = (a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]))
        hit += [o for o in others if o not in hit and _segment_gap(a, b, (o.pose.x, o.pose.y)) < clearance_m]
        walked += length
        if walked >= horizon_m:
            break
    return hit


def _without_discs(trav: np.ndarray, occ: OccupancyMap, centres: Sequence[tuple[float, float]], radius_m: float) -> np.ndarray:
    """A copy of ``trav`` with the cells within ``radius_m`` of each centre taken out."""
    out = trav.copy()
    k = int(math.ceil(radius_m / occ.resolution))
    off = np.arange(-k, k + 1)
    dr, dc = np.meshgrid(off, off, indexing="ij")
    disc = (dr**2 + dc**2) * occ.resolution**2 <= radius_m**2
    for x, y in centres:
        r0, c0 = occ.to_cell(x, y)
        rr, cc = (r0 + dr)[disc], (c0 + dc)[disc]
        ok = (rr >= 0) & (rr < out.shape[0]) & (cc >= 0) & (cc < out.shape[1])
        out[rr[ok], cc[ok]] = False
    return out


def yield_to(state: MissionState, cmd: CommandIssued, ahead: Sequence[RobotState], planning: PlanningConfig, cache: PlanCache) -> CommandIssued | None:
    """A step aside for ``cmd``'s robot, off the way of teammates that go first.

    Two robots that meet in a doorway cannot pass, and each waiting behind the other
    would wait for ever. The robot with the higher index gives way: it goes to the
    nearest reachable cell (within ``YIELD_RADIUS_M`` by path) that keeps
    ``teammate_clearance_m + YIELD_MARGIN_M`` from each of ``ahead`` and from its
    remaining path and goal, as an ``escape`` move (it replans once there, or after
    ``ESCAPE_TICKS``). ``None`` when there is no such cell.
    """
    occ = state.occupancy
    if occ is None:
        return None
    me = state.robot(cmd.robot)
    keep = planning.teammate_clearance_m + YIELD_MARGIN_M
    base = cache.traversable(occ, planning.clearance_m)
    trav = _without_discs(base, occ, [(o.pose.x, o.pose.y) for o in ahead], planning.teammate_clearance_m)
    start = snap_to_traversable(trav, occ.to_cell(me.pose.x, me.pose.y), occ.resolution)
    if start is None:
        return None
    # The graph of the cells around the start only: every move costs at least one cell
    # width, so a path of at most YIELD_RADIUS_M never leaves this window (two cells of
    # margin), and the bounded search finds the same cells at the same distances (float
    # sums of the same moves) as on the whole map, for a fraction of the graph.
    k = int(math.ceil(YIELD_RADIUS_M / occ.resolution)) + 2
    local = np.zeros_like(trav)
    ra, rb = max(0, start[0] - k), start[0] + k + 1
    ca, cb = max(0, start[1] - k), start[1] + k + 1
    local[ra:rb, ca:cb] = trav[ra:rb, ca:cb]
    graph = build_graph(local, occ.resolution)
    if graph is None:
        return None
    dist, _pred = fields_from(graph, [start], limit=YIELD_RADIUS_M)
    near = np.nonzero(np.isfinite(dist[0]))[0]
    if not near.size:
        return None
    flat = graph.full_idx[near]
    xs = occ.origin_x + (flat % occ.shape[1] + 0.5) * occ.resolution
    ys = occ.origin_y + (flat // occ.shape[1] + 0.5) * occ.resolution
    ok = np.ones(near.size, dtype=bool)
    for o in ahead:
        pts = [(o.pose.x, o.pose.y), *o.path, *(((o.goal.x, o.goal.y),) if o.goal is not None else ())]
        for a, b in zip(pts, pts[1:] or pts, strict=False):
            ok &= _segment_gaps(a, b, xs, ys) >= keep
    if not ok.any():
        return None
    order = np.lexsort((flat[ok], dist[0][near][ok]))
    cell = (int(flat[ok][order[0]] // occ.shape[1]), int(flat[ok][order[0]] % occ.shape[1]))
    grid = cache.search_grid(occ, planning.clearance_m)
    found = astar(trav, start, cell, occ.resolution, grid.without(base, trav) if grid is not None else None)
    if found is None:  # pragma: no cover - the cell came from the same graph
        return None
    x, y = occ.to_xy(*cell)
    path = path_waypoints(occ, trav, np.asarray(found[0], dtype=np.int64)) or ((x, y),)
    names = ", ".join(o.id for o in ahead)
    return CommandIssued(robot=me.id, kind="waypoint", waypoint=Waypoint(x=round(x, 4), y=round(y, 4)), path=path, purpose="escape",
                         task=cmd.task, note=f"giving way to {names}")


def _segment_gaps(a: tuple[float, float], b: tuple[float, float], xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Distances from points (xs, ys) to the segment ``a``-``b`` (vectorized ``_segment_gap``)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    n2 = dx * dx + dy * dy
    u = np.zeros_like(xs) if n2 <= 0.0 else np.clip(((xs - a[0]) * dx + (ys - a[1]) * dy) / n2, 0.0, 1.0)
    return np.asarray(np.hypot(a[0] + u * dx - xs, a[1] + u * dy - ys))


def detour(state: MissionState, cmd: CommandIssued, planning: PlanningConfig, cache: PlanCache) -> CommandIssued:
    """``cmd`` with its path replanned around teammates that stand in its way.

    The simulator (and real robots) do not let robots pass through each other, so a
    path through a teammate's disc ends in a blocked step. Cells within
    ``planning.teammate_clearance_m`` of each teammate in the way are taken out of the
    traversable grid and A* runs again (``clearance_m``, then ``clearance_min_m``).
    When there is no way round (a doorway), the robot with the higher index gives way
    (:func:`yield_to`) and the other keeps its command (it waits behind, or pushes on
    once its teammate stepped aside). Only teammates' *current* poses are used: the
    plan is remade at the next replan, and a blocked step triggers the escape move.
    """
    occ = state.occupancy
    blockers = teammates_in_way(state, cmd, planning.teammate_clearance_m, planning.teammate_horizon_m)
    if occ is None or not blockers or cmd.waypoint is None:
        return cmd
    me = state.robot(cmd.robot)
    centres = [(o.pose.x, o.pose.y) for o in blockers]
    clearances = (planning.clearance_m, planning.clearance_min_m) if planning.clearance_min_m < planning.clearance_m else (planning.clearance_m,)
    for clearance in clearances:
        base = cache.traversable(occ, clearance)
        trav = _without_discs(base, occ, centres, planning.teammate_clearance_m)
        start = snap_to_traversable(trav, occ.to_cell(me.pose.x, me.pose.y), occ.resolution)
        end = snap_to_traversable(trav, occ.to_cell(cmd.waypoint.x, cmd.waypoint.y), occ.resolution)
        grid = cache.search_grid(occ, clearance)
        if start is None or end is None or grid is None:
            continue
        # the cached grid's A* preparation with the discs taken out (the same search)
        found = astar(trav, start, end, occ.resolution, grid.without(base, trav))
        if found is None:
            continue
        path = path_waypoints(occ, trav, np.asarray(found[0], dtype=np.int64))
        return cmd.model_copy(update={"path": path})
    ahead = [o for o in blockers if o.index < me.index]
    if ahead:
        step_aside = yield_to(state, cmd, ahead, planning, cache)
        if step_aside is not None:
            return step_aside
    return cmd


def _safe(state: MissionState, e: Event) -> Event:
    """``e``, or a stop naming the reason when it is a waypoint outside known free space."""
    if isinstance(e, CommandIssued):
        why = unsafe_reason(state, e)
        if why is not None:
            return CommandIssued(robot=e.robot, kind="stop", purpose="unsafe", task=e.task, note=why)
    return e


class _Emitter:
    """Collects decisions and folds each into a local state copy.

    Safety net: a waypoint command whose goal or path leaves known free space is never
    emitted; a stop naming the reason takes its place (``planning.require_known_free``).
    Before that check a waypoint's path is taken round teammates in its way (``detour``).
    """

    def __init__(self, state: MissionState, require_known_free: bool = True, planning: PlanningConfig | None = None):
        self._state = state
        self.out: list[Event] = []
        self.require_known_free = require_known_free
        #: paths go round teammates in the way (``detour``); None: never
        self.planning = planning
        #: traversability and distance fields shared by the stages of this call only
        self.cache = PlanCache()

    @property
    def state(self) -> MissionState:
        """The state the stages decide from (a robot's own view for ``_TurnEmitter``)."""
        return self._state

    def emit(self, events: Sequence[Event], checked: bool = False) -> bool:
        asked = False
        for e in events:
            if self.planning is not None and isinstance(e, CommandIssued) and not checked:
                e = detour(self._state, e, self.planning, self.cache)
            if self.require_known_free and not checked:
                e = _safe(self._state, e)
            e = stamp(self._state, e)
            self.out.append(e)
            self._state = reduce(self._state, e)
            asked = asked or isinstance(e, ModelRequested)
        return asked


class _TurnEmitter(_Emitter):
    """One robot's turn when robots share nothing (``team.sharing = none``).

    The stages see the robot's own view; its decisions are recorded after a
    ``RobotTurnBegan`` and so fold into that view only. Waypoints are checked against
    the robot's own map: the observer's map, which holds what its teammate saw, would
    leak that knowledge into the decision.
    """

    def __init__(self, team: _Emitter, robot: str):
        super().__init__(team.state, team.require_known_free)
        self.team = team
        self.robot = robot

    @property
    def state(self) -> MissionState:
        return self.team.state.view(self.robot)

    def emit(self, events: Sequence[Event], checked: bool = False) -> bool:
        if not events:
            return False
        own = [_safe(self.state, e) if self.require_known_free else e for e in events]
        if self.team.state.turn != self.robot:
            self.team.emit([RobotTurnBegan(robot=self.robot)], checked=True)
        return self.team.emit(own, checked=True)


class CoRelNavPolicy:
    """``decide(state) -> decisions``; pure, deterministic, configured by ``PolicyConfig``."""

    def __init__(self, preset: str = "corelnav", config: PolicyConfig | None = None):
        self.preset = preset
        self.config = config or PolicyConfig()

    # ------------------------------------------------------------------ entry point
    def decide(self, state: MissionState) -> Decision:
        em = _Emitter(state, self.config.planning.require_known_free, self.config.planning)
        if state.started and not state.ended:
            self._stages(em, state.last_round)
        return Decision(tuple(em.out), em.state)

    def _stages(self, em: _Emitter, last: bool) -> None:
        if self._tasks(em) and not last:
            return
        if not em.state.tasks:
            return
        if self.config.team.sharing == "none":
            if not em.state.views:
                raise ValueError("team.sharing = none needs a state folded with per-robot views (a log recorded with shared robots cannot be continued so)")
            for robot in em.state.robots:
                self._robot_stages(_TurnEmitter(em, robot.id), em, last)
            return
        self._robot_stages(em, em, last)

    def _robot_stages(self, em: _Emitter, team: _Emitter, last: bool) -> None:
        """Stages 2-6 for the robots of ``em.state`` (all of them, or one in its own view)."""
        if self._embeddings(em) and not last:
            return
        if em.emit(verification_step(em.state, self.config)) and not last:
            return
        released = self._targets(em)
        self._issue_next(team)
        self._explore(em, released)
        self._escape(em)
        self._panoramas(em)

    # ------------------------------------------------------------------ stages
    def _tasks(self, em: _Emitter) -> bool:
        s = em.state
        if s.tasks:
            self._issue_next(em)
            return False
        given = self._given(s)
        if given is not None:
            sequential = self.config.tasks.protocol == "sequential"
            em.emit([TasksRegistered(tasks=given[:1] if sequential else given)])
            return False
        answers = s.models.answers_of("parse_instruction")
        if any(r.kind == "parse_instruction" for r in s.models.pending.values()):
            return False
        if any(not r.transport_failure for r in answers) or len(answers) >= PARSE_ATTEMPTS:
            return False  # the parser refused the instruction: the runtime ends the mission
        return em.emit([model_request(s, "parse_instruction", {"text": s.instruction}, attempt=len(answers))])

    @staticmethod
    def _given(s: MissionState) -> tuple[TaskSpec, ...] | None:
        """The mission's tasks, or those of the first successful parse of its instruction."""
        if s.mission_tasks:
            return s.mission_tasks
        for resp in s.models.answers_of("parse_instruction"):
            if resp.ok:
                return tuple(TaskSpec.model_validate(t) for t in resp.payload.get("tasks", ()))
        return None

    def _issue_next(self, em: _Emitter) -> None:
        """``sequential`` protocol: the next task once every task issued so far is closed."""
        s = em.state
        if self.config.tasks.protocol != "sequential" or not s.tasks or any(t.status != "closed" for t in s.tasks):
            return
        issued = {t.spec.id for t in s.tasks}
        following = [t for t in self._given(s) or () if t.id not in issued]
        if following:
            em.emit([TasksRegistered(tasks=(following[0],))])

    def _embeddings(self, em: _Emitter) -> bool:
        s = em.state
        pending = {t for r in s.models.pending.values() if r.kind == "embed_text" for t in r.payload.get("texts", ())}
        missing = sorted({t for t in field_texts(s, self.config.field.context_radius_m, self.config.field.context_max) if t not in s.models.embeddings and t not in pending})
        if not missing:
            return False
        reqs: list[Event] = [
            model_request(s, "embed_text", {"texts": missing[i : i + EMBED_BATCH], "model": s.embedder}, index=k)
            for k, i in enumerate(range(0, len(missing), EMBED_BATCH))
        ]
        return em.emit(reqs)

    def _targets(self, em: _Emitter) -> set[str]:
        """Arrivals, Hungarian assignment, and commands to the approach poses.

        A robot whose path to its approach pose fails gets the best approach pose it can
        still reach (a new ``TargetAssigned``); when it can reach none, it is returned
        as *released*: it explores this tick (the map grows) and tries again next tick,
        so an unreachable verified target never parks a robot.
        """
        em.emit(arrivals(em.state, self.config))
        em.emit(assign_targets(em.state, self.config, em.cache))
        stepping = final_steps(em.state, self.config)
        em.emit(stepping)
        released: set[str] = set()
        for task in em.state.tasks:
            if task.status != "assigned" or task.robot is None or task.approach is None:
                continue
            robot = em.state.robot(task.robot)
            if self._escaping(em.state, robot) or any(c.robot == robot.id for c in stepping):
                continue
            if (
                robot.goal_purpose == "target"
                and robot.goal_task == task.spec.id
                and robot.goal == task.approach
                and not self._stale(em.state, robot)
            ):
                continue
            approach = task.approach
            path = self._path(em.state, robot, approach, em.cache)
            if path is None:
                new = reapproach(em.state, self.config, task.spec.id, robot.id, em.cache)
                if new is not None:
                    em.emit([new])
                    approach = new.approach
                    path = self._path(em.state, robot, approach, em.cache)
            if path is None:
                released.add(robot.id)
                continue
            em.emit([CommandIssued(robot=robot.id, kind="waypoint", waypoint=approach, path=path, purpose="target", task=task.spec.id)])
        return released

    def _active(self, s: MissionState) -> list[RobotState]:
        n = self.config.planning.max_robots
        robots = [r for r in s.robots if r.status == "active"]
        return robots[:n] if n > 0 else robots

    def _stale(self, s: MissionState, robot: RobotState) -> bool:
        return s.tick - robot.goal_tick >= self.config.exploration.replan_every

    def _explore(self, em: _Emitter, released: set[str] | None = None) -> None:
        s = em.state
        free = released or set()
        busy = {t.robot for t in s.tasks if t.status == "assigned" and t.robot not in free}
        explorers = [r for r in self._active(s) if r.id not in busy and not self._escaping(s, r)]
        unassigned_open = [t for t in s.tasks if t.status in ("open", "verified")]
        if not unassigned_open:
            em.emit([CommandIssued(robot=r.id, kind="stop", purpose="idle") for r in explorers if r.goal_purpose != "stop"])
            return
        if not explorers:
            return
        if not any(self._needs_plan(s, r) for r in explorers):
            return
        if self.config.exploration.strategy == "co_navgpt":
            self._explore_by_planner(em, explorers)
            return
        self._follow(em, plan_exploration(s, self.config, [r.id for r in explorers], em.cache), explorers)

    def _explore_by_planner(self, em: _Emitter, explorers: list[RobotState]) -> None:
        """Co-NavGPT: goals from the planner model's answer to this plan's request, else ask.

        The request is answered before the next round (or, asked in the tick's last
        round, before the next tick), which applies it; an answer is fresh for the tick
        it was asked in and the next one, never later (``conavgpt`` has the fallbacks).
        """
        s = em.state
        cfg = self.config
        ids = planning_robots(s, cfg, [r.id for r in explorers])
        ctx = build_context(s, cfg, ids, em.cache) if ids else None
        if ctx is None or not ctx.frontiers:
            self._follow(em, ExplorationPlan(shortlists=shortlist_logs(ctx) if ctx is not None else {}), explorers)
            return
        answers = s.models.answers_of(PLANNER_KIND)
        fresh = answers[-1] if answers and answers[-1].request_id != s.planner_applied else None
        request = s.models.answered.get(fresh.request_id) if fresh is not None else None
        if fresh is None or request is None or request.tick < s.tick - 1:
            em.emit([model_request(s, PLANNER_KIND, planner_payload(s, cfg, ctx, ids), refs={"robots": ids})])
            return
        chosen, why = planner_goals(fresh, request.payload, ctx, ids, cfg)
        em.emit([PlannerAnswerApplied(request_id=fresh.request_id, fallbacks=why)])
        self._follow(em, plan_from(chosen, 0.0, False, ctx), explorers)

    def _follow(self, em: _Emitter, plan: ExplorationPlan, explorers: list[RobotState]) -> None:
        """Record an exploration plan (``GoalsAssigned``) and send its robots their goals."""
        em.emit(
            [
                GoalsAssigned(
                    assignments=plan.assignments,
                    q_value=plan.q_value,
                    kept_previous=plan.kept_previous,
                    shortlists=plan.shortlists,
                )
            ]
        )
        assigned = {a.robot for a in plan.assignments}
        cmds: list[Event] = []
        for a in plan.assignments:
            path = plan.paths.get(a.robot, ())
            purpose = plan.purposes.get(a.robot, "explore")
            cmds.append(CommandIssued(robot=a.robot, kind="waypoint", waypoint=a.frontier, path=tuple(path), purpose=purpose, task=a.task))
        for r in explorers:
            if r.id not in assigned and r.goal_purpose != "stop":
                cmds.append(CommandIssued(robot=r.id, kind="stop", purpose="no_frontier"))
        em.emit(cmds)

    def _needs_plan(self, s: MissionState, r: RobotState) -> bool:
        """Replan now: no exploration goal, stale (``replan_every``), reached, or resolved.

        An exploration goal is resolved when no open unknown cell is left near it (the
        frontier turned known); a viewpoint when its task is no longer open.
        """
        if r.goal is None or r.goal_purpose not in EXPLORATION_PURPOSES or self._stale(s, r):
            return True
        if math.hypot(r.pose.x - r.goal.x, r.pose.y - r.goal.y) <= self.config.exploration.goal_reached_m:
            return True
        if r.goal_purpose == "cover":
            return False
        if r.goal_purpose == "view":
            return not any(t.spec.id == r.goal_task and t.status == "open" for t in s.tasks)
        occ = s.occupancy
        if occ is None:
            return True
        rad = self.config.shortlist.frontier_reach_m + 2 * occ.resolution
        k = int(math.ceil(rad / occ.resolution))
        gr, gc = occ.to_cell(r.goal.x, r.goal.y)
        win = occ.grid[max(0, gr - k) : gr + k + 1, max(0, gc - k) : gc + k + 1]
        return not bool((win == UNKNOWN).any())

    def _escaping(self, s: MissionState, r: RobotState) -> bool:
        """Backing off an obstacle: an ``escape`` goal, not reached, issued ``ESCAPE_TICKS`` ago at most."""
        if r.goal is None or r.goal_purpose != "escape" or s.tick - r.goal_tick > ESCAPE_TICKS:
            return False
        return math.hypot(r.pose.x - r.goal.x, r.pose.y - r.goal.y) > 0.2

    def _escape(self, em: _Emitter) -> None:
        """A robot whose last primitive collided backs off the obstacle first.

        The simulator's follower (and a real robot's stack, which the heading tolerance
        mimics) keeps pushing forward while the heading error is small, so a robot that
        grazed a door jamb or a furniture corner would push forever. Of the twelve
        headings the robot can turn to exactly (its yaw plus multiples of 30 degrees), the
        one with the longest run free of occupied cells (a 0.36 m wide corridor, capped at
        ``ESCAPE_WINDOW_M``; ties: fewer turns) gets an escape goal ``ESCAPE_M`` ahead;
        colliding again while escaping picks anew without the current heading. After it
        is reached, or ``ESCAPE_TICKS`` later, the robot replans from where it stands.
        """
        s = em.state
        occ = s.occupancy
        if occ is None:
            return
        cmds: list[Event] = []
        blocked = occ.grid == OCCUPIED
        # a teammate is an obstacle to back away from too (robots block each other)
        gap = 2 * ROBOT_RADIUS_M + 0.05 if self.config.planning.teammate_clearance_m > 0.0 else 0.0
        for r in self._active(s):
            if r.bumps < 1 or (self._escaping(s, r) and r.bumps < 2):
                continue
            mates = [(o.pose.x, o.pose.y) for o in s.robots if o.id != r.id and o.status == "active"] if gap > 0.0 else []
            best: tuple[float, int, float] | None = None
            for k in range(12):
                turn = (k + 1) // 2 * (1 if k % 2 else -1)  # 0, +1, -1, +2, -2, ... (30-degree turns)
                yaw = r.pose.yaw + math.radians(30.0 * turn)
                if r.bumps >= 2 and turn == 0:
                    continue  # the heading that keeps colliding
                free = _free_run(occ, blocked, r.pose.x, r.pose.y, yaw, mates, gap)
                key = (-round(min(free, ESCAPE_WINDOW_M), 3), abs(turn), yaw)
                if best is None or key < (best[0], best[1], best[2]):
                    best = key
            assert best is not None
            yaw = best[2]
            wp = Waypoint(x=round(r.pose.x + ESCAPE_M * math.cos(yaw), 4), y=round(r.pose.y + ESCAPE_M * math.sin(yaw), 4))
            cmds.append(CommandIssued(robot=r.id, kind="waypoint", waypoint=wp, path=((wp.x, wp.y),), purpose="escape"))
        em.emit(cmds)

    def _panoramas(self, em: _Emitter) -> None:
        """A panorama (a topology node) when a robot is ``node_spacing_m`` from every node,
        or when it reached a complementary viewpoint (a new node is the new evidence).

        A robot that turns in place for a panorama (``state.panorama_ticks``) waits that
        much longer between panoramas, so it is never asked for one while a turn is
        under way (the simulator would ignore it; a robot might restart the turn).
        """
        s = em.state
        spacing = self.config.planning.node_spacing_m
        reached = self.config.exploration.goal_reached_m
        cmds: list[Event] = []
        for r in self._active(s):
            if r.last_panorama_tick >= 0 and s.tick - r.last_panorama_tick < 2 + s.panorama_ticks:
                continue
            far = all(n.pose.distance(r.pose) > spacing for n in s.topology.nodes)
            at_view = (
                r.goal is not None
                and r.goal_purpose == "view"
                and r.last_panorama_tick < r.goal_tick
                and math.hypot(r.pose.x - r.goal.x, r.pose.y - r.goal.y) <= reached
            )
            if far or at_view:
                cmds.append(CommandIssued(robot=r.id, kind="panorama", purpose="topology_node" if far else "complementary_view"))
        em.emit(cmds)

    # ------------------------------------------------------------------ helpers
    def _path(self, s: MissionState, robot: RobotState, goal: Waypoint, cache: PlanCache | None = None) -> tuple[tuple[float, float], ...] | None:
        """Waypoints to ``goal``: A* with ``clearance_m``, else with ``clearance_min_m``."""
        occ = s.occupancy
        if occ is None:
            return None
        pc = self.config.planning
        cache = cache if cache is not None else PlanCache()
        for clearance in (pc.clearance_m, pc.clearance_min_m) if pc.clearance_min_m < pc.clearance_m else (pc.clearance_m,):
            trav = cache.traversable(occ, clearance)
            start = snap_to_traversable(trav, occ.to_cell(robot.pose.x, robot.pose.y), occ.resolution)
            end = snap_to_traversable(trav, occ.to_cell(goal.x, goal.y), occ.resolution)
            if start is None or end is None:
                continue
            found = astar(trav, start, end, occ.resolution, cache.search_grid(occ, clearance))
            if found is None:
                continue
            cells, _cost = found
            return path_waypoints(occ, trav, np.asarray(cells, dtype=np.int64))
        return None

