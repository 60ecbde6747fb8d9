"""``Vis(xi)``, the visibility of a pose, for the gain ``G_i(f)`` of Eq. 3.

Eq. 3::

    U_i(f)   = ( U_{xi in Gamma_i(f)} Vis(xi) ) ∩ X_unk
    G_i(f)   = |U_i(f)| + eta |Vis(Gamma_i^end(f)) ∩ X_unk|
    E^tau_i  = w_d D̄^tau_i(f) + w_o Ō^tau_i(f) + w_b B^tau_i(f)
    P_i(f)   = w_u Ḡ_i(f) + max_tau E^tau_i(f) - w_a Ā_i(f) - w_h R̄_i(f)

``Vis(xi)`` is 2-D ray casting with the camera HFOV and range (``camera_fov``):
occupied cells block, unknown cells do not. Visibility is cast on cells ``vis_factor``
map cells wide (``VisGrid``); a coarse cell counts the fine unknown cells inside it, so
``|U|`` is in map cells. ``visibility`` casts many poses at once into a membership
matrix (``VisSets``) so that the size of a union of pose sets is one OR and one dot
product.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from engine.policies.config import ShortlistConfig
from engine.reducers.state import OCCUPIED, UNKNOWN, OccupancyMap, RobotState


@dataclass(frozen=True, eq=False)
class VisGrid:
    """The coarse visibility grid: blocking cells and fine-unknown counts per cell."""

    factor: int
    origin_x: float
    origin_y: float
    resolution: float
    blocked: np.ndarray
    weight: np.ndarray

    def codes(self) -> np.ndarray:
        """Flat uint8 per cell: bit 0 set where it blocks, bit 1 where it holds unknown map cells."""
        return (self.blocked.reshape(-1).view(np.uint8) | ((self.weight.reshape(-1) > 0).view(np.uint8) << 1)).astype(np.uint8)

    def count(self, cells: np.ndarray) -> float:
        """``|X ∩ X_unk|`` in map cells for sorted unique coarse indices ``cells``."""
        return float(self.weight.reshape(-1)[cells].sum()) if cells.size else 0.0


def vis_grid(occ: OccupancyMap, factor: int) -> VisGrid:
    """Coarse grid: a cell blocks if any of its map cells is occupied; weight = unknown count.

    The grid is padded up to a multiple of ``factor`` (padding neither blocks nor counts).
    Outside the known bounding box every map cell is unknown, so a coarse cell there
    blocks nothing and weighs its number of map cells; only the coarse cells that meet
    the box are reduced from the map (on a 48 m map a few metres of it are known early
    on, and reducing the whole grid was most of the cost).
    """
    h, w = occ.shape
    hc, wc = -(-h // factor), -(-w // factor)
    rows_in = np.minimum(factor, h - factor * np.arange(hc))
    cols_in = np.minimum(factor, w - factor * np.arange(wc))
    blocked = np.zeros((hc, wc), dtype=bool)
    weight = rows_in[:, None].astype(np.int64) * cols_in[None, :].astype(np.int64)
    r0, r1, c0, c1 = occ.known_bounds(margin=0)
    ra, rb = r0 // factor, -(-r1 // factor)
    ca, cb = c0 // factor, -(-c1 // factor)
    sub = occ.grid[ra * factor : rb * factor, ca * factor : cb * factor]
    hs, ws = (rb - ra) * factor, (cb - ca) * factor
    occd = np.zeros((hs, ws), dtype=bool)
    unk = np.zeros((hs, ws), dtype=np.int64)
    occd[: sub.shape[0], : sub.shape[1]] = sub == OCCUPIED
    unk[: sub.shape[0], : sub.shape[1]] = sub == UNKNOWN
    # any() and sum() over each factor x factor block as ORs and sums of strided slices
    # (exact; numpy's multi-axis reductions over the 4-d reshape were most of the cost)
    any_occ = occd[0::factor, 0::factor].copy()
    count = unk[0::factor, 0::factor].copy()
    for i in range(factor):
        for j in range(factor):
            if i or j:
                any_occ |= occd[i::factor, j::factor]
                count += unk[i::factor, j::factor]
    blocked[ra:rb, ca:cb] = any_occ
    weight[ra:rb, ca:cb] = count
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


#: ``(weight, first word, end word)`` of each weight class of ``pack_weighted``'s rows
WordClasses = tuple[tuple[int, int, int], ...]


def pack_weighted(member: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, WordClasses]:
    """The rows of ``member`` (bool, (n, U)) as packed uint64 bits, and their word classes.

    Column ``u`` weighs ``weight[u]`` (a non-negative integer: map cells). Columns are
    grouped by weight, each group starting on a word boundary, so that every word holds
    columns of one weight and the weighted size of a row, or of an OR of rows, is
    ``sum over classes of weight x popcount`` (``weighted_popcount``): exact integers, the
    same as the weighted sum of the bool row, on a few bits per column.
    """
    w = np.asarray(weight).reshape(-1).astype(np.int64)
    col = np.zeros(w.size, dtype=np.int64)
    classes: list[tuple[int, int, int]] = []
    word = 0
    for v in np.unique(w).tolist():
        at = np.flatnonzero(w == v)
        col[at] = word * 64 + np.arange(at.size)
        n = (at.size + 63) // 64
        if v > 0:
            classes.append((int(v), word, word + n))
        word += n
    out = np.zeros((member.shape[0], max(1, word) * 64), dtype=bool)
    out[:, col] = member
    return np.packbits(out, axis=1, bitorder="little").view(np.uint64), tuple(classes)


def weighted_popcount(words: np.ndarray, classes: WordClasses) -> np.ndarray:
    """Weighted number of set bits per row of ``words`` (see ``pack_weighted``), as float64."""
    counts = np.bitwise_count(words)
    total = np.zeros(words.shape[:-1], dtype=np.int64)
    for v, a, b in classes:
        total += v * counts[..., a:b].sum(axis=-1, dtype=np.int64)
    return total.astype(np.float64)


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
    # sample cells (int32: a few hundred thousand per plan, and half the memory traffic);
    # pr + sin * t and floor as before, computed in place in one float buffer
    f = np.sin(ang)[:, :, None] * t
    f += pr[:, None, None]
    np.floor(f, out=f)
    rows = f.astype(np.int32)
    np.multiply(np.cos(ang)[:, :, None], t, out=f)
    f += pc[:, None, None]
    np.floor(f, out=f)
    cols = f.astype(np.int32)
    inb = (rows >= 0) & (rows < hc) & (cols >= 0) & (cols < wc)
    rows *= wc
    rows += cols
    flat = rows
    flat[~inb] = 0
    # one gather for both per-cell facts: bit 0 blocks, bit 1 holds unknown map cells
    code = vis.codes()[flat]
    blk = ~inb
    blk |= (code & 1).view(bool)
    # a sample is seen when no sample before it on its ray blocks (the first block is seen)
    first = np.where(blk.any(axis=2), blk.argmax(axis=2), steps)
    seen = np.arange(steps)[None, None, :] <= first[:, :, None]
    seen &= inb
    seen &= (code >> 1).view(bool)
    pid = np.broadcast_to(np.arange(poses.shape[0], dtype=np.int64)[:, None, None], seen.shape)[seen]
    cells = flat[seen]
    mark = np.zeros(hc * wc, dtype=bool)
    mark[cells] = True
    universe = np.flatnonzero(mark)
    col = np.cumsum(mark, dtype=np.int32)
    col -= 1
    member = np.zeros((poses.shape[0], universe.size), dtype=bool)
    member.reshape(-1)[pid * universe.size + col[cells]] = True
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
