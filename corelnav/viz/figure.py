"""``corelnav figure``: a progression panel in the spirit of the paper's Fig. 4.

Per requested tick one column: the shared map with both robots' trajectories so far,
uncertain (orange) and final (red) target point clouds, topology nodes, small heat-map
insets of each task's field H^tau on the right, and below the latest panorama of every
robot (two rows of views). Drawn with OpenCV only (matplotlib is not a dependency), so
the same log and ticks give the same pixels.

All panels share one viewport — the known map at the last requested tick — so the map
visibly grows from panel to panel instead of being rescaled.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from corelnav.viz.timeline import (
    STATUS_COLORS,
    TickSnapshot,
    field_config,
    heat_rgb,
    instance_status,
    occupancy_rgb,
    panorama_strip,
    robot_color,
    snapshots,
)
from engine.events.base import Event
from engine.reducers.state import MissionState

MAP_PX = 480
INSET_PX = 160
TITLE_PX = 30
PANO_ROWS = 2
GAP_PX = 12
WHITE = (255, 255, 255)


class FigureError(ValueError):
    """The figure cannot be drawn for these ticks (message: one line)."""


@dataclass(frozen=True)
class Layout:
    """Pixel sizes of one panel (one tick) and of the whole figure."""

    n_ticks: int
    n_robots: int
    map_px: int = MAP_PX
    inset_px: int = INSET_PX

    @property
    def panel_w(self) -> int:
        return self.map_px + self.inset_px

    @property
    def pano_h(self) -> int:
        # 12 views of 4:3 in PANO_ROWS rows, scaled to the panel width, plus a label line
        return PANO_ROWS * int(round(self.panel_w / (12 / PANO_ROWS) * 3 / 4)) + 16

    @property
    def panel_h(self) -> int:
        return TITLE_PX + self.map_px + self.n_robots * self.pano_h

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the figure in pixels."""
        return (self.n_ticks * self.panel_w + (self.n_ticks - 1) * GAP_PX, self.panel_h)


@dataclass(frozen=True)
class Viewport:
    """The map-frame window drawn in every panel and its metres-to-pixels mapping."""

    x0: float
    y0: float
    side: float
    px: int

    def to_px(self, x: float, y: float) -> tuple[int, int]:
        s = self.px / self.side
        return (int(round((x - self.x0) * s)), int(round(self.px - (y - self.y0) * s)))


def parse_ticks(text: str) -> list[int]:
    try:
        ticks = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise FigureError(f"--ticks: expected comma-separated integers, got '{text}'") from None
    if not ticks:
        raise FigureError("--ticks: expected at least one tick")
    if any(t < 0 for t in ticks):
        raise FigureError(f"--ticks: ticks must be >= 0, got '{text}'")
    return ticks


def pick(events: Sequence[Event], ticks: Sequence[int]) -> list[TickSnapshot]:
    """The snapshot of each requested tick (the last one at or before it), in request order."""
    last = max((e.tick for e in events), default=-1)
    beyond = [t for t in ticks if t > last]
    if beyond:
        raise FigureError(f"--ticks: {', '.join(map(str, beyond))} beyond the log, which has ticks 0..{last}")
    wanted = sorted(set(ticks))
    got: dict[int, TickSnapshot] = {}
    for snap in snapshots(events):
        if snap.tick > wanted[-1]:
            break
        for t in wanted:
            if snap.tick <= t:
                got[t] = snap  # snapshots come in tick order: the last one kept is the latest <= t
    missing = [t for t in ticks if t not in got]
    if missing:
        raise FigureError(f"--ticks: no state at tick {missing[0]}")
    return [got[t] for t in ticks]


def viewport(state: MissionState, px: int) -> Viewport:
    occ = state.occupancy
    if occ is None:
        return Viewport(0.0, 0.0, 1.0, px)
    r0, r1, c0, c1 = occ.known_bounds(margin=6)
    side = max(r1 - r0, c1 - c0) * occ.resolution
    cx = occ.origin_x + (c0 + c1) / 2 * occ.resolution
    cy = occ.origin_y + (r0 + r1) / 2 * occ.resolution
    return Viewport(cx - side / 2, cy - side / 2, side, px)


def _raster(grid_rgb: np.ndarray, state: MissionState, vp: Viewport, fill: tuple[int, int, int]) -> np.ndarray:
    """Sample a per-cell RGB grid (row 0 = lowest y) into the viewport (nearest cell)."""
    occ = state.occupancy
    img = np.empty((vp.px, vp.px, 3), dtype=np.uint8)
    img[:] = fill
    if occ is None:
        return img
    centres = (np.arange(vp.px) + 0.5) * vp.side / vp.px
    cols = np.floor((vp.x0 + centres - occ.origin_x) / occ.resolution).astype(np.int64)
    rows = np.floor((vp.y0 + vp.side - centres - occ.origin_y) / occ.resolution).astype(np.int64)
    ok_c = (cols >= 0) & (cols < occ.shape[1])
    ok_r = (rows >= 0) & (rows < occ.shape[0])
    sub = grid_rgb[np.clip(rows, 0, occ.shape[0] - 1)][:, np.clip(cols, 0, occ.shape[1] - 1)]
    mask = ok_r[:, None] & ok_c[None, :]
    img[mask] = sub[mask]
    return img


def draw_map(snap: TickSnapshot, vp: Viewport) -> np.ndarray:
    import cv2

    st = snap.state
    img = _raster(occupancy_rgb(st.occupancy), st, vp, (128, 128, 128)) if st.occupancy is not None else np.full((vp.px, vp.px, 3), 128, np.uint8)
    status = instance_status(st)
    for want in ("uncertain", "verified"):  # final targets drawn last, on top
        for iid, s in sorted(status.items()):
            if s != want:
                continue
            for x, y in st.instances[iid].points[:, :2].astype(np.float64).tolist():
                cv2.circle(img, vp.to_px(x, y), 2, STATUS_COLORS[s], -1)
    for n in st.topology.nodes:
        cv2.circle(img, vp.to_px(n.pose.x, n.pose.y), 3, (60, 60, 220), -1)
    for r in st.robots:
        rgb = robot_color(st, r.id)
        pts = np.array([vp.to_px(x, y) for x, y in (*r.trail, (r.pose.x, r.pose.y))], dtype=np.int32)
        if len(pts) >= 2:
            cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, rgb, 2, cv2.LINE_AA)
        p = vp.to_px(r.pose.x, r.pose.y)
        cv2.circle(img, p, 6, rgb, -1)
        tip = vp.to_px(r.pose.x + 0.5 * math.cos(r.pose.yaw), r.pose.y + 0.5 * math.sin(r.pose.yaw))
        cv2.line(img, p, tip, (0, 0, 0), 2, cv2.LINE_AA)
        cv2.putText(img, r.id, (p[0] + 8, p[1] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, rgb, 1, cv2.LINE_AA)
    return img


def draw_insets(snap: TickSnapshot, vp: Viewport, cfg: object, px: int, height: int) -> np.ndarray:
    """A column of per-task heat maps, each labelled with its task id and target."""
    import cv2

    from engine.policies.field import field_grid

    col = np.full((height, px, 3), 255, dtype=np.uint8)
    st = snap.state
    y = 0
    for t in st.tasks:
        if y + px > height:
            break
        h = field_grid(st, t, cfg)  # type: ignore[arg-type]
        tile = _raster(heat_rgb(h), st, vp, (0, 0, 0)) if st.occupancy is not None else np.zeros((vp.px, vp.px, 3), np.uint8)
        tile = cv2.resize(tile, (px - 8, px - 8), interpolation=cv2.INTER_AREA)
        col[y + 4 : y + px - 4, 4 : px - 4] = tile
        label = f"{t.spec.id}: {t.spec.target}"
        cv2.putText(col, label, (8, y + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.42, WHITE, 1, cv2.LINE_AA)
        y += px
    return col


def draw_panoramas(snap: TickSnapshot, robots: Sequence[str], width: int, row_h: int) -> np.ndarray:
    import cv2

    out = np.full((row_h * len(robots), width, 3), 255, dtype=np.uint8)
    for k, rid in enumerate(robots):
        y = k * row_h
        p = snap.panoramas.get(rid)
        strip = panorama_strip(p) if p is not None else None
        body_h = row_h - 16
        if strip is not None:
            n = strip.shape[1] // PANO_ROWS
            rows = np.concatenate([strip[:, i * n : (i + 1) * n] for i in range(PANO_ROWS)], axis=0)
            out[y + 16 : y + row_h] = cv2.resize(rows, (width, body_h), interpolation=cv2.INTER_AREA)
            label = f"{rid}: panorama at tick {p.tick}" if p is not None else rid
        else:
            out[y + 16 : y + row_h] = 200
            label = f"{rid}: no panorama yet"
        cv2.putText(out, label, (4, y + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.42, robot_color(snap.state, rid), 1, cv2.LINE_AA)
    return out


def panel(snap: TickSnapshot, vp: Viewport, cfg: object, layout: Layout, robots: Sequence[str]) -> np.ndarray:
    import cv2

    img = np.full((layout.panel_h, layout.panel_w, 3), 255, dtype=np.uint8)
    cv2.putText(img, f"Step {snap.tick}", (6, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 2, cv2.LINE_AA)
    img[TITLE_PX : TITLE_PX + layout.map_px, : layout.map_px] = draw_map(snap, vp)
    img[TITLE_PX : TITLE_PX + layout.map_px, layout.map_px :] = draw_insets(snap, vp, cfg, layout.inset_px, layout.map_px)
    if robots:
        img[TITLE_PX + layout.map_px :] = draw_panoramas(snap, robots, layout.panel_w, layout.pano_h)
    return img


def render_figure(events: Sequence[Event], ticks: Sequence[int]) -> np.ndarray:
    """The whole figure (RGB uint8): one panel per tick, left to right in the given order."""
    if not ticks:
        raise FigureError("--ticks: expected at least one tick")
    snaps = pick(events, ticks)
    robots = [r.id for r in snaps[-1].state.robots]
    layout = Layout(len(ticks), len(robots))
    latest = max(snaps, key=lambda s: s.tick)
    vp = viewport(latest.state, layout.map_px)
    cfg = field_config(events)
    w, h = layout.size
    fig = np.full((h, w, 3), 255, dtype=np.uint8)
    for k, snap in enumerate(snaps):
        x = k * (layout.panel_w + GAP_PX)
        fig[:, x : x + layout.panel_w] = panel(snap, vp, cfg, layout, robots)
    return fig


def write_figure(events: Sequence[Event], ticks: Sequence[int], out: str | Path) -> tuple[int, int]:
    """Render and save as PNG; returns (width, height)."""
    import cv2

    fig = render_figure(events, ticks)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), np.ascontiguousarray(fig[:, :, ::-1])):
        raise FigureError(f"{out}: could not write the PNG")
    return (int(fig.shape[1]), int(fig.shape[0]))
