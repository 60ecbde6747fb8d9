"""Frame synchronisation (``adapters.robot.sync``) without Zenoh: messages in, events out.

Every clock here is passed in by hand (``now`` in seconds, stamps in nanoseconds), which
is exactly how the live transport and bag ingest drive the same code.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from adapters.robot import messages as rm
from adapters.robot.config import bridge_spec
from adapters.robot.sync import (
    Observation,
    TeamAssembler,
    TickBuilder,
    attachment,
    parse_attachment,
)
from adapters.sim.episodes import generate_episode
from engine.events.base import CameraIntrinsics, Pose
from engine.events.types import ActionExecuted, FrameObserved, RobotStatusChanged
from engine.mission import Mission

pytest.importorskip("rosbags")

S = 1_000_000_000
T = 1_700_000_000 * S  # a frame stamp on a robot's wall clock
CAM = CameraIntrinsics.from_hfov(8, 6, 79.0)

CATS = ("chair", "table", "sofa", "bed", "lamp", "tv", "sink", "oven", "clock", "mirror", "plant", "towel")


def _mission(**bridge: object) -> Mission:
    m = generate_episode("objnav2", 0, 0)
    spec: dict[str, object] = {"pose_wait_s": 0.2, "pose_tolerance_s": 0.25, "fault_timeout_s": 5.0}
    spec.update(bridge)
    return m.model_copy(update={"bridge": spec})


def _asm(**bridge: object) -> TeamAssembler:
    m = _mission(**bridge)
    assert [r.id for r in m.robots] == ["r0", "r1"]
    return TeamAssembler(bridge_spec(m), m)


def pose(asm: TeamAssembler, r: str, stamp: int, now: float, x: float, y: float = 0.0) -> None:
    asm.on_message(r, "pose", rm.odometry(stamp, "map", f"{r}/base_link", Pose(x=x, y=y)), now)


def info(asm: TeamAssembler, r: str, now: float) -> None:
    asm.on_message(r, "camera_info", rm.camera_info(CAM, 0, "cam"), now)


def depth(asm: TeamAssembler, r: str, stamp: int, now: float, mm: int = 1500) -> None:
    asm.on_message(r, "depth", rm.image(np.full((6, 8), mm, np.uint16), stamp, "cam", "16UC1"), now)


def rgb(asm: TeamAssembler, r: str, stamp: int, now: float, value: int = 90) -> None:
    asm.on_message(r, "rgb", rm.image(np.full((6, 8, 3), value, np.uint8), stamp, "cam", "rgb8"), now)


def det(asm: TeamAssembler, r: str, stamp: int, now: float, iid: int = 7) -> None:
    mask = np.zeros((6, 8), np.uint16)
    mask[2:4, 3:5] = iid
    asm.on_message(r, "detections", rm.detections(mask, {iid: "chair"}, stamp, "cam"), now)


def frame(asm: TeamAssembler, r: str, stamp: int, now: float, x: float, y: float = 0.0) -> Observation:
    """A complete frame with a pose at its stamp; returns the assembled observation."""
    info(asm, r, now)
    pose(asm, r, stamp, now, x, y)
    depth(asm, r, stamp, now)
    rgb(asm, r, stamp, now)
    det(asm, r, stamp, now)
    obs = asm.fresh(r, None)
    assert obs is not None and obs.stamp_ns == stamp
    return obs


# ----------------------------------------------------------------------------- exact-time sync


def test_a_frame_is_depth_detections_and_rgb_with_the_same_stamp() -> None:
    asm = _asm()
    info(asm, "r0", 10.0)
    pose(asm, "r0", T + S // 10, 10.0, 1.0)  # a pose after the stamp: no waiting involved
    depth(asm, "r0", T, 10.0, mm=1234)
    rgb(asm, "r0", T, 10.0, value=77)
    det(asm, "r0", T + 1, 10.0, iid=5)  # one nanosecond off: not this frame's detections
    assert asm.fresh("r0", None) is None
    det(asm, "r0", T, 10.01, iid=7)
    obs = asm.fresh("r0", None)
    assert obs is not None and obs.robot == "r0" and obs.stamp_ns == T
    assert obs.depth.dtype == np.uint16 and (obs.depth == 1234).all()
    assert obs.rgb is not None and (obs.rgb == 77).all()
    assert set(np.unique(obs.mask)) == {0, 7} and [(d.id, d.category, d.score) for d in obs.detections] == [(7, "chair", 1.0)]
    assert obs.camera.width == 8 and obs.camera.height == 6 and obs.pose.x == 1.0
    # the other robot's streams are its own
    assert asm.fresh("r1", None) is None


def test_a_frame_waits_for_every_configured_stream_and_camera_info() -> None:
    asm = _asm()
    pose(asm, "r0", T + S // 10, 10.0, 1.0)
    depth(asm, "r0", T, 10.0)
    det(asm, "r0", T, 10.0)
    assert asm.fresh("r0", None) is None, "no RGB yet"
    rgb(asm, "r0", T, 10.0)
    assert asm.fresh("r0", None) is None, "no CameraInfo yet"
    info(asm, "r0", 10.0)
    assert asm.fresh("r0", None) is not None

    # a robot without a detector (topics.detections: null): depth and RGB make a frame, no instances
    asm = _asm(robots=[{"id": "r0", "topics": {"detections": None}}])
    info(asm, "r0", 10.0)
    pose(asm, "r0", T, 10.0, 1.0)
    depth(asm, "r0", T, 10.0)
    rgb(asm, "r0", T, 10.0)
    obs = asm.fresh("r0", None)
    assert obs is not None and not obs.mask.any() and obs.detections == ()


# ----------------------------------------------------------------------------- pose matching


def test_the_pose_is_interpolated_between_the_samples_either_side_of_the_stamp() -> None:
    asm = _asm()
    pose(asm, "r0", T - S // 10, 10.0, 1.0)  # 100 ms before
    pose(asm, "r0", T + S // 20, 10.0, 2.0)  # 50 ms after
    pose(asm, "r0", T + S // 5, 10.0, 3.0)  # 200 ms after: newest
    info(asm, "r0", 10.0)
    depth(asm, "r0", T, 10.0)
    rgb(asm, "r0", T, 10.0)
    det(asm, "r0", T, 10.0)
    obs = asm.fresh("r0", None)
    assert obs is not None and obs.pose.x == pytest.approx(1.0 + 100 / 150, abs=1e-9)  # 2/3 of the way


def test_a_frame_waits_for_a_pose_at_or_after_its_stamp() -> None:
    asm = _asm()
    pose(asm, "r0", T - S // 20, 10.0, 1.0)  # 50 ms before the stamp, within tolerance
    info(asm, "r0", 10.0)
    depth(asm, "r0", T, 10.0)
    rgb(asm, "r0", T, 10.0)
    det(asm, "r0", T, 10.0)
    assert asm.fresh("r0", None) is None, "a pose at or after the stamp may still come"
    pose(asm, "r0", T + S // 50, 10.05, 2.0)  # 20 ms after, and it arrived in time
    obs = asm.fresh("r0", None)
    assert obs is not None and obs.pose.x == pytest.approx(1.0 + 50 / 70, abs=1e-9)  # interpolated at the stamp

    # no pose after the stamp within pose_wait_s (0.2 s) of the frame: the nearest earlier one
    asm = _asm()
    pose(asm, "r0", T - S // 20, 10.0, 1.0)
    info(asm, "r0", 10.0)
    depth(asm, "r0", T, 10.0)
    rgb(asm, "r0", T, 10.0)
    det(asm, "r0", T, 10.0)
    info(asm, "r0", 10.15)
    assert asm.fresh("r0", None) is None, "still inside pose_wait_s"
    info(asm, "r0", 10.25)
    obs = asm.fresh("r0", None)
    assert obs is not None and obs.pose.x == 1.0


@pytest.mark.parametrize(("tolerance", "expected"), [(0.25, None), (0.35, 1.0 + 500 / 800)])
def test_poses_farther_than_the_tolerance_are_refused(tolerance: float, expected: float | None) -> None:
    asm = _asm(pose_tolerance_s=tolerance)
    pose(asm, "r0", T - S // 2, 10.0, 1.0)  # 500 ms before
    pose(asm, "r0", T + 3 * S // 10, 10.0, 2.0)  # 300 ms after: the nearer; interpolated only within tolerance
    info(asm, "r0", 10.0)
    depth(asm, "r0", T, 10.0)
    rgb(asm, "r0", T, 10.0)
    det(asm, "r0", T, 10.0)
    info(asm, "r0", 11.0)  # long past pose_wait_s
    obs = asm.fresh("r0", None)
    assert (obs.pose.x if obs else None) == (pytest.approx(expected, abs=1e-9) if expected is not None else None)


def test_poses_in_another_frame_are_dropped() -> None:
    asm = _asm()
    asm.on_message("r0", "pose", rm.odometry(T, "odom", "r0/base_link", Pose(x=1.0, y=0.0)), 10.0)
    info(asm, "r0", 10.0)
    depth(asm, "r0", T, 10.0)
    rgb(asm, "r0", T, 10.0)
    det(asm, "r0", T, 10.0)
    assert asm.fresh("r0", None) is None and asm.streams["r0"].dropped == 1


# ----------------------------------------------------------------------------- panoramas


def _panorama_msg(stamp: int) -> Any:
    views: list[tuple[float, np.ndarray, np.ndarray, dict[int, str], np.ndarray | None]] = []
    for k in range(3):
        mask = np.zeros((6, 8), np.uint16)
        mask[1, k] = 3 + k
        views.append((k * 2.0, np.full((6, 8), 1000 + k, np.uint16), mask, {3 + k: CATS[k]},
                      np.full((6, 8, 3), 10 * k, np.uint8)))
    return rm.panorama(Pose(x=1.5, y=-2.0, yaw=0.5), CAM, views, stamp, "map", "cam")


def test_a_panorama_message_becomes_one_panorama_event() -> None:
    asm = _asm()
    asm.on_message("r0", "panorama", _panorama_msg(T), 20.0)
    pan = asm.panorama("r0", 19.0)
    assert pan is not None and pan.robot == "r0" and pan.source == "robot:r0" and pan.stamp_ns == T
    assert (pan.pose.x, pan.pose.y) == (1.5, -2.0) and abs(pan.pose.yaw - 0.5) < 1e-12
    assert pan.camera.width == 8 and pan.camera.height == 6
    assert [v.yaw for v in pan.views] == [0.0, 2.0, 4.0]
    for k, v in enumerate(pan.views):
        assert (v.depth == 1000 + k).all() and {d.id: d.category for d in v.detections} == {3 + k: CATS[k]} and v.mask[1, k] == 3 + k
        assert v.rgb is not None and (v.rgb == 10 * k).all()
    assert asm.panorama("r0", 19.0) is None, "each panorama is handed out once"
    assert asm.panorama("r1", 0.0) is None


def test_a_panorama_received_before_the_request_is_not_the_answer() -> None:
    asm = _asm()
    asm.on_message("r0", "panorama", _panorama_msg(T), 20.0)
    assert asm.panorama("r0", 21.0) is None
    assert asm.panorama("r0", 0.0) is None, "the stale one was discarded"


@pytest.mark.parametrize("field", ["yaws", "depth", "rgb", "detections", "all"])
def test_a_panorama_with_mismatched_views_is_dropped(field: str) -> None:
    asm = _asm()
    msg = _panorama_msg(T)
    fields = ["yaws", "depth", "rgb", "detections"] if field == "all" else [field]
    bad = dataclasses.replace(msg, **{f: getattr(msg, f)[:0 if field == "all" else 2] for f in fields})
    asm.on_message("r0", "panorama", bad, 20.0)
    assert asm.panorama("r0", 0.0) is None and asm.streams["r0"].dropped == 1
    asm.on_message("r0", "panorama", msg, 21.0)
    assert asm.panorama("r0", 0.0) is not None, "the next good one is taken"


# ----------------------------------------------------------------------------- ticks and status


def test_tick_events_per_robot_in_mission_order() -> None:
    asm = _asm()
    tb = TickBuilder(asm, ["r0", "r1"])
    frames = {"r1": frame(asm, "r1", T, 10.0, 5.0), "r0": frame(asm, "r0", T + 7, 10.0, 1.0)}
    first = tb.events(0, frames, {}, {}, with_action=False)
    assert [(type(e).__name__, getattr(e, "robot", None)) for e in first] == [("FrameObserved", "r0"), ("FrameObserved", "r1")]
    assert [(e.source, e.stamp_ns, e.tick) for e in first] == [("robot:r0", T + 7, 0), ("robot:r1", T, 0)]
    assert asm.fresh("r0", None) is None, "a frame turned into events is consumed"
    assert tb.state["r0"].last_stamp == T + 7 and tb.state["r0"].last_pose == Pose(x=1.0, y=0.0)
    later = tb.events(1, {"r0": frame(asm, "r0", T + S, 11.0, 1.0)}, {}, {})
    assert [type(e).__name__ for e in later] == ["ActionExecuted", "FrameObserved"]


def test_distance_travelled_is_the_path_length_of_the_pose_samples_between_frames() -> None:
    asm = _asm(pose_tolerance_s=0.1)
    tb = TickBuilder(asm, ["r0", "r1"])
    tb.events(0, {"r0": frame(asm, "r0", T, 10.0, 0.0)}, {}, {}, with_action=False)
    pose(asm, "r0", T + S, 11.0, 1.0, 0.0)
    pose(asm, "r0", T + 2 * S, 12.0, 1.0, 1.0)
    obs = frame(asm, "r0", T + 3 * S, 13.0, 2.0, 1.0)
    assert obs.pose == Pose(x=2.0, y=1.0)
    act = next(e for e in tb.events(1, {"r0": obs}, {}, {}) if isinstance(e, ActionExecuted))
    assert act.distance == pytest.approx(3.0)  # 1 + 1 + 1 along the samples, not the 2.24 m straight line
    assert act.action == "waypoint" and act.robot == "r0" and act.stamp_ns == T + 3 * S

    # standing still: a stop, unless the robot has a goal to drive to
    still = next(e for e in tb.events(2, {"r0": frame(asm, "r0", T + 4 * S, 14.0, 2.0, 1.0)}, {}, {})
                 if isinstance(e, ActionExecuted))
    assert (still.action, still.distance) == ("stop", 0.0)
    tb.state["r0"].moving = True
    driving = next(e for e in tb.events(3, {"r0": frame(asm, "r0", T + 5 * S, 15.0, 2.0, 1.0)}, {}, {})
                   if isinstance(e, ActionExecuted))
    assert (driving.action, driving.distance) == ("waypoint", 0.0)


def test_robots_without_a_frame_at_start_are_faulted() -> None:
    asm = _asm()
    tb = TickBuilder(asm, ["r0", "r1"])
    frames = {"r1": frame(asm, "r1", T, 10.0, 1.0)}
    status = tb.update_status(frames, 10.0, 5.0, start=True)
    assert status == {"r0": ("faulted", "no frame at start")}
    assert tb.state["r0"].status == "faulted" and tb.state["r1"].status == "active"
    events = tb.events(0, frames, {}, status, with_action=False)
    # mission order, whether or not a robot has a frame
    assert [(type(e).__name__, getattr(e, "robot", None)) for e in events] == [("RobotStatusChanged", "r0"), ("FrameObserved", "r1")]
    fault = events[0]
    assert isinstance(fault, RobotStatusChanged) and fault.status == "faulted" and fault.source == "robot:r0"


def test_a_silent_robot_is_faulted_after_the_timeout_and_reconnects_with_frames() -> None:
    asm = _asm()
    tb = TickBuilder(asm, ["r0", "r1"])
    start = {"r0": frame(asm, "r0", T, 10.0, 1.0), "r1": frame(asm, "r1", T, 10.0, 4.0)}
    assert tb.update_status(start, 10.0, 5.0, start=True) == {}
    tb.events(0, start, {}, {}, with_action=False)

    # r1 keeps talking; r0 has been silent since 10.0
    assert tb.update_status({"r1": frame(asm, "r1", T + S, 14.9, 4.0)}, 14.9, 5.0) == {}, "4.9 s is within 5 s"
    status = tb.update_status({"r1": frame(asm, "r1", T + S, 15.2, 4.0)}, 15.2, 5.0)
    assert status == {"r0": ("faulted", "silent for 5.2 s (> 5.0 s)")} and tb.state["r0"].status == "faulted"
    assert tb.update_status({}, 30.0, 5.0) == {"r1": ("faulted", "silent for 14.8 s (> 5.0 s)")}
    assert tb.update_status({}, 40.0, 5.0) == {}, "a fault is reported once"

    back = {"r0": frame(asm, "r0", T + 9 * S, 41.0, 1.5)}
    status = tb.update_status(back, 41.0, 5.0)
    assert status == {"r0": ("reconnected", "frames again")}
    assert tb.state["r0"].status == "active" and tb.state["r1"].status == "faulted"
    events = tb.events(9, back, {}, status)
    assert [type(e).__name__ for e in events] == ["RobotStatusChanged", "ActionExecuted", "FrameObserved"]
    assert isinstance(events[0], RobotStatusChanged) and events[0].status == "reconnected"
    assert events[0].stamp_ns == T + 9 * S and isinstance(events[2], FrameObserved)


def test_a_robot_never_heard_from_is_faulted() -> None:
    asm = _asm()
    tb = TickBuilder(asm, ["r0", "r1"])
    frames = {"r0": frame(asm, "r0", T, 1.0, 1.0)}
    assert tb.update_status(frames, 1.0, 5.0) == {"r1": ("faulted", "never heard from (> 5.0 s)")}


# ----------------------------------------------------------------------------- attachments


def test_attachments_round_trip_and_sequence_gaps_are_counted() -> None:
    att = attachment(41, T, b"gid")
    assert len(att) == 32 and parse_attachment(att) == (41, T, b"gid".ljust(16, b"\0"))
    assert parse_attachment(att[:-1]) is None and parse_attachment(None) is None
    asm = _asm()
    for seq in (1, 2, 5, 6):
        asm.on_message("r0", "camera_info", rm.camera_info(CAM, 0, "cam"), 1.0, seq)
    assert asm.streams["r0"].gaps == 2 and asm.streams["r1"].gaps == 0


# ----------------------------------------------------------------------------- bad input


def all_but_detections(asm: TeamAssembler) -> None:
    """Camera info, pose, depth and RGB of r0's frame at ``T``: only its detections are missing."""
    info(asm, "r0", 10.0)
    pose(asm, "r0", T, 10.0, 1.0)
    depth(asm, "r0", T, 10.0)
    rgb(asm, "r0", T, 10.0)


def test_a_refused_message_is_reported_by_the_next_tick_and_the_robot_goes_on() -> None:
    """Issue 16: a detections message naming a category outside the vocabulary is refused
    with a recorded reason and a counter; the frame it belonged to never completes, and
    the robot's next frame is served as usual."""
    from engine.events.types import ObservationRejected
    from engine.reducers import reduce
    from engine.reducers.state import MissionState, RobotState

    asm = _asm()
    tb = TickBuilder(asm, ["r0", "r1"])
    all_but_detections(asm)
    mask = np.zeros((6, 8), np.uint16)
    mask[2:4, 3:5] = 7
    asm.on_message("r0", "detections", rm.detections(mask, {7: "spaceship"}, T, "cam"), 10.0, where="/r0/detections message #3")
    assert asm.fresh("r0", None) is None, "the frame of the refused detections never completes"
    assert asm.streams["r0"].dropped == 1
    later = frame(asm, "r0", T + S, 11.0, 1.2)  # the next frame is fine
    events = tb.events(1, {"r0": later}, {}, {})
    (rej,) = [e for e in events if isinstance(e, ObservationRejected)]
    assert (rej.robot, rej.stream, rej.where, rej.source) == ("r0", "detections", "/r0/detections message #3", "robot:r0")
    assert rej.reason == "detections: category 'spaceship' of id 7 is not in the vocabulary"
    assert [type(e).__name__ for e in events if e.robot == "r0"][-1] == "FrameObserved"  # type: ignore[attr-defined]
    assert not [e for e in tb.events(2, {}, {}, {}) if isinstance(e, ObservationRejected)], "reported once"
    s = MissionState(robots=(RobotState(id="r0", index=0, pose=Pose(x=0.0, y=0.0)),))
    assert reduce(s, rej).robot("r0").rejected == 1


def test_a_mask_of_the_wrong_size_is_refused() -> None:
    asm = _asm()
    tb = TickBuilder(asm, ["r0", "r1"])
    all_but_detections(asm)
    mask = np.zeros((12, 16), np.uint16)  # the depth image is 8 x 6
    mask[2:4, 3:5] = 7
    asm.on_message("r0", "detections", rm.detections(mask, {7: "chair"}, T, "cam"), 10.0)
    assert asm.fresh("r0", None) is None
    (rej,) = [e for e in tb.events(1, {}, {}, {}) if type(e).__name__ == "ObservationRejected"]
    assert rej.reason == "detections: mask 16x12 does not match depth 8x6"  # type: ignore[attr-defined]
