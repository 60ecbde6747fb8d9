"""Exact RGB-D + instance rendering of a :class:`~adapters.sim.world.World`.

Why it can be exact *and* fast: every solid is a vertical prism (full-height walls and
axis-aligned object boxes) between a floor at z = 0 and a ceiling at z = ``height``.
For a level pinhole camera, pixel column ``u`` is a vertical plane; parametrise its
rays by forward (camera-z) depth ``t``: the ray's floor-plane point is
``c + t * (f + a_u * r)`` (``f`` heading, ``r`` right, ``a_u = (u + .5 - cx) / fx``), the
same for every row, and its height is ``z = h - t * b_v`` with ``b_v = (v + .5 - cy) / fy``.
So one 2-D slab test per (column, footprint) gives the entry/exit depths
``[t_in, t_out]`` of each prism; a pixel hits the prism at the smallest ``t`` in
``[t_in, t_out]`` where ``z(t)`` lies in ``[zmin, zmax]`` — an interval intersection,
vectorised over arrays shaped ``(H, W, K)`` for the ``K`` nearest footprints each column
crosses before its first wall (walls span floor to ceiling, so nothing behind the first
wall can be seen); the K candidates are folded in one (H, W) plane at a time. Depth is camera-z (not range), in uint16 millimetres; returns
outside ``[depth_min, depth_max]`` read 0. Instance ids are reported for surfaces nearer
than ``depth_max`` (also nearer than ``depth_min``, where depth reads 0), id 0 = wall,
floor, ceiling or nothing in range.

RGB is flat per-category colour with depth shading (faces whose normal is x are a little
darker than y-facing ones), beige walls, brown floor, white ceiling; beyond
``depth_max`` everything fades to a grey "fog" (RGB is not used for geometry).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adapters.sim.catalog import category_color
from adapters.sim.world import World
from engine.events.base import CameraIntrinsics

WALL_RGB = np.array([205, 195, 175], np.float32)
FLOOR_RGB = np.array([140, 105, 75], np.float32)
CEIL_RGB = np.array([235, 235, 235], np.float32)
FOG_RGB = np.array([90, 90, 90], np.float32)
_BIG = np.float32(1e30)


@dataclass(frozen=True)
class Frame:
    """One rendered view: depth (uint16 mm), instances (uint16), categories, optional RGB.

    ``instances`` are the world's object ids: ground truth, not a detector's output. The
    simulator emits them as an oracle frame's ``mask`` (one detection per id, its true
    category, score 1.0); ``adapters/perception.py`` turns that into what a detector and
    tracker would have said.
    """

    depth: np.ndarray
    instances: np.ndarray
    categories: dict[int, str]
    rgb: np.ndarray | None = None


class Scene:
    """The world's prisms as flat float arrays, ready for the per-column slab test."""

    def __init__(self, world: World):
        self.world = world
        self.height = float(world.height)
        objs = world.objects
        self.ids = np.array([o.id for o in objs], np.int64)
        self.categories = {o.id: o.category for o in objs}
        ob = np.array(
            [
                [o.box.xmin, o.box.ymin, o.box.xmax, o.box.ymax, o.box.zmin, o.box.zmax]
                for o in objs
            ],
            np.float64,
        ).reshape(-1, 6)
        self.obj_rect = ob[:, :4]
        self.obj_z = ob[:, 4:].astype(np.float32)
        self.wall_rect = np.array(
            [[w.xmin, w.ymin, w.xmax, w.ymax] for w in world.walls], np.float64
        ).reshape(-1, 4)
        cats = sorted({o.category for o in objs})
        self._cat_index = {c: i for i, c in enumerate(cats)}
        # palette row 0 = wall; rows 1.. = objects in order
        self.palette = np.array([WALL_RGB] + [category_color(o.category) for o in objs], np.float32)
        # + floor, ceiling, fog; +0.5 so that the uint8 cast after shading rounds
        self.palette_ext = np.concatenate(
            [self.palette, np.stack([FLOOR_RGB, CEIL_RGB, FOG_RGB])]
        ) + np.float32(0.5)


def _slab(
    rect: np.ndarray, px: float, py: float, dx: np.ndarray, dy: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Entry/exit depth of rays (per column) through rectangles: arrays ``(W, N)``.

    Also returns whether the entry face is x-facing (for shading).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_x = np.where(dx != 0, 1.0 / np.where(dx != 0, dx, 1.0), _BIG)[:, None]
        inv_y = np.where(dy != 0, 1.0 / np.where(dy != 0, dy, 1.0), _BIG)[:, None]
        tx1 = (rect[None, :, 0] - px) * inv_x
        tx2 = (rect[None, :, 2] - px) * inv_x
        ty1 = (rect[None, :, 1] - py) * inv_y
        ty2 = (rect[None, :, 3] - py) * inv_y
    txn, txf = np.minimum(tx1, tx2), np.maximum(tx1, tx2)
    tyn, tyf = np.minimum(ty1, ty2), np.maximum(ty1, ty2)
    t_in = np.maximum(txn, tyn)
    t_out = np.minimum(txf, tyf)
    return t_in, t_out, txn > tyn


def render(
    scene: Scene,
    x: float,
    y: float,
    yaw: float,
    cam: CameraIntrinsics,
    rgb: bool = True,
) -> Frame:
    """Render the view of a level camera at (x, y, ``cam.height_m``) looking along ``yaw``."""
    if abs(cam.pitch) > 1e-12:
        raise ValueError("the simulator renders level cameras only (pitch = 0)")
    W, H = cam.width, cam.height
    h = float(cam.height_m)
    far = float(cam.depth_max_m)
    a = (np.arange(W, dtype=np.float64) - cam.cx) / cam.fx
    c, s = math.cos(yaw), math.sin(yaw)
    dx = c + a * s
    dy = s - a * c
    # walls: full height, so the first wall each column meets bounds everything
    wt_in, wt_out, w_face = _slab(scene.wall_rect, x, y, dx, dy)
    w_ok = wt_out > np.maximum(wt_in, 0.0)
    w_t = np.where(w_ok, np.maximum(wt_in, 0.0), np.inf)
    w_arg = np.argmin(w_t, axis=1)
    col = np.arange(W)
    t_wall = w_t[col, w_arg] if w_t.shape[1] else np.full(W, np.inf)
    wall_face_x = w_face[col, w_arg] if w_t.shape[1] else np.zeros(W, bool)
    limit = np.minimum(t_wall, far)
    # objects crossed before the first wall and within range, K nearest per column
    n_obj = scene.obj_rect.shape[0]
    b = ((np.arange(H, dtype=np.float64) - cam.cy) / cam.fy).astype(np.float32)
    b_safe = np.where(b == 0, np.float32(1e-12), b)
    inf32 = np.float32(np.inf)
    # floor / ceiling per row
    t_floor = np.where(b > 0, h / b_safe, inf32).astype(np.float32)
    t_ceil = np.where(b < 0, (h - scene.height) / b_safe, inf32).astype(np.float32)
    t_bg = np.minimum(t_floor, t_ceil)[:, None]  # (H,1)
    t_best = np.minimum(t_bg, t_wall.astype(np.float32)[None, :])  # (H,W)
    best_k = np.full((H, W), -1, np.int64)
    face_best = np.broadcast_to(wall_face_x[None, :], (H, W))
    if n_obj:
        ot_in, ot_out, o_face = _slab(scene.obj_rect, x, y, dx, dy)
        o_ok = (ot_out > np.maximum(ot_in, 0.0)) & (ot_in < limit[:, None])
        counts = o_ok.sum(axis=1)
        K = int(counts.max()) if counts.size else 0
        if K:
            key = np.where(o_ok, ot_in, np.inf)
            order = np.argsort(key, axis=1, kind="stable")[:, :K]  # (W,K)
            valid = np.take_along_axis(o_ok, order, 1)
            t0 = np.maximum(np.take_along_axis(ot_in, order, 1), 0.0).astype(np.float32)
            t1 = np.take_along_axis(ot_out, order, 1).astype(np.float32)
            zlo = scene.obj_z[order, 0]
            zhi = scene.obj_z[order, 1]
            inv_b = (1.0 / b_safe)[:, None]  # (H,1)
            pos = (b_safe > 0)[:, None]
            of = np.take_along_axis(o_face, order, 1)
            # K is small: a loop over the K candidates with (H, W) planes is much faster
            # than reductions over a trailing axis of length K
            for j in range(K):
                # z(t) = h - t*b in [zlo, zhi]  <=>  t in [tz_lo, tz_hi]
                ta = (h - zhi[:, j])[None, :] * inv_b
                tb = (h - zlo[:, j])[None, :] * inv_b
                t_lo = np.maximum(np.where(pos, ta, tb), t0[None, :, j])
                t_hi = np.minimum(np.where(pos, tb, ta), t1[None, :, j])
                t_j = np.where((t_lo <= t_hi) & valid[None, :, j], t_lo, inf32)
                closer = t_j < t_best
                t_best = np.where(closer, t_j, t_best)
                best_k = np.where(closer, order[None, :, j], best_k)
                # shade like the slab face unless the box was hit through its top/bottom
                face_best = np.where(closer, of[None, :, j] & (t_j == t0[None, :, j]), face_best)
    in_range = t_best < far
    mm = np.rint(t_best.astype(np.float64) * 1000.0)
    depth_ok = in_range & (t_best >= cam.depth_min_m) & (t_best <= far)
    depth = np.where(depth_ok, mm, 0).astype(np.uint16)
    ids_all = np.concatenate([[0], scene.ids]).astype(np.uint16)
    inst = np.where(in_range, ids_all[best_k + 1], 0).astype(np.uint16)
    present = np.unique(inst)
    cats = {int(i): scene.categories[int(i)] for i in present if i != 0}
    image = None
    if rgb:
        n_pal = scene.palette.shape[0]
        is_bg = (best_k < 0) & (t_best < t_wall[None, :].astype(np.float32) - 1e-6)
        floor_px = is_bg & (t_floor[:, None] <= t_ceil[:, None])
        idx = np.where(is_bg, np.where(floor_px, n_pal, n_pal + 1), best_k + 1)
        idx = np.where(in_range, idx, n_pal + 2)
        shade = np.float32(1.0) - np.float32(0.55 / far) * np.minimum(t_best, np.float32(far))
        shade = np.where(face_best & ~is_bg, shade * np.float32(0.85), shade)
        shade = np.where(in_range, shade, np.float32(1.0))
        image = (scene.palette_ext[idx] * shade[..., None]).astype(np.uint8)
    return Frame(depth, inst, cats, image)


def panorama_yaws(yaw: float, n_views: int = 12) -> list[float]:
    """Yaws of an n-view panorama starting at the robot's heading, CCW, 360/n apart."""
    step = 2.0 * math.pi / n_views
    out = []
    for i in range(n_views):
        v = yaw + i * step
        out.append(math.atan2(math.sin(v), math.cos(v)))
    return out


def render_panorama(
    scene: Scene,
    x: float,
    y: float,
    yaw: float,
    cam: CameraIntrinsics,
    n_views: int = 12,
    rgb: bool = True,
) -> list[tuple[float, Frame]]:
    """An instantaneous 360-degree capture: ``n_views`` pinhole views from one pose.

    Models the real robots' panoramic camera: all views share the same instant and
    position (the robot does not rotate, no ticks pass), so a panorama costs no motion.
    """
    return [(v, render(scene, x, y, v, cam, rgb)) for v in panorama_yaws(yaw, n_views)]
