"""Collision-truncated rollouts ``Gamma_i(f)`` of Eq. 3 (the poses ``Vis`` is cast from).

Eq. 3::

    U_i(f)   = ( U_{xi in Gamma_i(f)} Vis(xi) ) ∩ X_unk
    G_i(f)   = |U_i(f)| + eta |Vis(Gamma_i^end(f)) ∩ X_unk|
    E^tau_i  = w_d D̄^tau_i(f) + w_o Ō^tau_i(f) + w_b B^tau_i(f)
    P_i(f)   = w_u Ḡ_i(f) + max_tau E^tau_i(f) - w_a Ā_i(f) - w_h R̄_i(f)

``Gamma_i(f)``: ``rollout_samples`` poses along the last ``rollout_len_m`` of robot
``i``'s path to ``f`` (heading = local travel direction, ``rollout_poses``), plus the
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


def rollout_poses(xy: np.ndarray, f: Frontier, cfg: ShortlistConfig) -> list[tuple[float, float, float]]:
    """Poses sampled along the last ``rollout_len_m`` of the path ``xy`` (K, 2) to ``f``."""
    if xy.shape[0] < 2:
        return [(f.xy[0], f.xy[1], math.atan2(f.normal[1], f.normal[0]))]
    seg = np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1]))
    cum = np.concatenate(([0.0], np.cumsum(seg)))
    total = float(cum[-1])
    out = []
    ns = cfg.rollout_samples
    # the arc positions of all samples, then both lookups in one searchsorted each (the
    # same float expressions elementwise as one sample at a time, so the same indices)
    s = [max(0.0, total - cfg.rollout_len_m * (1.0 - k / ns)) for k in range(1, ns + 1)]
    keys = np.array([[v - 1e-9 for v in s], [v - 0.3 - 1e-9 for v in s]])
    found = np.searchsorted(cum, keys.reshape(-1)).tolist()
    last = xy.shape[0] - 1
    pts = xy.tolist()
    for k in range(ns):
        i = min(found[k], last)
        j = max(0, found[ns + k])
        j = min(j, i - 1) if i > 0 else 0
        dx, dy = pts[i][0] - pts[j][0], pts[i][1] - pts[j][1]
        yaw = math.atan2(dy, dx) if (dx or dy) else math.atan2(f.normal[1], f.normal[0])
        out.append((pts[i][0], pts[i][1], yaw))
    return out


def rollouts_of(occ: OccupancyMap, paths: Sequence[np.ndarray], goals: Sequence[Frontier], cfg: ShortlistConfig) -> list[list[tuple[float, float, float]]]:
    """``rollout_poses(path_xy(occ, paths[i]), goals[i], cfg)`` for every ``i``, in one numpy pass.

    Why: a plan rolls out a few dozen candidate paths, and one path at a time was mostly
    numpy's per-call overhead. The paths (full-grid flat indices) are padded to one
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


def path_xy(occ: OccupancyMap, flat: np.ndarray) -> np.ndarray:
    """Cell centres (K, 2) of full-grid flat indices."""
    w = occ.shape[1]
    return np.stack([occ.origin_x + (flat % w + 0.5) * occ.resolution, occ.origin_y + (flat // w + 0.5) * occ.resolution], axis=1)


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
