"""Geometric planning on the shared occupancy map ``M_geo`` (Sec. III-D building blocks).

Traversability with clearance, metric geodesic distance fields over 8-connected cells
(``scipy.sparse.csgraph.dijkstra`` on a CSR graph built vectorized on the cropped
traversable bounding box), A* for single queries, path extraction, waypoint
sparsification and the action count ``A_i`` of Eq. 3.

Conventions: cells are ``(row, col)`` with row = y, col = x (as in ``OccupancyMap``).
Moves are 8-connected with metric weights (``res`` or ``res * sqrt(2)``); a diagonal move
is allowed only when both orthogonal neighbours are traversable (no corner cutting), in
the distance field and in A* alike, so the two agree exactly.

Clearance decision: only *occupied* cells count as obstacles for the clearance test;
unknown cells are never traversable themselves, but an unknown cell near a free cell
does not shrink that free cell's clearance. Frontier cells (free cells next to unknown)
must stay reachable, and unknown space is optimistic by nature; a later observation
that turns it into an obstacle makes the next plan avoid it.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from engine.policies.raster import distance_to_zero, label
from engine.reducers.state import FREE, OCCUPIED, OccupancyMap

Cell = tuple[int, int]

#: (dr, dc) of the eight moves; the first four are orthogonal
MOVES: tuple[Cell, ...] = ((0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))
#: a non-traversable start is snapped to the nearest traversable cell within this radius
SNAP_RADIUS_M = 0.5


def traversable(occ: OccupancyMap, clearance_m: float) -> np.ndarray:
    """Bool grid of known-free cells farther than ``clearance_m`` from every occupied cell.

    The Euclidean distance transform is computed on the known bounding box only (every
    occupied cell lies inside it); cells outside are unknown and thus not traversable.
    """
    out = np.zeros(occ.shape, dtype=bool)
    r0, r1, c0, c1 = occ.known_bounds(margin=2)
    grid = occ.grid[r0:r1, c0:c1]
    free = grid == FREE
    occupied = grid == OCCUPIED
    if not occupied.any():
        out[r0:r1, c0:c1] = free
        return out
    dist = distance_to_zero(~occupied) * occ.resolution
    out[r0:r1, c0:c1] = free & (dist > clearance_m)
    return out


def bounding_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(r0, r1, c0, c1) of the true cells of ``mask`` (end exclusive); ``None`` when there is none."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return (int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)


def _neighbour_table(trav: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(n, 8) node ids of each traversable cell's neighbours per ``MOVES`` (-1 where none).

    ``ids`` is padded by one cell of -1, so each move's neighbour ids are one shifted view;
    a diagonal is then taken out where an orthogonal neighbour it passes is missing.
    """
    h, w = trav.shape
    pad = np.full((h + 2, w + 2), -1, dtype=np.int64)
    pad[1:-1, 1:-1] = ids
    sel = trav.reshape(-1)
    nbr = np.stack([pad[1 + dr : h + 1 + dr, 1 + dc : w + 1 + dc].reshape(-1)[sel] for dr, dc in MOVES])
    has = nbr >= 0
    for k, (dr, dc) in enumerate(MOVES):
        if dr != 0 and dc != 0:
            # no corner cutting: both orthogonal neighbours traversable
            nbr[k][~(has[k] & has[MOVES.index((dr, 0))] & has[MOVES.index((0, dc))])] = -1
    return np.ascontiguousarray(nbr.T)


@dataclass(frozen=True)
class Graph:
    """The 8-connected graph over a traversable grid, cropped to its bounding box.

    ``full_idx[k]`` is the full-grid flat index of node ``k``; ``ids`` maps cropped cells
    to node ids (-1 where not traversable). Build once per plan, query many times.
    """

    shape: tuple[int, int]
    box: tuple[int, int, int, int]
    ids: np.ndarray
    full_idx: np.ndarray
    csr: csr_matrix
    resolution: float
    trav: np.ndarray

    def node(self, cell: Cell) -> int:
        r0, r1, c0, c1 = self.box
        r, c = cell
        if not (r0 <= r < r1 and c0 <= c < c1):
            return -1
        return int(self.ids[r - r0, c - c0])


def build_graph(trav: np.ndarray, resolution: float) -> Graph | None:
    """CSR graph of ``trav`` (metric edge weights), built vectorized; ``None`` if empty."""
    box = bounding_box(trav)
    if box is None:
        return None
    r0, r1, c0, c1 = box
    sub = trav[r0:r1, c0:c1]
    n = int(sub.sum())
    ids = np.full(sub.shape, -1, dtype=np.int64)
    ids[sub] = np.arange(n)
    nbr = _neighbour_table(sub, ids)
    valid = nbr >= 0
    step = resolution * np.array([math.hypot(dr, dc) for dr, dc in MOVES])
    indptr = np.concatenate(([0], np.cumsum(valid.sum(axis=1)))).astype(np.int64)
    data = np.broadcast_to(step, nbr.shape)[valid]
    csr = csr_matrix((data, nbr[valid], indptr), shape=(n, n))
    rr, cc = np.nonzero(sub)
    full_idx = (rr + r0) * trav.shape[1] + (cc + c0)
    return Graph((int(trav.shape[0]), int(trav.shape[1])), box, ids, full_idx, csr, resolution, trav)


def fields_from(graph: Graph, sources: Sequence[Cell], limit: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Node-indexed distances and predecessors (node ids, -9999 none) for each source.

    Sources must be nodes of ``graph``; rows follow ``sources``. ``limit`` bounds the search.
    """
    idx = [graph.node(s) for s in sources]
    if not idx:
        n = graph.full_idx.size
        return np.zeros((0, n)), np.zeros((0, n), dtype=np.int64)
    dd, pp = dijkstra(graph.csr, directed=True, indices=idx, return_predecessors=True, limit=limit)
    return np.atleast_2d(dd), np.atleast_2d(pp).astype(np.int64)


def to_full(graph: Graph, dist: np.ndarray, pred: np.ndarray, source: Cell) -> tuple[np.ndarray, np.ndarray]:
    """Full-grid ``(dist, pred)`` as ``distance_field`` returns them, from node-indexed rows."""
    h, w = graph.shape
    dfull = np.full(h * w, np.inf)
    pfull = np.full(h * w, -1, dtype=np.int64)
    dfull[graph.full_idx] = dist
    pv = np.where(pred >= 0, graph.full_idx[np.maximum(pred, 0)], -1)
    sid = graph.node(source)
    pv[sid] = graph.full_idx[sid]
    pfull[graph.full_idx] = pv
    return dfull.reshape(h, w), pfull.reshape(h, w)


def snap_to_traversable(trav: np.ndarray, cell: Cell, resolution: float, radius_m: float = SNAP_RADIUS_M) -> Cell | None:
    """``cell`` itself when traversable, else the nearest traversable cell within ``radius_m``.

    Ties are broken by (distance, row, col); ``None`` when there is none.
    """
    r, c = cell
    h, w = trav.shape
    if 0 <= r < h and 0 <= c < w and trav[r, c]:
        return cell
    k = int(math.ceil(radius_m / resolution))
    ra, rb = max(0, r - k), min(h, r + k + 1)
    ca, cb = max(0, c - k), min(w, c + k + 1)
    if ra >= rb or ca >= cb:
        return None
    rr, cc = np.nonzero(trav[ra:rb, ca:cb])
    if rr.size == 0:
        return None
    rr = rr + ra
    cc = cc + ca
    d2 = (rr - r) ** 2 + (cc - c) ** 2
    ok = d2 * resolution**2 <= radius_m**2 + 1e-12
    if not ok.any():
        return None
    order = np.lexsort((cc[ok], rr[ok], d2[ok]))
    i = int(order[0])
    return (int(rr[ok][i]), int(cc[ok][i]))


def distance_field(trav: np.ndarray, start: Cell, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Geodesic distances (m) from ``start`` over 8-connected traversable cells.

    Returns ``(dist, pred)`` of ``trav``'s shape: ``dist`` is ``inf`` where unreachable;
    ``pred`` holds the flat (full-grid) index of each cell's predecessor, the source's own
    index at the source and ``-1`` where unreachable. A non-traversable ``start`` is
    snapped to the nearest traversable cell within 0.3 m (``SNAP_RADIUS_M``); if there is
    none every cell is unreachable.
    """
    src = snap_to_traversable(trav, start, resolution)
    graph = build_graph(trav, resolution) if src is not None else None
    if src is None or graph is None:
        return np.full(trav.shape, np.inf), np.full(trav.shape, -1, dtype=np.int64)
    dd, pp = fields_from(graph, [src])
    return to_full(graph, dd[0], pp[0], src)


def extract_path(pred: np.ndarray, start: Cell, goal: Cell) -> list[Cell]:
    """Cells from the field's source to ``goal`` by following ``pred``; ``[]`` if unreachable.

    When ``start`` was snapped (the source differs from ``start``), ``start`` is prepended.
    """
    w = pred.shape[1]
    cur = goal[0] * w + goal[1]
    flat = pred.reshape(-1)
    if flat[cur] < 0:
        return []
    out: list[Cell] = []
    while True:
        out.append((cur // w, cur % w))
        nxt = int(flat[cur])
        if nxt == cur:
            break
        cur = nxt
    out.reverse()
    if out[0] != start:
        out.insert(0, start)
    return out


def extract_paths(pred: np.ndarray, goals: np.ndarray) -> list[np.ndarray]:
    """Vectorized ``extract_path`` for many goals: flat-index arrays from source to goal.

    ``goals`` are flat indices; an unreachable goal gives an empty array. All walks
    advance together, one numpy step per path cell of the longest path.
    """
    flat = pred.reshape(-1)
    goals = np.asarray(goals, dtype=np.int64)
    if goals.size == 0:
        return []
    cur = goals.copy()
    alive = flat[cur] >= 0
    trail = [cur.copy()]
    active = alive.copy()
    while active.any():
        nxt = np.where(active, flat[cur], cur)
        active = active & (nxt != cur)
        cur = nxt
        trail.append(cur.copy())
    steps = np.stack(trail, axis=1)  # (G, L): goal, ..., source, source...
    out: list[np.ndarray] = []
    for g in range(goals.size):
        if not alive[g]:
            out.append(np.zeros(0, dtype=np.int64))
            continue
        row = steps[g]
        # positions up to and including the first occurrence of the source
        diff = np.flatnonzero(row[1:] == row[:-1])
        end = int(diff[0]) + 1 if diff.size else row.size
        out.append(row[:end][::-1].copy())
    return out


def reachable(trav: np.ndarray, a: Cell, b: Cell) -> bool:
    """Whether traversable cell ``b`` can be reached from traversable cell ``a`` over ``trav``.

    Why 4-connected components suffice: a diagonal move is allowed only when both
    orthogonal neighbours are traversable, so every diagonal step has an orthogonal
    detour and the 8-move graph of ``astar``/``distance_field`` connects exactly the
    4-connected components of ``trav``. Labelling them (``raster.label``, on the traversable
    bounding box) is far cheaper than a search that has to exhaust a component to learn
    that the goal lies outside it.
    """
    box = bounding_box(trav)
    if box is None:
        return False
    r0, r1, c0, c1 = box
    if not (r0 <= a[0] < r1 and c0 <= a[1] < c1 and r0 <= b[0] < r1 and c0 <= b[1] < c1):
        return False
    labels, _ = label(trav[r0:r1, c0:c1], 4)
    la = labels[a[0] - r0, a[1] - c0]
    return bool(la != 0 and la == labels[b[0] - r0, b[1] - c0])


def _move_masks(sub: np.ndarray) -> np.ndarray:
    """Per cell of ``sub`` padded by one cell: bit ``k`` set where ``MOVES[k]`` is allowed
    (both cells traversable; a diagonal also needs both orthogonal neighbours)."""
    h, w = sub.shape
    pad = np.zeros((h + 2, w + 2), dtype=bool)
    pad[1:-1, 1:-1] = sub
    mask = np.zeros((h + 2, w + 2), dtype=np.uint8)
    for k, (dr, dc) in enumerate(MOVES):
        ok = sub & pad[1 + dr : h + 1 + dr, 1 + dc : w + 1 + dc]
        if dr != 0 and dc != 0:
            ok &= pad[1 + dr : h + 1 + dr, 1 : w + 1] & pad[1 : h + 1, 1 + dc : w + 1 + dc]
        mask[1:-1, 1:-1] |= ok.astype(np.uint8) << k
    return mask


_BY_MASK: dict[tuple[int, float], list[tuple[tuple[int, int, int, float], ...]]] = {}


def _moves_by_mask(wp: int, resolution: float) -> list[tuple[tuple[int, int, int, float], ...]]:
    """Per move mask (``_move_masks``): the allowed ``(flat offset, dr, dc, step)``, memoized."""
    key = (wp, resolution)
    got = _BY_MASK.get(key)
    if got is None:
        step_o = resolution * 1.0
        step_d = resolution * math.sqrt(2.0)
        moves = [(dr * wp + dc, dr, dc, step_o if k < 4 else step_d) for k, (dr, dc) in enumerate(MOVES)]
        got = [tuple(mv for k, mv in enumerate(moves) if bits >> k & 1) for bits in range(256)]
        if len(_BY_MASK) >= 64:
            _BY_MASK.clear()
        _BY_MASK[key] = got
    return got


@dataclass(frozen=True, eq=False)
class SearchGrid:
    """A traversable grid prepared for ``astar``: its bounding box and ``_move_masks`` there.

    ``astar`` builds this from its grid on every call; a caller that searches one grid
    many times, or grids that are that grid with some cells taken out (``without``),
    passes it instead (``PlanCache.search_grid``).
    """

    box: tuple[int, int, int, int]
    masks: np.ndarray

    def without(self, trav0: np.ndarray, trav: np.ndarray) -> SearchGrid:
        """The grid of ``trav``, a copy of ``trav0`` (this grid's) with some cells taken out.

        Any box holding every traversable cell serves ``astar`` alike (see there), so the
        box stays; a move is allowed on ``trav`` when it is on ``trav0`` and none of the
        cells it needs (its two ends, a diagonal's two orthogonal neighbours) was taken
        out, so the masks are ``trav0``'s with those moves cleared around each removed cell.
        """
        r0, r1, c0, c1 = self.box
        rr, cc = np.nonzero(trav0[r0:r1, c0:c1] & ~trav[r0:r1, c0:c1])
        if rr.size == 0:
            return self
        masks = self.masks.copy()
        wp = masks.shape[1]
        flat = masks.reshape(-1)
        cells = (rr + 1) * wp + cc + 1  # flat indices in the padded box
        for k, (dr, dc) in enumerate(MOVES):
            clear = np.uint8(0xFF ^ (1 << k))
            flat[cells - (dr * wp + dc)] &= clear  # the move that ends on a removed cell
            if dr != 0 and dc != 0:  # a diagonal that needs a removed orthogonal neighbour
                flat[cells - dr * wp] &= clear
                flat[cells - dc] &= clear
        flat[cells] = 0
        masks.setflags(write=False)
        return SearchGrid(self.box, masks)


def search_grid(trav: np.ndarray) -> SearchGrid | None:
    """``astar``'s preparation of ``trav`` (``None`` when nothing is traversable)."""
    box = bounding_box(trav)
    if box is None:
        return None
    r0, r1, c0, c1 = box
    masks = _move_masks(trav[r0:r1, c0:c1])
    masks.setflags(write=False)
    return SearchGrid(box, masks)


def astar(trav: np.ndarray, start: Cell, goal: Cell, resolution: float, grid: SearchGrid | None = None) -> tuple[list[Cell], float] | None:
    """A* (heapq, octile heuristic) from ``start`` to ``goal``: ``(cells, length_m)`` or ``None``.

    Same move set and start snapping as ``distance_field``; ``goal`` must be traversable.

    The search is that of a plain dict-and-tuple A* (heap keys ``(f, g, row, col)``, ``g``
    in steps of ``res`` and ``res * sqrt(2)``, an improvement must beat the best ``g`` by
    1e-12), with the same float expressions, so it returns the same path. It runs on
    flat indices of the traversable bounding box padded by one untraversable cell (a
    flat index orders like ``(row, col)``, so heap ties break alike; the heuristic only
    uses differences), with each cell's allowed moves precomputed (``_move_masks``), the
    best ``g`` less 1e-12 and the parent in lists over the padded box, and an unreachable goal answered by the
    4-connected labels of :func:`reachable` instead of exhausting the start's component.
    ``grid``: ``trav``'s ``SearchGrid`` when the caller has it (the same search).
    """
    src = snap_to_traversable(trav, start, resolution)
    h, w = trav.shape
    gr, gc = goal
    if src is None or not (0 <= gr < h and 0 <= gc < w) or not trav[gr, gc]:
        return None
    grid = grid if grid is not None else search_grid(trav)
    assert grid is not None  # src is traversable
    r0, r1, c0, c1 = grid.box
    sub = trav[r0:r1, c0:c1]
    # reachable(trav, src, goal), on the box computed once (both cells are traversable)
    labels, _ = label(sub, 4)
    la = labels[src[0] - r0, src[1] - c0]
    if not (la != 0 and la == labels[gr - r0, gc - c0]):
        return None
    allowed = grid.masks.tobytes()
    wp = sub.shape[1] + 2
    diag = math.sqrt(2.0) - 2.0
    by_mask = _moves_by_mask(wp, resolution)
    pgr, pgc = gr - r0 + 1, gc - c0 + 1
    s = (src[0] - r0 + 1) * wp + src[1] - c0 + 1
    target = pgr * wp + pgc
    dr0, dc0 = abs(src[0] - gr), abs(src[1] - gc)
    # per padded cell, the best g less 1e-12 (inf: not reached yet): the bound an
    # improvement must beat, the same float as subtracting at every comparison
    bound = [math.inf] * len(allowed)
    bound[s] = 0.0 - 1e-12
    parent = [0] * len(allowed)
    heap: list[tuple[float, float, int]] = [(resolution * (dr0 + dc0 + diag * min(dr0, dc0)), 0.0, s)]
    closed = bytearray(len(allowed))
    pop, push = heapq.heappop, heapq.heappush
    while heap:
        _, g, p = pop(heap)
        if closed[p]:
            continue
        if p == target:
            flat = [p]
            while flat[-1] != s:
                flat.append(parent[flat[-1]])
            flat.reverse()
            path = [(q // wp - 1 + r0, q % wp - 1 + c0) for q in flat]
            if path[0] != start:
                path.insert(0, start)
            return path, g
        closed[p] = 1
        r, c = divmod(p, wp)
        er0, ec0 = r - pgr, c - pgc
        for off, dr, dc, step in by_mask[allowed[p]]:
            q = p + off
            ng = g + step
            if ng < bound[q]:
                bound[q] = ng - 1e-12
                parent[q] = p
                er, ec = abs(er0 + dr), abs(ec0 + dc)
                push(heap, (ng + resolution * (er + ec + diag * (er if er < ec else ec)), ng, q))
    return None  # pragma: no cover - reachable() said the goal is in the start's component


def xy_to_waypoints(xy: np.ndarray, spacing_m: float = 0.5) -> tuple[tuple[float, float], ...]:
    """Waypoints along the polyline ``xy`` (K, 2): the first point past each multiple of
    ``spacing_m`` of arc length, then always the last point; the first point is omitted."""
    if xy.shape[0] == 0:
        return ()
    if xy.shape[0] == 1:
        return ((float(xy[0, 0]), float(xy[0, 1])),)
    cum = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1])))))
    bucket = np.floor(cum / spacing_m + 1e-9).astype(np.int64)
    idx = np.flatnonzero(bucket[1:] != bucket[:-1]) + 1
    idx = idx[idx < xy.shape[0] - 1]
    keep = np.concatenate((idx, [xy.shape[0] - 1]))
    return tuple((float(xy[i, 0]), float(xy[i, 1])) for i in keep)


def cells_to_waypoints(occ: OccupancyMap, cells: Sequence[Cell], spacing_m: float = 0.5) -> tuple[tuple[float, float], ...]:
    """Map-frame waypoints along ``cells`` about every ``spacing_m`` of arc length.

    The first cell (where the robot stands) is not a waypoint; the last is always the goal.
    """
    if not cells:
        return ()
    arr = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
    xy = np.stack([occ.origin_x + (arr[:, 1] + 0.5) * occ.resolution, occ.origin_y + (arr[:, 0] + 0.5) * occ.resolution], axis=1)
    return xy_to_waypoints(xy, spacing_m)


def wrap_angle(a: float) -> float:
    """Angle wrapped to ``(-pi, pi]``."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def action_count(points: Sequence[tuple[float, float]], start_pose_yaw: float, step_m: float = 0.25, turn_deg: float = 30.0) -> int:
    """``A_i`` of Eq. 3: forward and turning primitives to follow ``points``.

    ``points[0]`` is the robot's position, heading ``start_pose_yaw``; for each following
    segment the robot turns in place ``round(|dyaw| / turn_deg)`` times, then moves
    forward ``ceil(length / step_m)`` times. Zero-length segments are skipped.
    """
    turn = math.radians(turn_deg)
    yaw = start_pose_yaw
    n = 0
    for (x0, y0), (x1, y1) in zip(points[:-1], points[1:], strict=False):
        length = math.hypot(x1 - x0, y1 - y0)
        if length < 1e-9:
            continue
        head = math.atan2(y1 - y0, x1 - x0)
        n += int(round(abs(wrap_angle(head - yaw)) / turn))
        n += int(math.ceil(length / step_m - 1e-9))
        yaw = head
    return n


_LINSPACE: dict[int, np.ndarray] = {}


def _unit_steps(m: int) -> np.ndarray:
    """``np.linspace(0, 1, m)`` (memoized; read-only)."""
    t = _LINSPACE.get(m)
    if t is None:
        t = np.linspace(0.0, 1.0, m)
        t.setflags(write=False)
        if len(_LINSPACE) < 4096:
            _LINSPACE[m] = t
    return t


def _segments_clear(trav: np.ndarray, a: np.ndarray, bs: np.ndarray) -> np.ndarray:
    """For cell ``a`` (2,) and cells ``bs`` (J, 2): is the straight segment a->b inside ``trav``?

    The segment is sampled every quarter cell (of the longest segment of the batch); a
    sample's cell (nearest centre) must be traversable. Exact enough on a grid whose
    traversable set already keeps the clearance margin. Cells outside the grid count as
    not traversable.
    """
    if bs.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    d = bs - a[None, :]
    m = int(np.ceil(np.abs(d).max() * 4.0)) + 1
    t = _unit_steps(max(m, 2))
    rows = np.rint(a[0] + d[:, 0, None] * t[None, :]).astype(np.int64)
    cols = np.rint(a[1] + d[:, 1, None] * t[None, :]).astype(np.int64)
    h, w = trav.shape
    lo, hi = bs.min(axis=0), bs.max(axis=0)
    if min(a[0], lo[0]) >= 0 and min(a[1], lo[1]) >= 0 and max(a[0], hi[0]) <= h - 1 and max(a[1], hi[1]) <= w - 1:
        # every sample lies between two cells of the grid, so it is inside too
        return np.asarray(trav.reshape(-1)[rows * w + cols].all(axis=1))
    inb = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    ok = np.zeros(rows.shape, dtype=bool)
    ok[inb] = trav[rows[inb], cols[inb]]
    return np.asarray(ok.all(axis=1))


def _window_clear(flat_trav: np.ndarray, width: int, a: np.ndarray, bs: np.ndarray) -> np.ndarray:
    """``_segments_clear(trav, a, bs)`` for points known to lie inside the grid (its fast path).

    The same samples (``a + d t``, rounded half to even), with the flat cell index formed
    in place from the rounded floats (exact small integers) and converted once: the
    per-call numpy overhead is most of the cost of a window of ~30 short segments.
    """
    d = bs - a[None, :]
    t = _unit_steps(max(int(np.ceil(np.abs(d).max() * 4.0)) + 1, 2))
    idx = np.rint(a[0] + d[:, 0, None] * t[None, :])
    idx *= width
    idx += np.rint(a[1] + d[:, 1, None] * t[None, :])
    return np.asarray(flat_trav[idx.astype(np.int64)].all(axis=1))


def smooth_path(
    trav: np.ndarray, cells: np.ndarray, resolution: float, max_seg_m: float = 1.0, tree: dict[tuple[int, int], int] | None = None
) -> np.ndarray:
    """Greedy string pulling of a grid path: indices into ``cells`` (K, 2) of the kept corners.

    From each kept point, the farthest later path point that is in straight line of
    sight over ``trav`` (see ``_segments_clear``) is kept next. The first point (the
    robot, possibly snapped) is always kept and so is the last. Segments are not capped
    here (see ``path_waypoints``). Deterministic; cost ~ O(K * window).

    ``tree``: a memo shared by paths of one shortest-path tree on this ``trav`` (the
    paths from one robot to its goals). In a tree the cells between two cells of a path
    are fixed by those two, so a step is keyed by the flat indices of its window's first
    and last cells, and paths that leave the robot the same way pull their common
    beginning once.
    """
    k = cells.shape[0]
    if k <= 2:
        return np.arange(k)
    pts = cells.astype(np.float64)
    keep = [0]
    i = 0
    window = max(4, int(math.ceil(4.0 * max_seg_m / resolution)))
    h, w = trav.shape
    inside = bool(cells.min() >= 0 and cells[:, 0].max() <= h - 1 and cells[:, 1].max() <= w - 1)
    flat_trav = trav.reshape(-1)
    flat = (cells[:, 0] * w + cells[:, 1]).tolist() if tree is not None else []
    while i < k - 1:
        hi = min(k - 1, i + window)
        key = (flat[i], flat[hi]) if tree is not None else None
        step = tree.get(key) if tree is not None and key is not None else None
        if step is None:
            if inside:
                ok = _window_clear(flat_trav, w, pts[i], pts[i + 1 : hi + 1])
            else:
                ok = _segments_clear(trav, pts[i], pts[i + 1 : hi + 1])
            ok[0] = True  # adjacent path cells are always connected
            step = 1 + int(np.flatnonzero(ok)[-1])
            if tree is not None and key is not None:
                tree[key] = step
        i += step
        keep.append(i)
    return np.asarray(keep, dtype=np.int64)


def smooth_paths(
    trav: np.ndarray, paths: Sequence[np.ndarray], resolution: float, max_seg_m: float = 1.0, trees: Sequence[dict[tuple[int, int], int] | None] | None = None
) -> list[np.ndarray]:
    """``smooth_path`` of each of ``paths`` (cells (K, 2)), with ``trees[i]`` its memo.

    Why: a plan string-pulls the paths of a few dozen candidates, each a handful of
    windows, and one window at a time was mostly numpy's per-call overhead. Here the
    paths advance together: each round checks the next window of every path not done
    in one batch (``_window_steps``). Paths of one tree share its memo (``trees`` may
    repeat a dict), also within a round. A path with cells outside the grid goes
    through ``smooth_path`` itself.
    """
    trees = trees if trees is not None else [None] * len(paths)
    out: list[np.ndarray | None] = [None] * len(paths)
    h, w = trav.shape
    window = max(4, int(math.ceil(4.0 * max_seg_m / resolution)))
    # per path still to pull: (index, offset of its points in ``pts``, length, flat cells, kept corners)
    live: list[tuple[int, int, int, list[int], list[int]]] = []
    chunks: list[np.ndarray] = []
    at = 0
    for n, cells in enumerate(paths):
        k = cells.shape[0]
        if k <= 2:
            out[n] = np.arange(k)
        elif not bool(cells.min() >= 0 and cells[:, 0].max() <= h - 1 and cells[:, 1].max() <= w - 1):
            out[n] = smooth_path(trav, cells, resolution, max_seg_m, trees[n])
        else:
            live.append((n, at, k, (cells[:, 0] * w + cells[:, 1]).tolist(), [0]))
            chunks.append(cells)
            at += k
    pts = np.concatenate(chunks).astype(np.float64) if chunks else np.zeros((0, 2))
    flat_trav = trav.reshape(-1)
    while live:
        # the windows to check this round, once per (memo, key) not memoized yet
        todo: dict[tuple[int, tuple[int, int]], tuple[int, int]] = {}
        for pos, (n, start, k, flat, keep) in enumerate(live):
            i = keep[-1]
            key = (flat[i], flat[min(k - 1, i + window)])
            tree = trees[n]
            if tree is None or key not in tree:
                todo.setdefault((id(tree) if tree is not None else -1 - pos, key), (start + i, min(k - 1, i + window) - i))
        found: dict[tuple[int, tuple[int, int]], int] = {}
        if todo:
            spans = np.array(list(todo.values()), dtype=np.int64)
            found = dict(zip(todo, _window_steps(flat_trav, w, pts, spans[:, 0], spans[:, 1]), strict=True))
        still: list[tuple[int, int, int, list[int], list[int]]] = []
        for pos, (n, start, k, flat, keep) in enumerate(live):
            i = keep[-1]
            key = (flat[i], flat[min(k - 1, i + window)])
            tree = trees[n]
            step = tree.get(key) if tree is not None else None
            if step is None:
                step = found[(id(tree) if tree is not None else -1 - pos, key)]
                if tree is not None:
                    tree[key] = step
            keep.append(i + step)
            if i + step < k - 1:
                still.append((n, start, k, flat, keep))
            else:
                out[n] = np.asarray(keep, dtype=np.int64)
        live = still
    return [np.asarray(o) for o in out]


_LINSPACE_ROWS: list[np.ndarray] = [np.ones((0, 0))]


def _linspace_rows(m_max: int) -> np.ndarray:
    """Row ``m`` (``2 <= m < m_max``): ``_unit_steps(m)`` padded with 1.0 to ``m_max`` columns.

    One read-only table, grown (to a power of two) when a longer row is needed.
    """
    table = _LINSPACE_ROWS[0]
    if table.shape[0] < m_max:
        size = 1 << max(6, (m_max - 1).bit_length())
        table = np.ones((size, size))
        for m in range(2, size):
            table[m, :m] = _unit_steps(m)
        table.setflags(write=False)
        _LINSPACE_ROWS[0] = table
    return table[:m_max, :m_max]


def _window_steps(flat_trav: np.ndarray, width: int, pts: np.ndarray, first: np.ndarray, segs: np.ndarray) -> list[int]:
    """``smooth_path``'s step for each window: from point ``first[k]`` of ``pts`` to the
    ``segs[k]`` points after it, 1 + the last of them in line of sight (``_window_clear``).

    A segment's samples are those of ``_window_clear``: its window's own
    ``_unit_steps(m)``, ``m`` from the window's longest offset, and the same float
    operations elementwise. The batch pads a shorter sample row with its last value
    (t = 1, a sample already taken). The step only needs the last clear segment, so the
    window's last segment is checked first (in open space it is clear: one segment of a
    window's ~30), and only the windows where it is blocked check all their segments
    (a shorter window padded with its last segment, which is not read back).
    """
    s_max = int(segs.max())
    j = np.arange(s_max)
    a = pts[first]
    d = pts[first[:, None] + 1 + np.minimum(j[None, :], segs[:, None] - 1)] - a[:, None, :]
    ms = np.maximum(np.ceil(np.abs(d).max(axis=(1, 2)) * 4.0).astype(np.int64) + 1, 2)
    t = _linspace_rows(int(ms.max()) + 1)[ms]
    steps = segs.copy()  # 1 + the last segment's index, where that segment is clear
    dl = d[np.arange(d.shape[0]), segs - 1]
    idx = np.rint(a[:, 0, None] + dl[:, 0, None] * t)
    idx *= width
    idx += np.rint(a[:, 1, None] + dl[:, 1, None] * t)
    blocked = np.flatnonzero(~flat_trav[idx.astype(np.int64)].all(axis=1) & (segs > 1))
    if blocked.size:
        a, d, t = a[blocked], d[blocked], t[blocked]
        idx3 = np.rint(a[:, 0, None, None] + d[:, :, 0, None] * t[:, None, :])
        idx3 *= width
        idx3 += np.rint(a[:, 1, None, None] + d[:, :, 1, None] * t[:, None, :])
        ok = np.asarray(flat_trav[idx3.astype(np.int64)].all(axis=2))
        ok[:, 0] = True  # adjacent path cells are always connected
        ok &= j[None, :] < segs[blocked, None]
        steps[blocked] = s_max - np.argmax(ok[:, ::-1], axis=1)
    return steps.tolist()


def path_waypoints(
    occ: OccupancyMap, trav: np.ndarray, cells: np.ndarray, max_seg_m: float = 0.5, tree: dict[tuple[int, int], int] | None = None
) -> tuple[tuple[float, float], ...]:
    """Map-frame waypoints for a grid path ``cells`` (K, 2 rows/cols), first cell excluded.

    The path is string-pulled (``smooth_path``) so that the robot drives straight lines
    between corners instead of a staircase of 0.5 m waypoints (with 30-degree turns and a
    15-degree heading tolerance, every bend of a staircase costs turns); segments longer
    than ``max_seg_m`` get evenly spaced intermediate points, which keeps a robot that
    heads up to 15 degrees off the line close to it (lateral error <~ 0.13 m at 0.5 m
    spacing, inside the clearance margin). The last point is the goal cell. ``tree``: see
    ``smooth_path``.
    """
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    if cells.shape[0] == 0:
        return ()
    if cells.shape[0] == 1:
        return (occ.to_xy(int(cells[0, 0]), int(cells[0, 1])),)
    return _corner_waypoints(occ, cells, smooth_path(trav, cells, occ.resolution, max_seg_m, tree), max_seg_m)


def paths_waypoints(
    occ: OccupancyMap, trav: np.ndarray, paths: Sequence[np.ndarray], max_seg_m: float = 0.5, trees: Sequence[dict[tuple[int, int], int] | None] | None = None
) -> list[tuple[tuple[float, float], ...]]:
    """``path_waypoints`` of each of ``paths`` (``trees[i]``: its memo), string-pulled together (``smooth_paths``)."""
    cells = [np.asarray(c, dtype=np.int64).reshape(-1, 2) for c in paths]
    keeps = smooth_paths(trav, cells, occ.resolution, max_seg_m, trees)
    out: list[tuple[tuple[float, float], ...]] = []
    for c, keep in zip(cells, keeps, strict=True):
        if c.shape[0] == 0:
            out.append(())
        elif c.shape[0] == 1:
            out.append((occ.to_xy(int(c[0, 0]), int(c[0, 1])),))
        else:
            out.append(_corner_waypoints(occ, c, keep, max_seg_m))
    return out


def _corner_waypoints(occ: OccupancyMap, cells: np.ndarray, keep: np.ndarray, max_seg_m: float) -> tuple[tuple[float, float], ...]:
    """``path_waypoints`` from the kept corners ``keep`` of ``cells``: each segment split evenly."""
    out: list[tuple[float, float]] = []
    pts = cells[keep].astype(np.float64).tolist()  # the corners as Python floats (exact small integers)
    for (ra, ca), (rb, cb) in zip(pts[:-1], pts[1:], strict=True):
        length = math.hypot(rb - ra, cb - ca) * occ.resolution
        n = max(1, int(math.ceil(length / max_seg_m - 1e-9)))
        for s in range(1, n + 1):
            r = ra + (rb - ra) * s / n
            c = ca + (cb - ca) * s / n
            out.append((occ.origin_x + (c + 0.5) * occ.resolution, occ.origin_y + (r + 0.5) * occ.resolution))
    return tuple(out)


def flat_to_cells(flat: np.ndarray, width: int) -> np.ndarray:
    """(K, 2) rows/cols of full-grid flat indices."""
    flat = np.asarray(flat, dtype=np.int64)
    return np.stack([flat // width, flat % width], axis=1) if flat.size else np.zeros((0, 2), dtype=np.int64)


class PlanCache:
    """Memo of traversability grids, graphs and distance fields for one policy call.

    Keys are the identity of the occupancy grid object (``OccupancyMap`` and its arrays
    are immutable, and the cache holds a reference to every grid it keyed, so an id is
    never reused while the cache lives), the clearance and, for fields, the snapped
    source cell. Every value is what the uncached function returns for the same
    arguments, so sharing one cache between the stages of ``decide`` (targets,
    exploration, paths) changes no decision. Build a fresh cache per call.
    """

    def __init__(self) -> None:
        self._grids: dict[int, np.ndarray] = {}
        self._trav: dict[tuple[int, float], np.ndarray] = {}
        self._graph: dict[tuple[int, float], Graph | None] = {}
        self._search: dict[tuple[int, float], SearchGrid | None] = {}
        self._rows: dict[tuple[int, float, Cell], tuple[np.ndarray, np.ndarray]] = {}

    def _key(self, occ: OccupancyMap, clearance_m: float) -> tuple[int, float]:
        gid = id(occ.grid)
        self._grids.setdefault(gid, occ.grid)
        return (gid, float(clearance_m))

    def traversable(self, occ: OccupancyMap, clearance_m: float) -> np.ndarray:
        """``traversable(occ, clearance_m)`` (read-only)."""
        key = self._key(occ, clearance_m)
        trav = self._trav.get(key)
        if trav is None:
            trav = traversable(occ, clearance_m)
            trav.setflags(write=False)
            self._trav[key] = trav
        return trav

    def search_grid(self, occ: OccupancyMap, clearance_m: float) -> SearchGrid | None:
        """``search_grid`` of the cached traversable grid (``astar``'s preparation)."""
        key = self._key(occ, clearance_m)
        if key not in self._search:
            self._search[key] = search_grid(self.traversable(occ, clearance_m))
        return self._search[key]

    def graph(self, occ: OccupancyMap, clearance_m: float) -> Graph | None:
        """``build_graph`` of the cached traversable grid."""
        key = self._key(occ, clearance_m)
        if key not in self._graph:
            self._graph[key] = build_graph(self.traversable(occ, clearance_m), occ.resolution)
        return self._graph[key]

    def rows(self, occ: OccupancyMap, clearance_m: float, sources: Sequence[Cell]) -> tuple[np.ndarray, np.ndarray]:
        """``fields_from(graph, sources)`` for sources that are nodes of the cached graph.

        Each source's row is computed once (csgraph's Dijkstra treats every source of a
        multi-source call independently, so a row does not depend on its companions).
        """
        graph = self.graph(occ, clearance_m)
        assert graph is not None
        key = self._key(occ, clearance_m)
        missing = [s for s in dict.fromkeys(sources) if (*key, s) not in self._rows]
        if missing:
            dd, pp = fields_from(graph, missing)
            for k, s in enumerate(missing):
                self._rows[(*key, s)] = (dd[k], pp[k])
        if not sources:
            return fields_from(graph, [])
        got = [self._rows[(*key, s)] for s in sources]
        return np.stack([g[0] for g in got]), np.stack([g[1] for g in got])

    def distance_field(self, occ: OccupancyMap, clearance_m: float, start: Cell) -> tuple[np.ndarray, np.ndarray]:
        """``distance_field(traversable(occ, clearance_m), start, occ.resolution)``."""
        trav = self.traversable(occ, clearance_m)
        src = snap_to_traversable(trav, start, occ.resolution)
        graph = self.graph(occ, clearance_m) if src is not None else None
        if src is None or graph is None:
            return np.full(trav.shape, np.inf), np.full(trav.shape, -1, dtype=np.int64)
        dd, pp = self.rows(occ, clearance_m, [src])
        return to_full(graph, dd[0], pp[0], src)

    def distances_at(self, occ: OccupancyMap, clearance_m: float, start: Cell, cells: Sequence[Cell]) -> np.ndarray:
        """The ``dist`` of :meth:`distance_field` at ``cells`` alone (``inf`` where unreachable).

        Why: the targets stage reads the path costs of a few approach cells per robot, and
        a distance grid of the whole map per robot (megabytes on a large house, written
        for a handful of reads) was most of what it paid for them.
        """
        trav = self.traversable(occ, clearance_m)
        src = snap_to_traversable(trav, start, occ.resolution)
        graph = self.graph(occ, clearance_m) if src is not None else None
        out = np.full(len(cells), np.inf)
        if src is None or graph is None or not cells:
            return out
        dd, _pp = self.rows(occ, clearance_m, [src])
        nodes = np.array([graph.node(c) for c in cells], dtype=np.int64)
        on = nodes >= 0
        out[on] = dd[0][nodes[on]]
        return out
