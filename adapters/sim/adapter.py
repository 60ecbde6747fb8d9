"""``SimAdapter``: the project's own simulator behind the engine's Adapter protocol.

Per tick and per robot (in mission order) ``execute`` returns: an optional
``PanoramaCaptured`` (taken at the pose *before* this tick's primitive: a panorama is an
instantaneous 360-degree capture, like the real robots' panoramic camera, and costs no
motion), one ``ActionExecuted`` (the primitive actually run, metres moved, true pose)
and one ``FrameObserved`` (at the new pose). Commands:

* ``waypoint``: replaces the robot's path (``path`` points, then ``waypoint`` if it is
  not already the last point; its ``yaw``, if set, is turned to at the end). The path
  persists across ticks until reached or replaced; one primitive per tick.
* ``action``: runs the given primitive now and clears any path (manual override).
* ``stop``: clears the path. ``panorama``: also capture a panorama this tick.

With ``sensors.panorama = rotate`` (a robot without a panoramic camera) a panorama
command starts a turn in place instead: the robot turns left ``PANORAMA_TURNS`` times,
one 30-degree primitive per tick, and the ``PanoramaCaptured`` comes in the tick of the
last turn (after its ``ActionExecuted``, at the pose it started from). A waypoint
received meanwhile is followed once the turn is complete; a manual ``action`` cancels it
(no panorama); a second panorama command during the turn changes nothing.

A robot with no path emits ``ActionExecuted(action="stop", distance=0)``. Every event
has ``source="sim"``, ``tick=tick`` and ``stamp_ns = tick * 0.5 s``. Robots block each
other (``motion.forward``): a step into a teammate is not executed (``collided=True``,
0 m), and robots move in mission order, each seeing the teammates' poses of this tick. Output is a pure
function of the mission and the commands (no global RNG, no clocks).

Frames are **oracle** frames, the paper's simulation setting: the mask holds the world's
object ids, every detection has its true category and score 1.0, depth is exact and the
pose is the true pose. The simulator knows nothing of noise: a detector and tracker's
errors (local ids, track switches, misses, false positives, label confusion, mask
boundaries, depth noise, pose drift) are one stage *after* it,
:class:`adapters.perception.PerceivedAdapter`, which ``corelnav.backends.make_adapter``
always wraps it with (profile ``oracle`` by default, ``mission.perception``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from adapters.sim import metrics
from adapters.sim.generate import generate_world
from adapters.sim.motion import Collider, State, follow, forward, turn, wrap
from adapters.sim.render import Frame, Scene, render, render_panorama
from adapters.sim.world import World
from engine.events.base import CameraIntrinsics, Event, Pose
from engine.events.types import (
    ActionExecuted,
    CommandIssued,
    Detection,
    FrameObserved,
    PanoramaCaptured,
    PanoramaView,
)
from engine.mission import PANORAMA_TURNS, Mission

TICK_NS = 500_000_000
#: bump when ``snapshot()``'s record or what ``execute`` keeps between ticks changes
SNAPSHOT_FORMAT = 1


def world_of(mission: Mission) -> World:
    """The mission's world: ``mission.world`` if given, else generated from its seed."""
    return (
        World.from_dict(mission.world)
        if mission.world is not None
        else generate_world(mission.seed)
    )


def camera_of(mission: Mission) -> CameraIntrinsics:
    s = mission.sensors
    return CameraIntrinsics.from_hfov(
        s.width,
        s.height,
        s.hfov_deg,
        height_m=s.camera_height_m,
        depth_min_m=s.depth_min_m,
        depth_max_m=s.depth_max_m,
    )


@dataclass
class _Robot:
    id: str
    state: State
    collider: Collider
    path: list[tuple[float, float]] = field(default_factory=list)
    final_yaw: float | None = None
    #: turns left of a panorama taken by rotating in place (``sensors.panorama = rotate``)
    rotating: int = 0


class SimAdapter:
    """Procedural-house simulator; also a :class:`engine.adapter.Scorer`."""

    name = "sim"

    def __init__(self) -> None:
        self.mission: Mission | None = None
        self.world: World | None = None
        self.scene: Scene | None = None
        self.camera: CameraIntrinsics | None = None
        self.robots: dict[str, _Robot] = {}
        self.closed = False

    # -- protocol
    def start(self, mission: Mission) -> list[Event]:
        self.start_quiet(mission)
        return [self._frame(rb, 0) for rb in self.robots.values()]

    def execute(self, commands: Sequence[CommandIssued], tick: int) -> list[Event]:
        if self.mission is None or self.closed:
            raise RuntimeError("SimAdapter.execute called before start() or after close()")
        panorama: set[str] = set()
        manual: dict[str, str] = {}
        for cmd in commands:
            rb = self.robots.get(cmd.robot)
            if rb is None:
                raise ValueError(f"command for unknown robot {cmd.robot!r}")
            if cmd.kind == "panorama":
                panorama.add(rb.id)
            elif cmd.kind == "stop":
                rb.path, rb.final_yaw = [], None
                manual.pop(rb.id, None)
            elif cmd.kind == "waypoint":
                pts = [(float(px), float(py)) for px, py in cmd.path]
                yaw = None
                if cmd.waypoint is not None:
                    wp = (float(cmd.waypoint.x), float(cmd.waypoint.y))
                    if not pts or math.hypot(pts[-1][0] - wp[0], pts[-1][1] - wp[1]) > 1e-6:
                        pts.append(wp)
                    yaw = cmd.waypoint.yaw
                rb.path, rb.final_yaw = pts, yaw
                manual.pop(rb.id, None)
            elif cmd.kind == "action":
                if cmd.action is None:
                    raise ValueError("CommandIssued(kind='action') needs an action")
                rb.path, rb.final_yaw = [], None
                rb.rotating = 0
                manual[rb.id] = cmd.action
        rotate = self.mission.sensors.panorama == "rotate"
        out: list[Event] = []
        for rb in self.robots.values():
            if rotate:
                if rb.id in panorama and rb.rotating == 0 and rb.id not in manual:
                    rb.rotating = PANORAMA_TURNS
                if rb.rotating > 0:
                    rb.rotating -= 1
                    out.append(self._step(rb, "turn_left", tick))
                    if rb.rotating == 0:
                        out.append(self._panorama(rb, tick))
                    out.append(self._frame(rb, tick))
                    continue
            elif rb.id in panorama:
                out.append(self._panorama(rb, tick))
            out.append(self._step(rb, manual.get(rb.id), tick))
            out.append(self._frame(rb, tick))
        return out

    def close(self) -> None:
        self.closed = True
        self.scene = None

    # -- snapshot / restore (engine.adapter.Snapshottable)
    def snapshot(self) -> dict[str, Any]:
        """The robots after the last tick: poses, paths, final yaws, panorama turns left.

        Everything else ``execute`` reads is a pure function of the mission (the world,
        the scene, the camera), rebuilt by ``restore``.
        """
        if self.mission is None:
            raise RuntimeError("SimAdapter.snapshot called before start()")
        return {
            "adapter": "sim",
            "format": SNAPSHOT_FORMAT,
            "robots": [
                {"id": rb.id, "x": rb.state.x, "y": rb.state.y, "yaw": rb.state.yaw, "path": [list(p) for p in rb.path],
                 "final_yaw": rb.final_yaw, "rotating": rb.rotating}
                for rb in self.robots.values()
            ],
        }

    def restore(self, mission: Mission, snap: dict[str, Any]) -> None:
        """Become the adapter that ``snapshot()`` described (its next ``execute`` is the original's)."""
        if snap.get("adapter") != "sim" or snap.get("format") != SNAPSHOT_FORMAT:
            raise ValueError("not a snapshot of this simulator version")
        self.start_quiet(mission)
        saved = {r["id"]: r for r in snap.get("robots", [])}
        if set(saved) != set(self.robots):
            raise ValueError(f"snapshot robots {sorted(saved)} are not the mission's {sorted(self.robots)}")
        for rid, rb in self.robots.items():
            r = saved[rid]
            rb.state = State(float(r["x"]), float(r["y"]), float(r["yaw"]))
            rb.path = [(float(px), float(py)) for px, py in r["path"]]
            rb.final_yaw = None if r["final_yaw"] is None else float(r["final_yaw"])
            rb.rotating = int(r["rotating"])

    def start_quiet(self, mission: Mission) -> None:
        """``start`` without rendering the first frames (``restore`` overwrites the robots)."""
        self.mission = mission
        self.world = world_of(mission)
        self.scene = Scene(self.world)
        self.camera = camera_of(mission)
        obstacles = self.world.obstacles()
        self.robots = {
            r.id: _Robot(r.id, State(float(r.start.x), float(r.start.y), wrap(float(r.start.yaw))), Collider(obstacles, r.radius))
            for r in mission.robots
        }
        self.closed = False

    def score(self, mission: Mission, events: Sequence[Event], state: Any = None) -> dict[str, Any]:
        """``metrics.score``; ``state`` (the engine's final state) lets it match instances to objects."""
        return metrics.score(mission, events, state=state)

    # -- internals
    def _step(self, rb: _Robot, action: str | None, tick: int) -> ActionExecuted:
        if action is None:
            action, rb.path, rb.final_yaw = follow(rb.state, rb.path, rb.final_yaw)
        moved, collided = 0.0, False
        if action == "forward":
            others = [
                (o.state.x, o.state.y, rb.collider.radius + o.collider.radius)
                for o in self.robots.values()
                if o.id != rb.id
            ]
            rb.state, moved, collided = forward(rb.collider, rb.state, others=others)
        elif action in ("turn_left", "turn_right"):
            rb.state = turn(rb.state, action == "turn_left")
        return ActionExecuted(
            robot=rb.id,
            action=action,
            collided=collided,
            distance=moved,
            pose_gt=_pose(rb.state),
            tick=tick,
            source=self.name,
            stamp_ns=tick * TICK_NS,
        )

    def _frame(self, rb: _Robot, tick: int) -> FrameObserved:
        assert self.mission is not None and self.camera is not None and self.scene is not None
        f = render(self.scene, rb.state.x, rb.state.y, rb.state.yaw, self.camera, self.mission.sensors.rgb)
        return FrameObserved(
            robot=rb.id,
            pose=_pose(rb.state),
            camera=self.camera,
            depth=f.depth,
            mask=f.instances,
            detections=oracle_detections(f),
            rgb=f.rgb,
            tick=tick,
            source=self.name,
            stamp_ns=tick * TICK_NS,
        )

    def _panorama(self, rb: _Robot, tick: int) -> PanoramaCaptured:
        assert self.mission is not None and self.camera is not None and self.scene is not None
        s = self.mission.sensors
        views = tuple(
            PanoramaView(yaw=yaw, depth=f.depth, mask=f.instances, detections=oracle_detections(f), rgb=f.rgb)
            for yaw, f in render_panorama(
                self.scene, rb.state.x, rb.state.y, rb.state.yaw, self.camera, s.panorama_views, s.panorama_rgb
            )
        )
        return PanoramaCaptured(
            robot=rb.id,
            pose=_pose(rb.state),
            camera=self.camera,
            views=views,
            tick=tick,
            source=self.name,
            stamp_ns=tick * TICK_NS,
        )


def _pose(s: State) -> Pose:
    return Pose(x=s.x, y=s.y, yaw=s.yaw)


def oracle_detections(f: Frame) -> tuple[Detection, ...]:
    """A perfect detector's output for a rendered view: every visible object, its true
    category, score 1.0 (the mask is the rendering's object ids)."""
    return tuple(Detection(id=i, category=c, score=1.0) for i, c in sorted(f.categories.items()))
