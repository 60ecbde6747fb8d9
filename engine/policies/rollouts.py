"""Collision-truncated rollouts ``Gamma_i(f)`` of Eq. 3 (the poses ``Vis`` is cast from).

Eq. 3::

    U_i(f)   = ( U_{xi in Gamma_i(f)} Vis(xi) ) ∩ X_unk
    G_i(f)   = |U_i(f)| + eta |Vis(Gamma_i^end(f)) ∩ X_unk|
    E^tau_i  = w_d D̄^tau_i(f) + w_o Ō^tau_i(f) + w_b B^tau_i(f)
    P_i(f)   = w_u Ḡ_i(f) + max_tau E^tau_i(f) - w_a Ā_i(f) - w_h R̄_i(f)

``Gamma_i(f)``: ``rollout_samples`` poses along the last ``rollout_len_m`` of robot
``i``'s path to ``f`` (heading = local travel direction, ``rollouts_of``), plus the
terminal pose ``Gamma_i^end(f)`` reached by continuing ``rollout_extend_m`` past ``f``
along the frontier's outward normal, truncated before the first occupied cell
(``terminal_pose``). Paths come from a Dijkstra predecessor row (``walk_paths``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from engine.policies.config import ShortlistConfig
from engine.policies.frontiers import Frontier
from engine.reducers.state import OCCUPIED, OccupancyMap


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


def rollouts_of(occ: OccupancyMap, paths: Sequence[np.ndarray], goals: Sequence[Frontier], cfg: ShortlistConfig) -> list[list[tuple[float, float, float]]]:
    """The rollout poses of each path ``paths[i]`` (full-grid flat indices) to ``goals[i]``.

    A path's poses: ``rollout_samples`` arc positions ``s_k = max(0, L - len (1 - k/n))``
    (``L`` its length), each at the first cell whose running length reaches ``s_k``, heading
    from the first cell 0.3 m of arc before it (the goal's normal where the two coincide);
    a path of one cell stands at the goal, facing its normal.

    Why all at once: a plan rolls out a few dozen candidate paths, and one path at a time
    was mostly numpy's per-call overhead (``tests/policies/test_plan_terms_reference.py``
    keeps the one-path definition and checks every pose against it). The paths (full-grid flat indices) are padded to one
    length with their last cell, so a padded row's segment lengths are 0 and its
    running sums stay at the path's length (the same sequential sums as one row alone);
    ``searchsorted`` on a nondecreasing row is the count of its entries below the key,
    which the padding (equal to the length, above every key) does not change. The
    headings are ``math.atan2`` of the same differences, so every pose is the same float.
    """
    out: list[list[tuple[float, float, float]]] = [[] for _ in paths]
    long = [i for i, p in enumerate(paths) if p.size >= 2]
    for i, p in enumerate(paths):
        if p.size < 2:
            f = goals[i]
            out[i] = [(f.xy[0], f.xy[1], math.atan2(f.normal[1], f.normal[0]))]
    if not long:
        return out
    sizes = np.array([paths[i].size for i in long], dtype=np.int64)
    width = int(sizes.max())
    flat = np.empty((len(long), width), dtype=np.int64)
    for row, i in enumerate(long):
        p = paths[i]
        flat[row, : p.size] = p
        flat[row, p.size :] = p[-1]
    w = occ.shape[1]
    xs = occ.origin_x + (flat % w + 0.5) * occ.resolution
    ys = occ.origin_y + (flat // w + 0.5) * occ.resolution
    cum = np.zeros((len(long), width))
    np.cumsum(np.hypot(np.diff(xs, axis=1), np.diff(ys, axis=1)), axis=1, out=cum[:, 1:])
    total = cum[:, -1]
    ns = cfg.rollout_samples
    s = np.maximum(0.0, total[:, None] - np.array([cfg.rollout_len_m * (1.0 - k / ns) for k in range(1, ns + 1)])[None, :])
    at = (cum[:, None, :] < (s - 1e-9)[:, :, None]).sum(axis=2)
    back = (cum[:, None, :] < ((s - 0.3) - 1e-9)[:, :, None]).sum(axis=2)
    last = sizes - 1
    ii = np.minimum(at, last[:, None])
    jj = np.where(ii > 0, np.minimum(np.maximum(0, back), ii - 1), 0)
    rows = np.arange(len(long))[:, None]
    xi, yi = xs[rows, ii].tolist(), ys[rows, ii].tolist()
    dxs, dys = (xs[rows, ii] - xs[rows, jj]).tolist(), (ys[rows, ii] - ys[rows, jj]).tolist()
    for row, i in enumerate(long):
        f = goals[i]
        poses = []
        for k in range(ns):
            dx, dy = dxs[row][k], dys[row][k]
            yaw = math.atan2(dy, dx) if (dx or dy) else math.atan2(f.normal[1], f.normal[0])
            poses.append((xi[row][k], yi[row][k], yaw))
        out[i] = poses
    return out


def walk_paths(pred: np.ndarray, goals: np.ndarray, source: int) -> list[np.ndarray]:
    """Node paths source -> goal for each goal node from a csgraph predecessor row.

    An unreachable goal (no predecessor, not the source) gets an empty path. Paths of one
    tree share their beginnings, so each goal is walked up only until a node of a path
    already built, whose prefix it takes over: the work is the size of the subtree the
    goals span, not the sum of their path lengths (plain Python over a list: the walks
    are a few thousand steps, where per-step numpy calls cost more than the steps).
    """
    parent = pred.tolist()
    on_path: dict[int, tuple[list[int], int]] = {}  # node -> (a built path holding it, its index there)
    out: list[np.ndarray] = []
    for g in np.asarray(goals, dtype=np.int64).tolist():
        if g != source and parent[g] < 0:
            out.append(np.zeros(0, dtype=np.int64))
            continue
        up: list[int] = []
        cur = g
        while cur != source and cur not in on_path:
            up.append(cur)
            cur = parent[cur]
        if cur == source:
            path = [source]
        else:
            held, i = on_path[cur]
            path = held[: i + 1]
        up.reverse()
        first_new = len(path)
        path += up
        for i in range(first_new, len(path)):
            on_path[path[i]] = (path, i)
        out.append(np.array(path, dtype=np.int64))
    return out
