"""The tf2-like buffer (adapters/robot/tf.py): transforms, lookups, camera mounting, messages."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from adapters.robot import messages as rm
from adapters.robot.tf import (
    TF_MESSAGE,
    CameraMount,
    TfBuffer,
    Transform,
    camera_mount,
    interpolate_pose,
    optical_mount_transform,
    tf_message,
)

pytest.importorskip("rosbags")

S = 1_000_000_000
coord = st.floats(-50.0, 50.0, allow_nan=False)
unit = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def transforms(draw: st.DrawFn) -> Transform:
    q = (draw(unit), draw(unit), draw(unit), draw(unit))
    assume(math.sqrt(sum(c * c for c in q)) > 0.1)
    return Transform((draw(coord), draw(coord), draw(coord)), q)


def _rx(a: float) -> np.ndarray:
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _ry(a: float) -> np.ndarray:
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _rz(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def _close(a: Transform | None, b: Transform, tol: float = 1e-9) -> bool:
    return a is not None and bool(np.allclose(a.matrix(), b.matrix(), atol=tol))


def _yaw(tf: Transform) -> float:
    x, y, z, w = tf.q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


# ----------------------------------------------------------------------------- Transform


@settings(max_examples=200, deadline=None)
@given(transforms(), transforms())
def test_compose_inverse_round_trip_and_matrix_agree(a: Transform, b: Transform) -> None:
    assert np.allclose(a.compose(a.inverse()).matrix(), np.eye(4), atol=1e-9)
    assert np.allclose(a.inverse().compose(a).matrix(), np.eye(4), atol=1e-9)
    # composition is the matrix product (parent<-mid @ mid<-child), not the other order
    assert np.allclose(a.compose(b).matrix(), a.matrix() @ b.matrix(), atol=1e-9)
    assert np.allclose(a.inverse().matrix(), np.linalg.inv(a.matrix()), atol=1e-9)
    assert abs(math.sqrt(sum(c * c for c in a.q)) - 1.0) < 1e-12


def test_transform_maps_child_points_into_the_parent() -> None:
    # a child 1 m ahead of the parent, turned left by 90 degrees: its +x is the parent's +y
    tf = Transform.planar(1.0, 0.0, math.pi / 2)
    assert np.allclose(tf.apply((2.0, 0.0, 0.0)), (1.0, 2.0, 0.0), atol=1e-12)
    assert np.allclose(tf.matrix() @ np.array([2.0, 0.0, 0.0, 1.0]), (1.0, 2.0, 0.0, 1.0), atol=1e-12)
    assert np.allclose(Transform.planar(1, 2, 0.3, z=0.5).matrix()[:3, 3], (1, 2, 0.5))
    assert Transform.identity().matrix().tolist() == np.eye(4).tolist()
    with pytest.raises(ValueError):
        Transform((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        Transform((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))


# ----------------------------------------------------------------------------- TfBuffer


def _robot_tree(buf: TfBuffer) -> None:
    """map -> odom (dynamic) -> base_link (dynamic) -> camera_link -> camera_optical_frame (static)."""
    buf.add("map", "odom", Transform.planar(1.0, 2.0, 0.0), 0, static=False)
    buf.add("map", "odom", Transform.planar(1.0, 2.0, 0.0), 10 * S, static=False)
    buf.add("odom", "base_link", Transform.planar(0.0, 0.0, 0.0), 4 * S, static=False)
    buf.add("odom", "base_link", Transform.planar(2.0, 0.0, math.pi / 2), 6 * S, static=False)
    buf.add("base_link", "camera_link", Transform((0.3, 0.05, 0.88), (0, 0, 0, 1)), 0, static=True)
    buf.add("camera_link", "camera_optical_frame", optical_mount_transform(0.0, 0.0), 0, static=True)


def test_lookup_along_a_chain_with_static_and_dynamic_edges() -> None:
    buf = TfBuffer()
    _robot_tree(buf)
    assert buf.frames() == {"map", "odom", "base_link", "camera_link", "camera_optical_frame"}
    # at t = 6 s the base is at odom (2, 0) facing +y; the camera is 0.3 ahead, 0.05 left
    got = buf.lookup("map", "camera_optical_frame", 6 * S)
    assert got is not None
    expected = (Transform.planar(1.0, 2.0, 0.0).compose(Transform.planar(2.0, 0.0, math.pi / 2))
                .compose(Transform((0.3, 0.05, 0.88), (0, 0, 0, 1))).compose(optical_mount_transform(0.0, 0.0)))
    assert _close(got, expected)
    assert np.allclose(got.t, (1.0 + 2.0 - 0.05, 2.0 + 0.3, 0.88), atol=1e-12)
    # a point 2 m along the optical axis is 2 m along map +y (the base faces +y)
    assert np.allclose(got.apply((0.0, 0.0, 2.0)), (2.95, 4.3, 0.88), atol=1e-12)
    # the reverse lookup is the inverse; static-only lookups hold at any time
    assert _close(buf.lookup("camera_optical_frame", "map", 6 * S), got.inverse())
    assert _close(buf.lookup("base_link", "camera_optical_frame", 123 * S),
                  Transform((0.3, 0.05, 0.88), (0, 0, 0, 1)).compose(optical_mount_transform(0.0, 0.0)))
    assert _close(buf.lookup("odom", "odom", 5 * S), Transform.identity())


def test_lookup_between_siblings_goes_through_the_common_ancestor() -> None:
    buf = TfBuffer()
    buf.add("base_link", "left_cam", Transform.planar(0.0, 0.5, 0.0), 0, static=True)
    buf.add("base_link", "right_cam", Transform.planar(0.0, -0.5, math.pi), 0, static=True)
    got = buf.lookup("left_cam", "right_cam", 0)
    # right_cam's origin is 1 m to the right of left_cam, turned around
    assert _close(got, Transform.planar(0.0, -1.0, math.pi))
    assert got is not None and np.allclose(got.apply((1.0, 0.0, 0.0)), (-1.0, -1.0, 0.0), atol=1e-12)
    # cousins through a dynamic grandparent edge: map -> odom -> {base_link -> cam, beacon}
    buf.add("odom", "base_link", Transform.planar(1.0, 0.0, 0.0), 0, static=False)
    buf.add("odom", "beacon", Transform.planar(4.0, 3.0, 0.0), 0, static=True)
    assert _close(buf.lookup("left_cam", "beacon", 0), Transform.planar(3.0, 2.5, 0.0))


def test_dynamic_edge_interpolates_between_bracketing_samples() -> None:
    buf = TfBuffer()
    buf.add("odom", "base_link", Transform.planar(0.0, 0.0, 0.0), 4 * S, static=False)
    buf.add("odom", "base_link", Transform.planar(2.0, 1.0, math.pi / 2), 6 * S, static=False)
    mid = buf.lookup("odom", "base_link", 5 * S)
    assert mid is not None
    assert np.allclose(mid.t, (1.0, 0.5, 0.0), atol=1e-12)
    assert abs(_yaw(mid) - math.pi / 4) < 1e-9          # slerp halfway: 45 degrees
    quarter = buf.lookup("odom", "base_link", 4 * S + S // 2)
    assert quarter is not None and abs(_yaw(quarter) - math.pi / 8) < 1e-9
    assert np.allclose(quarter.t, (0.5, 0.25, 0.0), atol=1e-12)
    # exact samples come back as they are
    assert _close(buf.lookup("odom", "base_link", 6 * S), Transform.planar(2.0, 1.0, math.pi / 2))


def test_slerp_takes_the_short_way_across_pi() -> None:
    buf = TfBuffer()
    buf.add("odom", "base_link", Transform.planar(0, 0, math.radians(170)), 0, static=False)
    buf.add("odom", "base_link", Transform.planar(0, 0, math.radians(-170)), 2 * S, static=False)
    mid = buf.lookup("odom", "base_link", S)
    assert mid is not None and abs(abs(_yaw(mid)) - math.pi) < 1e-9


def test_outside_the_samples_nearest_within_tolerance_else_refused() -> None:
    buf = TfBuffer()  # tolerance 0.1 s
    buf.add("odom", "base_link", Transform.planar(0.0, 0.0, 0.0), 4 * S, static=False)
    buf.add("odom", "base_link", Transform.planar(2.0, 0.0, 0.0), 6 * S, static=False)
    assert _close(buf.lookup("odom", "base_link", 6 * S + 50_000_000), Transform.planar(2.0, 0.0, 0.0))
    assert _close(buf.lookup("odom", "base_link", 4 * S - 100_000_000), Transform.planar(0.0, 0.0, 0.0))
    assert buf.lookup("odom", "base_link", 6 * S + 150_000_000) is None
    assert buf.lookup("odom", "base_link", 3 * S) is None
    assert buf.lookup("odom", "base_link", 60 * S) is None
    # a chain is refused when any dynamic edge on it is
    buf.add("base_link", "camera_link", Transform.planar(0.3, 0.0, 0.0), 0, static=True)
    assert buf.lookup("odom", "camera_link", 60 * S) is None
    assert buf.lookup("odom", "camera_link", 5 * S) is not None


def test_cache_keeps_only_the_last_cache_s_of_samples() -> None:
    buf = TfBuffer(cache_s=10.0)
    buf.add("odom", "base_link", Transform.planar(0.0, 0.0, 0.0), 0, static=False)
    buf.add("odom", "base_link", Transform.planar(1.0, 0.0, 0.0), 5 * S, static=False)
    assert buf.lookup("odom", "base_link", 0) is not None
    buf.add("odom", "base_link", Transform.planar(2.0, 0.0, 0.0), 12 * S, static=False)
    assert buf.lookup("odom", "base_link", 0) is None            # dropped: older than 12 s - 10 s
    assert buf.lookup("odom", "base_link", 5 * S) is not None


def test_unknown_or_disconnected_frames_give_none() -> None:
    buf = TfBuffer()
    _robot_tree(buf)
    assert buf.lookup("map", "nowhere", 6 * S) is None
    assert buf.lookup("nowhere", "map", 6 * S) is None
    assert buf.lookup("nowhere", "nowhere", 6 * S) is None
    buf.add("world", "robot2/odom", Transform.identity(), 0, static=True)   # a second tree
    assert buf.lookup("map", "robot2/odom", 6 * S) is None
    assert buf.lookup("robot2/odom", "base_link", 6 * S) is None
    assert TfBuffer().lookup("a", "b", 0) is None


def test_frame_ids_lose_a_leading_slash_and_bad_edges_are_refused() -> None:
    buf = TfBuffer()
    buf.add("/odom", "/base_link", Transform.planar(1.0, 0.0, 0.0), 0, static=True)
    assert buf.frames() == {"odom", "base_link"}
    assert _close(buf.lookup("odom", "base_link", 0), Transform.planar(1.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        buf.add("a", "a", Transform.identity(), 0, static=True)
    with pytest.raises(ValueError):
        buf.add("", "a", Transform.identity(), 0, static=True)


# ----------------------------------------------------------------------------- camera mounting


def test_camera_mount_inverts_optical_mount_transform() -> None:
    m = camera_mount(optical_mount_transform(0.3, 0.88, 0.05, 0.1, 0.2))
    assert isinstance(m, CameraMount)
    for got, want in ((m.forward_m, 0.3), (m.height_m, 0.88), (m.left_m, 0.05), (m.yaw, 0.1), (m.pitch, 0.2),
                      (m.roll, 0.0)):
        assert abs(got - want) < 1e-9


def test_optical_mount_transform_is_the_rep103_optical_rotation() -> None:
    # level, straight ahead: optical z = base x, optical x = -base y, optical y = -base z
    r = optical_mount_transform(0.0, 0.0).matrix()[:3, :3]
    assert np.allclose(r, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-12)
    # the URDF chain: camera_link at rpy (0, pitch, yaw), the optical frame at rpy (-pi/2, 0, -pi/2)
    r_opt = _rz(-math.pi / 2) @ _ry(0.0) @ _rx(-math.pi / 2)
    link = _rz(0.1) @ _ry(0.2)
    assert np.allclose(optical_mount_transform(0.3, 0.88, 0.05, 0.1, 0.2).matrix()[:3, :3], link @ r_opt, atol=1e-12)


def test_rolled_optical_frame_reports_its_roll() -> None:
    roll = math.radians(10.0)
    about_optical_axis = Transform((0.0, 0.0, 0.0), (0.0, 0.0, math.sin(roll / 2), math.cos(roll / 2)))
    rolled = optical_mount_transform(0.3, 0.88, 0.0, 0.1, 0.2).compose(about_optical_axis)
    m = camera_mount(rolled)
    assert abs(m.roll - roll) < 1e-9
    assert abs(m.pitch - 0.2) < 1e-9 and abs(m.yaw - 0.1) < 1e-9
    assert _close(optical_mount_transform(0.3, 0.88, 0.0, 0.1, 0.2, roll=roll), rolled)
    assert abs(camera_mount(optical_mount_transform(0.0, 0.5, roll=-roll)).roll + roll) < 1e-9


def test_point_ahead_of_a_pitched_camera_lands_below_and_ahead() -> None:
    pitch, yaw = math.radians(30.0), math.radians(20.0)
    tf = optical_mount_transform(0.3, 0.88, 0.05, yaw, pitch)
    x, y, z = tf.apply((0.0, 0.0, 2.0))   # 2 m along the optical axis
    # worked example: 2 cos 30 = 1.7320508, 2 sin 30 = 1.0
    assert abs(x - (0.3 + 1.7320508075688772 * math.cos(yaw))) < 1e-9
    assert abs(y - (0.05 + 1.7320508075688772 * math.sin(yaw))) < 1e-9
    assert abs(z - (0.88 - 1.0)) < 1e-9                       # positive pitch looks down
    # image right (optical +x) is to the robot's right; image down (optical +y) is below the axis
    level = optical_mount_transform(0.0, 1.0)
    assert np.allclose(level.apply((1.0, 0.0, 0.0)), (0.0, -1.0, 1.0), atol=1e-12)
    assert np.allclose(level.apply((0.0, 1.0, 0.0)), (0.0, 0.0, 0.0), atol=1e-12)


def test_camera_mount_looking_straight_down() -> None:
    m = camera_mount(optical_mount_transform(0.1, 0.5, 0.0, 0.4, math.pi / 2))
    assert abs(m.pitch - math.pi / 2) < 1e-9 and abs(m.yaw - 0.4) < 1e-6 and m.roll == 0.0


def test_camera_mount_from_a_buffer_lookup() -> None:
    buf = TfBuffer()
    buf.add("base_footprint", "base_link", Transform((0.0, 0.0, 0.1), (0, 0, 0, 1)), 0, static=True)
    s, c = math.sin(0.25 / 2), math.cos(0.25 / 2)   # camera_link pitched down 0.25 rad (URDF rpy 0 0.25 0)
    buf.add("base_link", "camera_link", Transform((0.2, 0.0, 0.7), (0.0, s, 0.0, c)), 0, static=True)
    buf.add("camera_link", "camera_optical_frame", optical_mount_transform(0.0, 0.0), 0, static=True)
    tf = buf.lookup("base_footprint", "camera_optical_frame", 0)
    assert tf is not None
    m = camera_mount(tf)
    assert np.allclose((m.forward_m, m.left_m, m.height_m, m.yaw, m.pitch, m.roll), (0.2, 0.0, 0.8, 0.0, 0.25, 0.0),
                       atol=1e-9)


# ----------------------------------------------------------------------------- messages


def test_tf_message_round_trips_through_cdr_into_the_buffer() -> None:
    cam = optical_mount_transform(0.0, 0.0)
    entries = [
        ("odom", "base_link", Transform.planar(1.5, -0.5, 0.7), 3 * S + 250),
        ("base_link", "camera_link", Transform((0.3, 0.05, 0.88), (0.1, 0.2, 0.3, 0.9)), 3 * S + 250),
        ("/camera_link", "/camera_optical_frame", cam, 0),
    ]
    msg = rm.decode(rm.encode(tf_message(entries), TF_MESSAGE), TF_MESSAGE)
    assert [t.header.frame_id for t in msg.transforms] == ["odom", "base_link", "/camera_link"]
    assert [t.child_frame_id for t in msg.transforms] == ["base_link", "camera_link", "/camera_optical_frame"]
    assert rm.stamp_of(msg.transforms[0].header) == 3 * S + 250
    assert _close(Transform.from_msg(msg.transforms[1].transform), entries[1][2], 1e-12)
    buf = TfBuffer()
    buf.add_message(rm.decode(rm.encode(tf_message(entries[:2]), TF_MESSAGE), TF_MESSAGE), static=False)
    buf.add_message(rm.decode(rm.encode(tf_message(entries[2:]), TF_MESSAGE), TF_MESSAGE), static=True)
    assert buf.frames() == {"odom", "base_link", "camera_link", "camera_optical_frame"}
    assert _close(buf.lookup("odom", "base_link", 3 * S + 250), entries[0][2])
    assert _close(buf.lookup("odom", "camera_optical_frame", 3 * S + 250),
                  entries[0][2].compose(entries[1][2]).compose(cam))
    assert buf.lookup("odom", "base_link", 4 * S) is None         # dynamic: 1 s away is refused
    assert buf.lookup("camera_link", "camera_optical_frame", 99 * S) is not None   # static: any time


def test_add_message_keeps_valid_transforms_and_names_refused_ones() -> None:
    msg = tf_message([("a", "a", Transform.identity(), 0), ("a", "b", Transform.identity(), 0)])
    buf = TfBuffer()
    with pytest.raises(ValueError, match="'a' -> 'a'"):
        buf.add_message(msg, static=True)
    assert _close(buf.lookup("a", "b", 0), Transform.identity())


# ----------------------------------------------------------------------------- interpolate_pose


def test_interpolate_pose_midpoint_wrap_tolerance() -> None:
    samples = [(0, (0.0, 0.0, 0.0)), (2 * S, (2.0, 4.0, 1.0))]
    assert interpolate_pose(samples, S, S - 1) is None  # a gap wider than twice the tolerance is not bridged
    mid = interpolate_pose(samples, S, S)
    assert mid is not None and np.allclose(mid, (1.0, 2.0, 0.5))
    assert interpolate_pose(samples, 2 * S, 0) == (2.0, 4.0, 1.0)
    # yaw along the short arc across +-pi: 3.1 and -3.1 meet at +-pi, not 0
    wrap = interpolate_pose([(0, (0.0, 0.0, 3.1)), (2 * S, (0.0, 0.0, -3.1))], S, S)
    assert wrap is not None and abs(abs(wrap[2]) - math.pi) < 1e-9
    quarter = interpolate_pose([(0, (0.0, 0.0, 3.1)), (4 * S, (0.0, 0.0, -3.1))], S, S)
    assert quarter is not None and abs(quarter[2] - (3.1 + (2 * math.pi - 6.2) / 4)) < 1e-9
    # outside the samples: the nearest one within tolerance, else None
    assert interpolate_pose(samples, 2 * S + 50, 100) == (2.0, 4.0, 1.0)
    assert interpolate_pose(samples, -100, 100) == (0.0, 0.0, 0.0)
    assert interpolate_pose(samples, 2 * S + 101, 100) is None
    assert interpolate_pose(samples, -101, 100) is None
    assert interpolate_pose([], 0, 10**12) is None
