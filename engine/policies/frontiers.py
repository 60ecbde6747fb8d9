"""Exploration goals ``f`` of Eq. 3: frontier segments, complementary viewpoints, cover points.

Eq. 3::

    U_i(f)   = ( U_{xi in Gamma_i(f)} Vis(xi) ) ∩ X_unk
    G_i(f)   = |U_i(f)| + eta |Vis(Gamma_i^end(f)) ∩ X_unk|
    E^tau_i  = w_d D̄^tau_i(f) + w_o Ō^tau_i(f) + w_b B^tau_i(f)
    P_i(f)   = w_u Ḡ_i(f) + max_tau E^tau_i(f) - w_a Ā_i(f) - w_h R̄_i(f)

This module only says *where* ``f`` can be; the rollouts ``Gamma_i(f)`` are in
``engine.policies.rollouts``, ``Vis`` in ``engine.policies.visibility`` and the terms and
the shortlist ``P_i(f)`` in ``engine.policies.shortlists``.

* Frontiers: known free cells 8-adjacent to unknown, 8-connected components, split into
  tiles ``frontier_segment_m`` wide (a long frontier offers several distinct goals),
  segments smaller than ``min_frontier_cells`` dropped, the largest ``max_frontiers``
  kept; representative = the segment's traversable cell closest to its centroid.
  Enclosed unknown pockets are not frontiers (``open_unknown``) and a segment at a goal
  some robot already reached is dropped. Each carries its outward normal (towards the
  unknown cells around it), along which ``Gamma^end(f)`` continues.
* Complementary viewpoints of UNCERTAIN hypotheses (``view_points``) and, once neither
  is left, cover points far from every topology node (``cover_points``) are goals of
  the same type (``Frontier.kind``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from engine.policies.config import ShortlistConfig
from engine.policies.field import instance_xy
from engine.policies.planning import Cell, snap_to_traversable, wrap_angle
from engine.policies.raster import dilate8, label
from engine.reducers.state import FREE, OCCUPIED, UNKNOWN, MissionState, OccupancyMap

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


def frontier_mask(grid: np.ndarray, unknown: np.ndarray | None = None) -> np.ndarray:
    """Known free cells 8-adjacent to an unknown cell (``unknown`` overrides ``grid == UNKNOWN``)."""
    unknown = grid == UNKNOWN if unknown is None else unknown
    near = dilate8(unknown)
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
    lab, n = label(unknown, 4)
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
    labels, n = label(frontier_mask(grid, unknown), 8)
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


def stranded_targets(state: MissionState, cfg: ShortlistConfig) -> list[int]:
    """Instances of *verified* tasks no robot holds (``cfg.view_stranded``).

    Exploration runs after the targets stage has assigned every verified task it could
    (Hungarian, ``engine.policies.targets``), so a task still verified here had no
    reachable approach pose: the floor around its target is not yet known free (it
    was seen from across a room, and the robots' exploration goals lead elsewhere: in
    a large home they may never come back). Such a target is looked at like an
    UNCERTAIN one, from any bearing, until the map offers an approach.
    """
    if not cfg.view_stranded:
        return []
    return [t.instance for t in state.tasks if t.status == "verified" and t.instance is not None and t.instance in state.instances]


def view_points(
    state: MissionState, trav: np.ndarray, cfg: ShortlistConfig, visited: Sequence[tuple[float, float]], first_id: int
) -> tuple[Frontier, ...]:
    """Complementary viewpoints for the UNCERTAIN hypotheses of open tasks (Sec. III-E),
    and for verified targets no robot could be sent to (:func:`stranded_targets`).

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
    targets: list[tuple[int, list[float]]] = []
    for h in sorted(state.hypotheses, key=lambda h: h.key):
        if h.status != "uncertain" or h.task not in open_tasks or h.target_id not in state.instances:
            continue
        tx, ty = instance_xy(state, h.target_id)
        bearings = []
        for node_id, _yaw in h.sectors:
            if 0 <= node_id < len(state.topology.nodes):
                p = state.topology.nodes[node_id].pose
                bearings.append(math.atan2(p.y - ty, p.x - tx))
        targets.append((h.target_id, bearings))
    targets += [(i, []) for i in stranded_targets(state, cfg)]
    for target_id, bearings in targets:
        tx, ty = instance_xy(state, target_id)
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
