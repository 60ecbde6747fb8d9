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


#: metres of slack in the view culling (:func:`_in_view`): float error is far below it
_CULL_M = 1e-6


def _range_of(alpha: float, beta: float, x0: np.ndarray, x1: np.ndarray, y0: np.ndarray, y1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Min and max of ``alpha * X + beta * Y`` over axis-aligned rectangles (corner offsets)."""
    ax0, ax1, by0, by1 = alpha * x0, alpha * x1, beta * y0, beta * y1
    return np.minimum(ax0, ax1) + np.minimum(by0, by1), np.maximum(ax0, ax1) + np.maximum(by0, by1)


def _in_view(rect: np.ndarray, x: float, y: float, c: float, s: float, a: np.ndarray, far: float) -> np.ndarray:
    """Indices of the footprints that a ray of the view may hit before ``far``: a superset.

    A column's ray is ``(x, y) + t * (f + a_u * r)`` with ``f = (c, s)`` and ``r = (s, -c)``,
    so a floor point at forward distance ``F`` (along ``f``) and lateral offset ``L`` (along
    ``r``) lies on it at ``t = F`` exactly when ``L = a_u * F``. A footprint is left out
    only when no point of it qualifies, with ``_CULL_M`` of slack: entirely behind the
    camera, beside the outermost rays, or farther than ``far`` at the widest ray's
    stretch. A left-out footprint could never pass the slab test, so the rendering is
    the one without culling; most of a house is out of view, and the slab test, the sort
    and the gathers after it scaled with every object (issue 12).
    """
    x0, x1, y0, y1 = rect[:, 0] - x, rect[:, 2] - x, rect[:, 1] - y, rect[:, 3] - y
    a_lo, a_hi = float(a[0]), float(a[-1])
    _, f_max = _range_of(c, s, x0, x1, y0, y1)
    right_min, _ = _range_of(s - a_hi * c, -c - a_hi * s, x0, x1, y0, y1)  # L - a_hi F
    _, left_max = _range_of(s - a_lo * c, -c - a_lo * s, x0, x1, y0, y1)  # L - a_lo F
    gap = np.hypot(np.maximum(np.maximum(x0, -x1), 0.0), np.maximum(np.maximum(y0, -y1), 0.0))
    reach = far * math.sqrt(1.0 + max(a_lo * a_lo, a_hi * a_hi)) + 1e3 * _CULL_M
    keep = (f_max >= -_CULL_M) & (right_min <= _CULL_M) & (left_max >= -_CULL_M) & (gap <= reach)
    return np.flatnonzero(keep)


def _objects(
    scene: Scene, x: float, y: float, c: float, s: float, a: np.ndarray, dx: np.ndarray, dy: np.ndarray, limit: np.ndarray,
    h: float, b_safe: np.ndarray, t_best: np.ndarray, wall_face_x: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nearest object hit per pixel over the background/wall depths ``t_best`` (H, W):
    new (depth, object index or -1, x-facing face) planes.

    Only footprints in view (:func:`_in_view`) and then only those some column crosses
    are tested and sorted; they keep their order, so each column's candidates come in
    the order (depth, then object index) of the test over all objects.
    """
    H, W = t_best.shape
    best_k = np.full((H, W), -1, np.int64)
    face_best = np.repeat(wall_face_x[None, :], H, axis=0)
    cand = _in_view(scene.obj_rect, x, y, c, s, a, float(limit.max(initial=0.0))) if scene.obj_rect.shape[0] else np.zeros(0, np.intp)
    if cand.size == 0:
        return t_best, best_k, face_best
    ot_in, ot_out, o_face = _slab(scene.obj_rect[cand], x, y, dx, dy)
    o_ok = (ot_out > np.maximum(ot_in, 0.0)) & (ot_in < limit[:, None])
    crossed = o_ok.any(axis=0)
    if not crossed.any():
        return t_best, best_k, face_best
    sel = cand[crossed]
    ot_in, ot_out, o_face, o_ok = ot_in[:, crossed], ot_out[:, crossed], o_face[:, crossed], o_ok[:, crossed]
    K = int(o_ok.sum(axis=1).max())
    key = np.where(o_ok, ot_in, np.inf)
    rank = np.argsort(key, axis=1, kind="stable")[:, :K]  # (W,K), into sel
    order = sel[rank]  # object indices
    valid = np.take_along_axis(o_ok, rank, 1)
    t0 = np.maximum(np.take_along_axis(ot_in, rank, 1), 0.0).astype(np.float32)
    t1 = np.take_along_axis(ot_out, rank, 1).astype(np.float32)
    zlo = scene.obj_z[order, 0]
    zhi = scene.obj_z[order, 1]
    of = np.take_along_axis(o_face, rank, 1)
    inv_b = (1.0 / b_safe)[None, :]  # (1,H)
    pos = (b_safe > 0)[None, :]
    inf32 = np.float32(np.inf)
    # K is small: a loop over the K candidates is much faster than reductions over a
    # trailing axis of length K. The j-th candidate of most columns is none (K is the
    # busiest column's count), so each pass works on the columns that have one (a
    # column without one could never get closer); the planes are held (W, H) meanwhile,
    # so those columns are contiguous rows. Every element gets the numbers it got on
    # the full (H, W) plane.
    tb_t, bk_t, fb_t = t_best.T.copy(), best_k.T.copy(), face_best.T.copy()
    for j in range(K):
        cols = np.flatnonzero(valid[:, j])
        t0_j = t0[cols, j][:, None]
        # z(t) = h - t*b in [zlo, zhi]  <=>  t in [tz_lo, tz_hi]
        ta = (h - zhi[cols, j])[:, None] * inv_b
        tb = (h - zlo[cols, j])[:, None] * inv_b
        t_lo = np.maximum(np.where(pos, ta, tb), t0_j)
        t_hi = np.minimum(np.where(pos, tb, ta), t1[cols, j][:, None])
        t_j = np.where(t_lo <= t_hi, t_lo, inf32)
        best_c = tb_t[cols]
        closer = t_j < best_c
        tb_t[cols] = np.where(closer, t_j, best_c)
        bk_t[cols] = np.where(closer, order[cols, j][:, None], bk_t[cols])
        # shade like the slab face unless the box was hit through its top/bottom
        fb_t[cols] = np.where(closer, of[cols, j][:, None] & (t_j == t0_j), fb_t[cols])
    return np.ascontiguousarray(tb_t.T), np.ascontiguousarray(bk_t.T), np.ascontiguousarray(fb_t.T)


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
    b = ((np.arange(H, dtype=np.float64) - cam.cy) / cam.fy).astype(np.float32)
    b_safe = np.where(b == 0, np.float32(1e-12), b)
    inf32 = np.float32(np.inf)
    # floor / ceiling per row
    t_floor = np.where(b > 0, h / b_safe, inf32).astype(np.float32)
    t_ceil = np.where(b < 0, (h - scene.height) / b_safe, inf32).astype(np.float32)
    t_bg = np.minimum(t_floor, t_ceil)[:, None]  # (H,1)
    t_best = np.minimum(t_bg, t_wall.astype(np.float32)[None, :])  # (H,W)
    t_best, best_k, face_best = _objects(scene, x, y, c, s, a, dx, dy, limit, h, b_safe, t_best, wall_face_x)
    in_range = t_best < far
    mm = np.rint(t_best.astype(np.float64) * 1000.0)
    depth_ok = in_range & (t_best >= cam.depth_min_m) & (t_best <= far)
    depth = np.where(depth_ok, mm, 0).astype(np.uint16)
    ids_all = np.concatenate([[0], scene.ids]).astype(np.uint16)
    inst = np.where(in_range, ids_all[best_k + 1], 0).astype(np.uint16)
    present = np.flatnonzero(np.bincount(inst.reshape(-1)))  # np.unique's ids, without its sort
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
        # np.take and an in-place product: the numbers of ``palette_ext[idx] * shade``
        # with one (H, W, 3) temporary fewer
        image = np.take(scene.palette_ext, idx, axis=0)
        image *= shade[..., None]
        image = image.astype(np.uint8)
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
