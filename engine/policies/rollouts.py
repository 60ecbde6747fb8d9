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


def walk_paths(pred: np.ndarray, goals: np.ndarray, source: int) -> list[np.ndarray]:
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
