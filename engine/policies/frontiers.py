"""Frontiers, collision-truncated rollouts and the per-robot shortlist ``P_i(f)`` (Eq. 3).

Eq. 3::

    U_i(f)   = ( U_{xi in Gamma_i(f)} Vis(xi) ) ∩ X_unk
    G_i(f)   = |U_i(f)| + eta |Vis(Gamma_i^end(f)) ∩ X_unk|
    E^tau_i  = w_d D̄^tau_i(f) + w_o Ō^tau_i(f) + w_b B^tau_i(f)
    P_i(f)   = w_u Ḡ_i(f) + max_tau E^tau_i(f) - w_a Ā_i(f) - w_h R̄_i(f)

A bar is division by a fixed typical scale (``ShortlistConfig.scale_*``).

* Frontiers: known free cells 8-adjacent to unknown, 8-connected components, split into
  tiles ``frontier_segment_m`` wide (a long frontier offers several distinct goals),
  segments smaller than ``min_frontier_cells`` dropped, the largest ``max_frontiers``
  kept; representative = the segment's traversable cell closest to its centroid.
* Rollout ``Gamma_i(f)``: ``rollout_samples`` poses along the last ``rollout_len_m`` of
  robot ``i``'s path to ``f`` (heading = local travel direction), plus the terminal
  pose reached by continuing ``rollout_extend_m`` past ``f`` along the frontier's
  outward normal (towards the unknown cells around it), truncated before the first
  occupied cell. ``Vis(xi)`` is 2-D ray casting with the camera HFOV and range:
  occupied cells block, unknown cells do not. Visibility is cast on cells
  ``vis_factor`` map cells wide; a coarse cell counts the fine unknown cells inside it,
  so ``|U|`` is in map cells.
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
from scipy import ndimage

from engine.policies.config import PolicyConfig, ShortlistConfig
from engine.policies.field import compatibility, field_at, instance_xy
from engine.policies.planning import (
    Cell,
    Graph,
    PlanCache,
    action_count,
    flat_to_cells,
    path_waypoints,
    snap_to_traversable,
    wrap_angle,
)
from engine.reducers.state import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    MissionState,
    OccupancyMap,
    RobotState,
)

#: window (m) around a frontier whose unknown cells define its outward normal
NORMAL_WINDOW_M = 1.0


@dataclass(frozen=True)
class Frontier:
    """A frontier segment: id (rank by size), representative cell and point, size, normal.

    ``kind`` is ``"frontier"``, ``"view"`` (a complementary viewpoint of an UNCERTAIN
    hypothesis, ``view_points``; its ``B`` is 1 by construction, its normal points at
    the target) or ``"cover"`` (a place far from every topology node, ``cover_points``,
    offered only when there is neither a frontier nor a viewpoint). All enter the same
    shortlist and joint assignment.
    """

    id: int
    cell: Cell
    xy: tuple[float, float]
    size: int
    normal: tuple[float, float]
    kind: str = "frontier"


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
class VisGrid:
    """The coarse visibility grid: blocking cells and fine-unknown counts per cell."""

    factor: int
    origin_x: float
    origin_y: float
    resolution: float
    blocked: np.ndarray
    weight: np.ndarray

    def count(self, cells: np.ndarray) -> float:
        """``|X ∩ X_unk|`` in map cells for sorted unique coarse indices ``cells``."""
        return float(self.weight.reshape(-1)[cells].sum()) if cells.size else 0.0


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


# --------------------------------------------------------------------------- frontiers


def frontier_mask(grid: np.ndarray, unknown: np.ndarray | None = None) -> np.ndarray:
    """Known free cells 8-adjacent to an unknown cell (``unknown`` overrides ``grid == UNKNOWN``)."""
    unknown = grid == UNKNOWN if unknown is None else unknown
    near = ndimage.binary_dilation(unknown, structure=np.ones((3, 3), dtype=bool))
    return (grid == FREE) & near


def _normal(grid: np.ndarray, cell: Cell, k: int) -> tuple[float, float]:
    """Unit vector (x, y) from ``cell`` toward the mean unknown cell within ``k`` cells."""
    r, c = cell
    h, w = grid.shape
    ra, rb, ca, cb = max(0, r - k), min(h, r + k + 1), max(0, c - k), min(w, c + k + 1)
    rr, cc = np.nonzero(grid[ra:rb, ca:cb] == UNKNOWN)
    if rr.size == 0:
        return (1.0, 0.0)
    dy = float(rr.mean() + ra - r)
    dx = float(cc.mean() + ca - c)
    n = math.hypot(dx, dy)
    return (dx / n, dy / n) if n > 1e-9 else (1.0, 0.0)


def open_unknown(grid: np.ndarray, resolution: float, pocket_max_m2: float) -> np.ndarray:
    """Unknown cells of ``grid`` minus enclosed pockets of at most ``pocket_max_m2``.

    An unknown 4-connected component that does not touch the border of ``grid`` (the
    known bounding box plus a margin, so the unexplored outside always touches it) and
    is that small is the unseen inside of a piece of furniture (a wardrobe, the space
    under a table the column scan saw through) rather than space to explore: standing
    next to it reveals nothing, so it is not a frontier.
    """
    unknown = grid == UNKNOWN
    if pocket_max_m2 <= 0.0 or not unknown.any():
        return unknown
    lab, n = ndimage.label(unknown)
    if n == 0:
        return unknown
    sizes = np.bincount(lab.reshape(-1), minlength=n + 1).astype(np.float64) * resolution**2
    pocket = sizes <= pocket_max_m2
    pocket[0] = False
    pocket[np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))] = False
    return unknown & ~pocket[lab]


def extract_frontiers(
    occ: OccupancyMap, trav: np.ndarray, cfg: ShortlistConfig, visited: Sequence[tuple[float, float]] = ()
) -> tuple[Frontier, ...]:
    """Frontier segments, largest first (ties by representative cell), at most ``max_frontiers``.

    Segments that border only enclosed unknown pockets (``open_unknown``) are not
    frontiers; a segment whose representative lies within ``visited_m`` of a goal some
    robot already reached (``visited``) is dropped: standing there did not resolve it.
    """
    r0, r1, c0, c1 = occ.known_bounds(margin=2)
    grid = occ.grid[r0:r1, c0:c1]
    unknown = open_unknown(grid, occ.resolution, cfg.pocket_max_m2)
    labels, n = ndimage.label(frontier_mask(grid, unknown), structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return ()
    rr, cc = np.nonzero(labels)
    tile = max(1, int(math.ceil(cfg.frontier_segment_m / occ.resolution)))
    ntc = (grid.shape[1] + tile - 1) // tile
    key = labels[rr, cc].astype(np.int64) * ((grid.shape[0] // tile + 1) * ntc) + (rr // tile) * ntc + (cc // tile)
    seg_keys, seg = np.unique(key, return_inverse=True)
    size = np.bincount(seg)
    cy = np.bincount(seg, weights=rr) / size
    cx = np.bincount(seg, weights=cc) / size
    d2 = (rr - cy[seg]) ** 2 + (cc - cx[seg]) ** 2
    ok_t = trav[rr + r0, cc + c0]
    d2 = np.where(ok_t, d2, np.inf)
    order = np.lexsort((cc, rr, d2, seg))
    first = np.ones(order.size, dtype=bool)
    first[1:] = seg[order][1:] != seg[order][:-1]
    reps = order[first]  # one per segment, in segment order
    k = int(math.ceil(NORMAL_WINDOW_M / occ.resolution))
    found: list[tuple[int, int, int, Frontier]] = []
    for s_idx in range(seg_keys.size):
        if size[s_idx] < cfg.min_frontier_cells:
            continue
        i = int(reps[s_idx])
        cell: Cell | None = (int(rr[i]) + r0, int(cc[i]) + c0)
        if not np.isfinite(d2[i]):
            # a frontier hugging furniture or a wall is still worth a look from nearby
            cell = snap_to_traversable(trav, (int(round(cy[s_idx])) + r0, int(round(cx[s_idx])) + c0), occ.resolution, cfg.frontier_reach_m)
        if cell is None:
            continue
        fx, fy = occ.to_xy(*cell)
        if any(math.hypot(fx - vx, fy - vy) <= cfg.visited_m for vx, vy in visited):
            continue
        normal = _normal(occ.grid, cell, k)
        found.append((-int(size[s_idx]), cell[0], cell[1], Frontier(0, cell, occ.to_xy(*cell), int(size[s_idx]), normal)))
    found.sort(key=lambda t: (t[0], t[1], t[2]))
    out = []
    for rank, (_, _, _, f) in enumerate(found[: cfg.max_frontiers]):
        out.append(Frontier(rank, f.cell, f.xy, f.size, f.normal))
    return tuple(out)


# --------------------------------------------------------------------------- visibility


def vis_grid(occ: OccupancyMap, factor: int) -> VisGrid:
    """Coarse grid: a cell blocks if any of its map cells is occupied; weight = unknown count."""
    h, w = occ.shape
    hp, wp = -(-h // factor) * factor, -(-w // factor) * factor
    occd = np.zeros((hp, wp), dtype=bool)
    unk = np.zeros((hp, wp), dtype=np.int32)
    occd[:h, :w] = occ.grid == OCCUPIED
    unk[:h, :w] = occ.grid == UNKNOWN
    blocked = np.asarray(occd.reshape(hp // factor, factor, wp // factor, factor).any(axis=(1, 3)))
    weight = unk.reshape(hp // factor, factor, wp // factor, factor).sum(axis=(1, 3))
    return VisGrid(factor, occ.origin_x, occ.origin_y, occ.resolution * factor, blocked, weight)


@dataclass(frozen=True, eq=False)
class VisSets:
    """``Vis(xi) ∩ X_unk`` of many poses as a dense membership matrix.

    ``universe`` holds the sorted coarse-cell indices seen from some pose, ``member[p, u]``
    whether pose ``p`` sees ``universe[u]`` and ``weight[u]`` that cell's fine-unknown count
    (float, exact integers), so the weighted size of a union of pose sets is one row-wise
    OR and one dot product.
    """

    universe: np.ndarray
    member: np.ndarray
    weight: np.ndarray

    def cells(self, mask: np.ndarray) -> np.ndarray:
        """Sorted coarse-cell indices of a membership row (or an OR of rows)."""
        return self.universe[np.flatnonzero(mask)]


def visibility(vis: VisGrid, poses: np.ndarray, hfov_deg: float, range_m: float) -> VisSets:
    """``Vis(xi) ∩ X_unk`` per pose (x, y, yaw), as ``VisSets`` (see ``visible_sets``)."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if poses.shape[0] == 0:
        return VisSets(np.zeros(0, dtype=np.int64), np.zeros((0, 0), dtype=bool), np.zeros(0))
    steps = max(1, int(math.ceil(range_m / vis.resolution)))
    hfov = math.radians(hfov_deg)
    n_rays = max(2, int(math.ceil(hfov * steps)) + 1)
    offs = np.linspace(-hfov / 2.0, hfov / 2.0, n_rays)
    t = np.arange(1, steps + 1, dtype=np.float64)
    hc, wc = vis.blocked.shape
    pr = (poses[:, 1] - vis.origin_y) / vis.resolution
    pc = (poses[:, 0] - vis.origin_x) / vis.resolution
    ang = poses[:, 2:3] + offs[None, :]
    rows = np.floor(pr[:, None, None] + np.sin(ang)[:, :, None] * t).astype(np.int64)
    cols = np.floor(pc[:, None, None] + np.cos(ang)[:, :, None] * t).astype(np.int64)
    inb = (rows >= 0) & (rows < hc) & (cols >= 0) & (cols < wc)
    flat = rows * wc + cols
    flat[~inb] = 0
    blk = ~inb
    blk |= vis.blocked.reshape(-1)[flat]
    # a sample is seen when no sample before it on its ray blocks (the first block is seen)
    first = np.where(blk.any(axis=2), blk.argmax(axis=2), steps)
    seen = np.arange(steps)[None, None, :] <= first[:, :, None]
    seen &= inb
    seen &= vis.weight.reshape(-1)[flat] > 0
    pid = np.broadcast_to(np.arange(poses.shape[0])[:, None, None], seen.shape)[seen]
    cells = flat[seen]
    mark = np.zeros(hc * wc, dtype=bool)
    mark[cells] = True
    universe = np.flatnonzero(mark)
    col = np.cumsum(mark) - 1
    member = np.zeros((poses.shape[0], universe.size), dtype=bool)
    member[pid, col[cells]] = True
    weight = vis.weight.reshape(-1)[universe].astype(np.float64)
    return VisSets(universe, member, weight)


def visible_sets(vis: VisGrid, poses: np.ndarray, hfov_deg: float, range_m: float) -> list[np.ndarray]:
    """``Vis(xi) ∩ X_unk`` per pose (x, y, yaw) as sorted unique coarse-cell indices.

    Rays span the HFOV about one coarse cell apart at full range and are sampled every
    coarse cell; a ray stops at (and includes) its first blocking cell or the grid edge.
    """
    vs = visibility(vis, poses, hfov_deg, range_m)
    return [vs.cells(row) for row in vs.member]


def camera_fov(robot: RobotState, cfg: ShortlistConfig) -> tuple[float, float]:
    """(HFOV degrees, range m) from the robot's intrinsics, else the configured defaults."""
    cam = robot.camera
    if cam is None:
        return (cfg.hfov_deg, cfg.vis_range_m)
    return (math.degrees(2.0 * math.atan2(cam.width / 2.0, cam.fx)), float(cam.depth_max_m))


# --------------------------------------------------------------------------- rollouts


def terminal_pose(occ: OccupancyMap, f: Frontier, extend_m: float) -> tuple[float, float, float]:
    """``Gamma^end(f)``: ``f`` moved ``extend_m`` along its normal, stopping before an occupied cell."""
    x, y = f.xy
    nx, ny = f.normal
    n_steps = int(math.floor(extend_m / occ.resolution))
    for k in range(1, n_steps + 1):
        xs, ys = f.xy[0] + nx * k * occ.resolution, f.xy[1] + ny * k * occ.resolution
        r, c = occ.to_cell(xs, ys)
        if not occ.inside(r, c) or occ.grid[r, c] == OCCUPIED:
            break
        x, y = xs, ys
    return (x, y, math.atan2(ny, nx))


def rollout_poses(xy: np.ndarray, f: Frontier, cfg: ShortlistConfig) -> list[tuple[float, float, float]]:
    """Poses sampled along the last ``rollout_len_m`` of the path ``xy`` (K, 2) to ``f``."""
    if xy.shape[0] < 2:
        return [(f.xy[0], f.xy[1], math.atan2(f.normal[1], f.normal[0]))]
    seg = np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1]))
    cum = np.concatenate(([0.0], np.cumsum(seg)))
    total = float(cum[-1])
    out = []
    ns = cfg.rollout_samples
    for k in range(1, ns + 1):
        s = max(0.0, total - cfg.rollout_len_m * (1.0 - k / ns))
        i = min(int(np.searchsorted(cum, s - 1e-9)), xy.shape[0] - 1)
        j = max(0, int(np.searchsorted(cum, s - 0.3 - 1e-9)))
        j = min(j, i - 1) if i > 0 else 0
        dx, dy = xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1]
        yaw = math.atan2(dy, dx) if (dx or dy) else math.atan2(f.normal[1], f.normal[0])
        out.append((float(xy[i, 0]), float(xy[i, 1]), yaw))
    return out


def path_xy(occ: OccupancyMap, flat: np.ndarray) -> np.ndarray:
    """Cell centres (K, 2) of full-grid flat indices."""
    w = occ.shape[1]
    return np.stack([occ.origin_x + (flat % w + 0.5) * occ.resolution, occ.origin_y + (flat // w + 0.5) * occ.resolution], axis=1)


def _walk(pred: np.ndarray, goals: np.ndarray, source: int) -> list[np.ndarray]:
    """Node paths source -> goal for each goal node from a csgraph predecessor row."""
    cur = goals.astype(np.int64).copy()
    ok = (cur == source) | (pred[cur] >= 0)
    trail = [cur.copy()]
    active = ok & (cur != source)
    while active.any():
        cur = np.where(active, pred[np.where(active, cur, 0)], cur)
        trail.append(cur.copy())
        active = active & (cur != source)
    steps = np.stack(trail, axis=1)
    out = []
    for g in range(goals.size):
        if not ok[g]:
            out.append(np.zeros(0, dtype=np.int64))
            continue
        row = steps[g]
        end = int(np.flatnonzero(row == source)[0]) + 1
        out.append(row[:end][::-1].copy())
    return out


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


def directional_prior(node: tuple[float, float, dict[int, tuple[int, ...]]] | None, a: dict[int, float], f: Frontier, sigma_deg: float) -> float:
    """``D^tau_i(f) = max_j [a_j]_+ exp(-(theta_f - yaw)^2 / 2 sigma^2)`` over j's sectors."""
    if node is None:
        return 0.0
    x, y, sectors = node
    if math.hypot(f.xy[0] - x, f.xy[1] - y) < 1e-9:
        return 0.0
    theta = math.atan2(f.xy[1] - y, f.xy[0] - x)
    sig = math.radians(sigma_deg)
    best = 0.0
    for jid in sorted(sectors):
        aj = a.get(jid, 0.0)
        if aj <= best:
            continue
        for yaw in sectors[jid]:
            d = wrap_angle(theta - math.radians(yaw))
            best = max(best, aj * math.exp(-(d * d) / (2.0 * sig * sig)))
    return best


def view_bonus(state: MissionState, task: str, frontiers: Sequence[Frontier], cfg: ShortlistConfig) -> np.ndarray:
    """``B^tau(f)`` for each frontier: 1 for a missing view of an UNCERTAIN target of ``task``."""
    out = np.zeros(len(frontiers))
    min_ang = math.radians(cfg.bonus_min_angle_deg)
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


def view_points(
    state: MissionState, trav: np.ndarray, cfg: ShortlistConfig, visited: Sequence[tuple[float, float]], first_id: int
) -> tuple[Frontier, ...]:
    """Complementary viewpoints for the UNCERTAIN hypotheses of open tasks (Sec. III-E).

    UNCERTAIN "preserves the hypothesis and triggers complementary re-observation": for
    each such target, traversable cells at ``view_min_m..view_max_m`` from its centre,
    one per 45-degree sector (closest to the middle of the band, then row, col), whose
    bearing from the target differs by at least ``bonus_min_angle_deg`` from every
    bearing it was already observed from (the nodes of ``D_h``), with a straight line of
    sight to the target through non-occupied cells, and not within ``visited_m`` of a
    goal a robot already reached. Ids continue after the frontiers'.
    """
    occ = state.occupancy
    if occ is None or cfg.view_max_m <= 0.0:
        return ()
    open_tasks = {t.spec.id for t in state.tasks if t.status == "open"}
    min_ang = math.radians(cfg.bonus_min_angle_deg)
    blocked = occ.grid == OCCUPIED
    out: list[Frontier] = []
    seen_cells: set[Cell] = set()
    for h in sorted(state.hypotheses, key=lambda h: h.key):
        if h.status != "uncertain" or h.task not in open_tasks or h.target_id not in state.instances:
            continue
        tx, ty = instance_xy(state, h.target_id)
        bearings = []
        for node_id, _yaw in h.sectors:
            if 0 <= node_id < len(state.topology.nodes):
                p = state.topology.nodes[node_id].pose
                bearings.append(math.atan2(p.y - ty, p.x - tx))
        tr, tc = occ.to_cell(tx, ty)
        k = int(math.ceil(cfg.view_max_m / occ.resolution))
        ra, rb = max(0, tr - k), min(occ.shape[0], tr + k + 1)
        ca, cb = max(0, tc - k), min(occ.shape[1], tc + k + 1)
        rr, cc = np.nonzero(trav[ra:rb, ca:cb])
        if rr.size == 0:
            continue
        rr, cc = rr + ra, cc + ca
        xs = occ.origin_x + (cc + 0.5) * occ.resolution
        ys = occ.origin_y + (rr + 0.5) * occ.resolution
        d = np.hypot(xs - tx, ys - ty)
        ok = (d >= cfg.view_min_m) & (d <= cfg.view_max_m)
        if not ok.any():
            continue
        rr, cc, xs, ys, d = rr[ok], cc[ok], xs[ok], ys[ok], d[ok]
        ang = np.arctan2(ys - ty, xs - tx)
        sector = np.floor((ang + math.pi) / (math.pi / 4.0)).astype(np.int64) % 8
        mid = 0.5 * (cfg.view_min_m + cfg.view_max_m)
        order = np.lexsort((cc, rr, np.round(np.abs(d - mid), 9), sector))
        done: set[int] = set()
        for i in order.tolist():
            sec = int(sector[i])
            if sec in done:
                continue
            b = float(ang[i])
            if any(abs(wrap_angle(b - s)) < min_ang for s in bearings):
                done.add(sec)
                continue
            x, y = float(xs[i]), float(ys[i])
            if any(math.hypot(x - vx, y - vy) <= cfg.visited_m for vx, vy in visited):
                continue
            # line of sight: no occupied cell until 0.6 m before the target centre
            n = max(2, int(math.ceil(float(d[i]) / (occ.resolution * 0.5))))
            t = np.linspace(0.0, 1.0, n)
            px, py = x + (tx - x) * t, y + (ty - y) * t
            far = np.hypot(px - tx, py - ty) > 0.6
            prow = np.floor((py[far] - occ.origin_y) / occ.resolution).astype(np.int64)
            pcol = np.floor((px[far] - occ.origin_x) / occ.resolution).astype(np.int64)
            if blocked[prow, pcol].any():
                continue
            done.add(sec)
            cell = (int(rr[i]), int(cc[i]))
            if cell in seen_cells:
                continue
            seen_cells.add(cell)
            nx, ny = (tx - x) / float(d[i]), (ty - y) / float(d[i])
            out.append(Frontier(first_id + len(out), cell, occ.to_xy(*cell), 0, (nx, ny), kind="view"))
    return tuple(out)


def cover_points(
    state: MissionState, trav: np.ndarray, spacing_m: float, visited: Sequence[tuple[float, float]], limit: int
) -> tuple[Frontier, ...]:
    """Places to take new panoramas once no frontier and no viewpoint is left.

    Traversable cells on a lattice ``spacing_m / 2`` apart that lie more than
    ``spacing_m`` from every topology node and more than ``spacing_m / 2`` from every
    goal already reached: a panorama there adds a node (new ``I_n``, new proposals,
    objects hidden behind furniture from the old viewpoints). Row-major order, at most
    ``limit``. An open task with nothing of this left leaves the robot idle.
    """
    occ = state.occupancy
    if occ is None:
        return ()
    step = max(1, int(round(spacing_m / 2.0 / occ.resolution)))
    rr, cc = np.nonzero(trav[::step, ::step])
    if rr.size == 0:
        return ()
    rr, cc = rr * step, cc * step
    xs = occ.origin_x + (cc + 0.5) * occ.resolution
    ys = occ.origin_y + (rr + 0.5) * occ.resolution
    ok = np.ones(rr.size, dtype=bool)
    for n in state.topology.nodes:
        ok &= np.hypot(xs - n.pose.x, ys - n.pose.y) > spacing_m
    for vx, vy in visited:
        ok &= np.hypot(xs - vx, ys - vy) > spacing_m / 2.0
    idx = np.flatnonzero(ok)[:limit]
    return tuple(Frontier(k, (int(rr[i]), int(cc[i])), occ.to_xy(int(rr[i]), int(cc[i])), 0, (1.0, 0.0), kind="cover") for k, i in enumerate(idx))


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
        paths = _walk(pred[ri], goal_nodes, src)
        for k, f in enumerate(frontiers):
            if not reach[k]:
                continue
            full = graph.full_idx[paths[k]]
            xy = path_xy(occ, full)
            ids = [f.id]
            for p in rollout_poses(xy, f, sc):
                key = (*occ.to_cell(p[0], p[1]), int(round(math.degrees(p[2]) / 5.0)) % 72)
                if key not in pose_index:
                    pose_index[key] = len(pose_list)
                    pose_list.append(p)
                ids.append(pose_index[key])
            pending.append((robot, f, full, float(dist[ri][goal_nodes[k]])))
            pose_rows.append(ids)
    fov = camera_fov(ordered[0], sc)
    vs = visibility(vis, np.array(pose_list), fov[0], fov[1])
    # |U_i(f)| and |V^end_i(f)| of every candidate at once (exact integer counts)
    width = max(len(r) for r in pose_rows)
    rows_arr = np.array([r + [r[-1]] * (width - len(r)) for r in pose_rows], dtype=np.int64)
    unions = np.asarray(vs.member[rows_arr].any(axis=1))
    n_unk = unions @ vs.weight
    n_end = vs.member[rows_arr[:, 0]] @ vs.weight
    seen_flat = occ.seen_by.reshape(-1)
    nodes = {r.id: latest_node_pose(state, r.id) for r in ordered}
    w = occ.shape[1]

    e_best: list[float] = []

    def finisher(i: int) -> Callable[[Candidate], tuple[tuple[tuple[float, float], ...], int, float, np.ndarray, np.ndarray]]:
        def finish(c: Candidate) -> tuple[tuple[tuple[float, float], ...], int, float, np.ndarray, np.ndarray]:
            robot = pending[i][0]
            wps = path_waypoints(occ, trav, flat_to_cells(c.path, w))
            A = action_count([(robot.pose.x, robot.pose.y), *wps], robot.pose.yaw)
            P = sc.w_u * c.G / sc.scale_gain_cells + e_best[i] - sc.w_a * A / sc.scale_actions - sc.w_h * c.R / sc.scale_reuse
            return wps, A, P, vs.cells(unions[i]), vs.cells(vs.member[rows_arr[i, 0]])

        return finish

    by_robot: dict[str, list[tuple[float, int, Candidate]]] = {r.id: [] for r in ordered}
    for i, (robot, f, full, length) in enumerate(pending):
        G = float(n_unk[i]) + sc.eta * float(n_end[i])
        team = np.uint8(0xFF ^ (1 << (robot.index % 8)))
        R = float(np.mean((seen_flat[full] & team) != 0)) if full.size else 0.0
        best_t: str | None = None
        best_e, best_d, best_o, best_b = 0.0, 0.0, 0.0, 0.0
        for t in tasks:
            tid = t.spec.id
            D = directional_prior(nodes[robot.id], comp[tid], f, sc.sector_sigma_deg)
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
        by_robot[robot.id].append((bound, f.id, cand))
    for rid, entries in by_robot.items():
        entries.sort(key=lambda e: (-e[0], e[1]))
        top: list[Candidate] = []
        rest: list[Candidate] = []
        for bound, _fid, cand in entries:
            if sc.w_a >= 0.0 and len(top) >= sc.K:
                kth = top[sc.K - 1]
                if bound + 1e-9 < kth.P:
                    rest.append(cand)
                    continue
            top.append(cand)
            top.sort(key=lambda c: (-c.P, c.frontier.id))
        ctx.feasible[rid] = tuple(top + rest)
        ctx.shortlists[rid] = tuple(top[: sc.K])
    return ctx


def shortlist_logs(ctx: FrontierContext) -> dict[str, list[dict[str, float | str | None]]]:
    """``GoalsAssigned.shortlists``: robot -> its top-K entries."""
    return {rid: [c.as_log() for c in cands] for rid, cands in sorted(ctx.shortlists.items())}
