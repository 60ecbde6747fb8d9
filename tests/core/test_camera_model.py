"""The camera model: the ROS/OpenCV pixel convention, the mounting on the robot, and the
detector's confidence threshold, as the map folds them.

* a pixel at ``u = cx`` looks straight along the optical axis (ROS/OpenCV: pixel ``u``'s
  centre is at ``u``);
* a camera ``forward_m`` ahead of the robot's origin sees a wall that much nearer;
* a camera pitched down sees the floor where trigonometry puts it;
* a detection scoring below ``mapping.assoc_min_score`` makes no instance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from assoc_scene import frame, started

from engine.events.base import CameraIntrinsics, Pose
from engine.policies.config import PolicyConfig
from engine.reducers import reduce
from engine.reducers.geometry import backproject, camera_pose, column_headings, pixel_rays


def test_the_principal_pixel_looks_along_the_optical_axis() -> None:
    cam = CameraIntrinsics(width=161, height=121, fx=100.0, fy=100.0, cx=80.0, cy=60.0)
    sx, sy = pixel_rays(cam)
    assert sx[60, 80] == 0.0 and sy[60, 80] == 0.0
    assert sx[60, 81] == pytest.approx(1 / 100.0)
    centred = CameraIntrinsics.from_hfov(160, 120)
    assert centred.cx == 79.5 and centred.cy == 59.5  # (W - 1) / 2: the image's middle between two pixels
    sx, _ = pixel_rays(centred)
    assert sx[0, 79] == pytest.approx(-sx[0, 80])  # symmetric about the middle


def test_a_camera_mounted_ahead_of_the_base_sees_from_there() -> None:
    depth = np.full((121, 161), 2000, np.uint16)  # 2 m ahead of the camera everywhere
    base = CameraIntrinsics(width=161, height=121, fx=100.0, fy=100.0, cx=80.0, cy=60.0)
    ahead = base.model_copy(update={"forward_m": 0.3, "left_m": 0.1})
    pose = Pose(x=1.0, y=2.0, yaw=math.pi / 2)  # facing +y
    pts0, pix0 = backproject(depth, base, pose)
    pts1, pix1 = backproject(depth, ahead, pose)
    k = int(np.flatnonzero((pix0[:, 0] == 60) & (pix0[:, 1] == 80))[0])
    assert pts0[k] == pytest.approx([1.0, 4.0, base.height_m])
    assert pts1[k] == pytest.approx([1.0 - 0.1, 4.3, base.height_m])  # 0.3 ahead (+y), 0.1 to the left (-x)
    assert camera_pose(pose, base) is pose  # no mounting: the robot's pose itself
    turned = base.model_copy(update={"yaw": 0.25})
    assert column_headings(turned, pose)[80] == pytest.approx(pose.yaw + 0.25)


def test_a_camera_pitched_down_sees_the_floor_where_it_is() -> None:
    theta, h = math.radians(20.0), 1.2
    cam = CameraIntrinsics(width=161, height=121, fx=100.0, fy=100.0, cx=80.0, cy=60.0, height_m=h, pitch=theta,
                           depth_max_m=10.0)
    along = h / math.sin(theta)  # the optical axis meets the floor this far along it (camera z)
    depth = np.zeros((121, 161), np.uint16)
    depth[60, 80] = round(along * 1000)
    pts, _ = backproject(depth, cam, Pose(x=0.0, y=0.0, yaw=0.0))
    assert pts[0] == pytest.approx([h / math.tan(theta), 0.0, 0.0], abs=2e-3)
    level = cam.model_copy(update={"pitch": 0.0})
    flat, _ = backproject(depth, level, Pose(x=0.0, y=0.0, yaw=0.0))
    assert flat[0][2] == pytest.approx(h)  # without the pitch the same pixel would be at the camera's height


BOX = (3.0, -0.5, 0.0, 3.8, 0.5, 0.8)


@pytest.mark.parametrize(("min_score", "made"), [(0.0, 1), (0.5, 1), (0.6, 0)])
def test_detections_below_the_score_threshold_make_no_instance(min_score: float, made: int) -> None:
    policy = PolicyConfig.model_validate({"mapping": {"assoc_min_score": min_score, "assoc_confirm_obs": 1,
                                                      "assoc_confirm_support": 0.0}})
    s = started(policy)
    s = reduce(s, frame("r0", Pose(x=0.0, y=0.0), [(5, "sofa", BOX)], score=0.55))
    assert len({**s.instances, **s.tentative}) == made
