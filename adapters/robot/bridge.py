"""``RobotAdapter``: the engine's adapter for a team of ROS 2 robots reached over Zenoh.

This module is the transport: the Zenoh session, subscriptions, publishers, the
threads Zenoh calls back on and the clock. Frame synchronisation — which messages
make one frame, which pose goes with it, when a robot is faulted — is the pure
:mod:`adapters.robot.sync` (:class:`~adapters.robot.sync.TeamAssembler`,
:class:`~adapters.robot.sync.TickBuilder`), shared with bag ingest.

Per robot the bridge subscribes to its pose, RGB, depth, ``CameraInfo``, instance
detections and (optionally) panoramas (topics from :class:`~adapters.robot.config.BridgeSpec`)
and feeds every decoded sample, stamped with the bridge's monotonic clock, to the
assembler.

A tick (``execute(commands, tick)``):

1. commands become ROS messages, by the command's ``kind`` (its ``purpose`` is never
   read): ``waypoint`` → ``geometry_msgs/PoseStamped`` on the robot's ``goal_pose``
   (Nav2's convention), or, with ``goal_interface = navigate_to_pose``, a goal of Nav2's
   ``NavigateToPose`` action (:mod:`adapters.robot.nav2`), whose accepted / rejected /
   executing / succeeded / aborted / canceled come back as ``GoalStatusReported`` events
   with the next tick (a stop cancels the goal); ``action`` (a primitive) → a goal 0.25 m ahead or the current
   position turned by 30 degrees; ``stop`` → the robot's current pose as goal *and*
   ``std_msgs/String "stop"`` on ``<ns>/corelnav/status``; ``panorama`` →
   ``std_msgs/String "panorama"`` on ``<ns>/corelnav/panorama_request`` and, if the
   robot has a panorama topic, the next panorama is awaited (up to
   ``panorama_timeout_s``); a robot without one gets nothing (logged). Goals farther
   than ``max_goal_distance_m`` from the robot's pose are never sent (logged, counted);
2. the mission heartbeat (``std_msgs/String`` JSON on ``corelnav/mission``:
   ``{"state", "mission", "run", "tick", "control": {robot: messages sent}}``) is
   published;
3. the bridge waits until every active robot has delivered a fresh synchronized frame
   (received after the heartbeat, newer than its last one), or ``tick_period_s`` passes;
4. the tick's events come from :meth:`~adapters.robot.sync.TickBuilder.events`
   (``RobotStatusChanged``, ``GoalStatusReported``, ``PanoramaCaptured``,
   ``ActionExecuted``, ``FrameObserved`` per robot in mission order; ``source`` is ``robot:<id>``, ``stamp_ns`` the robot's
   header stamp).

Reliability: a robot silent for ``fault_timeout_s`` is reported ``faulted`` (the policy
then ignores it) and sent a stop; when it speaks again it is ``reconnected``. Samples
that carry a CoRelNav/rmw_zenoh-style attachment (sequence number, source timestamp,
GID) are checked for gaps (``RobotAdapter.gaps``). ``close()`` — called by the runtime
at mission end, on Ctrl-C and when the engine faults — stops every robot and publishes
the ``ended`` heartbeat; it is idempotent.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from adapters.robot import messages as rm
from adapters.robot.config import BridgeSpec, RobotLink, bridge_spec
from adapters.robot.keys import team_key, topic_key
from adapters.robot.sync import (
    Observation,
    TeamAssembler,
    TickBuilder,
    attachment,
    input_streams,
    parse_attachment,
    stream_type,
)
from engine.events.base import Event
from engine.events.types import CommandIssued, GoalStatusReported, PanoramaCaptured
from engine.mission import Mission

log = logging.getLogger("corelnav.robot")

FORWARD_M = 0.25
TURN_RAD = math.radians(30.0)
#: how often start() repeats the ``started`` heartbeat until every robot answered
HEARTBEAT_REPEAT_S = 0.25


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
        #: per robot with ``goal_interface = navigate_to_pose``: its action client
        self._nav: dict[str, Any] = {}
        #: what the action servers said since the last tick, per robot
        self._goal_news: dict[str, list[GoalStatusReported]] = {}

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
        status = self.ticks.update_status(frames, self._clock(), self.spec.fault_timeout_s, start=True)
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
            status = tb.update_status(frames, self._clock(), spec.fault_timeout_s)
            news = {r: [e.model_copy(update={"tick": tick}) for e in evs] for r, evs in self._goal_news.items() if evs}
            self._goal_news = {}
        for r in panorama - set(pans):
            log.warning("tick %d: %s: no panorama within %.1f s", tick, r, spec.panorama_timeout_s)
        for r, (st, _why) in status.items():
            if st == "faulted":
                self._stop(r, tick)
        return tb.events(tick, frames, pans, status, goals=news)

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
            for c in self._nav.values():
                try:
                    c.close()
                except Exception:  # noqa: BLE001
                    pass
            self._nav.clear()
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
        rm.typestore()  # built before any Zenoh callback needs it (see messages.typestore)
        if any(link.topics.goal_interface == "navigate_to_pose" for link in self.spec.robots):
            from adapters.robot.nav2 import register_types

            register_types()
        if self._session is None:
            self._session = zenoh.open(zenoh_config(self.spec))
        keys: set[str] = set()
        for link in self.spec.robots:
            for stream, topic in input_streams(link).items():
                key = self._key(link, topic, stream_type(link, stream))
                if key in keys:
                    continue  # a team topic (``/tf``) listed by every robot: one subscription
                keys.add(key)
                self._subs.append(self._session.declare_subscriber(key, self._callback(link.id, stream, stream_type(link, stream))))
            if link.topics.goal_interface == "navigate_to_pose" and link.id not in self._nav:
                from adapters.robot.nav2 import NavigateToPoseClient

                self._nav[link.id] = NavigateToPoseClient(
                    self._session, link.ns, link.id, self._on_goal_update, action=link.topics.navigate_action,
                    key_prefix=self.spec.key_prefix, frame_id=self.spec.map_frame, key_convention=self.spec.key_convention)

    def _on_goal_update(self, u: Any) -> None:
        """An action client's news (a Zenoh thread): kept for the next tick's events."""
        with self._lock:
            client = self._nav.get(u.robot)
            # the client's own record: it is set before the goal is sent, so even an answer
            # that comes back before send() returns is judged against the right goal
            latest = client.latest if client is not None else None
            ev = GoalStatusReported(robot=u.robot, goal_id=u.goal_id, status=u.status, x=u.x, y=u.y, reason=u.reason,
                                    superseded=latest is not None and latest != u.goal_id, source=f"robot:{u.robot}",
                                    stamp_ns=self._robot_stamp(u.robot) if self.ticks is not None else None)
            self._goal_news.setdefault(u.robot, []).append(ev)
            log.info("robot %s: goal %s (%.2f, %.2f) %s: %s", u.robot, u.goal_id[:8], u.x, u.y, u.status, u.reason)
            self._lock.notify_all()

    def _callback(self, robot: str, stream: str, msgtype: str) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            where = str(sample.key_expr)
            try:
                msg = rm.decode(sample.payload.to_bytes(), msgtype)
            except Exception as e:  # noqa: BLE001 - a bad sample must not kill the session
                with self._lock:
                    if self.asm is not None:  # recorded with the next tick, like any refusal
                        self.asm.refuse(robot, stream, f"cannot decode {msgtype} ({type(e).__name__})", where)
                return
            att = parse_attachment(sample.attachment.to_bytes() if sample.attachment is not None else None)
            with self._lock:
                if self.asm is not None:
                    self.asm.on_message(robot, stream, msg, self._clock(), att[0] if att else None, where=where)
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

    def _goal(self, robot: str, x: float, y: float, yaw: float, tick: int, moving: bool) -> bool:
        """Send a ``goal_pose``; ``moving`` is False for a stop (the goal is the current pose)."""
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
        client = self._nav.get(robot)
        if client is not None:  # Nav2's action: a stop cancels the goal being pursued
            if moving:
                client.send(x, y, yaw, self._robot_stamp(robot))
                rs.control += 1  # a control message like a publication (the lockstep team counts it)
            else:
                client.cancel()
            rs.moving = moving
            return True
        msg = rm.pose_stamped(self._robot_stamp(robot), self.spec.map_frame, x, y, yaw)
        self._publish(robot, link.topics.goal, rm.POSE_STAMPED, msg, self._robot_stamp(robot))
        rs.moving = moving
        return True

    def _stop(self, robot: str, tick: int) -> None:
        assert self.spec is not None and self.ticks is not None
        rs = self.ticks.state[robot]
        link = self.spec.link(robot)
        if rs.last_pose is not None:
            self._goal(robot, rs.last_pose.x, rs.last_pose.y, rs.last_pose.yaw, tick, moving=False)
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
            self._goal(cmd.robot, gx, gy, yaw, tick, moving=True)
        elif cmd.kind == "action":
            if pose is None or cmd.action is None:
                log.warning("tick %d: %s: action %s without a known pose; not sent", tick, cmd.robot, cmd.action)
                return False
            if cmd.action == "forward":
                self._goal(cmd.robot, pose.x + FORWARD_M * math.cos(pose.yaw), pose.y + FORWARD_M * math.sin(pose.yaw),
                           pose.yaw, tick, moving=True)
            else:
                dyaw = TURN_RAD if cmd.action == "turn_left" else -TURN_RAD
                self._goal(cmd.robot, pose.x, pose.y, math.atan2(math.sin(pose.yaw + dyaw), math.cos(pose.yaw + dyaw)),
                           tick, moving=True)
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
