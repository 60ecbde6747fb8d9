"""Folding depth into the shared occupancy map ``M_geo`` (0.075 m cells).

Per image column we know the horizontal distance to the nearest obstacle (a depth
point between ``OBSTACLE_Z_MIN`` and ``OBSTACLE_Z_MAX``, the band a 0.18 m-radius robot
can hit) and to the farthest floor return. Cells of obstacle points become occupied;
cells on the column's ray up to the nearest obstacle (or the farthest return when the
column saw none) become free. Occupied cells are never cleared by a later free ray:
the scenes are static and a missed obstacle is worse than a missed free cell.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np

from engine.events.base import CameraIntrinsics, Pose
from engine.reducers.geometry import backproject_xyz, camera_pose, column_headings
from engine.reducers.rules import FoldRules
from engine.reducers.state import FREE, OCCUPIED, UNKNOWN, OccupancyMap, frozen_array


def fold_depth(
    grid: np.ndarray,
    seen_by: np.ndarray,
    occ: OccupancyMap,
    depth_mm: np.ndarray,
    camera: CameraIntrinsics,
    pose: Pose,
    robot_bit: int,
    rules: FoldRules,
) -> None:
    """Update writable ``grid`` and ``seen_by`` in place with one depth image.

    Runs for every frame of every robot (a sixth of a bench tick, issue 12), so it works
    on whole-image and flat-grid arrays; every number is the one the per-point version
    computed (maxima and minima are exact; the same elementwise float operations).
    """
    if not (grid.flags.c_contiguous and seen_by.flags.c_contiguous):
        raise ValueError("fold_depth writes through flat views: grid and seen_by must be C-contiguous")
    b = backproject_xyz(depth_mm, camera, pose)
    res = occ.resolution
    eye = camera_pose(pose, camera)  # free rays start at the optical centre
    horiz = np.hypot(b.x - eye.x, b.y - eye.y)
    is_obst = (b.z >= rules.obstacle_z_min_m) & (b.z <= rules.obstacle_z_max_m)
    any_obst = bool(is_obst.any())
    # per column: the farthest return, and the nearest obstacle (a max / min over the
    # image's rows, on an image holding each pixel's horizontal distance)
    plane = np.zeros(b.valid.shape)  # distances are >= 0: an empty pixel never wins a max
    plane[b.valid] = horiz
    far = plane.max(axis=0, initial=0.0)
    near_obst = np.full(camera.width, np.inf)
    if any_obst:
        plane.fill(np.inf)
        plane[b.rows[is_obst], b.cols[is_obst]] = horiz[is_obst]
        near_obst = plane.min(axis=0)
    reach = np.where(np.isfinite(near_obst), near_obst - 0.5 * res, far)
    # free rays, sampled at half a cell
    heads = column_headings(camera, pose)
    n_steps = int(math.ceil(max(float(reach.max(initial=0.0)), 0.0) / (0.5 * res))) + 1
    t = np.arange(n_steps) * (0.5 * res)
    keep = t[None, :] <= reach[:, None]
    rx = eye.x + np.cos(heads)[:, None] * t[None, :]
    ry = eye.y + np.sin(heads)[:, None] * t[None, :]
    h, w = grid.shape
    cells = _cells(ry[keep], rx[keep], occ, h, w)
    flat_grid, flat_seen = grid.reshape(-1), seen_by.reshape(-1)  # views: the caller's arrays are contiguous
    bit = np.uint8(1 << (robot_bit % 8))
    free_cells = cells[flat_grid[cells] == UNKNOWN]
    flat_grid[free_cells] = FREE
    flat_seen[cells] |= bit
    # obstacles
    if any_obst:
        cells = _cells(b.y[is_obst], b.x[is_obst], occ, h, w)
        flat_grid[cells] = OCCUPIED
        flat_seen[cells] |= bit
    mark_robot_free(grid, occ, pose, rules.robot_free_radius_m)


def _cells(y: np.ndarray, x: np.ndarray, occ: OccupancyMap, h: int, w: int) -> np.ndarray:
    """Flat indices (row * w + col) of the cells holding map points, those off the grid dropped."""
    fr = np.floor((y - occ.origin_y) / occ.resolution).astype(np.int64)
    fc = np.floor((x - occ.origin_x) / occ.resolution).astype(np.int64)
    ok = (fr >= 0) & (fr < h) & (fc >= 0) & (fc < w)
    return fr[ok] * w + fc[ok]


@cache
def _disc(k: int, resolution: float, radius_m: float) -> tuple[tuple[int, int], ...]:
    """The (row, col) offsets of the cells within ``radius_m`` of a cell's centre (the
    footprint test of :func:`mark_robot_free`, evaluated once per size)."""
    return tuple(
        (dr, dc) for dr in range(-k, k + 1) for dc in range(-k, k + 1) if (dr * dr + dc * dc) * resolution**2 <= radius_m**2
    )


def mark_robot_free(grid: np.ndarray, occ: OccupancyMap, pose: Pose, radius_m: float) -> None:
    """The robot's own footprint is known free space (it stands there)."""
    r0, c0 = occ.to_cell(pose.x, pose.y)
    k = int(math.ceil(radius_m / occ.resolution))
    h, w = grid.shape
    for dr, dc in _disc(k, occ.resolution, radius_m):
        r, c = r0 + dr, c0 + dc
        if 0 <= r < h and 0 <= c < w and grid[r, c] != OCCUPIED:
            grid[r, c] = FREE


def fold_frames(
    occ: OccupancyMap,
    frames: list[tuple[np.ndarray, CameraIntrinsics, Pose]],
    robot_bit: int,
    rules: FoldRules,
) -> OccupancyMap:
    """A new map with every (depth, camera, pose) folded in; the input is untouched."""
    grid = occ.grid.copy()
    seen = occ.seen_by.copy()
    for depth, camera, pose in frames:
        fold_depth(grid, seen, occ, depth, camera, pose, robot_bit, rules)
    return replace(occ, grid=frozen_array(grid), seen_by=frozen_array(seen))
