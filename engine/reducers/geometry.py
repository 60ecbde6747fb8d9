"""Back-projection of depth images into the map frame (pure numpy).

Conventions (shared with every adapter): the camera is level at ``camera.height_m``
above the floor, looking along the robot's yaw; pixel ``(u, v)`` has its centre at
``(u + 0.5, v + 0.5)``; depth is camera-z (not range) in millimetres, 0 = no return.
"""

from __future__ import annotations

import math

import numpy as np

from engine.events.base import CameraIntrinsics, Pose


def pixel_rays(camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel (x/z, y/z) slopes in the camera frame (right, down), shape (H, W)."""
    u = (np.arange(camera.width, dtype=np.float64) + 0.5 - camera.cx) / camera.fx
    v = (np.arange(camera.height, dtype=np.float64) + 0.5 - camera.cy) / camera.fy
    return np.broadcast_to(u[None, :], (camera.height, camera.width)), np.broadcast_to(v[:, None], (camera.height, camera.width))


def backproject(
    depth_mm: np.ndarray, camera: CameraIntrinsics, pose: Pose, mask: np.ndarray | None = None, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Map-frame points (K, 3) of valid depth pixels, and their (row, col) pixel indices (K, 2).

    ``mask`` selects pixels (e.g. one instance); ``stride`` subsamples rows and columns.
    """
    sx, sy = pixel_rays(camera)
    d = depth_mm[::stride, ::stride].astype(np.float64) / 1000.0
    sx = sx[::stride, ::stride]
    sy = sy[::stride, ::stride]
    valid = d > 0.0
    if mask is not None:
        valid &= mask[::stride, ::stride]
    rows, cols = np.nonzero(valid)
    z = d[rows, cols]
    xc = sx[rows, cols] * z
    yc = sy[rows, cols] * z
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    wx = pose.x + z * c + xc * s
    wy = pose.y + z * s - xc * c
    wz = camera.height_m - yc
    pts = np.stack([wx, wy, wz], axis=1)
    return pts, np.stack([rows * stride, cols * stride], axis=1)


def column_headings(camera: CameraIntrinsics, pose: Pose) -> np.ndarray:
    """Map-frame heading of each image column's vertical plane, shape (W,)."""
    u = (np.arange(camera.width, dtype=np.float64) + 0.5 - camera.cx) / camera.fx
    return pose.yaw - np.arctan(u)
