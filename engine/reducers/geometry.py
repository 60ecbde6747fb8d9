"""Back-projection of depth images into the map frame (pure numpy).

Conventions (shared with every adapter): pixel ``(u, v)`` has its centre at ``(u, v)``
(ROS/OpenCV); the camera sits where :class:`~engine.events.base.CameraIntrinsics` says
on its robot (by default level at ``camera.height_m`` above the robot's origin, looking
along its yaw); depth is camera-z (not range) in millimetres, 0 = no return.
"""

from __future__ import annotations

import math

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
    pts = np.stack([wx, wy, wz], axis=1)
    return pts, np.stack([rows * stride, cols * stride], axis=1)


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
