"""``RobotAdapter``: the engine's adapter for a team of ROS 2 robots reached over Zenoh.

Per robot the bridge subscribes to its pose, RGB, depth, ``CameraInfo``, instance
detections and (optionally) panoramas (topics from :class:`~adapters.robot.config.BridgeSpec`),
and assembles **synchronized frames**: depth, detections and RGB with the *same* header
stamp (exact-time sync), the latest ``CameraInfo``, and the pose sample nearest to the
frame's stamp — waiting up to ``pose_wait_s`` for a pose at or after the stamp, so that
the nearest sample is well defined, and refusing poses farther than
``pose_tolerance_s``.

A tick (``execute(commands, tick)``):

1. commands become ROS messages: ``waypoint`` → ``geometry_msgs/PoseStamped`` on the
   robot's ``goal_pose`` (Nav2's convention); ``action`` (a primitive) → a goal 0.25 m
   ahead or the current position turned by 30 degrees; ``stop`` → the robot's current
   pose as goal *and* ``std_msgs/String "stop"`` on ``<ns>/corelnav/status``;
   ``panorama`` → ``std_msgs/String "panorama"`` on ``<ns>/corelnav/panorama_request``
   and, if the robot has a panorama topic, the next panorama is awaited (up to
   ``panorama_timeout_s``); a robot without one gets nothing (logged). Goals farther
   than ``max_goal_distance_m`` from the robot's pose are never sent (logged, counted);
2. the mission heartbeat (``std_msgs/String`` JSON on ``corelnav/mission``:
   ``{"state", "mission", "run", "tick", "control": {robot: messages sent}}``) is
   published;
3. the bridge waits until every active robot has delivered a fresh synchronized frame
   (received after the heartbeat, newer than its last one), or ``tick_period_s`` passes;
4. per robot, in mission order: ``RobotStatusChanged`` (faulted / reconnected),
   ``PanoramaCaptured``, ``ActionExecuted`` (``waypoint`` while a goal is active, else
   ``stop``; ``distance`` = path length of the pose samples since the last frame) and
   ``FrameObserved``. Event ``stamp_ns`` is the robot's header stamp (MCAP publish_time);
   ``source`` is ``robot:<id>``.

Reliability: a robot silent for ``fault_timeout_s`` is reported ``faulted`` (the policy
then ignores it) and sent a stop; when it speaks again it is ``reconnected``. Samples
that carry a CoRelNav/rmw_zenoh-style attachment (sequence number, source timestamp,
GID) are checked for gaps (``RobotAdapter.gaps``). ``close()`` — called by the runtime
at mission end, on Ctrl-C and when the engine faults — stops every robot and publishes
the ``ended`` heartbeat; it is idempotent.

:class:`TeamAssembler` holds the synchronization logic without any I/O or clock of its
own, so that :mod:`adapters.robot.ingest` turns a bag into the same events.
"""

from __future__ import annotations

import json
import logging
import math
import os
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from adapters.robot import messages as rm
from adapters.robot.config import BridgeSpec, RobotLink, bridge_spec
from adapters.robot.keys import team_key, topic_key
from engine.events.base import CameraIntrinsics, Event, Pose
from engine.events.types import (
    ActionExecuted,
    CommandIssued,
    FrameObserved,
    PanoramaCaptured,
    PanoramaView,
    RobotStatusChanged,
)
from engine.mission import Mission

log = logging.getLogger("corelnav.robot")

FORWARD_M = 0.25
TURN_RAD = math.radians(30.0)
#: how many unfinished frames (distinct stamps) are kept per robot
MAX_PARTIAL = 8
MAX_POSES = 512
#: how often start() repeats the ``started`` heartbeat until every robot answered
HEARTBEAT_REPEAT_S = 0.25

#: stream name → message type (pose and rgb depend on the robot's topics)
STREAM_TYPES = {
    "depth": rm.IMAGE,
    "camera_info": rm.CAMERA_INFO,
    "detections": rm.INSTANCE_DETECTIONS,
    "panorama": rm.PANORAMA,
}


def stream_type(link: RobotLink, stream: str) -> str:
    """The ROS message type of one of a robot's streams."""
    if stream == "pose":
        return rm.ODOMETRY if link.topics.pose_type == "odometry" else rm.POSE_STAMPED
    if stream == "rgb":
        return rm.COMPRESSED_IMAGE if link.topics.rgb_compressed else rm.IMAGE
    return STREAM_TYPES[stream]


def input_streams(link: RobotLink) -> dict[str, str]:
    """Stream name → relative topic for everything the bridge subscribes to."""
    t = link.topics
    out = {"pose": t.pose, "depth": t.depth, "camera_info": t.camera_info}
    if t.rgb:
        out["rgb"] = t.rgb
    if t.detections:
        out["detections"] = t.detections
    if t.panorama:
        out["panorama"] = t.panorama
    return out


# ----------------------------------------------------------------------------- attachments

_ATT = struct.Struct("<qq16s")


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """Sequence number, source timestamp and 16-byte GID, little endian (32 bytes)."""
    return _ATT.pack(int(seq), int(stamp_ns), gid[:16].ljust(16, b"\0"))


def parse_attachment(data: bytes | None) -> tuple[int, int, bytes] | None:
    if data is None or len(data) != _ATT.size:
        return None
    seq, stamp, gid = _ATT.unpack(data)
    return int(seq), int(stamp), bytes(gid)


# ----------------------------------------------------------------------------- assembly


@dataclass
class Observation:
    """One robot's synchronized frame, ready to become events."""

    robot: str
    stamp_ns: int
    pose: Pose
    camera: CameraIntrinsics
    depth: np.ndarray
    instances: np.ndarray
    categories: dict[int, str]
    rgb: np.ndarray | None
    rx: float


@dataclass
class _Partial:
    depth: np.ndarray | None = None
    rgb: np.ndarray | None = None
    det: rm.Detections | None = None
    rx: float = 0.0


@dataclass
class _Stream:
    link: RobotLink
    poses: deque[tuple[int, Pose]] = field(default_factory=lambda: deque(maxlen=MAX_POSES))
    camera: CameraIntrinsics | None = None
    partial: dict[int, _Partial] = field(default_factory=dict)
    ready: dict[int, Observation] = field(default_factory=dict)
    panoramas: list[tuple[float, PanoramaCaptured]] = field(default_factory=list)
    last_rx: float | None = None
    last_seq: dict[str, int] = field(default_factory=dict)
    gaps: int = 0
    dropped: int = 0


class TeamAssembler:
    """Decoded ROS messages in, synchronized observations out; times are passed in.

    ``now`` is whatever clock the caller runs on: monotonic seconds live, bag seconds
    when ingesting. Thread-safety is the caller's business (the bridge holds a lock).
    """

    def __init__(self, spec: BridgeSpec, mission: Mission):
        self.spec = spec
        s = mission.sensors
        self._mount = {
            r.id: (r.camera_height_m if r.camera_height_m is not None else s.camera_height_m, r.camera_pitch)
            for r in spec.robots
        }
        self._depth_range = (s.depth_min_m, s.depth_max_m)
        self.streams = {r.id: _Stream(r) for r in spec.robots}

    # -- input
    def on_message(self, robot: str, stream: str, msg: Any, now: float, seq: int | None = None) -> None:
        st = self.streams[robot]
        st.last_rx = now
        if seq is not None:
            last = st.last_seq.get(stream)
            if last is not None and seq > last + 1:
                st.gaps += seq - last - 1
                log.warning("robot %s: %s lost %d message(s) (seq %d -> %d)", robot, stream, seq - last - 1, last, seq)
            st.last_seq[stream] = seq
        try:
            self._on(st, stream, msg, now)
        except rm.MessageError as e:
            st.dropped += 1
            log.warning("robot %s: %s dropped: %s", robot, stream, e)

    def _camera(self, st: _Stream, msg: Any) -> CameraIntrinsics:
        h, pitch = self._mount[st.link.id]
        return rm.intrinsics_of(msg, h, pitch, *self._depth_range)

    def _on(self, st: _Stream, stream: str, msg: Any, now: float) -> None:
        if stream == "pose":
            frame = str(msg.header.frame_id).lstrip("/")
            if frame != self.spec.map_frame:
                raise rm.MessageError(f"pose in frame {frame!r}, expected the map frame {self.spec.map_frame!r}")
            p = msg.pose.pose if hasattr(msg, "child_frame_id") else msg.pose
            stamp = rm.stamp_of(msg.header)
            if st.poses and stamp < st.poses[-1][0]:
                st.poses.clear()  # the robot's clock went back (restart, bag loop)
            st.poses.append((stamp, rm.pose_of(p)))
        elif stream == "camera_info":
            st.camera = self._camera(st, msg)
        elif stream == "panorama":
            st.panoramas.append((now, self._panorama(st, msg)))
        else:
            stamp = rm.stamp_of(msg.header)
            part = st.partial.get(stamp)
            if part is None:
                part = st.partial[stamp] = _Partial()
                for old in sorted(st.partial)[:-MAX_PARTIAL]:
                    del st.partial[old]
            part.rx = now
            if stream == "depth":
                part.depth = rm.depth_mm_of(msg)
            elif stream == "rgb":
                part.rgb = rm.rgb_of(msg)
            elif stream == "detections":
                part.det = rm.detections_of(msg)
        self._complete(st, now)

    def _pose_at(self, st: _Stream, stamp: int, now: float, rx: float) -> Pose | None:
        if not st.poses:
            return None
        after = st.poses[-1][0] >= stamp
        if not after and now - rx < self.spec.pose_wait_s:
            return None  # a pose at or after the stamp may still come
        best = min(st.poses, key=lambda sp: abs(sp[0] - stamp))
        if abs(best[0] - stamp) > self.spec.pose_tolerance_s * 1e9:
            return None
        return best[1]

    def _complete(self, st: _Stream, now: float) -> None:
        t = st.link.topics
        for stamp in sorted(st.partial):
            part = st.partial[stamp]
            if part.depth is None or st.camera is None:
                continue
            if t.rgb and part.rgb is None:
                continue
            if t.detections and part.det is None:
                continue
            pose = self._pose_at(st, stamp, now, part.rx)
            if pose is None:
                continue
            del st.partial[stamp]
            obs = self._observation(st, stamp, pose, part)
            if obs is not None:
                st.ready[stamp] = obs
                for old in sorted(st.ready)[:-MAX_PARTIAL]:
                    del st.ready[old]
                for old in [s for s in st.partial if s < stamp]:
                    del st.partial[old]  # older frames that never completed are gone

    def _observation(self, st: _Stream, stamp: int, pose: Pose, part: _Partial) -> Observation | None:
        cam = st.camera
        assert cam is not None and part.depth is not None
        h, w = part.depth.shape
        if (cam.height, cam.width) != (h, w):
            st.dropped += 1
            log.warning("robot %s: depth %dx%d does not match camera_info %dx%d", st.link.id, w, h, cam.width, cam.height)
            return None
        inst = part.det.mask if part.det is not None else np.zeros((h, w), np.uint16)
        cats = dict(part.det.categories) if part.det is not None else {}
        rgb = part.rgb
        if inst.shape != (h, w) or (rgb is not None and rgb.shape != (h, w, 3)):
            st.dropped += 1
            log.warning("robot %s: rgb/detections size does not match depth %dx%d", st.link.id, w, h)
            return None
        return Observation(st.link.id, stamp, pose, cam, part.depth, inst, cats, rgb, part.rx)

    def _panorama(self, st: _Stream, msg: Any) -> PanoramaCaptured:
        cam = self._camera(st, msg.camera_info)
        n = len(msg.yaws)
        if not n or len(msg.depth) != n or len(msg.detections) != n or len(msg.rgb) not in (0, n):
            raise rm.MessageError("panorama: yaws, depth, detections (and rgb) must have one entry per view")
        views = []
        for k in range(n):
            depth = rm.depth_mm_of(msg.depth[k])
            det = rm.detections_of(msg.detections[k])
            rgb = rm.rgb_of(msg.rgb[k]) if len(msg.rgb) else None
            if depth.shape != (cam.height, cam.width) or det.mask.shape != depth.shape:
                raise rm.MessageError(f"panorama view {k}: image size does not match its camera_info")
            views.append(PanoramaView(yaw=float(msg.yaws[k]), depth=depth, instances=det.mask, categories=det.categories, rgb=rgb))
        stamp = rm.stamp_of(msg.header)
        return PanoramaCaptured(robot=st.link.id, pose=rm.pose_of(msg.pose), camera=cam, views=tuple(views),
                                source=f"robot:{st.link.id}", stamp_ns=stamp)

    # -- output
    def fresh(self, robot: str, after_stamp: int | None, after_rx: float | None = None) -> Observation | None:
        """The newest ready frame newer than ``after_stamp`` (and received after ``after_rx``)."""
        st = self.streams[robot]
        for stamp in sorted(st.ready, reverse=True):
            obs = st.ready[stamp]
            if (after_stamp is None or stamp > after_stamp) and (after_rx is None or obs.rx >= after_rx):
                return obs
            break
        return None

    def consume(self, robot: str, upto_stamp: int) -> None:
        st = self.streams[robot]
        for s in [s for s in st.ready if s <= upto_stamp]:
            del st.ready[s]

    def panorama(self, robot: str, after_rx: float) -> PanoramaCaptured | None:
        """The first panorama received at or after ``after_rx`` (older ones are discarded)."""
        st = self.streams[robot]
        while st.panoramas:
            rx, pan = st.panoramas.pop(0)
            if rx >= after_rx:
                return pan
        return None

    def travelled(self, robot: str, since_stamp: int | None, since_pose: Pose | None, obs: Observation) -> float:
        """Path length of the pose samples between the previous frame and ``obs``."""
        if since_pose is None:
            return 0.0
        pts = [since_pose]
        pts += [p for s, p in self.streams[robot].poses if (since_stamp is None or s > since_stamp) and s < obs.stamp_ns]
        pts.append(obs.pose)
        return float(sum(a.distance(b) for a, b in zip(pts, pts[1:], strict=False)))


@dataclass
class _RobotState:
    status: str = "active"
    last_stamp: int | None = None
    last_pose: Pose | None = None
    moving: bool = False
    control: int = 0


class TickBuilder:
    """Turns one tick's observations into events, in mission order (shared with ingest)."""

    def __init__(self, assembler: TeamAssembler, robots: Sequence[str]):
        self.asm = assembler
        self.robots = list(robots)
        self.state = {r: _RobotState() for r in robots}

    def events(self, tick: int, frames: dict[str, Observation], panoramas: dict[str, PanoramaCaptured],
               status: dict[str, tuple[str, str]], with_action: bool = True) -> list[Event]:
        out: list[Event] = []
        for r in self.robots:
            rs = self.state[r]
            src = f"robot:{r}"
            obs = frames.get(r)
            if r in status:
                st, why = status[r]
                out.append(RobotStatusChanged(robot=r, status=st, reason=why, tick=tick, source=src,
                                              stamp_ns=obs.stamp_ns if obs else rs.last_stamp))
            if r in panoramas:
                out.append(panoramas[r].model_copy(update={"tick": tick}))
            if obs is None:
                continue
            if with_action:
                dist = self.asm.travelled(r, rs.last_stamp, rs.last_pose, obs)
                out.append(ActionExecuted(robot=r, action="waypoint" if rs.moving or dist > 1e-9 else "stop", distance=dist,
                                          tick=tick, source=src, stamp_ns=obs.stamp_ns))
            out.append(FrameObserved(robot=r, pose=obs.pose, camera=obs.camera, depth=obs.depth, instances=obs.instances,
                                     categories=obs.categories, rgb=obs.rgb, tick=tick, source=src, stamp_ns=obs.stamp_ns))
            self.asm.consume(r, obs.stamp_ns)
            rs.last_stamp, rs.last_pose = obs.stamp_ns, obs.pose
        return out


# ----------------------------------------------------------------------------- zenoh


def zenoh_config(spec: BridgeSpec, listen: Sequence[str] = ()) -> Any:
    """A Zenoh config: explicit endpoints, multicast scouting off unless asked for."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(spec.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(spec.multicast_scouting))
    conf.insert_json5("connect/endpoints", json.dumps(list(spec.endpoints)))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen or spec.listen)))
    return conf


class RobotBridgeError(RuntimeError):
    """The robots cannot be reached or never delivered a usable frame."""


class RobotAdapter:
    """The ROS 2 robot team behind the engine's :class:`~engine.adapter.Adapter` protocol."""

    name = "robot"

    def __init__(self, mission: Mission | None = None, clock: Callable[[], float] = time.monotonic):
        self.mission = mission
        self.spec: BridgeSpec | None = bridge_spec(mission) if mission is not None else None
        self._clock = clock
        self._lock = threading.Condition()
        self._session: Any = None
        self._subs: list[Any] = []
        self._pubs: dict[tuple[str, str], Any] = {}
        self._gid = os.urandom(16)
        self._pub_seq: dict[tuple[str, str], int] = {}
        self._run = ""
        self.asm: TeamAssembler | None = None
        self.ticks: TickBuilder | None = None
        #: goals refused by the max-distance check, as (tick, robot, distance)
        self.rejected: list[tuple[int, str, float]] = []
        self.closed = False

    # -- protocol
    def start(self, mission: Mission) -> list[Event]:
        self.mission = mission
        self.spec = bridge_spec(mission)
        self.asm = TeamAssembler(self.spec, mission)
        self.ticks = TickBuilder(self.asm, [r.id for r in mission.robots])
        self._run = os.urandom(8).hex()
        self.closed = False
        self._open()
        deadline = self._clock() + self.spec.start_timeout_s
        t0 = self._clock()
        frames: dict[str, Observation] = {}
        next_hb = t0
        with self._lock:
            while True:
                if self._clock() >= next_hb:  # repeated until heard: the first may precede routing
                    self._heartbeat("started", 0)
                    next_hb = self._clock() + HEARTBEAT_REPEAT_S
                for r in self.ticks.robots:
                    if r not in frames:
                        obs = self.asm.fresh(r, None, t0)
                        if obs is not None:
                            frames[r] = obs
                if len(frames) == len(self.ticks.robots) or self._clock() >= deadline:
                    break
                self._lock.wait(max(0.0, min(next_hb, deadline) - self._clock()))
        if not frames:
            self.close()
            raise RobotBridgeError(
                f"no robot delivered a synchronized frame within {self.spec.start_timeout_s} s on {list(self.spec.endpoints)} "
                f"(keys like {self._key(self.spec.robots[0], self.spec.robots[0].topics.depth, rm.IMAGE)!r})"
            )
        status = {r: ("faulted", "no frame at start") for r in self.ticks.robots if r not in frames}
        for r in status:
            self.ticks.state[r].status = "faulted"
        return self.ticks.events(0, frames, {}, status, with_action=False)

    def execute(self, commands: Sequence[CommandIssued], tick: int) -> list[Event]:
        if self.closed or self.asm is None or self.ticks is None or self.spec is None:
            raise RuntimeError("RobotAdapter.execute called before start() or after close()")
        spec, tb = self.spec, self.ticks
        panorama: set[str] = set()
        for cmd in commands:
            if cmd.robot not in tb.state:
                raise ValueError(f"command for unknown robot {cmd.robot!r}")
            if tb.state[cmd.robot].status != "active":
                log.info("tick %d: %s is %s; %s not sent", tick, cmd.robot, tb.state[cmd.robot].status, cmd.kind)
                continue
            if self._send(cmd, tick):
                panorama.add(cmd.robot)
        t0 = self._clock()
        frames: dict[str, Observation] = {}
        pans: dict[str, PanoramaCaptured] = {}
        min_end = t0 + spec.min_tick_s
        frame_deadline = t0 + spec.tick_period_s
        pan_deadline = t0 + max(spec.tick_period_s, spec.panorama_timeout_s)
        with self._lock:
            self._heartbeat("running", tick)
            while True:
                now = self._clock()
                self._poll(frames, pans, panorama, t0, now)
                active = [r for r in tb.robots if tb.state[r].status == "active" or self.asm.fresh(r, tb.state[r].last_stamp, t0)]
                frames_done = all(r in frames for r in active) or now >= frame_deadline
                pans_done = all(r in pans for r in panorama) or now >= pan_deadline
                if frames_done and pans_done and now >= min_end:
                    break
                wake = [d for d in (frame_deadline, pan_deadline, min_end) if d > now]
                self._lock.wait(max(0.0, min(wake) - now) if wake else 0.01)
            status = self._status_changes(frames, self._clock())
        for r in panorama - set(pans):
            log.warning("tick %d: %s: no panorama within %.1f s", tick, r, spec.panorama_timeout_s)
        for r, (st, _why) in status.items():
            tb.state[r].status = "active" if st == "reconnected" else st
            if st == "faulted":
                self._stop(r, tick)
        return tb.events(tick, frames, pans, status)

    def close(self) -> None:
        """Stop every robot, publish the ``ended`` heartbeat, close the session (idempotent)."""
        if self.closed:
            return
        self.closed = True
        if self._session is None:
            return
        try:
            if self.ticks is not None:
                for r in self.ticks.robots:
                    self._stop(r, -1)
            self._heartbeat("ended", -1)
        except Exception as e:  # noqa: BLE001 - closing must finish
            log.warning("robot bridge: stopping robots failed: %s", e)
        finally:
            for s in self._subs:
                try:
                    s.undeclare()
                except Exception:  # noqa: BLE001
                    pass
            self._subs.clear()
            self._pubs.clear()
            try:
                self._session.close()
            finally:
                self._session = None

    # -- statistics
    @property
    def gaps(self) -> dict[str, int]:
        return {r: s.gaps for r, s in self.asm.streams.items()} if self.asm else {}

    # -- internals
    def _key(self, link: RobotLink, topic: str, msgtype: str, publish: bool = False) -> str:
        assert self.spec is not None
        return topic_key(link.ns, topic, self.spec.key_convention, prefix=self.spec.key_prefix, domain_id=self.spec.domain_id,
                         msgtype=msgtype if publish else None, type_hash=rm.type_hash(msgtype) if publish else None)

    def _open(self) -> None:
        import zenoh

        assert self.spec is not None and self.asm is not None
        if self._session is None:
            self._session = zenoh.open(zenoh_config(self.spec))
        for link in self.spec.robots:
            for stream, topic in input_streams(link).items():
                self._subs.append(self._session.declare_subscriber(self._key(link, topic, stream_type(link, stream)),
                                                                   self._callback(link.id, stream, stream_type(link, stream))))

    def _callback(self, robot: str, stream: str, msgtype: str) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            try:
                msg = rm.decode(sample.payload.to_bytes(), msgtype)
            except Exception as e:  # noqa: BLE001 - a bad sample must not kill the session
                log.warning("robot %s: undecodable %s sample on %s: %s", robot, msgtype, sample.key_expr, e)
                return
            att = parse_attachment(sample.attachment.to_bytes() if sample.attachment is not None else None)
            with self._lock:
                if self.asm is not None:
                    self.asm.on_message(robot, stream, msg, self._clock(), att[0] if att else None)
                self._lock.notify_all()

        return on_sample

    def _publish(self, robot: str | None, topic: str, msgtype: str, msg: Any, stamp_ns: int) -> None:
        assert self.spec is not None and self._session is not None
        k = (robot or "", topic)
        pub = self._pubs.get(k)
        if pub is None:
            if robot is None:
                key = team_key(topic, self.spec.key_convention, prefix=self.spec.key_prefix, domain_id=self.spec.domain_id,
                               msgtype=msgtype, type_hash=rm.type_hash(msgtype))
            else:
                key = self._key(self.spec.link(robot), topic, msgtype, publish=True)
            pub = self._pubs[k] = self._session.declare_publisher(key)
        seq = self._pub_seq.get(k, 0) + 1
        self._pub_seq[k] = seq
        pub.put(rm.encode(msg, msgtype), attachment=attachment(seq, stamp_ns, self._gid))
        if robot is not None and self.ticks is not None:
            self.ticks.state[robot].control += 1

    def _heartbeat(self, state: str, tick: int) -> None:
        assert self.spec is not None and self.mission is not None and self.ticks is not None
        body = {"state": state, "mission": self.mission.name, "run": self._run, "tick": tick,
                "control": {r: s.control for r, s in self.ticks.state.items()}}
        self._publish(None, self.spec.mission_topic, rm.STRING, rm.string(json.dumps(body, sort_keys=True)), 0)

    def _robot_stamp(self, robot: str) -> int:
        assert self.ticks is not None
        return self.ticks.state[robot].last_stamp or 0

    def _goal(self, robot: str, x: float, y: float, yaw: float, tick: int, purpose: str) -> bool:
        assert self.spec is not None and self.ticks is not None
        rs = self.ticks.state[robot]
        if rs.last_pose is not None:
            d = math.hypot(x - rs.last_pose.x, y - rs.last_pose.y)
            if d > self.spec.max_goal_distance_m:
                self.rejected.append((tick, robot, d))
                log.warning("tick %d: %s: goal (%.2f, %.2f) is %.1f m away (> %.1f m); not sent", tick, robot, x, y, d,
                            self.spec.max_goal_distance_m)
                return False
        link = self.spec.link(robot)
        msg = rm.pose_stamped(self._robot_stamp(robot), self.spec.map_frame, x, y, yaw)
        self._publish(robot, link.topics.goal, rm.POSE_STAMPED, msg, self._robot_stamp(robot))
        rs.moving = purpose != "stop"
        return True

    def _stop(self, robot: str, tick: int) -> None:
        assert self.spec is not None and self.ticks is not None
        rs = self.ticks.state[robot]
        link = self.spec.link(robot)
        if rs.last_pose is not None:
            self._goal(robot, rs.last_pose.x, rs.last_pose.y, rs.last_pose.yaw, tick, "stop")
        self._publish(robot, link.topics.status, rm.STRING, rm.string("stop"), self._robot_stamp(robot))
        rs.moving = False

    def _send(self, cmd: CommandIssued, tick: int) -> bool:
        """Publish one command; True if a panorama is now awaited from the robot."""
        assert self.spec is not None and self.ticks is not None
        rs = self.ticks.state[cmd.robot]
        link = self.spec.link(cmd.robot)
        pose = rs.last_pose
        if cmd.kind == "stop":
            self._stop(cmd.robot, tick)
        elif cmd.kind == "panorama":
            self._publish(cmd.robot, link.topics.panorama_request, rm.STRING, rm.string("panorama"), self._robot_stamp(cmd.robot))
            if link.topics.panorama is None:
                log.info("tick %d: %s has no panorama topic; panorama command not answered", tick, cmd.robot)
                return False
            return True
        elif cmd.kind == "waypoint":
            pts = [(float(x), float(y)) for x, y in cmd.path]
            if cmd.waypoint is not None:
                pts.append((cmd.waypoint.x, cmd.waypoint.y))
            if not pts:
                log.warning("tick %d: %s: waypoint command without a waypoint or path", tick, cmd.robot)
                return False
            gx, gy = pts[-1]
            if cmd.waypoint is not None and cmd.waypoint.yaw is not None:
                yaw = cmd.waypoint.yaw
            else:
                px, py = pts[-2] if len(pts) >= 2 else ((pose.x, pose.y) if pose else (gx, gy))
                yaw = math.atan2(gy - py, gx - px) if (gx, gy) != (px, py) else (pose.yaw if pose else 0.0)
            self._goal(cmd.robot, gx, gy, yaw, tick, cmd.purpose or "waypoint")
        elif cmd.kind == "action":
            if pose is None or cmd.action is None:
                log.warning("tick %d: %s: action %s without a known pose; not sent", tick, cmd.robot, cmd.action)
                return False
            if cmd.action == "forward":
                self._goal(cmd.robot, pose.x + FORWARD_M * math.cos(pose.yaw), pose.y + FORWARD_M * math.sin(pose.yaw),
                           pose.yaw, tick, "action")
            else:
                dyaw = TURN_RAD if cmd.action == "turn_left" else -TURN_RAD
                self._goal(cmd.robot, pose.x, pose.y, math.atan2(math.sin(pose.yaw + dyaw), math.cos(pose.yaw + dyaw)),
                           tick, "action")
        return False

    def _poll(self, frames: dict[str, Observation], pans: dict[str, PanoramaCaptured], wanted: set[str],
              t0: float, now: float) -> None:
        assert self.asm is not None and self.ticks is not None
        for r in self.ticks.robots:
            if r not in frames:
                obs = self.asm.fresh(r, self.ticks.state[r].last_stamp, t0)
                if obs is not None:
                    frames[r] = obs
            if r in wanted and r not in pans:
                pan = self.asm.panorama(r, t0)
                if pan is not None:
                    pans[r] = pan

    def _status_changes(self, frames: dict[str, Observation], now: float) -> dict[str, tuple[str, str]]:
        assert self.asm is not None and self.ticks is not None and self.spec is not None
        out: dict[str, tuple[str, str]] = {}
        for r in self.ticks.robots:
            rs = self.ticks.state[r]
            last = self.asm.streams[r].last_rx
            if rs.status == "faulted" and r in frames:
                out[r] = ("reconnected", "frames again")
            elif rs.status == "active" and r not in frames and (last is None or now - last > self.spec.fault_timeout_s):
                silent = "never heard from" if last is None else f"silent for {now - last:.1f} s"
                out[r] = ("faulted", f"{silent} (> {self.spec.fault_timeout_s} s)")
        return out
