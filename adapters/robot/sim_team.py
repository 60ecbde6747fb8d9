"""A simulated robot team that speaks only ROS 2 messages over Zenoh (a separate process).

``python -m adapters.robot.sim_team --mission M --endpoint tcp/127.0.0.1:PORT``

It runs :mod:`adapters.sim`'s world, renderer and motion primitives for each robot of
mission ``M`` and behaves, on the wire, like a ROS 2 robot behind zenoh-bridge-ros2dds:

* publishes per robot (topics from the mission's ``bridge`` section, see
  :class:`~adapters.robot.config.BridgeSpec`): ``nav_msgs/Odometry`` in the map frame,
  ``sensor_msgs/Image`` RGB (rgb8) and depth (16UC1 mm), ``sensor_msgs/CameraInfo``,
  ``corelnav_msgs/InstanceDetections`` (the simulator's oracle detections: world ids as
  the robot's local ids, true labels, scores; the bridge's perception wrapper adds a
  detector's errors) and, when
  asked on ``corelnav/panorama_request``, a ``corelnav_msgs/Panorama``;
* follows ``geometry_msgs/PoseStamped`` goals on ``goal_pose`` like a Nav2 stack: a
  straight line when it is collision-free, else a path planned on the world's
  navigation grid (the "prior map"), executed with the simulator's primitives (0.25 m
  forward, 30-degree turns, one per step); ``std_msgs/String "stop"`` on
  ``corelnav/status`` clears the goal;
* or, for a robot whose ``goal_interface`` is ``navigate_to_pose``, serves Nav2's
  ``NavigateToPose`` action (:class:`adapters.robot.nav2.NavigateToPoseServer`): a goal
  outside the world is rejected; one with no path is aborted, as is one the robot is
  blocked on for 3 steps; one reached within 0.3 m succeeds; a cancel stops the robot.
  ``--reject-goals 2,5`` / ``--abort-goals 3`` reject or abort those goals (by their
  order, per robot), as a flaky navigation stack would: fault injection for tests.

Two clocks:

* ``--mode lockstep`` (default): the team advances one step per mission heartbeat of the
  bridge (``corelnav/mission``, tick ``N``), after it has received every control
  message the heartbeat announces. Stamps are simulated time (``N * 0.5 s``). A run is
  therefore reproducible, which the adapter conformance check needs. A ``started``
  heartbeat with a new run id resets the team to the mission's start poses.
* ``--mode free --rate HZ``: the team steps on its own timer like real robots; the bridge
  sees whatever arrives.

One process may serve some of the mission's robots (``--robots r1``), as each real robot
runs its own stack: killing that process is a robot going down. With ``--state FILE`` it
writes its robots' poses there after every step and, started again, resumes from them (a
rebooted robot is still where it stopped); a process that hears the heartbeat of a run
already under way joins it at the heartbeat's tick. ``--connect`` dials the bridge
instead of (or besides) listening.

It prints ``READY`` on stdout once its subscriptions are declared; SIGTERM/SIGINT end it.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from adapters.robot import messages as rm
from adapters.robot import tf as rtf
from adapters.robot.config import BridgeSpec, RobotLink, bridge_spec
from adapters.robot.keys import team_key, topic_key
from adapters.robot.nav2 import NavigateToPoseServer
from adapters.robot.sync import attachment, stream_type
from adapters.sim.adapter import SimAdapter, world_of
from adapters.sim.motion import Collider, NavGrid
from engine.events.base import Event, Pose
from engine.events.types import (
    ActionExecuted,
    CommandIssued,
    FrameObserved,
    PanoramaCaptured,
    Waypoint,
)
from engine.mission import Mission, load_mission

log = logging.getLogger("corelnav.sim_team")

#: how long a lockstep step waits for the control messages its heartbeat announces
CONTROL_WAIT_S = 3.0
#: at most one re-publication of the start frames per this many seconds
REPUBLISH_S = 0.2
#: an action goal this close is reached (succeeded); blocked this many steps, aborted
NAV_REACHED_M = 0.3
NAV_BLOCKED_STEPS = 3


def camera_frame(link: RobotLink) -> str:
    return f"{link.ns}/camera_optical_frame"


def base_frame(link: RobotLink) -> str:
    """The frame the simulated robot's odometry is of: the link's ``base_frame``, else ``<ns>/base_link`` (on the floor)."""
    return (link.base_frame or f"{link.ns}/base_link").strip("/")


def static_transforms(links: Sequence[RobotLink], camera_height_m: float) -> Any:
    """``/tf_static`` of simulated robots: each camera's optical frame ``camera_height_m``
    above its base, looking ahead, as a URDF's camera_link + optical frame chain gives."""
    mount = rtf.optical_mount_transform(0.0, camera_height_m)
    return rtf.tf_message([(base_frame(link), camera_frame(link), mount, 0) for link in links])


def observation_messages(ev: Event, link: RobotLink, map_frame: str) -> Iterator[tuple[str, str, str, Any, int]]:
    """ROS messages for one simulator observation: ``(stream, topic, msgtype, msg, stamp_ns)``.

    A ``FrameObserved`` gives the pose first, then camera info, RGB, detections and depth;
    a ``PanoramaCaptured`` gives one ``Panorama``; other events give nothing.
    """
    t = link.topics
    stamp = int(ev.stamp_ns or 0)
    cam_frame = camera_frame(link)
    if isinstance(ev, FrameObserved):
        if t.pose_type == "odometry":
            pose_msg = rm.odometry(stamp, map_frame, base_frame(link), ev.pose)
        else:
            pose_msg = rm.pose_stamped(stamp, map_frame, ev.pose.x, ev.pose.y, ev.pose.yaw)
        yield "pose", t.pose, stream_type(link, "pose"), pose_msg, stamp
        yield "camera_info", t.camera_info, rm.CAMERA_INFO, rm.camera_info(ev.camera, stamp, cam_frame), stamp
        if t.rgb and ev.rgb is not None:
            rgb_msg = rm.compressed_image(ev.rgb, stamp, cam_frame) if t.rgb_compressed else rm.image(ev.rgb, stamp, cam_frame, "rgb8")
            yield "rgb", t.rgb, stream_type(link, "rgb"), rgb_msg, stamp
        if t.detections:
            det_msg = rm.detections(ev.mask, ev.labels(), stamp, cam_frame, {d.id: d.score for d in ev.detections})
            yield "detections", t.detections, rm.INSTANCE_DETECTIONS, det_msg, stamp
        yield "depth", t.depth, rm.IMAGE, rm.image(ev.depth, stamp, cam_frame, "16UC1"), stamp
    elif isinstance(ev, PanoramaCaptured) and t.panorama:
        views = [(v.yaw, v.depth, v.mask, v.detections, v.rgb) for v in ev.views]
        yield "panorama", t.panorama, rm.PANORAMA, rm.panorama(ev.pose, ev.camera, views, stamp, map_frame, cam_frame), stamp


class Navigator:
    """Goal → path, like a navigation stack with a prior map of the (simulated) world."""

    def __init__(self, mission: Mission):
        world = world_of(mission)
        self.grid = NavGrid(world)
        self.colliders = {r.id: Collider(world.obstacles(), r.radius) for r in mission.robots}

    def route(self, robot: str, x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]] | None:
        """A straight line if it is free, else a path on the grid; None: no way there."""
        d = math.hypot(x1 - x0, y1 - y0)
        n = max(2, int(d / 0.02) + 1)
        xs, ys = np.linspace(x0, x1, n), np.linspace(y0, y1, n)
        col = self.colliders[robot]
        if bool((col.clearance(xs, ys) >= col.radius).all()):
            return [(x1, y1)]
        planned = self.grid.plan((x0, y0), (x1, y1))
        return list(planned) if planned else None

    def path(self, robot: str, x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
        """:meth:`route`, or the straight line when there is none (a topic goal has no way to refuse)."""
        return self.route(robot, x0, y0, x1, y1) or [(x1, y1)]


class SimTeam:
    """The team: a :class:`SimAdapter` whose commands come from, and observations go to, Zenoh."""

    def __init__(self, mission: Mission, endpoint: str | None, mode: str = "lockstep", rate_hz: float = 10.0,
                 robots: Sequence[str] | None = None, connect: Sequence[str] = (), state_file: str | None = None,
                 reject_goals: Sequence[int] = (), abort_goals: Sequence[int] = ()):
        import zenoh

        self.full = mission
        self.spec: BridgeSpec = bridge_spec(mission)
        served = list(robots) if robots else [r.id for r in mission.robots]
        unknown = sorted(set(served) - {r.id for r in mission.robots})
        if unknown:
            raise SystemExit(f"--robots: {unknown} are not robots of mission {mission.name}")
        self.mission = mission.model_copy(update={"robots": tuple(r for r in mission.robots if r.id in served)})
        self.state_file = Path(state_file) if state_file else None
        self.mode = mode
        self.rate_hz = rate_hz
        self.sim = SimAdapter()
        self.nav = Navigator(mission)
        self.lock = threading.Lock()
        self.controls: dict[str, list[tuple[str, Any]]] = {r.id: [] for r in self.mission.robots}
        self.received: dict[str, int] = {r.id: 0 for r in self.mission.robots}
        self.heartbeats: queue.Queue[dict[str, Any]] = queue.Queue()
        self.control_cv = threading.Condition(self.lock)
        self.run_id: str | None = None
        self.tick = 0
        self.last_events: list[Event] = []
        self._republished = 0.0
        self.stopping = threading.Event()
        self.gid = os.urandom(16)
        self.seq: dict[str, int] = {}
        rm.typestore()  # built before any Zenoh callback needs it (see messages.typestore)
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps([endpoint] if endpoint else []))
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        self.session = zenoh.open(conf)
        self.pubs: dict[str, Any] = {}
        self.subs: list[Any] = []
        s = self.spec
        for link in (x for x in s.robots if x.id in self.controls):
            t = link.topics
            for name, topic, typ in (("goal", t.goal, rm.POSE_STAMPED), ("status", t.status, rm.STRING),
                                     ("panorama", t.panorama_request, rm.STRING)):
                key = topic_key(link.ns, topic, s.key_convention, prefix=s.key_prefix, domain_id=s.domain_id)
                self.subs.append(self.session.declare_subscriber(key, self._on_control(link.id, name, typ)))
        mkey = team_key(s.mission_topic, s.key_convention, prefix=s.key_prefix, domain_id=s.domain_id)
        self.subs.append(self.session.declare_subscriber(mkey, self._on_heartbeat))
        # Nav2's action, for the robots that take goals so
        self.reject_goals, self.abort_goals = set(reject_goals), set(abort_goals)
        self.nav_servers: dict[str, NavigateToPoseServer] = {}
        self.nav_offered: dict[str, int] = {}
        self.nav_taken: dict[str, int] = {}
        self.nav_followed: dict[str, str | None] = {}
        self.nav_bumps: dict[str, int] = {}
        world = world_of(mission)
        self._extent = (world.width, world.depth)
        for link in (x for x in s.robots if x.id in self.controls and x.topics.goal_interface == "navigate_to_pose"):
            self.nav_servers[link.id] = NavigateToPoseServer(
                self.session, link.ns, action=link.topics.navigate_action, key_prefix=s.key_prefix,
                accept=self._nav_accept(link.id), key_convention=s.key_convention)
            self.nav_offered[link.id] = self.nav_taken[link.id] = self.nav_bumps[link.id] = 0
            self.nav_followed[link.id] = None

    # -- input (zenoh threads)
    def _on_control(self, robot: str, name: str, typ: str) -> Any:
        def cb(sample: Any) -> None:
            msg = rm.decode(sample.payload.to_bytes(), typ)
            with self.control_cv:
                if name == "goal":
                    p = rm.pose_of(msg.pose)
                    self.controls[robot].append(("goal", (p.x, p.y, p.yaw)))
                elif name == "status":
                    if str(msg.data).strip() == "stop":
                        self.controls[robot].append(("stop", None))
                elif str(msg.data).strip() == "panorama":
                    self.controls[robot].append(("panorama", None))
                self.received[robot] += 1
                self.control_cv.notify_all()

        return cb

    def _nav_accept(self, robot: str) -> Any:
        def accept(x: float, y: float, yaw: float) -> bool:
            with self.control_cv:  # a goal is a control message the heartbeat counts
                self.nav_offered[robot] += 1
                n = self.nav_offered[robot]
                self.received[robot] += 1
                self.control_cv.notify_all()
            inside = 0.0 <= x <= self._extent[0] and 0.0 <= y <= self._extent[1]
            ok = inside and n not in self.reject_goals
            log.info("%s: goal %d (%.2f, %.2f) %s", robot, n, x, y, "accepted" if ok else "rejected")
            return ok

        return accept

    def _nav_commands(self, tick: int) -> list[CommandIssued]:
        """Commands from the action servers' goals (never under ``self.lock``: the servers call back into it)."""
        out: list[CommandIssued] = []
        for robot, server in self.nav_servers.items():
            g = server.goal()
            followed = self.nav_followed[robot]
            if g is None:
                if followed is not None:  # canceled (a stop) or ended
                    out.append(CommandIssued(robot=robot, kind="stop", tick=tick))
                    self.nav_followed[robot] = None
                continue
            gid, x, y, yaw = g
            if gid == followed:
                continue
            self.nav_followed[robot] = gid
            self.nav_taken[robot] += 1
            self.nav_bumps[robot] = 0
            st = self.sim.robots[robot].state
            route = self.nav.route(robot, st.x, st.y, x, y)
            if route is None or self.nav_taken[robot] in self.abort_goals:
                server.abort(gid)
                self.nav_followed[robot] = None
                out.append(CommandIssued(robot=robot, kind="stop", tick=tick))
                continue
            out.append(CommandIssued(robot=robot, kind="waypoint", waypoint=Waypoint(x=x, y=y, yaw=yaw), path=tuple(route), tick=tick))
        return out

    def _nav_progress(self, events: list[Event]) -> None:
        """After a step: a goal reached succeeds; one the robot is blocked on for 3 steps is aborted."""
        for robot, server in self.nav_servers.items():
            g = server.goal()
            if g is None or g[0] != self.nav_followed[robot]:
                continue
            st = self.sim.robots[robot].state
            bumped = any(isinstance(e, ActionExecuted) and e.robot == robot and e.collided for e in events)
            self.nav_bumps[robot] = self.nav_bumps[robot] + 1 if bumped else 0
            if math.hypot(st.x - g[1], st.y - g[2]) <= NAV_REACHED_M:
                server.succeed(g[0])
                self.nav_followed[robot] = None
            elif self.nav_bumps[robot] >= NAV_BLOCKED_STEPS:
                server.abort(g[0])
                self.nav_followed[robot] = None

    def _on_heartbeat(self, sample: Any) -> None:
        try:
            body = json.loads(rm.decode(sample.payload.to_bytes(), rm.STRING).data)
        except (ValueError, KeyError):
            return
        if isinstance(body, dict):
            self.heartbeats.put(body)

    # -- output
    def _publish_tf_static(self) -> None:
        """The cameras' mounting (ROS latches ``/tf_static``; here it goes out with every start frame)."""
        s = self.spec
        links = [x for x in s.robots if x.id in self.controls]
        topic = links[0].topics.tf_static if links else None
        if topic is None:
            return
        key = topic_key(links[0].ns, topic, s.key_convention, prefix=s.key_prefix, domain_id=s.domain_id,
                        msgtype=rtf.TF_MESSAGE, type_hash=rm.type_hash(rtf.TF_MESSAGE) if s.key_convention == "rmw_zenoh" else None)
        pub = self.pubs.get(key)
        if pub is None:
            pub = self.pubs[key] = self.session.declare_publisher(key)
        pub.put(rm.encode(static_transforms(links, self.mission.sensors.camera_height_m), rtf.TF_MESSAGE))

    def _publish(self, events: list[Event]) -> None:
        s = self.spec
        for ev in events:
            robot = getattr(ev, "robot", None)
            if robot is None:
                continue
            link = s.link(robot)
            for _stream, topic, typ, msg, stamp in observation_messages(ev, link, s.map_frame):
                key = topic_key(link.ns, topic, s.key_convention, prefix=s.key_prefix, domain_id=s.domain_id,
                                msgtype=typ, type_hash=rm.type_hash(typ) if s.key_convention == "rmw_zenoh" else None)
                pub = self.pubs.get(key)
                if pub is None:
                    pub = self.pubs[key] = self.session.declare_publisher(key)
                n = self.seq.get(key, 0) + 1
                self.seq[key] = n
                pub.put(rm.encode(msg, typ), attachment=attachment(n, stamp, self.gid))

    # -- stepping
    def _commands(self, tick: int) -> list[CommandIssued]:
        out: list[CommandIssued] = []
        for robot, items in self.controls.items():
            for kind, arg in items:
                if kind == "goal":
                    x, y, yaw = arg
                    st = self.sim.robots[robot].state
                    path = self.nav.path(robot, st.x, st.y, x, y)
                    out.append(CommandIssued(robot=robot, kind="waypoint", waypoint=Waypoint(x=x, y=y, yaw=yaw),
                                             path=tuple(path), tick=tick))
                elif kind == "stop":
                    out.append(CommandIssued(robot=robot, kind="stop", tick=tick))
                else:
                    out.append(CommandIssued(robot=robot, kind="panorama", tick=tick))
            items.clear()
        return out

    def reset(self, run: str) -> None:
        with self.lock:
            for items in self.controls.values():
                items.clear()
            self.received = {r: 0 for r in self.received}
        self.run_id = run
        self.tick = 0
        self.last_events = self.sim.start(self.mission)
        self._publish_tf_static()
        self._publish(self.last_events)
        self._republished = time.monotonic()
        self._save()

    def join(self, run: str, tick: int, announced: dict[str, Any]) -> None:
        """Join a run under way at ``tick``: from the poses of ``--state`` (where the robots
        stopped), else the mission's starts; the first frames carry this tick's stamp.

        The control messages the heartbeat ``announced`` were sent before this process
        listened, or were taken already: they count as received (a lockstep step waits
        only for newer ones)."""
        poses = self._load(run)
        robots = tuple(r.model_copy(update={"start": poses[r.id]}) if r.id in poses else r for r in self.mission.robots)
        with self.lock:
            for items in self.controls.values():
                items.clear()
            for r in self.received:
                self.received[r] = max(self.received[r], int(announced.get(r, 0)))
        self.run_id = run
        self.sim.start(self.mission.model_copy(update={"robots": robots}))
        self._publish_tf_static()
        log.warning("joined run %s at tick %d (%s)", run, tick, "poses from " + str(self.state_file) if poses else "start poses")
        self.step(tick)

    def _save(self) -> None:
        if self.state_file is None:
            return
        body = {"run": self.run_id, "tick": self.tick,
                "poses": {r: [rb.state.x, rb.state.y, rb.state.yaw] for r, rb in self.sim.robots.items()}}
        tmp = self.state_file.with_suffix(".tmp")
        tmp.write_text(json.dumps(body))
        tmp.replace(self.state_file)  # atomic: a kill never leaves half a file

    def _load(self, run: str) -> dict[str, Pose]:
        """The poses ``--state`` kept for ``run`` (none from another run)."""
        if self.state_file is None or not self.state_file.exists():
            return {}
        body = json.loads(self.state_file.read_text())
        if body.get("run") != run:
            return {}
        return {r: Pose(x=p[0], y=p[1], yaw=p[2]) for r, p in body.get("poses", {}).items() if r in self.controls}

    def step(self, tick: int) -> None:
        nav = self._nav_commands(tick)
        with self.lock:
            cmds = self._commands(tick) + nav
        self.tick = tick
        self.last_events = self.sim.execute(cmds, tick)
        self._nav_progress(self.last_events)
        self._publish(self.last_events)
        self._save()

    def _wait_controls(self, want: dict[str, int]) -> None:
        deadline = time.monotonic() + CONTROL_WAIT_S
        with self.control_cv:
            while any(self.received.get(r, 0) < int(n) for r, n in want.items()):
                left = deadline - time.monotonic()
                if left <= 0:
                    log.warning("control messages missing after %.1f s: %s of %s", CONTROL_WAIT_S, self.received, want)
                    return
                self.control_cv.wait(left)

    def handle(self, hb: dict[str, Any]) -> None:
        state, run, tick = hb.get("state"), str(hb.get("run", "")), int(hb.get("tick", 0))
        log.info("heartbeat %s run %s tick %d (at run %s tick %d)", state, run, tick, self.run_id, self.tick)
        if state == "started":
            if run != self.run_id:
                self.reset(run)
            elif self.tick == 0 and time.monotonic() - self._republished > REPUBLISH_S:
                self._publish_tf_static()
                self._publish(self.last_events)  # the bridge may have missed them
                self._republished = time.monotonic()
        elif state == "running" and run != self.run_id and run:
            self.join(run, tick, hb.get("control", {}))  # a run under way: this process (re)started mid-mission
        elif state == "running" and run == self.run_id and self.mode == "lockstep" and tick > self.tick:
            self._wait_controls({r: n for r, n in hb.get("control", {}).items() if r in self.controls})
            self.step(tick)
        elif state == "ended" and run == self.run_id:
            with self.lock:
                for r in self.controls:
                    self.controls[r].append(("stop", None))

    def serve(self) -> None:
        period = 1.0 / self.rate_hz
        next_step = time.monotonic() + period
        while not self.stopping.is_set():
            timeout = 0.2 if self.mode == "lockstep" else max(0.0, next_step - time.monotonic())
            try:
                self.handle(self.heartbeats.get(timeout=timeout))
            except queue.Empty:
                pass
            if self.mode == "free" and self.run_id is not None and time.monotonic() >= next_step:
                self.step(self.tick + 1)
                next_step += period

    def close(self) -> None:
        for server in self.nav_servers.values():
            server.close()
        for s in self.subs:
            s.undeclare()
        self.session.close()


def _ordinals(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m adapters.robot.sim_team", description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--mission", required=True, help="mission file (JSON); its bridge section names topics")
    ap.add_argument("--endpoint", default=None, help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect to (repeatable)")
    ap.add_argument("--robots", default=None, help="comma-separated robot ids this process serves (default: all)")
    ap.add_argument("--state", default=None, help="file to keep the robots' poses in, and resume from")
    ap.add_argument("--reject-goals", default="", help="fault injection: reject these action goals (1-based, per robot), e.g. 2,5")
    ap.add_argument("--abort-goals", default="", help="fault injection: abort these accepted action goals (1-based, per robot)")
    ap.add_argument("--mode", choices=("lockstep", "free"), default="lockstep")
    ap.add_argument("--rate", type=float, default=10.0, help="steps per second in free mode")
    ap.add_argument("--verbose", action="store_true", help="log every heartbeat on stderr")
    args = ap.parse_args(argv)
    if not args.endpoint and not args.connect:
        ap.error("give --endpoint (listen) or --connect")
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="sim_team %(relativeCreated)d ms: %(message)s")
    team = SimTeam(load_mission(args.mission), args.endpoint, args.mode, args.rate,
                   robots=args.robots.split(",") if args.robots else None, connect=args.connect, state_file=args.state,
                   reject_goals=_ordinals(args.reject_goals), abort_goals=_ordinals(args.abort_goals))

    def _stop(_sig: int, _frame: Any) -> None:
        team.stopping.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print("READY", flush=True)
    try:
        team.serve()
    finally:
        team.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
