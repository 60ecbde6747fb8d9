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

import numpy as np

from engine.events.base import CameraIntrinsics, Pose
from engine.reducers.geometry import backproject, camera_pose, column_headings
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
    """Update writable ``grid`` and ``seen_by`` in place with one depth image."""
    pts, pix = backproject(depth_mm, camera, pose)
    res = occ.resolution
    width = camera.width
    eye = camera_pose(pose, camera)  # free rays start at the optical centre
    hx = pts[:, 0] - eye.x
    hy = pts[:, 1] - eye.y
    horiz = np.hypot(hx, hy)
    is_obst = (pts[:, 2] >= rules.obstacle_z_min_m) & (pts[:, 2] <= rules.obstacle_z_max_m)
    cols = pix[:, 1]
    far = np.zeros(width)
    np.maximum.at(far, cols, horiz)
    near_obst = np.full(width, np.inf)
    if is_obst.any():
        np.minimum.at(near_obst, cols[is_obst], horiz[is_obst])
    reach = np.where(np.isfinite(near_obst), near_obst - 0.5 * res, far)
    # free rays, sampled at half a cell
    heads = column_headings(camera, pose)
    n_steps = int(math.ceil(max(float(reach.max(initial=0.0)), 0.0) / (0.5 * res))) + 1
    t = np.arange(n_steps) * (0.5 * res)
    keep = t[None, :] <= reach[:, None]
    rx = eye.x + np.cos(heads)[:, None] * t[None, :]
    ry = eye.y + np.sin(heads)[:, None] * t[None, :]
    fr = np.floor((ry[keep] - occ.origin_y) / res).astype(np.int64)
    fc = np.floor((rx[keep] - occ.origin_x) / res).astype(np.int64)
    h, w = grid.shape
    ok = (fr >= 0) & (fr < h) & (fc >= 0) & (fc < w)
    fr, fc = fr[ok], fc[ok]
    bit = np.uint8(1 << (robot_bit % 8))
    free_cells = grid[fr, fc] == UNKNOWN
    grid[fr[free_cells], fc[free_cells]] = FREE
    seen_by[fr, fc] |= bit
    # obstacles
    if is_obst.any():
        orow = np.floor((pts[is_obst, 1] - occ.origin_y) / res).astype(np.int64)
        ocol = np.floor((pts[is_obst, 0] - occ.origin_x) / res).astype(np.int64)
        ok = (orow >= 0) & (orow < h) & (ocol >= 0) & (ocol < w)
        grid[orow[ok], ocol[ok]] = OCCUPIED
        seen_by[orow[ok], ocol[ok]] |= bit
    mark_robot_free(grid, occ, pose, rules.robot_free_radius_m)


def mark_robot_free(grid: np.ndarray, occ: OccupancyMap, pose: Pose, radius_m: float) -> None:
    """The robot's own footprint is known free space (it stands there)."""
    r0, c0 = occ.to_cell(pose.x, pose.y)
    k = int(math.ceil(radius_m / occ.resolution))
    h, w = grid.shape
    for dr in range(-k, k + 1):
        for dc in range(-k, k + 1):
            r, c = r0 + dr, c0 + dc
            if 0 <= r < h and 0 <= c < w and (dr * dr + dc * dc) * occ.resolution**2 <= radius_m**2:
                if grid[r, c] != OCCUPIED:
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
