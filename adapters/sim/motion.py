"""Motion primitives, collisions, waypoint-path following and the navigable grid.

The paper's low-level actions are 0.25 m forward and 30-degree turns; each tick a robot
executes at most one. A colliding forward moves **as far as is free** (sampled every
1 cm along the step, no sliding) and reports ``collided=True``; a blocked robot may move
0 m. Robots are discs of radius 0.18 m; obstacles are walls and floor-standing object
footprints (see ``Obj.is_obstacle``). Robots are obstacles to each other too: a forward
step that would bring a robot's disc into a teammate's (discs closer than the sum of
their radii, and closer than they were) is not executed at all, a blocked action
(``collided=True``, 0 m); robots move in mission order within a tick, so a robot sees
where the teammates before it have just moved.

Path following mimics a robot's navigation stack: drop path points within ``REACH_M``,
turn toward the next point while the heading error exceeds ``HEADING_TOL``, else step
forward; after the last point, turn to the waypoint's yaw if one was given.

``NavGrid`` rasterises clearance on a 0.1 m grid for geodesic distances (8-connected
Dijkstra, via scipy's csgraph), used by the episode generator for success regions, ``L``
and solvability, and handy as an oracle planner.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from adapters.sim.world import Rect, World

FORWARD_M = 0.25
TURN_RAD = math.radians(30.0)
ROBOT_RADIUS = 0.18
REACH_M = 0.2
HEADING_TOL = math.radians(15.0)
GRID_RES = 0.1


def wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    v = math.atan2(math.sin(a), math.cos(a))
    return math.pi if v == -math.pi else v


@dataclass(frozen=True)
class State:
    x: float
    y: float
    yaw: float


class Collider:
    """Disc-vs-rectangles collision tests for one robot radius."""

    def __init__(self, obstacles: Sequence[Rect], radius: float = ROBOT_RADIUS):
        self.r = np.array([[o.xmin, o.ymin, o.xmax, o.ymax] for o in obstacles], float).reshape(
            -1, 4
        )
        self.radius = float(radius)

    @staticmethod
    def of(world: World, radius: float = ROBOT_RADIUS) -> Collider:
        return Collider(world.obstacles(), radius)

    def clearance(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Distance from each point to the nearest obstacle footprint (0 inside one)."""
        xs = np.asarray(xs, float)[..., None]
        ys = np.asarray(ys, float)[..., None]
        if not len(self.r):
            return np.full(xs.shape[:-1], np.inf)
        dx = np.maximum(np.maximum(self.r[:, 0] - xs, xs - self.r[:, 2]), 0.0)
        dy = np.maximum(np.maximum(self.r[:, 1] - ys, ys - self.r[:, 3]), 0.0)
        return np.asarray(np.hypot(dx, dy).min(axis=-1))

    def free(self, x: float, y: float) -> bool:
        return bool(self.clearance(np.array([x]), np.array([y]))[0] >= self.radius)


def forward(
    col: Collider,
    s: State,
    step: float = FORWARD_M,
    others: Sequence[tuple[float, float, float]] = (),
) -> tuple[State, float, bool]:
    """Move ``step`` along the heading, or as far as is free; returns (state, moved, collided).

    ``others``: teammates as ``(x, y, d_min)``, ``d_min`` the sum of both radii. A step
    that would come closer than ``d_min`` to one (and closer than it starts) is blocked
    whole: robots do not push into each other.
    """
    n = max(1, int(round(step / 0.01)))
    fr = np.arange(1, n + 1) / n * step
    xs = s.x + fr * math.cos(s.yaw)
    ys = s.y + fr * math.sin(s.yaw)
    for ox, oy, d_min in others:
        gap = np.hypot(xs - ox, ys - oy)
        if bool(((gap < d_min) & (gap < math.hypot(s.x - ox, s.y - oy))).any()):
            return s, 0.0, True
    ok = col.clearance(xs, ys) >= col.radius
    if ok.all():
        return State(float(xs[-1]), float(ys[-1]), s.yaw), float(step), False
    first_bad = int(np.argmin(ok))
    if first_bad == 0:
        return s, 0.0, True
    d = float(fr[first_bad - 1])
    return State(s.x + d * math.cos(s.yaw), s.y + d * math.sin(s.yaw), s.yaw), d, True


def turn(s: State, left: bool) -> State:
    return State(s.x, s.y, wrap(s.yaw + (TURN_RAD if left else -TURN_RAD)))


def follow(
    s: State, path: list[tuple[float, float]], final_yaw: float | None = None
) -> tuple[str, list[tuple[float, float]], float | None]:
    """The next primitive for following ``path``; returns (action, remaining path, final yaw).

    ``action`` is forward / turn_left / turn_right / stop. The caller executes it.
    """
    rest = list(path)
    while rest and math.hypot(rest[0][0] - s.x, rest[0][1] - s.y) <= REACH_M:
        rest.pop(0)
    if rest:
        tx, ty = rest[0]
        err = wrap(math.atan2(ty - s.y, tx - s.x) - s.yaw)
    elif final_yaw is not None:
        err = wrap(final_yaw - s.yaw)
        if abs(err) <= HEADING_TOL:
            return "stop", [], None
        return ("turn_left" if err > 0 else "turn_right"), [], final_yaw
    else:
        return "stop", [], None
    if abs(err) > HEADING_TOL:
        return ("turn_left" if err > 0 else "turn_right"), rest, final_yaw
    return "forward", rest, final_yaw


class NavGrid:
    """Where a disc robot fits, on a ``res`` grid over the house, and geodesics over it."""

    def __init__(self, world: World, radius: float = ROBOT_RADIUS, res: float = GRID_RES):
        self.world = world
        self.res = float(res)
        self.radius = float(radius)
        self.x0, self.y0 = -0.05, -0.05
        self.nx = int(math.ceil((world.width + 0.1) / res))
        self.ny = int(math.ceil((world.depth + 0.1) / res))
        xs = self.x0 + (np.arange(self.nx) + 0.5) * res
        ys = self.y0 + (np.arange(self.ny) + 0.5) * res
        self.xs, self.ys = xs, ys
        clear = np.full((self.ny, self.nx), 2.0)
        gx, gy = np.meshgrid(xs, ys)
        for o in world.obstacles():
            c0 = max(0, int((o.xmin - 2.0 - self.x0) / res))
            c1 = min(self.nx, int((o.xmax + 2.0 - self.x0) / res) + 1)
            r0 = max(0, int((o.ymin - 2.0 - self.y0) / res))
            r1 = min(self.ny, int((o.ymax + 2.0 - self.y0) / res) + 1)
            sx, sy = gx[r0:r1, c0:c1], gy[r0:r1, c0:c1]
            dx = np.maximum(np.maximum(o.xmin - sx, sx - o.xmax), 0.0)
            dy = np.maximum(np.maximum(o.ymin - sy, sy - o.ymax), 0.0)
            clear[r0:r1, c0:c1] = np.minimum(clear[r0:r1, c0:c1], np.hypot(dx, dy))
        self.clearance = clear
        self.free = clear >= radius
        self._graph = self._build_graph()
        self._plan_graph: csr_matrix | None = None
        _, self.labels = connected_components(self._graph, directed=False)
        self.labels = np.where(self.free.reshape(-1), self.labels, -1).reshape(self.ny, self.nx)

    def _build_graph(self, keep_away: float = 0.0) -> csr_matrix:
        """8-connected graph over free cells; diagonals may not cut blocked corners.

        ``keep_away > 0`` makes cells with clearance below it up to 4x as costly, so that
        planned paths keep off walls (a robot turning in 30-degree steps wobbles).
        """
        free = self.free
        R, C = np.nonzero(free)
        rows, cols, vals = [], [], []
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            r2, c2 = R + dr, C + dc
            ok = (r2 < self.ny) & (c2 >= 0) & (c2 < self.nx)
            r1, c1, r2, c2 = R[ok], C[ok], r2[ok], c2[ok]
            good = free[r2, c2]
            if dr and dc:
                good &= free[r2, c1] & free[r1, c2]
            rows.append(r1[good] * self.nx + c1[good])
            cols.append(r2[good] * self.nx + c2[good])
            w = np.full(int(good.sum()), self.res * math.hypot(dr, dc))
            if keep_away > 0:
                cl = np.minimum(
                    self.clearance[r1[good], c1[good]], self.clearance[r2[good], c2[good]]
                )
                w = w * (
                    1.0
                    + 3.0 * np.clip((keep_away - cl) / max(keep_away - self.radius, 1e-6), 0.0, 1.0)
                )
            vals.append(w)
        n = self.ny * self.nx
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        v = np.concatenate(vals)
        m = coo_matrix(
            (np.concatenate([v, v]), (np.concatenate([r, c]), np.concatenate([c, r]))), shape=(n, n)
        )
        return m.tocsr()

    # -- cells
    def cell(self, x: float, y: float) -> tuple[int, int]:
        c = int(math.floor((x - self.x0) / self.res))
        r = int(math.floor((y - self.y0) / self.res))
        return min(max(r, 0), self.ny - 1), min(max(c, 0), self.nx - 1)

    def nearest_free(self, x: float, y: float) -> tuple[int, int] | None:
        r, c = self.cell(x, y)
        if self.free[r, c]:
            return r, c
        rr, cc = np.nonzero(self.free)
        if not len(rr):
            return None
        d = (self.xs[cc] - x) ** 2 + (self.ys[rr] - y) ** 2
        k = int(np.argmin(d))
        if d[k] > 0.3**2:
            return None
        return int(rr[k]), int(cc[k])

    def xy(self, r: int, c: int) -> tuple[float, float]:
        return float(self.xs[c]), float(self.ys[r])

    def flat(self, cells: Sequence[tuple[int, int]]) -> np.ndarray:
        return np.array([r * self.nx + c for r, c in cells], np.int64)

    # -- geodesics
    def distances(self, sources: np.ndarray, offsets: np.ndarray | None = None) -> np.ndarray:
        """Geodesic distance field (ny, nx) from the nearest source (plus its offset)."""
        sources = np.asarray(sources, np.int64)
        n = self.ny * self.nx
        if sources.size == 0:
            return np.full((self.ny, self.nx), np.inf)
        if offsets is None:
            d = dijkstra(self._graph, directed=False, indices=sources, min_only=True)
        else:  # a virtual source node joined to each source by (offset + 1), minus 1 after
            g = self._graph.tocoo()
            rows = np.concatenate([g.row, np.full(sources.size, n)])
            cols = np.concatenate([g.col, sources])
            vals = np.concatenate([g.data, np.asarray(offsets, float) + 1.0])
            m = coo_matrix((vals, (rows, cols)), shape=(n + 1, n + 1)).tocsr()
            d = dijkstra(m, directed=True, indices=n)[:n] - 1.0
        return np.asarray(d).reshape(self.ny, self.nx)

    def plan(
        self, start: tuple[float, float], goal: tuple[float, float]
    ) -> list[tuple[float, float]] | None:
        """A wall-shy shortest grid path (cell centres, every 3rd kept) or None if unreachable."""
        s = self.nearest_free(*start)
        g = self.nearest_free(*goal)
        if s is None or g is None:
            return None
        si, gi = s[0] * self.nx + s[1], g[0] * self.nx + g[1]
        if self._plan_graph is None:
            self._plan_graph = self._build_graph(keep_away=0.45)
        dist, pred = dijkstra(
            self._plan_graph, directed=False, indices=si, return_predecessors=True
        )
        if not np.isfinite(dist[gi]):
            return None
        cells = [gi]
        while cells[-1] != si:
            cells.append(int(pred[cells[-1]]))
        cells.reverse()
        pts = [self.xy(k // self.nx, k % self.nx) for k in cells]
        return pts[1::3] + ([pts[-1]] if (len(pts) - 1) % 3 else [])


def unreachable_rooms(world: World, grid: NavGrid | None = None) -> list[int]:
    """Rooms (ids) with no navigable cell, 0.3 m inside their walls, in the largest
    navigable component: furniture can wall off a room's part beyond a doorway."""
    g = grid if grid is not None else NavGrid(world)
    labels = g.labels[g.labels >= 0]
    if not labels.size:
        return [r.id for r in world.rooms]
    ids, counts = np.unique(labels, return_counts=True)
    main = int(ids[int(np.argmax(counts))])
    out = []
    for r in world.rooms:
        inner = r.interior.grown(-0.3)
        r0, c0 = g.cell(inner.xmin, inner.ymin)
        r1, c1 = g.cell(inner.xmax, inner.ymax)
        if not (g.labels[max(r0, 0) : r1 + 1, max(c0, 0) : c1 + 1] == main).any():
            out.append(r.id)
    return out
