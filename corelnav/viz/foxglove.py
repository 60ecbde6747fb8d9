"""``corelnav export --foxglove``: the log plus channels in Foxglove's own schemas.

Our log already opens in Foxglove (JSON + JSON Schema), but its 3D panel only draws
messages in Foxglove's schemas. This writes a new MCAP with

* every original channel and message copied byte for byte (so the export still holds
  the whole run), and
* ``/foxglove/map`` (``foxglove.Grid``, RGBA occupancy), ``/foxglove/fields/<task>``
  (``foxglove.Grid``, H^tau heat, every N ticks), ``/foxglove/tf``
  (``foxglove.FrameTransforms``: ``map -> <robot> -> <robot>/camera``),
  ``/foxglove/scene`` (``foxglove.SceneUpdate``: robots, trajectories, goals, topology
  nodes and edges, instances coloured by hypothesis status) and
  ``/foxglove/cameras/<robot>/rgb`` / ``.../panorama`` (``foxglove.CompressedImage``, PNG),

all ``json``-encoded with schema name ``foxglove.X`` and ``jsonschema`` encoding.

Time: our ``log_time`` is a logical clock (``seq + 1`` ns), which would squeeze a whole
mission into microseconds of playback. The export re-times every message to one second
per tick (``log_time = tick s + seq + 1 ns``; Foxglove messages of a tick at
``tick s + 0.999 s``, after the tick's events), so the timeline plays the mission. Message
*data* is untouched: ``seq`` inside each event still defines the order.

The schemas written into the file are Foxglove's published ones (``@foxglove/schemas``,
MIT) without descriptions, vendored in ``foxglove_schemas.json`` so an export needs no
node; the tests check the vendored copy against the npm package. Foxglove uses them to
find base64 ``bytes`` fields (``contentEncoding``), so they must be the real ones.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from corelnav.viz.timeline import (
    MAP_COLORS,
    RGB,
    STATUS_COLORS,
    TickSnapshot,
    field_config,
    heat_rgb,
    instance_status,
    panorama_strip,
    robot_color,
    snapshots,
)
from engine.events.base import Event
from engine.events.types import FrameObserved
from engine.reducers.state import MissionState, OccupancyMap

SECOND = 1_000_000_000
#: Foxglove messages of tick t are stamped here (after every event of the tick)
TICK_END_NS = 999_000_000
MAP_FRAME = "map"
SCHEMA_FILE = Path(__file__).with_name("foxglove_schemas.json")
#: camera optical frame (x right, y down, z forward) in the robot frame (x forward, z up)
OPTICAL_ROTATION = {"x": -0.5, "y": 0.5, "z": -0.5, "w": 0.5}


@cache
def foxglove_schemas() -> dict[str, dict[str, Any]]:
    """Foxglove's JSON schemas by name (``foxglove.Grid`` ...), from the vendored copy."""
    data: dict[str, dict[str, Any]] = json.loads(SCHEMA_FILE.read_text())
    return data


@dataclass
class ExportStats:
    copied: int = 0
    written: dict[str, int] = field(default_factory=dict)
    ticks: int = 0
    truncated_source: bool = False


# ----------------------------------------------------------------------------- message builders


def stamp(tick: int) -> dict[str, int]:
    return {"sec": int(tick), "nsec": 0}


def vec3(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "z": float(z)}


def yaw_quat(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def pose(x: float, y: float, z: float, yaw: float = 0.0) -> dict[str, Any]:
    return {"position": vec3(x, y, z), "orientation": yaw_quat(yaw)}


def color(rgb: RGB, a: float = 1.0) -> dict[str, float]:
    return {"r": rgb[0] / 255.0, "g": rgb[1] / 255.0, "b": rgb[2] / 255.0, "a": float(a)}


def rgba_grid(img: np.ndarray, alpha: np.ndarray, x0: float, y0: float, res: float, z: float, tick: int) -> dict[str, Any]:
    """A ``foxglove.Grid`` with RGBA UINT8 fields (the 3D panel colours it directly)."""
    h, w = img.shape[:2]
    data = np.concatenate([img, alpha.reshape(h, w, 1)], axis=2).astype(np.uint8)
    fields = [{"name": n, "offset": i, "type": 1} for i, n in enumerate(("red", "green", "blue", "alpha"))]
    return {
        "timestamp": stamp(tick),
        "frame_id": MAP_FRAME,
        "pose": {"position": vec3(x0, y0, z), "orientation": dict(IDENTITY)},
        "column_count": int(w),
        "cell_size": {"x": float(res), "y": float(res)},
        "row_stride": int(w * 4),
        "cell_stride": 4,
        "fields": fields,
        "data": base64.b64encode(np.ascontiguousarray(data).tobytes()).decode("ascii"),
    }


def map_grid(occ: OccupancyMap, tick: int) -> dict[str, Any]:
    """The known part of ``M_geo`` as RGBA (unknown cells half transparent); row 0 = lowest y."""
    r0, r1, c0, c1 = occ.known_bounds(margin=4)
    g = occ.grid[r0:r1, c0:c1]
    img = np.zeros((*g.shape, 3), dtype=np.uint8)
    alpha = np.full(g.shape, 255, dtype=np.uint8)
    for value, rgb in MAP_COLORS.items():
        img[g == value] = rgb
    alpha[g == -1] = 90
    return rgba_grid(img, alpha, occ.origin_x + c0 * occ.resolution, occ.origin_y + r0 * occ.resolution, occ.resolution, 0.0, tick)


def field_grid_msg(state: MissionState, task_index: int, h: np.ndarray, tick: int) -> dict[str, Any]:
    occ = state.occupancy
    assert occ is not None
    r0, r1, c0, c1 = occ.known_bounds(margin=4)
    crop = h[r0:r1, c0:c1]
    img = heat_rgb(crop)
    alpha = np.where(crop > 0, 200, 0).astype(np.uint8)
    # each task's field floats slightly above the map so layers do not z-fight
    return rgba_grid(img, alpha, occ.origin_x + c0 * occ.resolution, occ.origin_y + r0 * occ.resolution, occ.resolution,
                     0.02 * (task_index + 1), tick)


def transforms(state: MissionState, tick: int) -> dict[str, Any]:
    out = []
    for r in state.robots:
        out.append({"timestamp": stamp(tick), "parent_frame_id": MAP_FRAME, "child_frame_id": r.id,
                    "translation": vec3(r.pose.x, r.pose.y, 0.0), "rotation": yaw_quat(r.pose.yaw)})
        cam_h = r.camera.height_m if r.camera is not None else 0.88
        out.append({"timestamp": stamp(tick), "parent_frame_id": r.id, "child_frame_id": f"{r.id}/camera",
                    "translation": vec3(0.0, 0.0, cam_h), "rotation": dict(OPTICAL_ROTATION)})
    return {"transforms": out}


def entity(tick: int, frame: str, eid: str, **prims: list[dict[str, Any]]) -> dict[str, Any]:
    """A ``foxglove.SceneEntity`` with every primitive list present (the schema requires all)."""
    e: dict[str, Any] = {"timestamp": stamp(tick), "frame_id": frame, "id": eid, "lifetime": {"sec": 0, "nsec": 0},
                         "frame_locked": frame != MAP_FRAME, "metadata": []}
    for k in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        e[k] = prims.get(k, [])
    return e


def text(x: float, y: float, z: float, s: str, rgb: RGB = (0, 0, 0), size: float = 12.0) -> dict[str, Any]:
    return {"pose": pose(x, y, z), "billboard": True, "font_size": size, "scale_invariant": True, "color": color(rgb), "text": s}


def line(points: list[tuple[float, float, float]], rgb: RGB, kind: int = 0, thickness: float = 0.04, a: float = 1.0) -> dict[str, Any]:
    return {"type": kind, "pose": pose(0, 0, 0), "thickness": thickness, "scale_invariant": False,
            "points": [vec3(*p) for p in points], "color": color(rgb, a), "colors": [], "indices": []}


def sphere(x: float, y: float, z: float, d: float, rgb: RGB, a: float = 1.0) -> dict[str, Any]:
    return {"pose": pose(x, y, z), "size": vec3(d, d, d), "color": color(rgb, a)}


def scene(snap: TickSnapshot) -> dict[str, Any]:
    """Robots (in their own frames), trajectories, goals, topology and instances (map frame)."""
    st, t = snap.state, snap.tick
    ents: list[dict[str, Any]] = []
    for r in st.robots:
        rgb = robot_color(st, r.id)
        arrow = {"pose": pose(0, 0, 0.15), "shaft_length": 0.3, "shaft_diameter": 0.06, "head_length": 0.15,
                 "head_diameter": 0.14, "color": color(rgb)}
        cyl = {"pose": pose(0, 0, 0.15), "size": vec3(0.36, 0.36, 0.3), "bottom_scale": 1.0, "top_scale": 1.0, "color": color(rgb, 0.8)}
        ents.append(entity(t, r.id, f"robot/{r.id}", arrows=[arrow], cylinders=[cyl], texts=[text(0, 0, 0.6, f"{r.id} {r.status}", rgb)]))
        trail = [(x, y, 0.05) for x, y in r.trail] + [(r.pose.x, r.pose.y, 0.05)]
        lines = [line(trail, rgb)]
        if len(r.path) >= 2:
            lines.append(line([(x, y, 0.06) for x, y in r.path], rgb, thickness=0.02, a=0.6))
        ents.append(entity(t, MAP_FRAME, f"trajectory/{r.id}", lines=lines))
    goals = [sphere(a.frontier.x, a.frontier.y, 0.1, 0.25, robot_color(st, a.robot), 0.9) for a in st.assignments]
    goal_texts = [text(a.frontier.x, a.frontier.y, 0.35, f"goal {a.robot}->{a.task or '-'}", robot_color(st, a.robot)) for a in st.assignments]
    ents.append(entity(t, MAP_FRAME, "goals", spheres=goals, texts=goal_texts))
    nodes = st.topology.nodes
    node_spheres = [sphere(n.pose.x, n.pose.y, 0.3, 0.2, (60, 60, 220)) for n in nodes]
    node_texts = [text(n.pose.x, n.pose.y, 0.5, f"n{n.id}", (60, 60, 220)) for n in nodes]
    edge_pts = [(nodes[i].pose.x, nodes[i].pose.y, 0.3) for a, b in sorted(st.topology.edges) for i in (a, b) if a < len(nodes) and b < len(nodes)]
    edge_lines = [line(edge_pts, (80, 80, 200), kind=2, thickness=0.03)] if edge_pts else []
    ents.append(entity(t, MAP_FRAME, "topology", spheres=node_spheres, lines=edge_lines, texts=node_texts))
    status = instance_status(st)
    cubes, labels = [], []
    for iid in sorted(st.instances):
        inst = st.instances[iid]
        b = inst.bbox
        rgb = STATUS_COLORS[status[iid]]
        cubes.append({"pose": pose((b[0] + b[3]) / 2, (b[1] + b[4]) / 2, (b[2] + b[5]) / 2),
                      "size": vec3(max(b[3] - b[0], 0.05), max(b[4] - b[1], 0.05), max(b[5] - b[2], 0.05)),
                      "color": color(rgb, 0.55 if status[iid] == "none" else 0.85)})
        suffix = "" if status[iid] == "none" else f" ({status[iid]})"
        labels.append(text((b[0] + b[3]) / 2, (b[1] + b[4]) / 2, b[5] + 0.15, f"{iid}:{inst.category}{suffix}", rgb, 10.0))
    ents.append(entity(t, MAP_FRAME, "instances", cubes=cubes, texts=labels))
    return {"deletions": [], "entities": ents}


def _png_b64(rgb: np.ndarray) -> str:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(np.asarray(rgb)[:, :, ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:  # pragma: no cover - cv2 never fails on uint8 RGB
        raise ValueError("PNG encoding failed")
    return base64.b64encode(buf.tobytes()).decode("ascii")


def camera_image(f: FrameObserved) -> dict[str, Any] | None:
    if f.rgb is None:
        return None
    return {"timestamp": stamp(f.tick), "frame_id": f"{f.robot}/camera", "data": _png_b64(f.rgb), "format": "png"}


# ----------------------------------------------------------------------------- writer


class _Out:
    """The output MCAP: copied channels keep their schema; Foxglove channels are added lazily."""

    def __init__(self, fh: IO[bytes]) -> None:
        self.writer = Writer(fh, compression=CompressionType.ZSTD, chunk_size=4 * 1024 * 1024)
        self.writer.start(profile="corelnav", library="corelnav export --foxglove")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.stats = ExportStats()

    def foxglove(self, topic: str, schema_name: str, msg: dict[str, Any], log_time: int) -> None:
        ch = self.channels.get(topic)
        if ch is None:
            sid = self.schemas.get(schema_name)
            if sid is None:
                data = json.dumps(foxglove_schemas()[schema_name], sort_keys=True).encode()
                sid = self.writer.register_schema(name=schema_name, encoding="jsonschema", data=data)
                self.schemas[schema_name] = sid
            ch = self.writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self.channels[topic] = ch
        data = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()
        self.writer.add_message(ch, log_time=log_time, data=data, publish_time=log_time)
        self.stats.written[schema_name] = self.stats.written.get(schema_name, 0) + 1


def _copy_source(src: Path, out: _Out, tick_of: dict[int, int]) -> None:
    """Copy every schema, channel, message and metadata record of complete chunks, re-timed."""
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    pending_schemas: dict[int, Schema] = {}
    with open(src, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    pending_schemas[rec.id] = rec
                elif isinstance(rec, Channel) and rec.id not in channel_ids:
                    sid = 0
                    if rec.schema_id:
                        if rec.schema_id not in schema_ids:
                            s = pending_schemas[rec.schema_id]
                            schema_ids[rec.schema_id] = out.writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
                        sid = schema_ids[rec.schema_id]
                    channel_ids[rec.id] = out.writer.register_channel(topic=rec.topic, message_encoding=rec.message_encoding,
                                                                       schema_id=sid, metadata=dict(rec.metadata))
                elif isinstance(rec, Message) and rec.channel_id in channel_ids:
                    seq = rec.log_time - 1
                    if seq not in tick_of:  # a message the reader did not recover: leave it out
                        continue
                    t = tick_of[seq] * SECOND + seq + 1
                    out.writer.add_message(channel_ids[rec.channel_id], log_time=t, data=rec.data, publish_time=rec.publish_time,
                                           sequence=rec.sequence)
                    out.stats.copied += 1
                elif isinstance(rec, Metadata):
                    out.writer.add_metadata(rec.name, dict(rec.metadata))
        except Exception:  # a truncated source: everything before the cut is copied
            out.stats.truncated_source = True


def export_foxglove(src: str | Path, out_path: str | Path, events: Sequence[Event], field_every: int = 10) -> ExportStats:
    """Write ``out_path``: ``src`` re-timed, plus Foxglove-schema channels built from ``events``."""
    src, out_path = Path(src), Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tick_of = {e.seq: e.tick for e in events}
    last_tick = max((e.tick for e in events), default=0)
    cfg = field_config(events)
    with open(out_path, "wb") as fh:
        out = _Out(fh)
        out.writer.add_metadata("corelnav.export", {"source": str(src), "time": "log_time = tick s + seq + 1 ns",
                                                    "foxglove_schemas": "@foxglove/schemas 2.1.0"})
        _copy_source(src, out, tick_of)
        for snap in snapshots(events):
            _write_tick(out, snap, cfg, field_every, last_tick)
            out.stats.ticks += 1
        out.writer.finish()
    return out.stats


def _write_tick(out: _Out, snap: TickSnapshot, cfg: Any, field_every: int, last_tick: int) -> None:
    from engine.policies.field import field_grid

    st = snap.state
    t = snap.tick * SECOND + TICK_END_NS
    if st.occupancy is not None:
        out.foxglove("/foxglove/map", "foxglove.Grid", map_grid(st.occupancy, snap.tick), t)
        if snap.tick % max(1, field_every) == 0 or snap.tick >= last_tick:
            for k, task in enumerate(st.tasks):
                h = field_grid(st, task, cfg)
                out.foxglove(f"/foxglove/fields/{task.spec.id}", "foxglove.Grid", field_grid_msg(st, k, h, snap.tick), t)
    if st.robots:
        out.foxglove("/foxglove/tf", "foxglove.FrameTransforms", transforms(st, snap.tick), t)
    out.foxglove("/foxglove/scene", "foxglove.SceneUpdate", scene(snap), t)
    for f in snap.new_frames:
        img = camera_image(f)
        if img is not None:
            out.foxglove(f"/foxglove/cameras/{f.robot}/rgb", "foxglove.CompressedImage", img, t)
    for p in snap.new_panoramas:
        strip = panorama_strip(p)
        if strip is not None:
            msg = {"timestamp": stamp(p.tick), "frame_id": f"{p.robot}/camera", "data": _png_b64(strip), "format": "png"}
            out.foxglove(f"/foxglove/cameras/{p.robot}/panorama", "foxglove.CompressedImage", msg, t)
