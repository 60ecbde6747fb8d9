"""The fast ``astar`` and ``smooth_path`` pinned against plain reference implementations.

The references are the straightforward versions (a dict-and-tuple A* over ``(row, col)``
cells with heap keys ``(f, g, row, col)``; string pulling that tests every window with a
bounds-checked sampler and no memo). The fast versions must return exactly the same
cells, lengths and kept corners on random grids (ties included: open grids have many
equal-cost paths, and only the same tie-breaking gives the same one).
"""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

from engine.policies.planning import (
    MOVES,
    _move_masks,
    astar,
    distance_field,
    extract_path,
    path_waypoints,
    paths_waypoints,
    search_grid,
    smooth_path,
    smooth_paths,
    snap_to_traversable,
)
from engine.reducers.state import FREE, OCCUPIED, OccupancyMap, frozen_array

RES = 0.075


def reference_astar(trav: np.ndarray, start: tuple[int, int], goal: tuple[int, int], resolution: float) -> tuple[list[tuple[int, int]], float] | None:
    src = snap_to_traversable(trav, start, resolution)
    h, w = trav.shape
    gr, gc = goal
    if src is None or not (0 <= gr < h and 0 <= gc < w) or not trav[gr, gc]:
        return None
    diag = math.sqrt(2.0) - 2.0

    def heur(r: int, c: int) -> float:
        dr, dc = abs(r - gr), abs(c - gc)
        return resolution * (dr + dc + diag * min(dr, dc))

    best: dict[tuple[int, int], float] = {src: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap: list[tuple[float, float, int, int]] = [(heur(*src), 0.0, src[0], src[1])]
    closed: set[tuple[int, int]] = set()
    while heap:
        _, g, r, c = heapq.heappop(heap)
        if (r, c) in closed:
            continue
        if (r, c) == goal:
            path = [goal]
            while path[-1] != src:
                path.append(parent[path[-1]])
            path.reverse()
            if path[0] != start:
                path.insert(0, start)
            return path, g
        closed.add((r, c))
        for k, (dr, dc) in enumerate(MOVES):
            nr, nc = r + dr, c + dc
            if not (0 <= nr < h and 0 <= nc < w) or not trav[nr, nc]:
                continue
            if k >= 4 and not (trav[r + dr, c] and trav[r, c + dc]):
                continue
            ng = g + resolution * (1.0 if k < 4 else math.sqrt(2.0))
            if ng < best.get((nr, nc), math.inf) - 1e-12:
                best[(nr, nc)] = ng
                parent[(nr, nc)] = (r, c)
                heapq.heappush(heap, (ng + heur(nr, nc), ng, nr, nc))
    return None


def reference_clear(trav: np.ndarray, a: np.ndarray, bs: np.ndarray) -> np.ndarray:
    d = bs - a[None, :]
    m = max(int(np.ceil(np.abs(d).max() * 4.0)) + 1, 2)
    t = np.linspace(0.0, 1.0, m)
    rows = np.rint(a[0] + d[:, 0, None] * t[None, :]).astype(np.int64)
    cols = np.rint(a[1] + d[:, 1, None] * t[None, :]).astype(np.int64)
    h, w = trav.shape
    inb = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    ok = np.zeros(rows.shape, dtype=bool)
    ok[inb] = trav[rows[inb], cols[inb]]
    return np.asarray(ok.all(axis=1))


def reference_smooth(trav: np.ndarray, cells: np.ndarray, resolution: float, max_seg_m: float = 1.0) -> np.ndarray:
    k = cells.shape[0]
    if k <= 2:
        return np.arange(k)
    pts = cells.astype(np.float64)
    keep = [0]
    i = 0
    window = max(4, int(math.ceil(4.0 * max_seg_m / resolution)))
    while i < k - 1:
        hi = min(k - 1, i + window)
        ok = reference_clear(trav, pts[i], pts[i + 1 : hi + 1])
        ok[0] = True
        j = i + 1 + int(np.flatnonzero(ok)[-1])
        keep.append(j)
        i = j
    return np.asarray(keep, dtype=np.int64)


def random_grid(rng: np.random.Generator, h: int, w: int, density: float) -> np.ndarray:
    """Random blocks and speckle on an open grid, sometimes with a wall (disconnected parts)."""
    trav = rng.random((h, w)) >= density
    for _ in range(int(rng.integers(0, 6))):
        r, c = int(rng.integers(0, h)), int(rng.integers(0, w))
        trav[r : r + int(rng.integers(2, 8)), c : c + int(rng.integers(2, 8))] = False
    if rng.random() < 0.3:
        trav[:, int(rng.integers(1, w - 1))] = False
    return trav


@pytest.mark.parametrize("seed", range(40))
def test_astar_matches_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(8, 40)), int(rng.integers(8, 40))
    trav = random_grid(rng, h, w, float(rng.choice([0.0, 0.05, 0.15, 0.3])))
    for _ in range(12):
        # starts anywhere (snapping, off-grid-adjacent cells), goals mostly traversable
        start = (int(rng.integers(0, h)), int(rng.integers(0, w)))
        free = np.argwhere(trav)
        if free.size and rng.random() < 0.85:
            goal = tuple(int(v) for v in free[int(rng.integers(0, len(free)))])
        else:
            goal = (int(rng.integers(-1, h + 1)), int(rng.integers(-1, w + 1)))
        res = float(rng.choice([RES, 0.05, 0.1]))
        want = reference_astar(trav, start, goal, res)  # type: ignore[arg-type]
        got = astar(trav, start, goal, res)  # type: ignore[arg-type]
        if want is None:
            assert got is None
        else:
            assert got is not None
            assert got[0] == want[0]
            assert got[1] == want[1]  # bit-identical length


def test_astar_matches_reference_on_an_open_grid_with_a_partial_box() -> None:
    # a traversable set that does not touch the grid's border (the fast version crops)
    trav = np.zeros((30, 30), dtype=bool)
    trav[5:25, 3:27] = True
    trav[10:20, 14] = False
    for start, goal in [((6, 4), (24, 26)), ((2, 2), (20, 20)), ((15, 10), (15, 20)), ((24, 3), (5, 26))]:
        assert astar(trav, start, goal, RES) == reference_astar(trav, start, goal, RES)


@pytest.mark.parametrize("seed", range(25))
def test_astar_on_a_grid_with_cells_taken_out_matches_reference(seed: int) -> None:
    # detour's grids: the cached grid with discs taken out, searched with its SearchGrid
    rng = np.random.default_rng(500 + seed)
    h, w = int(rng.integers(10, 50)), int(rng.integers(10, 50))
    trav0 = random_grid(rng, h, w, float(rng.choice([0.0, 0.05, 0.15])))
    base = search_grid(trav0)
    if base is None:
        return
    for _ in range(6):
        trav = trav0.copy()
        for _disc in range(int(rng.integers(0, 4))):
            r, c, k = int(rng.integers(0, h)), int(rng.integers(0, w)), int(rng.integers(0, 4))
            rr, cc = np.ogrid[:h, :w]
            trav[(rr - r) ** 2 + (cc - c) ** 2 <= k * k] = False
        grid = base.without(trav0, trav)
        r0, r1, c0, c1 = grid.box
        assert np.array_equal(grid.masks, _move_masks(trav[r0:r1, c0:c1]))
        free = np.argwhere(trav)
        if free.size == 0:
            continue
        for _q in range(4):
            start = (int(rng.integers(0, h)), int(rng.integers(0, w)))
            goal = tuple(int(v) for v in free[int(rng.integers(0, len(free)))])
            assert astar(trav, start, goal, RES, grid) == reference_astar(trav, start, goal, RES)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", range(10))
def test_paths_pulled_together_match_one_by_one(seed: int) -> None:
    # build_context string-pulls its candidates' paths in one batch (smooth_paths)
    rng = np.random.default_rng(2000 + seed)
    h, w = int(rng.integers(20, 70)), int(rng.integers(20, 70))
    trav = random_grid(rng, h, w, float(rng.choice([0.0, 0.05, 0.1])))
    free = np.argwhere(trav)
    if free.size == 0:
        return
    paths: list[np.ndarray] = []
    trees: list[dict[tuple[int, int], int] | None] = []
    memos: list[dict[tuple[int, int], int]] = [{}, {}]
    for m in range(2):
        src = tuple(int(v) for v in free[int(rng.integers(0, len(free)))])
        _dist, pred = distance_field(trav, src, RES)  # type: ignore[arg-type]
        for g in free[rng.integers(0, len(free), size=12)]:
            paths.append(np.array(extract_path(pred, src, (int(g[0]), int(g[1]))), dtype=np.int64).reshape(-1, 2))  # type: ignore[arg-type]
            trees.append(memos[m] if rng.random() < 0.8 else None)
    paths.append(np.array([[-1, 0], [0, 0], [0, 1], [1, 2], [2, 2], [3, 3]], dtype=np.int64))  # leaves the grid
    trees.append(None)
    want = [reference_smooth(trav, p, RES, 0.5) for p in paths]
    for _twice in range(2):  # the second time with the memos filled
        got = smooth_paths(trav, paths, RES, 0.5, trees)
        assert all(np.array_equal(g, x) for g, x in zip(got, want, strict=True))
    grid = np.where(trav, FREE, OCCUPIED).astype(np.int8)
    occ = OccupancyMap(0.0, 0.0, RES, frozen_array(grid), frozen_array(np.zeros(grid.shape, dtype=np.uint8)))
    assert paths_waypoints(occ, trav, paths) == [path_waypoints(occ, trav, p) for p in paths]


@pytest.mark.parametrize("seed", range(25))
def test_smooth_path_matches_reference(seed: int) -> None:
    rng = np.random.default_rng(1000 + seed)
    h, w = int(rng.integers(15, 60)), int(rng.integers(15, 60))
    trav = random_grid(rng, h, w, float(rng.choice([0.0, 0.05, 0.1])))
    free = np.argwhere(trav)
    if free.size == 0:
        return
    src = tuple(int(v) for v in free[int(rng.integers(0, len(free)))])
    _dist, pred = distance_field(trav, src, RES)  # type: ignore[arg-type]
    tree: dict[tuple[int, int], int] = {}
    goals = free[rng.integers(0, len(free), size=15)]
    for g in goals:
        cells = np.array(extract_path(pred, src, (int(g[0]), int(g[1]))), dtype=np.int64).reshape(-1, 2)  # type: ignore[arg-type]
        seg = float(rng.choice([0.3, 0.5, 1.0]))
        want = reference_smooth(trav, cells, RES, seg)
        # without and with the shared memo (paths of one shortest-path tree, one max_seg)
        assert np.array_equal(smooth_path(trav, cells, RES, seg), want)
        if seg == 0.5:
            assert np.array_equal(smooth_path(trav, cells, RES, seg, tree=tree), want)
    # paths whose cells leave the grid (the bounds-checked sampler)
    cells = np.array([[-1, 0], [0, 0], [0, 1], [1, 2], [2, 2], [3, 3]], dtype=np.int64)
    assert np.array_equal(smooth_path(trav, cells, RES), reference_smooth(trav, cells, RES))
