"""ROS 2 message (de)serialization in CDR, the detection message, and key conventions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adapters.robot import messages as rm
from adapters.robot.config import bridge_spec
from adapters.robot.keys import ros_topic, topic_key
from adapters.sim.episodes import generate_episode
from engine.events.base import CameraIntrinsics, Pose
from engine.mission import MissionError

pytest.importorskip("rosbags")
CAM = CameraIntrinsics.from_hfov(64, 48, 79.0)


def _rt(msg: object, typ: str) -> object:
    return rm.decode(rm.encode(msg, typ), typ)


def test_depth_16uc1_mm_and_32fc1_m_decode_to_uint16_mm() -> None:
    rng = np.random.default_rng(0)
    mm = rng.integers(0, 6000, (48, 64)).astype(np.uint16)
    assert np.array_equal(rm.depth_mm_of(_rt(rm.image(mm, 1, "c"), rm.IMAGE)), mm)
    m = (mm / 1000.0).astype(np.float32)
    m[0, 0], m[0, 1] = np.nan, np.inf
    got = rm.depth_mm_of(_rt(rm.image(m, 1, "c"), rm.IMAGE))
    assert got.dtype == np.uint16 and got[0, 0] == 0 and got[0, 1] == 0
    assert np.abs(got[1:].astype(int) - mm[1:].astype(int)).max() <= 1


def test_rgb_bgr_and_compressed_images_decode_to_rgb() -> None:
    rgb = np.random.default_rng(1).integers(0, 256, (48, 64, 3)).astype(np.uint8)
    assert np.array_equal(rm.rgb_of(_rt(rm.image(rgb, 1, "c", "rgb8"), rm.IMAGE)), rgb)
    bgr_msg = _rt(rm.image(rgb, 1, "c", "bgr8"), rm.IMAGE)
    assert bgr_msg.encoding == "bgr8" and np.array_equal(np.asarray(bgr_msg.data).reshape(48, 64, 3), rgb[..., ::-1])  # type: ignore[attr-defined]
    assert np.array_equal(rm.rgb_of(bgr_msg), rgb)
    assert np.array_equal(rm.rgb_of(_rt(rm.compressed_image(rgb, 1, "c"), rm.COMPRESSED_IMAGE)), rgb)
    with pytest.raises(rm.MessageError, match="encoding"):
        rm.rgb_of(_rt(rm.image(np.zeros((4, 4), np.uint16), 1, "c"), rm.IMAGE))


def test_camera_info_odometry_and_pose_stamped_round_trip() -> None:
    ci = _rt(rm.camera_info(CAM, 5, "c"), rm.CAMERA_INFO)
    assert rm.intrinsics_of(ci, CAM.height_m, CAM.pitch, CAM.depth_min_m, CAM.depth_max_m) == CAM
    odo = _rt(rm.odometry(1_500_000_001, "map", "r0/base_link", Pose(x=1.5, y=-2.0, yaw=-2.0)), rm.ODOMETRY)
    assert rm.stamp_of(odo.header) == 1_500_000_001 and odo.header.frame_id == "map"  # type: ignore[attr-defined]
    p = rm.pose_of(odo.pose.pose)  # type: ignore[attr-defined]
    assert (p.x, p.y) == (1.5, -2.0) and math.isclose(p.yaw, -2.0, abs_tol=1e-12)
    goal = _rt(rm.pose_stamped(7, "map", 3.0, 4.0, math.pi / 2), rm.POSE_STAMPED)
    assert math.isclose(rm.pose_of(goal.pose).yaw, math.pi / 2)  # type: ignore[attr-defined]


def test_instance_detections_message_is_registered_and_round_trips() -> None:
    mask = np.zeros((48, 64), np.uint16)
    mask[2:9, 3:7], mask[20:30, :] = 7, 300
    mask[40:, 40:] = 5  # an id without a category becomes background
    det = _rt(rm.detections(mask, {7: "chair", 300: "table"}, 9, "c", {7: 0.5}), rm.INSTANCE_DETECTIONS)
    assert list(det.ids) == [5, 7, 300] and list(det.scores)[1] == pytest.approx(0.5)  # type: ignore[attr-defined]
    d = rm.detections_of(det)
    assert d.stamp_ns == 9 and d.categories == {7: "chair", 300: "table"}
    assert [(x.id, x.category, x.score) for x in d.detections()] == [(7, "chair", 0.5), (300, "table", 1.0)]  # scores kept
    assert int(d.mask[45, 45]) == 0 and np.array_equal(d.mask[:40], mask[:40])
    assert "corelnav_msgs/msg/InstanceDetections" in rm.typestore().types
    assert rm.type_hash(rm.INSTANCE_DETECTIONS).startswith("RIHS01_")


def _bad_detections(**change: object) -> object:
    """A valid two-detection message (chair 7, table 300), with fields replaced."""
    from dataclasses import replace

    mask = np.zeros((48, 64), np.uint16)
    mask[2:9, 3:7], mask[20:30, :] = 7, 300
    msg = rm.detections(mask, {7: "chair", 300: "table"}, 9, "c", {7: 0.5, 300: 0.9})
    return _rt(replace(msg, **change), rm.INSTANCE_DETECTIONS)  # type: ignore[type-var]


@pytest.mark.parametrize(
    ("change", "says"),
    [
        ({"categories": ["chair", "spaceship"]}, "category 'spaceship' of id 300 is not in the vocabulary"),
        ({"scores": np.array([math.nan, 0.9], np.float32)}, "score nan of id 7 is not a probability"),
        ({"scores": np.array([0.5, 1.5], np.float32)}, "score 1.5 of id 300 is not a probability"),
        ({"scores": np.array([0.5, -0.1], np.float32)}, "of id 300 is not a probability"),
        ({"ids": np.array([7, 12], np.uint16)}, "id 12 (table) has no pixel in the mask"),
        ({"ids": np.array([7, 7], np.uint16)}, "id 7 is listed twice"),
        ({"categories": ["chair"]}, "2 ids but 1 categories"),
        ({"scores": np.array([0.5], np.float32)}, "2 ids but 1 scores"),
    ],
)
def test_a_detections_message_that_says_something_impossible_is_refused(change: dict[str, object], says: str) -> None:
    """Issue 16's bad input: the message is refused with one line naming what is wrong."""
    assert rm.detections_of(_bad_detections()).categories == {7: "chair", 300: "table"}  # as sent, it is fine
    with pytest.raises(rm.MessageError) as err:
        rm.detections_of(_bad_detections(**change))
    assert says in str(err.value) and "\n" not in str(err.value)


def test_key_conventions() -> None:
    assert ros_topic("r0", "odom") == "/r0/odom"
    assert topic_key("r0", "odom") == "r0/odom"
    assert topic_key("r0", "camera/depth", prefix="team") == "team/r0/camera/depth"
    assert topic_key("r0", "odom", "rmw_zenoh") == "0/r0/odom/*/*"
    h = rm.type_hash(rm.ODOMETRY)
    assert topic_key("r0", "odom", "rmw_zenoh", domain_id=3, msgtype=rm.ODOMETRY, type_hash=h) == (
        f"3/r0/odom/nav_msgs::msg::dds_::Odometry_/{h}"
    )


def test_bridge_spec_defaults_and_errors() -> None:
    m = generate_episode("objnav2", 0, 0)
    spec = bridge_spec(m)
    assert [r.id for r in spec.robots] == ["r0", "r1"] and spec.robots[1].ns == "r1"
    assert spec.endpoints == ("tcp/127.0.0.1:7447",) and spec.multicast_scouting is False
    with pytest.raises(MissionError, match="bridge.robots"):
        bridge_spec(m.model_copy(update={"bridge": {"robots": [{"id": "r9"}]}}))
    with pytest.raises(MissionError, match="bridge.tick_period_s"):
        bridge_spec(m.model_copy(update={"bridge": {"tick_period_s": -1}}))
