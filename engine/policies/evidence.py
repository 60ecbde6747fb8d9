"""Verification evidence ``E_n(h)`` and its cross-node aggregate ``E_h^agg`` (Sec. III-E, Eq. 6).

Single node: ``ROI_n`` is an oriented ``roi_m x roi_m`` (4 m) square whose axis ``u``
points along the bearing from node ``v_n`` to the target centroid and whose centre
lies between node and target, at ``min(d/2, ROI_CENTRE_OFFSET_M)`` in front of the
target (``d`` = node-target distance): the target and its surroundings stay inside
even when the node is far. ``E_n(h)`` holds every instance of ``I_n`` (seen from the
node's panorama) plus the target, with its points as they were when the node was made
(``TopoNode.points``; the live cache for logs before ``verify.node_points``) clipped to
the ROI.

Aggregate (Eq. 6): ``R_h = U_n ROI_n`` over the hypothesis' nodes and
``P_agg_j = P_live_j ∩ R_h`` for *every* instance of ``I_t`` (the latest point cache at
aggregation time, so evidence observed after a node was created enters), rendered from
the current occupancy map.

Each instance row: ``id, category, bbox [xmin, ymin, zmin, xmax, ymax, zmax]`` and
``centroid [x, y, z]`` of the clipped points, ``z_range [zmin, zmax]`` and ``height``
(vertical cues), ``points`` (clipped voxel count) and ``target`` (bool). Coordinates
are map-frame metres rounded to millimetres, so evidence and its request key are
deterministic. An instance needs ``MIN_POINTS`` clipped voxels to enter.
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from engine.events.types import TaskSpec
from engine.reducers.state import FREE, OCCUPIED, UNKNOWN, MissionState, TopoNode
from engine.relations import Box

MIN_POINTS = 3
ROI_CENTRE_OFFSET_M = 0.5
IMAGE_PX = 256

#: rendering colours (RGB)
COLOR_OUTSIDE = (0, 0, 0)
COLOR_UNKNOWN = (110, 110, 110)
COLOR_FREE = (235, 235, 235)
COLOR_OCCUPIED = (45, 45, 45)
COLOR_TARGET = (230, 25, 25)
COLOR_NODE = (20, 60, 230)
PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (44, 160, 44),
    (255, 127, 14),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (23, 190, 207),
    (188, 189, 34),
    (0, 128, 128),
    (128, 0, 128),
    (85, 107, 47),
    (210, 105, 30),
)


def _r(v: float) -> float:
    return round(float(v), 3)


@dataclass(frozen=True)
class ROI:
    """Oriented square evidence region: centre, axis yaw (node -> target bearing), side."""

    cx: float
    cy: float
    yaw: float
    size: float
    node: int

    def local(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) coordinates of map points (K, 2) in the ROI frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx = xy[:, 0] - self.cx
        dy = xy[:, 1] - self.cy
        return dx * c + dy * s, -dx * s + dy * c

    def contains(self, xy: np.ndarray) -> np.ndarray:
        u, v = self.local(xy)
        h = self.size / 2.0
        return (np.abs(u) <= h) & (np.abs(v) <= h)

    def corners(self) -> np.ndarray:
        h = self.size / 2.0
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        pts = [(h, h), (h, -h), (-h, -h), (-h, h)]
        return np.array([(self.cx + u * c - v * s, self.cy + u * s + v * c) for u, v in pts])

    def to_dict(self) -> dict[str, Any]:
        return {"node": self.node, "center": [_r(self.cx), _r(self.cy)], "yaw": _r(self.yaw), "size": _r(self.size)}


def node_roi(node: TopoNode, target_xy: tuple[float, float], size: float) -> ROI:
    """``ROI_n``: oriented along the node->target bearing, centred between node and target."""
    dx, dy = target_xy[0] - node.pose.x, target_xy[1] - node.pose.y
    d = math.hypot(dx, dy)
    yaw = math.atan2(dy, dx) if d > 1e-9 else node.pose.yaw
    back = min(d / 2.0, ROI_CENTRE_OFFSET_M)
    cx = target_xy[0] - back * math.cos(yaw)
    cy = target_xy[1] - back * math.sin(yaw)
    return ROI(_r(cx), _r(cy), _r(yaw), float(size), node.id)


def in_region(xy: np.ndarray, rois: tuple[ROI, ...]) -> np.ndarray:
    """Mask of points inside ``R_h = U ROI_n``."""
    mask = np.zeros(xy.shape[0], dtype=bool)
    for roi in rois:
        mask |= roi.contains(xy)
    return mask


@dataclass(frozen=True)
class Evidence:
    """``E_n(h)`` (one node) or ``E_h^agg`` (several): instance table and regions."""

    task: TaskSpec
    target_id: int
    nodes: tuple[int, ...]
    aggregated: bool
    rois: tuple[ROI, ...]
    rows: tuple[dict[str, Any], ...]
    #: the side of the voxels the rows' boxes are made of (``rules.voxel_m``): a box's
    #: faces are known to this resolution (``relations``' ``slack``)
    resolution_m: float = 0.0

    def categories(self) -> dict[int, str]:
        return {int(r["id"]): str(r["category"]) for r in self.rows}

    def boxes(self) -> dict[int, Box]:
        return {int(r["id"]): box_of_row(r) for r in self.rows}

    def roi_dict(self) -> dict[str, Any]:
        return {"frame": "map", "regions": [r.to_dict() for r in self.rois]}


def box_of_row(row: dict[str, Any]) -> Box:
    b = [float(v) for v in row["bbox"]]
    return Box(b[0], b[1], b[2], b[3], b[4], b[5])


def _row(iid: int, category: str, pts: np.ndarray, target: bool, grow_m: float) -> dict[str, Any]:
    """One instance's table row; its box grown by ``grow_m`` from the voxel centres ``pts``.

    ``grow_m`` is half a voxel (``verify.surface_rows``): a centre lies half a voxel inside
    the surface it stands for, so the centres' box is a voxel short on every axis, and
    the vertical relations, decided within ``VERTICAL_TOL`` (5 cm), flip on it: a bed
    whose top is 0.60 m and a lamp on a nightstand beside it, whose bottom is 0.50 m,
    read as 0.575 and 0.525, and ``under(bed, lamp)`` held.
    """
    lo = pts.min(axis=0).astype(np.float64) - grow_m
    hi = pts.max(axis=0).astype(np.float64) + grow_m
    mean = pts.mean(axis=0, dtype=np.float64)
    return {
        "id": int(iid),
        "category": category,
        "bbox": [_r(lo[0]), _r(lo[1]), _r(lo[2]), _r(hi[0]), _r(hi[1]), _r(hi[2])],
        "centroid": [_r(mean[0]), _r(mean[1]), _r(mean[2])],
        "z_range": [_r(lo[2]), _r(hi[2])],
        "height": _r(hi[2] - lo[2]),
        "points": int(pts.shape[0]),
        "target": bool(target),
    }


def target_xy(state: MissionState, target_id: int) -> tuple[float, float]:
    c = state.instances[target_id].center
    return (c[0], c[1])


def build_evidence(
    state: MissionState,
    task: TaskSpec,
    target_id: int,
    nodes: tuple[int, ...],
    aggregated: bool,
    roi_m: float,
    surface_rows: bool = True,
    at_node: bool = False,
) -> Evidence:
    """``E_n(h)`` for one node (``aggregated=False``) or ``E_h^agg`` over ``nodes`` (Eq. 6).

    ``surface_rows``: the rows box surfaces, half a voxel (``state.rules.voxel_m``) beyond
    the points' centres (:func:`_row`); false only for logs recorded before it.
    ``at_node``: single-node evidence draws each instance's points from the node's
    snapshot (``TopoNode.points``: as they were when the node was made, the paper's
    ``E_n``); an instance the node has no snapshot of (a target first confirmed later)
    keeps its live points. The aggregate always uses the live cache (Eq. 6's ``P_live``).
    """
    if not nodes:
        raise ValueError("evidence needs at least one node")
    if not aggregated and len(nodes) != 1:
        raise ValueError("single-node evidence takes exactly one node")
    txy = target_xy(state, target_id)
    topo_nodes = [state.topology.node(n) for n in nodes]
    rois = tuple(node_roi(n, txy, roi_m) for n in topo_nodes)
    if aggregated:
        members = set(state.instances)
    else:
        members = set(topo_nodes[0].visible) | {target_id}
    grow_m = state.rules.voxel_m / 2.0 if surface_rows else 0.0
    rows = []
    snapshot = not aggregated and at_node
    for iid in sorted(members):
        inst = state.instances.get(iid)
        if inst is None:
            continue
        core = topo_nodes[0].points_of(iid) if snapshot else None
        if core is None:
            core = inst.core_points
        if core.shape[0] == 0:
            continue
        pts = core[in_region(core[:, :2].astype(np.float64), rois)]
        if pts.shape[0] < MIN_POINTS and not (iid == target_id and pts.shape[0] > 0):
            continue
        rows.append(_row(iid, inst.category, pts, iid == target_id, grow_m))
    return Evidence(task, int(target_id), tuple(nodes), aggregated, rois, tuple(rows), float(state.rules.voxel_m))


# ----------------------------------------------------------------------------- rendering


def _render_frame(ev: Evidence) -> tuple[float, float, float, float]:
    """(cx, cy, yaw, side) of the image: the ROI itself, or a square around ``R_h``."""
    if len(ev.rois) == 1:
        r = ev.rois[0]
        return (r.cx, r.cy, r.yaw, r.size)
    pts = np.concatenate([r.corners() for r in ev.rois])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return (float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2), math.pi / 2.0, float(max(hi - lo)))


def render_evidence(state: MissionState, ev: Evidence, px: int = IMAGE_PX, labelled: bool = True) -> np.ndarray:
    """``Render(M_geo|R_h, {P_agg_j})``: (px, px, 3) uint8 RGB, up = ROI axis ``u``.

    Outside ``R_h`` black; unknown grey; free light; occupied dark; each instance's clipped
    points in a palette colour (target red, larger) with an ``id:category`` label; nodes
    blue dots. Pure OpenCV drawing: identical inputs give identical pixels.
    ``labelled=False`` (VLN-Game's top view): no labels, only the target's id, top left.
    """
    import cv2

    cx, cy, yaw, side = _render_frame(ev)
    c, s = math.cos(yaw), math.sin(yaw)
    idx = (np.arange(px, dtype=np.float64) + 0.5) / px
    u = side * (0.5 - idx)[:, None] * np.ones((1, px))
    v = side * (0.5 - idx)[None, :] * np.ones((px, 1))
    mx = cx + u * c - v * s
    my = cy + u * s + v * c
    img = np.zeros((px, px, 3), dtype=np.uint8)
    flat_xy = np.stack([mx.ravel(), my.ravel()], axis=1)
    inside = in_region(flat_xy, ev.rois).reshape(px, px)
    occ = state.occupancy
    labels = np.full((px, px), UNKNOWN, dtype=np.int8)
    if occ is not None:
        rows = np.floor((my - occ.origin_y) / occ.resolution).astype(np.int64)
        cols = np.floor((mx - occ.origin_x) / occ.resolution).astype(np.int64)
        ok = (rows >= 0) & (rows < occ.shape[0]) & (cols >= 0) & (cols < occ.shape[1])
        labels[ok] = occ.grid[rows[ok], cols[ok]]
    img[labels == UNKNOWN] = COLOR_UNKNOWN
    img[labels == FREE] = COLOR_FREE
    img[labels == OCCUPIED] = COLOR_OCCUPIED
    img[~inside] = COLOR_OUTSIDE

    def to_px(x: float, y: float) -> tuple[int, int]:
        dx, dy = x - cx, y - cy
        uu, vv = dx * c + dy * s, -dx * s + dy * c
        return (int(round((0.5 - vv / side) * px - 0.5)), int(round((0.5 - uu / side) * px - 0.5)))

    order = sorted(ev.rows, key=lambda r: (bool(r["target"]), int(r["id"])))
    for row in order:
        iid = int(row["id"])
        core = state.instances[iid].core_points
        pts = core[in_region(core[:, :2].astype(np.float64), ev.rois)]
        color = COLOR_TARGET if row["target"] else PALETTE[iid % len(PALETTE)]
        radius = 2 if row["target"] else 1
        for x, y in pts[:, :2].astype(np.float64).tolist():
            cv2.circle(img, to_px(x, y), radius, color, -1)
    for n in ev.nodes:
        node = state.topology.node(n)
        cv2.circle(img, to_px(node.pose.x, node.pose.y), 4, COLOR_NODE, -1)
    if not labelled:
        cv2.putText(img, str(ev.target_id), (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, COLOR_TARGET, 1, cv2.LINE_8)
        return img
    for row in order:
        col, r_ = to_px(float(row["centroid"][0]), float(row["centroid"][1]))
        text = f"{row['id']}:{row['category']}"
        cv2.putText(img, text, (col + 3, r_), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (0, 0, 0), 2, cv2.LINE_8)
        color = COLOR_TARGET if row["target"] else (255, 255, 255)
        cv2.putText(img, text, (col + 3, r_), cv2.FONT_HERSHEY_SIMPLEX, 0.33, color, 1, cv2.LINE_8)
    return img


def png_b64(img: np.ndarray) -> str:
    """Base64 PNG of an RGB image (fixed compression level)."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[:, :, ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:  # pragma: no cover - cv2 never fails on uint8 RGB
        raise ValueError("PNG encoding failed")
    return base64.b64encode(buf.tobytes()).decode("ascii")
