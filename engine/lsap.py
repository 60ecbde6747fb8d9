"""Minimum-cost assignment of a small rectangular cost matrix (the final Hungarian step).

Why not ``scipy.optimize.linear_sum_assignment``: importing ``scipy.optimize`` takes
about 0.4 s here, paid by every run, bench worker and what-if fork at its first target
assignment (a fork of a late tick reaches it on its first decision, issue 12), while the
matrices are robots x verified tasks, a few dozen entries. This is the same algorithm
scipy uses: the shortest augmenting path method in the form of Crouse (DF Crouse, "On
implementing 2D rectangular assignment algorithms", IEEE Trans. Aerospace and
Electronic Systems 52(4), 2016, pp. 1685-1686), with the same order of operations and
the same tie-breaking, so it returns exactly scipy's assignment, ties included
(``tests/core/test_lsap.py`` checks that against scipy). Like scipy's, it solves the
matrix as given: shifting it to non-negative entries first would round some entries and
break some ties the other way.

Tie-breaking, which decides between equally cheap assignments:
- columns are scanned from the highest index down (a constant matrix gives the identity);
- among columns at the same reduced path cost, an unassigned one wins (it ends the path);
- a scanned column leaves the scan list by swapping in its last entry.
"""

from __future__ import annotations

import math

import numpy as np


def linear_sum_assignment(cost: np.ndarray) -> tuple[list[int], list[int]]:
    """``(rows, cols)`` of a minimum-cost assignment of the 2-D ``cost`` matrix, rows
    ascending, ``min(n_rows, n_cols)`` pairs. Entries must be finite (callers map the
    unreachable to a large finite cost)."""
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 2:
        raise ValueError(f"cost must be a 2-D matrix, not {c.ndim}-D")
    if c.size == 0:
        return [], []
    if not np.isfinite(c).all():
        raise ValueError("cost matrix entries must be finite")
    transposed = c.shape[1] < c.shape[0]  # the method wants at least as many columns as rows
    if transposed:
        c = c.T
    nr, nc = c.shape
    col4row = _solve(c.tolist(), nr, nc)
    if not transposed:
        return list(range(nr)), col4row
    # back in the caller's orientation: the original rows (our columns) in order
    order = sorted(range(nr), key=lambda i: col4row[i])
    return [col4row[i] for i in order], order


def _solve(cost: list[list[float]], nr: int, nc: int) -> list[int]:
    """The column of each row (``nr <= nc``): one shortest augmenting path per row."""
    u = [0.0] * nr  # row duals
    v = [0.0] * nc  # column duals
    col4row = [-1] * nr
    row4col = [-1] * nc
    path = [-1] * nc
    for cur in range(nr):
        sink, min_val, dist, rows_seen, cols_seen = _augmenting_path(cost, u, v, path, row4col, cur, nc)
        # dual update: the reduced costs of the tree stay non-negative
        u[cur] += min_val
        for i in rows_seen:
            if i != cur:
                u[i] += min_val - dist[col4row[i]]
        for j in cols_seen:
            v[j] -= min_val - dist[j]
        # flip the path's assignments, from the sink back to the current row
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            col4row[i], j = j, col4row[i]
            if i == cur:
                break
    return col4row


def _augmenting_path(
    cost: list[list[float]], u: list[float], v: list[float], path: list[int], row4col: list[int], i: int, nc: int
) -> tuple[int, float, list[float], list[int], list[int]]:
    """Dijkstra over reduced costs from row ``i`` to the nearest unassigned column:
    ``(sink, its path cost, every column's path cost, rows reached, columns reached)``."""
    remaining = list(range(nc - 1, -1, -1))
    dist = [math.inf] * nc
    rows_seen: list[int] = []
    cols_seen: list[int] = []
    min_val = 0.0
    while True:
        rows_seen.append(i)
        ci, ui = cost[i], u[i]
        lowest = math.inf
        index = -1
        for it, j in enumerate(remaining):
            r = min_val + ci[j] - ui - v[j]
            if r < dist[j]:
                path[j] = i
                dist[j] = r
            if dist[j] < lowest or (dist[j] == lowest and row4col[j] == -1):
                lowest = dist[j]
                index = it
        min_val = lowest
        j = remaining[index]
        cols_seen.append(j)
        remaining[index] = remaining[-1]
        remaining.pop()
        if row4col[j] == -1:
            return j, min_val, dist, rows_seen, cols_seen
        i = row4col[j]
