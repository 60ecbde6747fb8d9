"""A Rerun recording of a log (``corelnav view``), on a ``tick`` sequence timeline.

Entity tree (also written into the recording as the ``readme`` document)::

    world                         map frame, right-handed, z up (metres)
    world/map                     occupancy M_geo (GridMap: free, occupied, unknown)
    world/robots/<id>             robot position (point, labelled) and heading (arrow)
    world/robots/<id>/trajectory  path travelled so far (line strip)
    world/robots/<id>/path        current planned path to its goal
    world/frontiers               shortlisted frontiers P_i per robot, labelled with P
    world/goals                   assigned exploration goals f*_A and target approaches
    world/topology/nodes          topology nodes v_n (labelled n<id>)
    world/topology/edges          topology edges E_t
    world/instances               instance point caches, coloured by hypothesis status
    world/instances/labels        instance centres labelled "id:category status"
    fields/<task>                 H^tau over the grid as a heat map (every N ticks)
    cameras/<id>/rgb, /depth      the robot's latest RGB-D frame
    cameras/<id>/panorama         its latest panorama, views side by side
    verification/<task>/log       every verification: answer, gate, nodes (TextLog)
    verification/<task>/evidence  the evidence image the verifier was shown
    mission/log                   mission end and task closures

Why things are logged only when they change (topology, frontiers, instances) or every
N ticks (fields, instance clouds): a 600-tick log otherwise makes a recording of
hundreds of MB and the viewer's latest-at query shows the last value anyway.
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
    verify_roi,
)
from engine.events.base import Event
from engine.events.types import MissionStarted, TasksRegistered
from engine.reducers.state import OccupancyMap

ROBOT_Z = 0.15
JPEG_QUALITY = 90

README = __doc__.split("::", 1)[1].split("Why things", 1)[0] if __doc__ else ""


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

    def __init__(self, rec: Any, events: Sequence[Event], field_every: int = 10) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.field_cfg = field_config(events)
        self.roi_m = verify_roi(events)
        self.field_every = max(1, field_every)
        self.stats = ViewStats()
        self.last = _Last()
        self.last_tick = events[-1].tick if events else 0

    def log(self, path: str, *archetypes: Any, static: bool = False) -> None:
        self.rec.log(path, *archetypes, static=static)
        self.stats.entities.add(path)

    def header(self, events: Sequence[Event]) -> None:
        rr = self.rr
        self.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        start = events[0] if events and isinstance(events[0], MissionStarted) else None
        title = f"# CoRelNav mission {start.mission.get('name', '?')} (preset {start.preset}, seed {start.seed})\n\n" if start else "# CoRelNav log\n\n"
        self.log("readme", rr.TextDocument(title + "Entity tree:\n\n```\n" + README.strip("\n") + "\n```\n", media_type="text/markdown"), static=True)

    def snapshot(self, snap: TickSnapshot) -> None:
        self.rec.set_time("tick", sequence=snap.tick)
        self.stats.ticks += 1
        st = snap.state
        decimated = snap.tick % self.field_every == 0 or snap.tick >= self.last_tick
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
            p = [r.pose.x, r.pose.y, ROBOT_Z]
            self.log(base, rr.Points3D([p], radii=[0.18], colors=[color], labels=[f"{r.id} ({r.status})"]),
                     rr.Arrows3D(origins=[p], vectors=[[0.45 * math.cos(r.pose.yaw), 0.45 * math.sin(r.pose.yaw), 0.0]], colors=[color]))
            trail = [[x, y, ROBOT_Z] for x, y in r.trail] + [p]
            self.log(f"{base}/trajectory", rr.LineStrips3D([trail], colors=[color], radii=[0.03]))
            path = [[x, y, ROBOT_Z] for x, y in r.path]
            self.log(f"{base}/path", rr.LineStrips3D([path] if len(path) >= 2 else [], colors=[color], radii=[0.015]))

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
        for f in snap.new_frames:
            if f.rgb is not None:
                self.log(f"cameras/{f.robot}/rgb", rr.Image(np.asarray(f.rgb)).compress(jpeg_quality=JPEG_QUALITY))
            self.log(f"cameras/{f.robot}/depth", rr.DepthImage(np.asarray(f.depth), meter=1000.0))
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
            img = evidence_image(j, self.roi_m)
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


def _blueprint(robots: list[str], tasks: list[str]) -> Any:
    import rerun.blueprint as rrb

    cams = [rrb.Spatial2DView(origin=f"cameras/{r}", name=f"camera {r}") for r in robots]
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
    robots = [str(r["id"]) for r in start.mission.get("robots", [])] if start else []
    rec = rr.RecordingStream("corelnav", recording_id=recording_id)
    tasks = _task_ids(events)
    bp = _blueprint(robots, tasks)
    if save is not None:
        rec.save(str(save), default_blueprint=bp)
    elif spawn:
        rec.spawn(default_blueprint=bp)
    writer = RerunWriter(rec, events, field_every)
    writer.header(events)
    for snap in snapshots(events):
        writer.snapshot(snap)
    rec.flush()
    rec.disconnect()
    writer.stats.path = str(save) if save is not None else None
    return writer.stats
