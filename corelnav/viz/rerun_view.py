"""A Rerun recording of a log (``corelnav view``, ``--view`` of a run), on a ``tick`` timeline.

Entity tree (also written into the recording as the ``readme`` document)::

    world                         map frame, right-handed, z up (metres)
    world/map                     occupancy M_geo (GridMap: free, occupied, unknown)
    world/robots/<id>             Transform3D: the robot's pose (x, y, yaw); a labelled
                                  marker and a heading arrow in the robot frame
    world/robots/<id>/camera      Transform3D: the camera mount (height_m, pitch, optical
                                  axes RDF) and Pinhole (the frame's intrinsics)
    world/robots/<id>/camera/rgb  the robot's latest RGB frame (projected in 3D)
    world/robots/<id>/camera/depth  its depth (DepthImage, mm, meter=1000: a 3D cloud)
    world/trajectories/<id>       path travelled so far (line strip, map frame)
    world/plans/<id>              current planned path to its goal (map frame)
    world/frontiers               shortlisted frontiers P_i per robot, labelled with P
    world/goals                   assigned exploration goals f*_A and target approaches
    world/topology/nodes          topology nodes v_n (labelled n<id>)
    world/topology/edges          topology edges E_t
    world/instances               instance point caches, coloured by hypothesis status
    world/instances/labels        instance centres labelled "id:category status"
    fields/<task>                 H^tau over the grid as a heat map (every N ticks)
    cameras/<id>/panorama         the robot's latest panorama, views side by side
    verification/<task>/log       every verification: answer, gate, nodes (TextLog)
    verification/<task>/evidence  the evidence image the verifier was shown
    mission/log                   mission end and task closures

Frames: the robot frame is the engine's (x forward, y left, z up, yaw counter-clockwise
from +x); the camera entity's axes are Rerun's camera convention RDF (x right, y down,
z forward), so its mount is ``R_y(pitch) @ RDF_TO_FLU`` at ``height_m`` above the robot
origin (``pitch`` in radians about the robot's y axis, positive tilts the view down, as
in REP 103). A depth pixel ``(u, v)`` at ``d`` mm is then the point the engine's
``backproject`` makes of it (tests/viz check this on a recorded frame).

Why things are logged only when they change (topology, frontiers, instances, the
camera mount and intrinsics) or every N ticks (fields, instance clouds): a 600-tick log
otherwise makes a recording of hundreds of MB and the viewer's latest-at query shows the
last value anyway. :class:`RerunWriter` logs one tick's snapshot; ``corelnav view``
feeds it a whole log, ``corelnav.viz.live`` the events of a run as they are recorded.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from corelnav.viz.timeline import (
    STATUS_COLORS,
    TickSnapshot,
    evidence_image,
    field_config,
    heat_rgb,
    instance_status,
    judgment_text,
    panorama_strip,
    robot_color,
    snapshots,
    verify_settings,
)
from engine.events.base import CameraIntrinsics, Event, Pose
from engine.events.types import FrameObserved, MissionStarted, TasksRegistered
from engine.reducers.state import OccupancyMap

ROBOT_Z = 0.15
JPEG_QUALITY = 90
#: how far from the camera Rerun draws the image plane (frustum depth), metres
IMAGE_PLANE_M = 0.6
#: depth images are uint16 millimetres
DEPTH_METER = 1000.0
#: camera axes (RDF: x right, y down, z forward) as columns in the robot frame (FLU)
RDF_TO_FLU = ((0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0))

README = __doc__.split("::", 1)[1].split("Frames:", 1)[0] if __doc__ else ""


@dataclass
class ViewStats:
    """What the recording holds: ticks, entity paths written, and the output file."""

    ticks: int = 0
    entities: set[str] = field(default_factory=set)
    path: str | None = None


@dataclass
class _Last:
    goals: object = None
    nodes: int = -1
    statuses: dict[int, str] = field(default_factory=dict)
    markers: dict[str, str] = field(default_factory=dict)
    cameras: dict[str, CameraIntrinsics] = field(default_factory=dict)


def camera_mount(cam: CameraIntrinsics) -> tuple[list[float], list[list[float]]]:
    """Translation and rotation (row-major 3x3) of the camera's RDF axes in the robot frame."""
    c, s = math.cos(cam.pitch), math.sin(cam.pitch)
    pitch = ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))
    cy, sy = math.cos(cam.yaw), math.sin(cam.yaw)
    yaw = ((cy, -sy, 0.0), (sy, cy, 0.0), (0.0, 0.0, 1.0))
    turn = [[sum(yaw[i][k] * pitch[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    rot = [[sum(turn[i][k] * RDF_TO_FLU[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    return [float(cam.forward_m), float(cam.left_m), float(cam.height_m)], rot


def robot_transform(rr: Any, pose: Pose) -> Any:
    """The robot's pose as a Transform3D of ``world/robots/<id>`` (the map frame is its parent)."""
    return rr.Transform3D(translation=[pose.x, pose.y, 0.0], rotation_axis_angle=rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=pose.yaw))


def camera_archetypes(rr: Any, cam: CameraIntrinsics) -> list[Any]:
    """Mount transform and pinhole of ``world/robots/<id>/camera`` for a frame's intrinsics.

    Rerun's image coordinates put a pixel's centre at ``u + 0.5``; ours (ROS/OpenCV) at
    ``u``: the principal point moves by half a pixel.
    """
    t, rot = camera_mount(cam)
    return [
        rr.Transform3D(translation=t, mat3x3=rot),
        rr.Pinhole(focal_length=[cam.fx, cam.fy], principal_point=[cam.cx + 0.5, cam.cy + 0.5], width=cam.width, height=cam.height,
                   camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=IMAGE_PLANE_M),
    ]


def _map_grid(occ: OccupancyMap) -> tuple[bytes, int, int, list[float]]:
    """Known-area crop of ``M_geo`` in ROS OccupancyGrid values (0 free, 100 occupied, 255 unknown)."""
    r0, r1, c0, c1 = occ.known_bounds(margin=4)
    g = occ.grid[r0:r1, c0:c1]
    out = np.full(g.shape, 255, dtype=np.uint8)
    out[g == 0] = 0
    out[g == 1] = 100
    tx = occ.origin_x + c0 * occ.resolution
    ty = occ.origin_y + r0 * occ.resolution
    return np.ascontiguousarray(out).tobytes(), int(g.shape[1]), int(g.shape[0]), [tx, ty, 0.0]


class RerunWriter:
    """Translates tick snapshots into Rerun archetypes on one ``RecordingStream``."""

    def __init__(self, rec: Any, start: MissionStarted | None, field_every: int = 10, last_tick: int | None = None) -> None:
        """``start`` carries the policy config (field, ROI); ``last_tick`` when known (a whole log)."""
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.start = start
        head: list[Event] = [start] if start is not None else []
        self.field_cfg = field_config(head)
        self.verify = verify_settings(head)
        self.roi_m = self.verify.roi_m
        self.field_every = max(1, field_every)
        self.stats = ViewStats()
        self.last = _Last()
        self.last_tick = last_tick

    def log(self, path: str, *archetypes: Any, static: bool = False) -> None:
        self.rec.log(path, *archetypes, static=static)
        self.stats.entities.add(path)

    def header(self) -> None:
        rr = self.rr
        start = self.start
        self.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        title = f"# CoRelNav mission {start.mission.get('name', '?')} (preset {start.preset}, seed {start.seed})\n\n" if start else "# CoRelNav log\n\n"
        self.log("readme", rr.TextDocument(title + "Entity tree:\n\n```\n" + README.strip("\n") + "\n```\n", media_type="text/markdown"), static=True)

    def snapshot(self, snap: TickSnapshot) -> None:
        """Log one tick: what changed in it, and the decimated layers every ``field_every`` ticks."""
        self.rec.set_time("tick", sequence=snap.tick)
        self.stats.ticks += 1
        st = snap.state
        final = snap.ended is not None or (self.last_tick is not None and snap.tick >= self.last_tick)
        decimated = snap.tick % self.field_every == 0 or final
        if st.occupancy is not None:
            self._map(st.occupancy)
        self._robots(snap)
        self._goals(snap)
        self._topology(snap)
        self._instances(snap, decimated)
        if decimated:
            self._fields(snap)
        self._cameras(snap)
        self._verifications(snap)
        if snap.ended is not None:
            self.log("mission/log", self.rr.TextLog(f"tick {snap.tick}: mission ended ({snap.ended.reason})", level="INFO"))

    # ------------------------------------------------------------------ world

    def _map(self, occ: OccupancyMap) -> None:
        rr = self.rr
        data, w, h, t = _map_grid(occ)
        fmt = rr.components.ImageFormat(width=w, height=h, color_model="L", channel_datatype="U8")
        self.log("world/map", rr.GridMap(data=data, format=fmt, cell_size=occ.resolution, translation=t, colormap=rr.components.Colormap.RvizMap))

    def _robots(self, snap: TickSnapshot) -> None:
        rr = self.rr
        for r in snap.state.robots:
            base = f"world/robots/{r.id}"
            color = robot_color(snap.state, r.id)
            self.log(base, robot_transform(rr, r.pose))
            label = f"{r.id} ({r.status})"
            if self.last.markers.get(r.id) != label:  # in the robot frame: moves with the transform
                self.last.markers[r.id] = label
                self.log(base, rr.Points3D([[0.0, 0.0, ROBOT_Z]], radii=[0.18], colors=[color], labels=[label]),
                         rr.Arrows3D(origins=[[0.0, 0.0, ROBOT_Z]], vectors=[[0.45, 0.0, 0.0]], colors=[color]))
            p = [r.pose.x, r.pose.y, ROBOT_Z]
            trail = [[x, y, ROBOT_Z] for x, y in r.trail] + [p]
            self.log(f"world/trajectories/{r.id}", rr.LineStrips3D([trail], colors=[color], radii=[0.03]))
            path = [[x, y, ROBOT_Z] for x, y in r.path]
            self.log(f"world/plans/{r.id}", rr.LineStrips3D([path] if len(path) >= 2 else [], colors=[color], radii=[0.015]))

    def _goals(self, snap: TickSnapshot) -> None:
        rr = self.rr
        st = snap.state
        if snap.goals is not None and snap.goals is not self.last.goals:
            self.last.goals = snap.goals
            pts, cols, labels = [], [], []
            for rid, entries in sorted(snap.goals.shortlists.items()):
                for k, c in enumerate(entries):
                    pts.append([float(c.get("x", 0.0)), float(c.get("y", 0.0)), 0.05])
                    cols.append(robot_color(st, rid))
                    labels.append(f"{rid}#{k + 1} P={float(c.get('P', 0.0)):.2f} task={c.get('task')}")
            self.log("world/frontiers", rr.Points3D(pts, colors=cols, radii=[0.08], labels=labels))
        pts, cols, labels = [], [], []
        for a in st.assignments:
            pts.append([a.frontier.x, a.frontier.y, 0.05])
            cols.append(robot_color(st, a.robot))
            labels.append(f"goal {a.robot} -> {a.task or '-'} ({a.score:.2f})")
        for t in st.tasks:
            if t.approach is not None and t.robot is not None:
                pts.append([t.approach.x, t.approach.y, 0.05])
                cols.append(STATUS_COLORS["verified"])
                labels.append(f"approach {t.robot} -> {t.spec.id} #{t.instance} ({t.status})")
        self.log("world/goals", rr.Points3D(pts, colors=cols, radii=[0.14], labels=labels))

    def _topology(self, snap: TickSnapshot) -> None:
        rr = self.rr
        topo = snap.state.topology
        if len(topo.nodes) == self.last.nodes:
            return
        self.last.nodes = len(topo.nodes)
        pts = [[n.pose.x, n.pose.y, 0.3] for n in topo.nodes]
        cols = [robot_color(snap.state, n.robot) for n in topo.nodes]
        self.log("world/topology/nodes", rr.Points3D(pts, colors=cols, radii=[0.12], labels=[f"n{n.id}" for n in topo.nodes]))
        strips = [[pts[a], pts[b]] for a, b in sorted(topo.edges) if a < len(pts) and b < len(pts)]
        self.log("world/topology/edges", rr.LineStrips3D(strips, colors=[(80, 80, 200)], radii=[0.02]))

    def _instances(self, snap: TickSnapshot, decimated: bool) -> None:
        rr = self.rr
        st = snap.state
        status = instance_status(st)
        if not decimated and status == self.last.statuses:
            return
        self.last.statuses = dict(status)
        ids = sorted(st.instances)
        clouds = [st.instances[i].points for i in ids]
        pts = np.concatenate(clouds) if clouds else np.zeros((0, 3), np.float32)
        cols = np.concatenate([np.tile(np.array(STATUS_COLORS[status[i]], np.uint8), (c.shape[0], 1)) for i, c in zip(ids, clouds, strict=True)]) if clouds else np.zeros((0, 3), np.uint8)
        self.log("world/instances", rr.Points3D(pts, colors=cols, radii=[0.03]))
        centres = [list(st.instances[i].center) for i in ids]
        labels = [f"{i}:{st.instances[i].category} {status[i] if status[i] != 'none' else ''}".strip() for i in ids]
        self.log("world/instances/labels", rr.Points3D(centres, colors=[STATUS_COLORS[status[i]] for i in ids], radii=[0.05], labels=labels))

    def _fields(self, snap: TickSnapshot) -> None:
        from engine.policies.field import field_grid

        rr = self.rr
        st = snap.state
        if st.occupancy is None:
            return
        r0, r1, c0, c1 = st.occupancy.known_bounds(margin=4)
        for t in st.tasks:
            h = field_grid(st, t, self.field_cfg)[r0:r1, c0:c1]
            # image rows run downwards: flip so +y is up, as in the 3D view from above
            self.log(f"fields/{t.spec.id}", rr.Image(heat_rgb(h[::-1])))

    # ------------------------------------------------------------------ sensors and verification

    def _cameras(self, snap: TickSnapshot) -> None:
        rr = self.rr
        latest: dict[str, FrameObserved] = {f.robot: f for f in snap.new_frames}  # latest-at shows the last anyway
        for rid, f in latest.items():
            cam = f"world/robots/{rid}/camera"
            if self.last.cameras.get(rid) != f.camera:
                self.last.cameras[rid] = f.camera
                self.log(cam, *camera_archetypes(rr, f.camera))
            if f.rgb is not None:
                self.log(f"{cam}/rgb", rr.Image(np.asarray(f.rgb)).compress(jpeg_quality=JPEG_QUALITY))
            self.log(f"{cam}/depth", rr.DepthImage(np.asarray(f.depth), meter=DEPTH_METER))
        for p in snap.new_panoramas:
            strip = panorama_strip(p)
            if strip is not None:
                self.log(f"cameras/{p.robot}/panorama", rr.Image(strip).compress(jpeg_quality=JPEG_QUALITY))

    def _verifications(self, snap: TickSnapshot) -> None:
        rr = self.rr
        for j in snap.judgments:
            base = f"verification/{j.event.task}"
            level = "INFO" if j.event.answer == "YES" and j.event.gate else "WARN" if j.event.answer == "UNCERTAIN" else "DEBUG"
            self.log(f"{base}/log", rr.TextLog(judgment_text(j), level=level))
            img = evidence_image(j, self.roi_m, self.verify.node_points == "at_node", self.verify.surface_rows)
            if img is not None:
                self.log(f"{base}/evidence", rr.Image(img))
        for t in snap.state.tasks:
            if t.status == "closed" and t.closed_tick == snap.tick:
                self.log("mission/log", rr.TextLog(f"tick {snap.tick}: task {t.spec.id} closed by {t.robot} at #{t.instance}", level="INFO"))


def _task_ids(events: Sequence[Event]) -> list[str]:
    """Task ids in registration order (tasks may be parsed from the instruction at tick 0)."""
    out: list[str] = []
    for e in events:
        if isinstance(e, TasksRegistered):
            out.extend(t.id for t in e.tasks if t.id not in out)
    return out


def mission_robots(start: MissionStarted | None) -> list[str]:
    return [str(r["id"]) for r in start.mission.get("robots", [])] if start else []


def mission_tasks(start: MissionStarted | None) -> list[str]:
    """Task ids the mission file names (parsed instructions register theirs at tick 0)."""
    return [str(t["id"]) for t in start.mission.get("tasks", []) if isinstance(t, dict) and "id" in t] if start else []


def blueprint(robots: list[str], tasks: list[str]) -> Any:
    """The default layout: the 3D mission view, per robot its camera (RGB, depth, panorama), fields, log."""
    import rerun.blueprint as rrb

    cams = [
        rrb.Tabs(
            rrb.Spatial2DView(origin=f"world/robots/{r}/camera", contents="$origin/rgb", name=f"{r} rgb"),
            rrb.Spatial2DView(origin=f"world/robots/{r}/camera", contents="$origin/depth", name=f"{r} depth"),
            rrb.Spatial2DView(origin=f"cameras/{r}", name=f"{r} panorama"),
            name=f"camera {r}",
        )
        for r in robots
    ]
    fields = [rrb.Spatial2DView(origin=f"fields/{t}", name=f"H {t}") for t in tasks]
    side = rrb.Vertical(
        rrb.Horizontal(*cams) if cams else rrb.TextDocumentView(origin="readme"),
        rrb.Horizontal(*fields) if fields else rrb.TextDocumentView(origin="readme"),
        rrb.Horizontal(rrb.Spatial2DView(origin="verification", name="evidence"), rrb.TextLogView(origin="/", name="log")),
    )
    return rrb.Blueprint(rrb.Horizontal(rrb.Spatial3DView(origin="world", name="mission"), side, column_shares=[3, 2]), collapse_panels=True)


def build_recording(events: Sequence[Event], save: str | Path | None, spawn: bool = False, field_every: int = 10,
                    recording_id: str | None = None) -> ViewStats:
    """Write ``events`` as a Rerun recording to ``save`` (an .rrd) and/or a spawned viewer."""
    import rerun as rr

    start = events[0] if events and isinstance(events[0], MissionStarted) else None
    rec = rr.RecordingStream("corelnav", recording_id=recording_id)
    tasks = mission_tasks(start)
    tasks += [t for t in _task_ids(events) if t not in tasks]
    bp = blueprint(mission_robots(start), tasks)
    if save is not None:
        rec.save(str(save), default_blueprint=bp)
    elif spawn:
        from corelnav.viz.live import spawn_viewer

        rec.connect_grpc(spawn_viewer(), default_blueprint=bp)  # a viewer on 127.0.0.1 only
    writer = RerunWriter(rec, start, field_every, last_tick=events[-1].tick if events else 0)
    writer.header()
    for snap in snapshots(events):
        writer.snapshot(snap)
    rec.flush()
    rec.disconnect()
    writer.stats.path = str(save) if save is not None else None
    return writer.stats
