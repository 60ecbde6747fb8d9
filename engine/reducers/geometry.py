"""Back-projection of depth images into the map frame (pure numpy).

Conventions (shared with every adapter): pixel ``(u, v)`` has its centre at ``(u, v)``
(ROS/OpenCV); the camera sits where :class:`~engine.events.base.CameraIntrinsics` says
on its robot (by default level at ``camera.height_m`` above the robot's origin, looking
along its yaw); depth is camera-z (not range) in millimetres, 0 = no return.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from engine.events.base import CameraIntrinsics, Pose


def camera_pose(pose: Pose, camera: CameraIntrinsics) -> Pose:
    """The optical centre's planar pose in the map: the robot's pose moved by the mounting."""
    if camera.forward_m == 0.0 and camera.left_m == 0.0 and camera.yaw == 0.0:
        return pose
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    return Pose(x=pose.x + camera.forward_m * c - camera.left_m * s, y=pose.y + camera.forward_m * s + camera.left_m * c,
                yaw=math.atan2(math.sin(pose.yaw + camera.yaw), math.cos(pose.yaw + camera.yaw)))


def pixel_rays(camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel (x/z, y/z) slopes in the camera frame (right, down), shape (H, W)."""
    u = (np.arange(camera.width, dtype=np.float64) - camera.cx) / camera.fx
    v = (np.arange(camera.height, dtype=np.float64) - camera.cy) / camera.fy
    return np.broadcast_to(u[None, :], (camera.height, camera.width)), np.broadcast_to(v[:, None], (camera.height, camera.width))


def backproject(
    depth_mm: np.ndarray, camera: CameraIntrinsics, pose: Pose, mask: np.ndarray | None = None, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Map-frame points (K, 3) of valid depth pixels, and their (row, col) pixel indices (K, 2).

    ``pose`` is the robot's; the camera's mounting (:func:`camera_pose`, ``pitch``) is
    applied here. ``mask`` selects pixels (e.g. one instance); ``stride`` subsamples rows
    and columns.
    """
    b = backproject_xyz(depth_mm, camera, pose, mask, stride)
    return np.stack([b.x, b.y, b.z], axis=1), np.stack([b.rows * stride, b.cols * stride], axis=1)


class BackProjected(NamedTuple):
    """:func:`backproject`'s points as contiguous coordinate arrays, with their pixels.

    ``rows`` and ``cols`` index the strided image (multiply by the stride for the
    full one); the points come in row-major pixel order, as ``np.nonzero`` gives them.
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    #: the strided image's valid pixels (``depth > 0`` and the mask), shape (H', W')
    valid: np.ndarray


def backproject_xyz(
    depth_mm: np.ndarray, camera: CameraIntrinsics, pose: Pose, mask: np.ndarray | None = None, stride: int = 1
) -> BackProjected:
    """The numbers of :func:`backproject`, without stacking them (callers that read one
    coordinate at a time skip a copy and strided reads).

    A pixel's ray slopes depend on its column (x) and its row (y) only, so they are
    looked up in the per-column and per-row vectors rather than in full (H, W) grids:
    the same float64 values, multiplied in the same order, for a fraction of the
    indexing (this runs for every frame a robot sees, issue 12).
    """
    u = (np.arange(camera.width, dtype=np.float64) - camera.cx) / camera.fx
    v = (np.arange(camera.height, dtype=np.float64) - camera.cy) / camera.fy
    d = depth_mm[::stride, ::stride].astype(np.float64) / 1000.0
    valid = d > 0.0
    if mask is not None:
        valid &= mask[::stride, ::stride]
    rows, cols = np.nonzero(valid)
    z = d[valid]  # = d[rows, cols]: boolean indexing walks the same row-major order
    xc = u[::stride][cols] * z
    yc = v[::stride][rows] * z
    cam = camera_pose(pose, camera)
    if camera.pitch != 0.0:
        # optical axis tilted down by pitch: forward = z cos - y sin, up = -(z sin + y cos)
        cp, sp = math.cos(camera.pitch), math.sin(camera.pitch)
        z, up = z * cp - yc * sp, -(z * sp + yc * cp)
    else:
        up = -yc
    c, s = math.cos(cam.yaw), math.sin(cam.yaw)
    wx = cam.x + z * c + xc * s
    wy = cam.y + z * s - xc * c
    wz = camera.height_m + up
    return BackProjected(wx, wy, wz, rows, cols, valid)


def column_headings(camera: CameraIntrinsics, pose: Pose) -> np.ndarray:
    """Map-frame heading of each image column's ray through the principal row, shape (W,).

    For a level camera this is the heading of the column's vertical plane; a pitched
    camera's column is not vertical, and its principal ray stands for it.
    """
    u = (np.arange(camera.width, dtype=np.float64) - camera.cx) / camera.fx
    cam = camera_pose(pose, camera)
    if camera.pitch != 0.0:
        return cam.yaw - np.arctan2(u, math.cos(camera.pitch))
    return cam.yaw - np.arctan(u)
