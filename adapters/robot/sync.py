"""Frame synchronisation for the robot bridge: decoded ROS messages in, engine events out.

Pure logic, shared by the live Zenoh transport (:mod:`adapters.robot.bridge`) and bag
ingest (:mod:`adapters.robot.ingest`): no Zenoh, no threads, no clock of its own —
every ``now`` is passed in by the caller (monotonic seconds live, bag seconds when
ingesting), and thread-safety is the caller's business.

* :class:`TeamAssembler` assembles per robot **synchronized frames**
  (:class:`Observation`): depth, detections and RGB with the *same* header stamp
  (exact-time sync), the latest ``CameraInfo``, and the robot's pose at the frame's
  stamp — interpolated between the pose samples either side of it, waiting up to
  ``pose_wait_s`` (after the frame was received) for a sample at or after the stamp, and
  refusing a stamp farther than ``pose_tolerance_s`` from every sample. The camera's
  mounting comes from tf: the transform from the robot's base frame to the depth
  image's ``frame_id`` at the frame's stamp (``/tf_static``, and ``/tf`` for a moving
  mount), an optical frame (z forward, x right, y down); where tf has none, from the
  mission (``camera_height_m``, ``camera_pitch``), said once per robot
  (:attr:`TeamAssembler.notes`). It also turns ``Panorama`` messages into
  ``PanoramaCaptured`` events, counts sequence gaps (from the attachment) and measures
  the path length travelled between frames.
* :class:`TickBuilder` keeps each robot's status (active / faulted), decides which
  robots fault (silent for ``fault_timeout_s``, or no frame at start) and reconnect
  (frames again), and turns one tick's observations into events, per robot in mission
  order: ``RobotStatusChanged``, ``PanoramaCaptured``, ``ActionExecuted`` and
  ``FrameObserved``.
* :func:`input_streams` / :func:`stream_type` name each robot's input streams and their
  ROS message types; :func:`attachment` / :func:`parse_attachment` the 32-byte sample
  attachment (sequence number, source stamp, GID).
"""

from __future__ import annotations

import logging
import math
import struct
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from adapters.robot import messages as rm
from adapters.robot import tf as rtf
from adapters.robot.config import BridgeSpec, RobotLink
from engine.events.base import CameraIntrinsics, Event, Pose
from engine.events.types import (
    ActionExecuted,
    Detection,
    FrameObserved,
    GoalStatusReported,
    ObservationRejected,
    PanoramaCaptured,
    PanoramaView,
    RobotStatusChanged,
)
from engine.mission import Mission

log = logging.getLogger("corelnav.robot")

#: how many unfinished frames (distinct stamps) are kept per robot
MAX_PARTIAL = 8
MAX_POSES = 512

#: stream name → message type (pose and rgb depend on the robot's topics)
STREAM_TYPES = {
    "depth": rm.IMAGE,
    "camera_info": rm.CAMERA_INFO,
    "detections": rm.INSTANCE_DETECTIONS,
    "panorama": rm.PANORAMA,
    "tf": rtf.TF_MESSAGE,
    "tf_static": rtf.TF_MESSAGE,
}
#: streams that belong to the team, not to one robot (one tf tree, frames named per robot)
TEAM_STREAMS = ("tf", "tf_static")
#: a camera rolled more than this about its optical axis is noted: the engine assumes none
MAX_ROLL_RAD = math.radians(2.0)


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
    if t.tf:
        out["tf"] = t.tf
    if t.tf_static:
        out["tf_static"] = t.tf_static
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
    """One robot's synchronized frame, ready to become events.

    ``mask`` holds the robot's detector's *local* ids (0 = none), ``detections`` their
    categories and scores (``InstanceDetections`` decoded, scores kept).
    """

    robot: str
    stamp_ns: int
    pose: Pose
    camera: CameraIntrinsics
    depth: np.ndarray
    mask: np.ndarray
    detections: tuple[Detection, ...]
    rgb: np.ndarray | None
    rx: float


@dataclass
class _Partial:
    depth: np.ndarray | None = None
    frame_id: str = ""
    rgb: np.ndarray | None = None
    det: rm.Detections | None = None
    rx: float = 0.0


@dataclass
class _Stream:
    link: RobotLink
    poses: deque[tuple[int, Pose]] = field(default_factory=lambda: deque(maxlen=MAX_POSES))
    #: the frame the poses are of (the link's ``base_frame``, else an Odometry's ``child_frame_id``)
    base_frame: str = ""
    camera: CameraIntrinsics | None = None
    partial: dict[int, _Partial] = field(default_factory=dict)
    ready: dict[int, Observation] = field(default_factory=dict)
    panoramas: list[tuple[float, PanoramaCaptured]] = field(default_factory=list)
    last_rx: float | None = None
    last_seq: dict[str, int] = field(default_factory=dict)
    gaps: int = 0
    dropped: int = 0
    #: refused messages not yet reported: (stream, reason, where)
    rejected: list[tuple[str, str, str | None]] = field(default_factory=list)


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
        self.streams = {r.id: _Stream(r, base_frame=(r.base_frame or f"{r.ns}/base_footprint").lstrip("/")) for r in spec.robots}
        #: the team's tf tree (``/tf`` and ``/tf_static``)
        self.tf = rtf.TfBuffer()
        #: things said once (a camera mounted from the mission for want of tf, a rolled camera)
        self.notes: list[str] = []
        self._noted: set[tuple[str, str]] = set()

    # -- input
    def on_message(self, robot: str, stream: str, msg: Any, now: float, seq: int | None = None,
                   where: str | None = None) -> None:
        """Take one decoded message; a bad one is refused (counted, and reported by the
        next tick as an ``ObservationRejected`` naming ``where`` it came from)."""
        st = self.streams[robot]
        if stream in TEAM_STREAMS:  # the team's tree: not a sign of this robot's life
            try:
                self.tf.add_message(msg, static=stream == "tf_static")
            except (AttributeError, TypeError, ValueError) as e:
                self._reject(st, stream, f"{stream}: {e}", where)
            return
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
            self._reject(st, stream, str(e), where)

    def _reject(self, st: _Stream, stream: str, reason: str, where: str | None = None) -> None:
        st.dropped += 1
        st.rejected.append((stream, reason, where))
        log.warning("robot %s: %s refused%s: %s", st.link.id, stream, f" ({where})" if where else "", reason)

    def refuse(self, robot: str, stream: str, reason: str, where: str | None = None) -> None:
        """Refuse a message the caller could not even decode."""
        self._reject(self.streams[robot], stream, reason, where)

    def rejections(self, robot: str) -> list[tuple[str, str, str | None]]:
        """The robot's refused messages since the last call (and forgets them)."""
        st = self.streams[robot]
        out, st.rejected = st.rejected, []
        return out

    def _camera(self, st: _Stream, msg: Any) -> CameraIntrinsics:
        h, pitch = self._mount[st.link.id]
        return rm.intrinsics_of(msg, h, pitch, *self._depth_range)

    def _on(self, st: _Stream, stream: str, msg: Any, now: float) -> None:
        if stream == "pose":
            frame = str(msg.header.frame_id).lstrip("/")
            if frame != self.spec.map_frame:
                raise rm.MessageError(f"pose in frame {frame!r}, expected the map frame {self.spec.map_frame!r}")
            p = msg.pose.pose if hasattr(msg, "child_frame_id") else msg.pose
            if hasattr(msg, "child_frame_id") and not st.link.base_frame and str(msg.child_frame_id).strip("/"):
                st.base_frame = str(msg.child_frame_id).strip("/")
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
                part.frame_id = str(msg.header.frame_id).strip("/")
            elif stream == "rgb":
                part.rgb = rm.rgb_of(msg)
            elif stream == "detections":
                part.det = rm.detections_of(msg)
        self._complete(st, now)

    def _pose_at(self, st: _Stream, stamp: int, now: float, rx: float) -> Pose | None:
        """The robot's pose at ``stamp``, interpolated between the samples either side."""
        if not st.poses:
            return None
        after = st.poses[-1][0] >= stamp
        if not after and now - rx < self.spec.pose_wait_s:
            return None  # a pose at or after the stamp may still come
        got = rtf.interpolate_pose([(t, (p.x, p.y, p.yaw)) for t, p in st.poses], stamp, int(self.spec.pose_tolerance_s * 1e9))
        return Pose(x=got[0], y=got[1], yaw=got[2]) if got is not None else None

    def note(self, robot: str, key: str, text: str) -> None:
        """Say ``text`` once (per robot and key): logged, and kept in :attr:`notes`."""
        if (robot, key) not in self._noted:
            self._noted.add((robot, key))
            self.notes.append(text)
            log.warning("%s", text)

    def mounted(self, st: _Stream, cam: CameraIntrinsics, frame_id: str, stamp: int) -> CameraIntrinsics:
        """``cam`` with its mounting from tf (base frame to ``frame_id`` at ``stamp``), else as configured."""
        base = st.base_frame
        tf = self.tf.lookup(base, frame_id, stamp) if frame_id and base else None
        if tf is None:
            self.note(st.link.id, "mount", f"robot {st.link.id}: no transform from {base or '(no base frame)'} to "
                      f"{frame_id or '(no camera frame_id)'} in tf; the camera mounting comes from the mission "
                      f"(height {cam.height_m:g} m, pitch {cam.pitch:g} rad, at the robot's origin)")
            return cam
        m = rtf.camera_mount(tf)
        if abs(m.roll) > MAX_ROLL_RAD:
            self.note(st.link.id, "roll", f"robot {st.link.id}: camera {frame_id} is rolled {math.degrees(m.roll):.1f} deg "
                      "about its optical axis; the engine takes it as level")
        # rounded to a nanometre / nanoradian: a mount straight ahead reads 0, not 1e-17
        return cam.model_copy(update={"forward_m": round(m.forward_m, 9), "left_m": round(m.left_m, 9),
                                      "height_m": round(m.height_m, 9), "yaw": round(m.yaw, 9),
                                      "pitch": round(m.pitch, 9), "mount": "tf"})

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
            self._reject(st, "depth", f"depth {w}x{h} does not match camera_info {cam.width}x{cam.height}")
            return None
        mask = part.det.mask if part.det is not None else np.zeros((h, w), np.uint16)
        dets = part.det.detections() if part.det is not None else ()
        rgb = part.rgb
        if mask.shape != (h, w):
            self._reject(st, "detections", f"detections: mask {mask.shape[1]}x{mask.shape[0]} does not match depth {w}x{h}")
            return None
        if rgb is not None and rgb.shape != (h, w, 3):
            self._reject(st, "rgb", f"rgb {rgb.shape[1]}x{rgb.shape[0]} does not match depth {w}x{h}")
            return None
        return Observation(st.link.id, stamp, pose, self.mounted(st, cam, part.frame_id, stamp), part.depth, mask, dets, rgb, part.rx)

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
            views.append(PanoramaView(yaw=float(msg.yaws[k]), depth=depth, mask=det.mask, detections=det.detections(), rgb=rgb))
        stamp = rm.stamp_of(msg.header)
        cam = self.mounted(st, cam, str(msg.camera_info.header.frame_id).strip("/"), stamp)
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
class RobotState:
    """What the bridge knows about one robot between ticks."""

    #: ``active`` or ``faulted`` (a faulted robot's commands are dropped; the policy ignores it)
    status: str = "active"
    #: stamp and pose of the last frame turned into events
    last_stamp: int | None = None
    last_pose: Pose | None = None
    #: whether the robot was last sent a goal to drive to (set by the transport; a stop clears it)
    moving: bool = False
    #: control messages sent to it this run (the transport counts; the heartbeat announces)
    control: int = 0


class TickBuilder:
    """Robot status and one tick's observations → events, in mission order (live and ingest)."""

    def __init__(self, assembler: TeamAssembler, robots: Sequence[str]):
        self.asm = assembler
        self.robots = list(robots)
        self.state = {r: RobotState() for r in robots}

    def update_status(self, frames: dict[str, Observation], now: float, fault_timeout_s: float,
                      start: bool = False) -> dict[str, tuple[str, str]]:
        """This tick's status changes ``robot → (status, reason)``, applied to :attr:`state`.

        At the start (tick 0) every robot without a frame is faulted. Later, an active robot
        without a frame that has been silent (nothing received) for more than
        ``fault_timeout_s`` — or was never heard from — is faulted; a faulted robot that
        delivers a frame again is reconnected (and active). ``now`` is on the assembler's clock.
        """
        out: dict[str, tuple[str, str]] = {}
        for r in self.robots:
            rs = self.state[r]
            last = self.asm.streams[r].last_rx
            if rs.status == "faulted" and r in frames:
                out[r] = ("reconnected", "frames again")
                rs.status = "active"
            elif rs.status == "active" and r not in frames:
                if start:
                    out[r] = ("faulted", "no frame at start")
                elif last is None or now - last > fault_timeout_s:
                    silent = "never heard from" if last is None else f"silent for {now - last:.1f} s"
                    out[r] = ("faulted", f"{silent} (> {fault_timeout_s} s)")
                else:
                    continue
                rs.status = "faulted"
        return out

    def events(self, tick: int, frames: dict[str, Observation], panoramas: dict[str, PanoramaCaptured],
               status: dict[str, tuple[str, str]], with_action: bool = True,
               goals: dict[str, list[GoalStatusReported]] | None = None) -> list[Event]:
        """One tick's events, per robot in mission order: refusals, status, goal news
        (``goals``: what its navigation stack said), panorama, action, frame."""
        out: list[Event] = []
        for r in self.robots:
            rs = self.state[r]
            src = f"robot:{r}"
            obs = frames.get(r)
            for stream, reason, where in self.asm.rejections(r):
                out.append(ObservationRejected(robot=r, stream=stream, reason=reason, where=where, tick=tick, source=src,
                                               stamp_ns=obs.stamp_ns if obs else rs.last_stamp))
            if r in status:
                st, why = status[r]
                out.append(RobotStatusChanged(robot=r, status=st, reason=why, tick=tick, source=src,
                                              stamp_ns=obs.stamp_ns if obs else rs.last_stamp))
            out.extend((goals or {}).get(r, ()))
            if r in panoramas:
                out.append(panoramas[r].model_copy(update={"tick": tick}))
            if obs is None:
                continue
            if with_action:
                dist = self.asm.travelled(r, rs.last_stamp, rs.last_pose, obs)
                out.append(ActionExecuted(robot=r, action="waypoint" if rs.moving or dist > 1e-9 else "stop", distance=dist,
                                          tick=tick, source=src, stamp_ns=obs.stamp_ns))
            out.append(FrameObserved(robot=r, pose=obs.pose, camera=obs.camera, depth=obs.depth, mask=obs.mask,
                                     detections=obs.detections, rgb=obs.rgb, tick=tick, source=src, stamp_ns=obs.stamp_ns))
            self.asm.consume(r, obs.stamp_ns)
            rs.last_stamp, rs.last_pose = obs.stamp_ns, obs.pose
        return out
