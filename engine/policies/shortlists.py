"""The per-robot shortlist ``P_i(f)`` (Eq. 3): its terms, candidates and the plan context.

Eq. 3::

    U_i(f)   = ( U_{xi in Gamma_i(f)} Vis(xi) ) ∩ X_unk
    G_i(f)   = |U_i(f)| + eta |Vis(Gamma_i^end(f)) ∩ X_unk|
    E^tau_i  = w_d D̄^tau_i(f) + w_o Ō^tau_i(f) + w_b B^tau_i(f)
    P_i(f)   = w_u Ḡ_i(f) + max_tau E^tau_i(f) - w_a Ā_i(f) - w_h R̄_i(f)

A bar is division by a fixed typical scale (``ShortlistConfig.scale_*``).

``build_context`` gathers the goals (``engine.policies.frontiers``), their rollouts
(``engine.policies.rollouts``) and visibility (``engine.policies.visibility``), scores
every reachable (robot, goal) pair as a ``Candidate`` and keeps each robot's top-K;
``shortlist_logs`` renders them for ``GoalsAssigned``.

* ``G_i``: ``|U_i(f)| + eta |V^end_i(f)|`` in map cells.
* ``D^tau_i``: from robot ``i``'s latest topology node, ``max_j [a_j]_+ k(theta_f - yaw)``
  over the panorama sectors ``yaw`` in which instance ``j`` was seen, with
  ``k = exp(-dtheta^2 / 2 sigma_theta^2)``; ``a_j`` = Eq. 2 compatibility.
* ``O^tau_i = H^tau(x_f)`` (Eq. 2). ``B^tau_i = 1`` when ``f`` lies within
  ``bonus_radius_m`` of an UNCERTAIN hypothesis target of ``tau`` and the bearing from
  the target to ``f`` differs by at least ``bonus_min_angle_deg`` from every observed
  viewpoint bearing (target -> node of each sector in ``D_h``); else 0.
* ``A_i``: ``action_count`` of the path's waypoints; ``R_i``: fraction of path cells
  already seen by a teammate (``seen_by`` bits of the other robots).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from engine.policies.config import PolicyConfig, ShortlistConfig
from engine.policies.field import compatibility, field_at, instance_xy
from engine.policies.frontiers import (
    Frontier,
    cover_points,
    extract_frontiers,
    stranded_targets,
    view_points,
)
from engine.policies.planning import (
    Cell,
    Graph,
    PlanCache,
    action_count,
    flat_to_cells,
    path_waypoints,
    paths_waypoints,
    snap_to_traversable,
    wrap_angle,
)
from engine.policies.rollouts import rollouts_of, terminal_pose, walk_paths
from engine.policies.visibility import (
    VisGrid,
    camera_fov,
    pack_weighted,
    vis_grid,
    visibility,
    weighted_popcount,
)
from engine.reducers.state import MissionState, OccupancyMap, RobotState


class Candidate:
    """One shortlist entry of robot ``robot`` with every Eq. 3 term (raw, before bars).

    ``path`` holds full-grid flat cell indices from the robot to ``f``; ``unk`` is
    ``U_i(f)`` and ``end`` is ``V^end_i(f)`` as sorted visibility-cell indices.

    Read-only. ``build_context`` creates candidates whose expensive terms (the
    straightened path's ``waypoints``, ``A`` and thus ``P``, and the cell sets ``unk`` and
    ``end``) are computed on first access by ``finish``; a candidate that cannot enter
    its robot's top-K is never finished unless something reads those terms (a previous
    goal it stands for, a baseline that picks it). Equality is identity.
    """

    __slots__ = ("robot", "frontier", "task", "G", "D", "O", "B", "R", "length_m", "path", "_P", "_A", "_waypoints", "_unk", "_end", "_finish")

    def __init__(
        self,
        robot: str,
        frontier: Frontier,
        task: str | None,
        P: float | None,
        G: float,
        D: float,
        O: float,  # noqa: E741 (the paper's symbol)
        B: float,
        A: int | None,
        R: float,
        length_m: float,
        path: np.ndarray,
        waypoints: tuple[tuple[float, float], ...] | None,
        unk: np.ndarray | None,
        end: np.ndarray | None,
        finish: Callable[[Candidate], tuple[tuple[tuple[float, float], ...], int, float, np.ndarray, np.ndarray]] | None = None,
    ) -> None:
        if finish is None and (P is None or A is None or waypoints is None or unk is None or end is None):
            raise ValueError("a candidate without finish needs every term")
        self.robot = robot
        self.frontier = frontier
        self.task = task
        self.G = G
        self.D = D
        self.O = O
        self.B = B
        self.R = R
        self.length_m = length_m
        self.path = path
        self._P = P
        self._A = A
        self._waypoints = waypoints
        self._unk = unk
        self._end = end
        self._finish = finish

    def _complete(self) -> None:
        if self._finish is not None:
            wps, A, P, unk, end = self._finish(self)
            self._waypoints, self._A, self._P, self._unk, self._end = wps, A, P, unk, end
            self._finish = None

    @property
    def finished(self) -> bool:
        """Whether the expensive terms have been computed."""
        return self._finish is None

    @property
    def P(self) -> float:
        self._complete()
        assert self._P is not None
        return self._P

    @property
    def A(self) -> int:
        self._complete()
        assert self._A is not None
        return self._A

    @property
    def waypoints(self) -> tuple[tuple[float, float], ...]:
        self._complete()
        assert self._waypoints is not None
        return self._waypoints

    @property
    def unk(self) -> np.ndarray:
        self._complete()
        assert self._unk is not None
        return self._unk

    @property
    def end(self) -> np.ndarray:
        self._complete()
        assert self._end is not None
        return self._end

    def as_log(self) -> dict[str, float | str | None]:
        """The ``GoalsAssigned.shortlists`` entry ``{x, y, task, P, G, D, O, B, A, R}``."""
        return {
            "x": round(self.frontier.xy[0], 4),
            "y": round(self.frontier.xy[1], 4),
            "task": self.task,
            "P": round(self.P, 6),
            "G": round(self.G, 6),
            "D": round(self.D, 6),
            "O": round(self.O, 6),
            "B": round(self.B, 6),
            "A": float(self.A),
            "R": round(self.R, 6),
        }


@dataclass(frozen=True, eq=False)
class FrontierContext:
    """Everything the allocation stage needs, computed once per plan."""

    occ: OccupancyMap
    trav: np.ndarray
    graph: Graph | None
    frontiers: tuple[Frontier, ...]
    vis: VisGrid
    eta: float
    feasible: dict[str, tuple[Candidate, ...]] = field(default_factory=dict)
    shortlists: dict[str, tuple[Candidate, ...]] = field(default_factory=dict)
    sources: dict[str, Cell] = field(default_factory=dict)


# --------------------------------------------------------------------------- semantic terms


def latest_node_pose(state: MissionState, robot: str) -> tuple[float, float, dict[int, tuple[int, ...]]] | None:
    """(x, y, sectors) of the robot's latest topology node (by tick, then id)."""
    best = None
    for n in state.topology.nodes:
        if n.robot == robot and (best is None or (n.tick, n.id) > (best.tick, best.id)):
            best = n
    if best is None:
        return None
    return (best.pose.x, best.pose.y, best.sector_map())


def _sector_terms(sectors: dict[int, tuple[int, ...]], a: dict[int, float]) -> list[tuple[float, list[float]]]:
    """``(a_j, sector yaws in radians)`` of the node's instances with ``a_j > 0``, largest ``a_j`` first."""
    terms = [(aj, [math.radians(yaw) for yaw in yaws]) for jid, yaws in sorted(sectors.items()) if (aj := a.get(jid, 0.0)) > 0.0]
    terms.sort(key=lambda t: -t[0])
    return terms


def directional_prior(node: tuple[float, float, dict[int, tuple[int, ...]]] | None, a: dict[int, float], f: Frontier, sigma_deg: float) -> float:
    """``D^tau_i(f) = max_j [a_j]_+ exp(-(theta_f - yaw)^2 / 2 sigma^2)`` over j's sectors."""
    return directional_priors(node, a, [f], sigma_deg)[0]


def directional_priors(node: tuple[float, float, dict[int, tuple[int, ...]]] | None, a: dict[int, float], goals: Sequence[Frontier], sigma_deg: float) -> list[float]:
    """``directional_prior`` of each of ``goals`` (the node's sector terms gathered once).

    A term ``a_j exp(.)`` never exceeds ``a_j`` (the rounded product of ``a_j`` and a
    number at most 1 is at most ``a_j``), so instances whose ``a_j`` cannot beat the
    best so far are skipped, largest ``a_j`` first: the same maximum of the same floats.
    """
    if node is None:
        return [0.0] * len(goals)
    x, y, sectors = node
    terms = _sector_terms(sectors, a)
    sig = math.radians(sigma_deg)
    den = 2.0 * sig * sig
    out: list[float] = []
    for f in goals:
        if not terms or math.hypot(f.xy[0] - x, f.xy[1] - y) < 1e-9:
            out.append(0.0)
            continue
        theta = math.atan2(f.xy[1] - y, f.xy[0] - x)
        best = 0.0
        for aj, yaws in terms:
            if aj <= best:
                break
            for yaw in yaws:
                d = wrap_angle(theta - yaw)
                best = max(best, aj * math.exp(-(d * d) / den))
        out.append(best)
    return out


def view_bonus(state: MissionState, task: str, frontiers: Sequence[Frontier], cfg: ShortlistConfig) -> np.ndarray:
    """``B^tau(f)`` for each frontier: 1 for a missing view of an UNCERTAIN target of ``task``,
    and for any goal near a verified target of ``task`` that no robot could be sent to
    (``frontiers.stranded_targets``: the map around it is still unknown)."""
    out = np.zeros(len(frontiers))
    min_ang = math.radians(cfg.bonus_min_angle_deg)
    stranded = set(stranded_targets(state, cfg))
    for t in state.tasks:
        if t.spec.id == task and t.instance in stranded:
            tx, ty = instance_xy(state, int(t.instance))
            for k, f in enumerate(frontiers):
                if math.hypot(f.xy[0] - tx, f.xy[1] - ty) <= cfg.bonus_radius_m:
                    out[k] = 1.0
    for h in state.hypotheses:
        if h.task != task or h.status != "uncertain" or h.target_id not in state.instances:
            continue
        tx, ty = instance_xy(state, h.target_id)
        seen = []
        for node_id, _yaw in h.sectors:
            if 0 <= node_id < len(state.topology.nodes):
                p = state.topology.nodes[node_id].pose
                seen.append(math.atan2(p.y - ty, p.x - tx))
        for k, f in enumerate(frontiers):
            if math.hypot(f.xy[0] - tx, f.xy[1] - ty) > cfg.bonus_radius_m:
                continue
            b = math.atan2(f.xy[1] - ty, f.xy[0] - tx)
            if all(abs(wrap_angle(b - s)) >= min_ang for s in seen):
                out[k] = 1.0
    return out


# --------------------------------------------------------------------------- shortlist


def _robot_source(trav: np.ndarray, occ: OccupancyMap, robot: RobotState) -> Cell | None:
    return snap_to_traversable(trav, occ.to_cell(robot.pose.x, robot.pose.y), occ.resolution)


def _reachable(graph: Graph, dist: np.ndarray, goals: Sequence[Frontier]) -> tuple[Frontier, ...]:
    """The goals some robot can reach (finite distance in one of the ``dist`` rows)."""
    out = []
    for f in goals:
        n = graph.node(f.cell)
        if n >= 0 and bool(np.isfinite(dist[:, n]).any()):
            out.append(f)
    return tuple(out)


def build_context(state: MissionState, cfg: PolicyConfig, robots: Sequence[str], cache: PlanCache | None = None) -> FrontierContext | None:
    """Frontiers, rollouts and all scored candidates for ``robots`` (``None`` without a map).

    Goals, in this order of fallback: reachable frontiers and complementary viewpoints
    (``view_points``); else reachable cover points (``cover_points``); each first on the
    map traversable with ``planning.clearance_m``, then, if that leaves nothing, with
    ``planning.clearance_min_m`` (a room behind a narrow gap between furniture).
    Frontier ids are renumbered ``0..n-1`` over the goals kept.

    ``ctx.shortlists[r]`` is robot ``r``'s top-K by ``(-P, id)``; ``ctx.feasible[r]`` holds
    every reachable candidate, the shortlist first, then the rest by decreasing upper
    bound of ``P``. Only candidates whose upper bound (``A`` at least the forward steps of
    the straight line to the goal) can still reach the top-K get their straightened path,
    ``A`` and ``P`` computed here; the others compute them when read (see ``Candidate``).
    """
    occ = state.occupancy
    if occ is None:
        return None
    cache = cache if cache is not None else PlanCache()
    sc = cfg.shortlist
    rstates = [state.robot(r) for r in robots]
    visited = sorted({p for r in state.robots for p in r.reached})
    vis = vis_grid(occ, sc.vis_factor)
    tiers = [cfg.planning.clearance_m]
    if cfg.planning.clearance_min_m < cfg.planning.clearance_m:
        tiers.append(cfg.planning.clearance_min_m)
    ctx: FrontierContext | None = None
    ctx_dist: tuple[np.ndarray, np.ndarray] | None = None
    for clearance in tiers:
        trav = cache.traversable(occ, clearance)
        graph = cache.graph(occ, clearance)
        ctx = FrontierContext(occ, trav, graph, (), vis, sc.eta)
        if graph is None:
            continue
        sources = {r.id: s for r in rstates if (s := _robot_source(trav, occ, r)) is not None}
        ordered = [r for r in rstates if r.id in sources]
        if not ordered:
            continue
        dist, pred = cache.rows(occ, clearance, [sources[r.id] for r in ordered])
        found = extract_frontiers(occ, trav, sc, visited)
        found = _reachable(graph, dist, found + view_points(state, trav, sc, visited, len(found)))
        if not found:
            found = _reachable(graph, dist, cover_points(state, trav, cfg.planning.node_spacing_m, visited, 4 * sc.max_frontiers))
            found = found[: sc.max_frontiers]
        if found:
            ctx = FrontierContext(occ, trav, graph, tuple(replace(f, id=k) for k, f in enumerate(found)), vis, sc.eta)
            ctx.sources.update(sources)
            ctx_dist = (dist, pred)
            break
    if ctx is None or not ctx.frontiers or ctx.graph is None or ctx_dist is None:
        return ctx
    graph, trav, frontiers, sources = ctx.graph, ctx.trav, ctx.frontiers, ctx.sources
    dist, pred = ctx_dist
    ordered = [r for r in rstates if r.id in sources]
    tasks = list(state.open_tasks)
    comp = {t.spec.id: compatibility(state, t, cfg.field) for t in tasks}
    fxy = np.array([f.xy for f in frontiers])
    heat = {t.spec.id: field_at(state, t, fxy, cfg.field, comp[t.spec.id]) for t in tasks}
    bonus = {t.spec.id: view_bonus(state, t.spec.id, frontiers, sc) for t in tasks}
    terminals = [terminal_pose(occ, f, sc.rollout_extend_m) for f in frontiers]
    goal_nodes = np.array([graph.node(f.cell) for f in frontiers])
    pending: list[tuple[RobotState, Frontier, np.ndarray, float]] = []
    pose_rows: list[list[int]] = []
    pose_list: list[tuple[float, float, float]] = list(terminals)
    pose_index: dict[tuple[int, int, int], int] = {}
    for ri, robot in enumerate(ordered):
        src = graph.node(sources[robot.id])
        reach = np.isfinite(dist[ri][goal_nodes])
        paths = walk_paths(pred[ri], goal_nodes, src)
        for k, f in enumerate(frontiers):
            if reach[k]:
                pending.append((robot, f, graph.full_idx[paths[k]], float(dist[ri][goal_nodes[k]])))
    # every candidate's rollout at once; poses met again (cell and 5-degree heading) are cast once
    for (_robot, f, _full, _length), poses in zip(pending, rollouts_of(occ, [p[2] for p in pending], [p[1] for p in pending], sc), strict=True):
        ids = [f.id]
        for p in poses:
            key = (*occ.to_cell(p[0], p[1]), int(round(math.degrees(p[2]) / 5.0)) % 72)
            if key not in pose_index:
                pose_index[key] = len(pose_list)
                pose_list.append(p)
            ids.append(pose_index[key])
        pose_rows.append(ids)
    fov = camera_fov(ordered[0], sc)
    vs = visibility(vis, np.array(pose_list), fov[0], fov[1])
    # |U_i(f)| and |V^end_i(f)| of every candidate at once (exact integer counts)
    width = max(len(r) for r in pose_rows)
    rows_arr = np.array([r + [r[-1]] * (width - len(r)) for r in pose_rows], dtype=np.int64)
    # exact integer counts from the pose sets as weighted bit rows (``pack_weighted``): a
    # bool-matrix product went through a float copy and BLAS, slow on a busy machine
    bits, classes = pack_weighted(vs.member, vs.weight)
    n_unk = weighted_popcount(np.bitwise_or.reduce(bits[rows_arr], axis=1), classes)
    n_end = weighted_popcount(bits[rows_arr[:, 0]], classes)
    seen_flat = occ.seen_by.reshape(-1)
    nodes = {r.id: latest_node_pose(state, r.id) for r in ordered}
    w = occ.shape[1]

    e_best: list[float] = []
    # one string-pulling memo per robot: its candidates' paths are one shortest-path tree
    trees: dict[str, dict[tuple[int, int], int]] = {}

    # waypoints computed ahead for candidates sure to be finished (see the top-K below)
    ready: dict[int, tuple[tuple[float, float], ...]] = {}

    def finisher(i: int) -> Callable[[Candidate], tuple[tuple[tuple[float, float], ...], int, float, np.ndarray, np.ndarray]]:
        def finish(c: Candidate) -> tuple[tuple[tuple[float, float], ...], int, float, np.ndarray, np.ndarray]:
            robot = pending[i][0]
            wps = ready.pop(i, None)
            if wps is None:
                wps = path_waypoints(occ, trav, flat_to_cells(c.path, w), tree=trees.setdefault(robot.id, {}))
            A = action_count([(robot.pose.x, robot.pose.y), *wps], robot.pose.yaw)
            P = sc.w_u * c.G / sc.scale_gain_cells + e_best[i] - sc.w_a * A / sc.scale_actions - sc.w_h * c.R / sc.scale_reuse
            return wps, A, P, vs.cells(vs.member[rows_arr[i]].any(axis=0)), vs.cells(vs.member[rows_arr[i, 0]])

        return finish

    # D^tau_i(f) of every robot, task and goal (per robot and task, the node's sectors once)
    prior = {(r.id, t.spec.id): directional_priors(nodes[r.id], comp[t.spec.id], frontiers, sc.sector_sigma_deg) for r in ordered for t in tasks}
    # R_i(f): the share of the path's cells a teammate saw, for all paths at once (the
    # mean of a bool row is its exact count over its length, as np.mean gives it)
    sizes = np.array([p[2].size for p in pending], dtype=np.int64)
    team = np.repeat(np.array([0xFF ^ (1 << (p[0].index % 8)) for p in pending], dtype=np.uint8), sizes)
    hit = (seen_flat[np.concatenate([p[2] for p in pending])] & team) != 0
    reuse = np.bincount(np.repeat(np.arange(len(pending)), sizes), weights=hit, minlength=len(pending))
    by_robot: dict[str, list[tuple[float, int, Candidate, int]]] = {r.id: [] for r in ordered}
    for i, (robot, f, full, length) in enumerate(pending):
        G = float(n_unk[i]) + sc.eta * float(n_end[i])
        R = float(reuse[i]) / float(full.size) if full.size else 0.0
        best_t: str | None = None
        best_e, best_d, best_o, best_b = 0.0, 0.0, 0.0, 0.0
        for t in tasks:
            tid = t.spec.id
            D = prior[(robot.id, tid)][f.id]
            obj = float(heat[tid][f.id])
            B = float(bonus[tid][f.id])
            E = sc.w_d * D / sc.scale_d + sc.w_o * obj / sc.scale_o + sc.w_b * B
            if best_t is None or E > best_e:
                best_t, best_e, best_d, best_o, best_b = tid, E, D, obj, B
        cand = Candidate(robot.id, f, best_t, None, G, best_d, best_o, best_b, None, R, length, full, None, None, None, finisher(i))
        e_best.append(best_e)
        # A >= the forward steps of the straight line robot -> goal (the path is no shorter)
        a_lb = max(0, math.ceil(math.hypot(f.xy[0] - robot.pose.x, f.xy[1] - robot.pose.y) / 0.25 - 1e-6)) if sc.w_a >= 0.0 else 0
        bound = sc.w_u * G / sc.scale_gain_cells + best_e - sc.w_a * a_lb / sc.scale_actions - sc.w_h * R / sc.scale_reuse
        by_robot[robot.id].append((bound, f.id, cand, i))
    for entries in by_robot.values():
        entries.sort(key=lambda e: (-e[0], e[1]))
    def pull(batch: list[int]) -> None:
        """String-pull the paths of ``batch`` together (``paths_waypoints``: the same waypoints as one by one)."""
        for i, wps in zip(batch, paths_waypoints(occ, trav, [flat_to_cells(pending[i][2], w) for i in batch],
                                                 trees=[trees.setdefault(pending[i][0].id, {}) for i in batch]), strict=True):
            ready[i] = wps

    # The first K entries of each robot by bound always enter its top-K below (every
    # entry does when w_a < 0), which finishes them: their paths are pulled in one batch.
    pull([e[3] for entries in by_robot.values() for e in (entries if sc.w_a < 0.0 else entries[: sc.K])])
    for rid, entries in by_robot.items():
        top: list[Candidate] = []
        rest: list[Candidate] = []
        for at, (bound, _fid, cand, i) in enumerate(entries):
            if sc.w_a >= 0.0 and len(top) >= sc.K:
                kth = top[sc.K - 1]
                if bound + 1e-9 < kth.P:
                    rest.append(cand)
                    continue
                if not cand.finished and i not in ready:
                    # it enters, so it is finished: with it, every later entry that may still
                    # enter (the K-th P only rises) is string-pulled in one batch
                    pull([e[3] for e in entries[at:] if e[0] + 1e-9 >= kth.P and not e[2].finished and e[3] not in ready])
            top.append(cand)
            top.sort(key=lambda c: (-c.P, c.frontier.id))
        ctx.feasible[rid] = tuple(top + rest)
        ctx.shortlists[rid] = tuple(top[: sc.K])
    return ctx


def shortlist_logs(ctx: FrontierContext) -> dict[str, list[dict[str, float | str | None]]]:
    """``GoalsAssigned.shortlists``: robot -> its top-K entries."""
    return {rid: [c.as_log() for c in cands] for rid, cands in sorted(ctx.shortlists.items())}
