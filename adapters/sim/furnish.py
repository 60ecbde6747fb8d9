"""Furniture placement: per-room-type recipes that put object boxes into one room.

Objects are placed from per-room-type recipes (bed against a wall with nightstands and
a painting above, chairs around a table, microwave on a counter, ...) by a
:class:`Placer`, which keeps doorways clear and floor objects apart.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from adapters.sim.catalog import CATALOG
from adapters.sim.world import WALL_HEIGHT, WALL_THICKNESS, Door, Obj, Rect, Room, round_mm
from engine.relations import Box

#: alcoves (``Placer.nook``): the stub's length and the pocket's slack around its object
NOOK_STUB_M = (1.1, 1.5)
NOOK_SLACK_M = (0.3, 0.5)
#: what stands in an alcove in a large home (object goals, none of them tall and wide)
NOOK_CATEGORIES = (
    "plant", "trash_can", "stool", "cabinet", "shelving", "armchair", "fire_extinguisher", "bench",
    "washing_machine", "dresser", "lamp", "chair",
)  # fmt: skip


class Placer:
    """Places objects in one room, avoiding doorways and other floor objects."""

    def __init__(
        self,
        rng: np.random.Generator,
        world_w: float,
        world_h: float,
        room: Room,
        doors: list[Door],
        objs: list[Obj],
    ):
        self.rng = rng
        self.room = room
        self.inner = room.interior
        self.objs = objs
        self.ww, self.wh = world_w, world_h
        self.keepout: list[Rect] = []
        for d in doors:
            half = d.width / 2 + 0.25
            if d.axis == "x":  # wall along x at y = d.y
                self.keepout.append(Rect(d.x - half, d.y - 1.1, d.x + half, d.y + 1.1))
            else:
                self.keepout.append(Rect(d.x - 1.1, d.y - half, d.x + 1.1, d.y + half))
        self.door_gaps = doors
        self.side_of: dict[int, int] = {}

    def _next_id(self) -> int:
        return len(self.objs) + 1

    def _size(self, cat: str) -> tuple[float, float, float]:
        s = CATALOG[cat]
        return (
            round_mm(self.rng.uniform(*s.w)),
            round_mm(self.rng.uniform(*s.d)),
            round_mm(self.rng.uniform(*s.h)),
        )

    def _floor_free(self, fp: Rect, margin: float = 0.06) -> bool:
        if not (
            self.inner.xmin - 1e-9 <= fp.xmin
            and fp.xmax <= self.inner.xmax + 1e-9
            and self.inner.ymin - 1e-9 <= fp.ymin
            and fp.ymax <= self.inner.ymax + 1e-9
        ):
            return False
        if any(fp.overlaps(k) for k in self.keepout):
            return False
        for o in self.objs:
            if (
                o.room == self.room.id
                and o.mount == "floor"
                and o.category != "rug"
                and fp.overlaps(o.footprint.grown(margin))
            ):
                return False
        return True

    def _add(self, cat: str, fp: Rect, z0: float, z1: float, mount: str, parent: int = 0) -> Obj:
        o = Obj(
            self._next_id(),
            cat,
            Box(
                round_mm(fp.xmin),
                round_mm(fp.ymin),
                round_mm(z0),
                round_mm(fp.xmax),
                round_mm(fp.ymax),
                round_mm(z1),
            ),
            self.room.id,
            mount,
            parent,
        )
        self.objs.append(o)
        return o

    def _side_rect(self, side: int, w: float, d: float, u: float) -> Rect:
        """Footprint of width ``w`` along side ``side`` (0 S, 1 E, 2 N, 3 W), depth ``d``, at fraction ``u``."""
        r = self.inner
        if side in (0, 2):
            x0 = r.xmin + u * max(r.w - w, 0.0)
            y0 = r.ymin if side == 0 else r.ymax - d
            return Rect(x0, y0, x0 + w, y0 + d)
        y0 = r.ymin + u * max(r.h - w, 0.0)
        x0 = r.xmax - d if side == 1 else r.xmin
        return Rect(x0, y0, x0 + d, y0 + w)

    def _outer_sides(self) -> list[int]:
        r = self.room.rect
        sides = []
        if abs(r.ymin) < 1e-6:
            sides.append(0)
        if abs(r.xmax - self.ww) < 1e-6:
            sides.append(1)
        if abs(r.ymax - self.wh) < 1e-6:
            sides.append(2)
        if abs(r.xmin) < 1e-6:
            sides.append(3)
        return sides

    def against_wall(
        self, cat: str, sides: Sequence[int] | None = None, tries: int = 30
    ) -> Obj | None:
        w, d, h = self._size(cat)
        for _ in range(tries):
            side = int(self.rng.choice(list(sides))) if sides else int(self.rng.integers(4))
            fp = self._side_rect(side, w, d, float(self.rng.random()))
            if self._floor_free(fp):
                o = self._add(cat, fp, 0.0, h, "floor")
                self.side_of[o.id] = side
                return o
        return None

    def free(self, cat: str, margin_wall: float = 0.5, tries: int = 30) -> Obj | None:
        w, d, h = self._size(cat)
        if self.rng.random() < 0.5:
            w, d = d, w
        r = self.inner.grown(-margin_wall)
        if r.w < w or r.h < d:
            return None
        for _ in range(tries):
            x0 = float(self.rng.uniform(r.xmin, r.xmax - w))
            y0 = float(self.rng.uniform(r.ymin, r.ymax - d))
            fp = Rect(x0, y0, x0 + w, y0 + d)
            if cat == "rug" or self._floor_free(fp):
                return self._add(cat, fp, 0.0, h, "floor")
        return None

    def on(self, cat: str, parent: Obj | None) -> Obj | None:
        if parent is None:
            return None
        w, d, h = self._size(cat)
        pf = parent.footprint
        if w > pf.w:
            w = pf.w * 0.8
        if d > pf.h:
            d = pf.h * 0.8
        for _ in range(10):
            x0 = float(self.rng.uniform(pf.xmin, pf.xmax - w))
            y0 = float(self.rng.uniform(pf.ymin, pf.ymax - d))
            fp = Rect(x0, y0, x0 + w, y0 + d)
            clash = any(o.parent == parent.id and fp.overlaps(o.footprint) for o in self.objs)
            if not clash:
                return self._add(cat, fp, parent.box.zmax, parent.box.zmax + h, "on", parent.id)
        return None

    def on_wall(
        self, cat: str, over: Obj | None = None, sides: Sequence[int] | None = None, tries: int = 30
    ) -> Obj | None:
        """Hang ``cat`` on a wall (optionally centred above ``over``, which stands against a wall)."""
        s = CATALOG[cat]
        w, d, h = self._size(cat)
        z0 = round_mm(self.rng.uniform(*s.z))
        for _ in range(tries):
            if over is not None:
                side = self.side_of.get(over.id)
                if side is None:
                    return None
                c = over.box.center_xy
                along = c[0] if side in (0, 2) else c[1]
                lo = self.inner.xmin if side in (0, 2) else self.inner.ymin
                span = (self.inner.w if side in (0, 2) else self.inner.h) - w
                u = min(max((along - w / 2 - lo) / max(span, 1e-6), 0.0), 1.0)
                u = min(max(u + float(self.rng.uniform(-0.05, 0.05)), 0.0), 1.0)
                z0 = max(z0, over.box.zmax + 0.25)
            else:
                side = int(self.rng.choice(list(sides))) if sides else int(self.rng.integers(4))
                u = float(self.rng.random())
            fp = self._side_rect(side, w, d, u)
            if z0 + h > WALL_HEIGHT - 0.05:
                z0 = WALL_HEIGHT - 0.05 - h
            if self._wall_ok(fp, side, z0, z0 + h):
                return self._add(cat, fp, z0, z0 + h, "wall")
        return None

    def _wall_ok(self, fp: Rect, side: int, z0: float, z1: float) -> bool:
        if not (
            self.inner.xmin - 1e-9 <= fp.xmin
            and fp.xmax <= self.inner.xmax + 1e-9
            and self.inner.ymin - 1e-9 <= fp.ymin
            and fp.ymax <= self.inner.ymax + 1e-9
        ):
            return False
        for d in self.door_gaps:  # no hanging things inside a doorway
            half = d.width / 2 + 0.1
            g = (
                Rect(d.x - half, d.y - 0.2, d.x + half, d.y + 0.2)
                if d.axis == "x"
                else Rect(d.x - 0.2, d.y - half, d.x + 0.2, d.y + half)
            )
            if fp.overlaps(g):
                return False
        for o in self.objs:
            if o.room != self.room.id or o.mount == "on":
                continue
            if (
                fp.overlaps(o.footprint.grown(0.05))
                and min(z1, o.box.zmax) > max(z0, o.box.zmin) - 0.05
            ):
                return False
        return True

    def beside(
        self, cat: str, anchor: Obj | None, gap: tuple[float, float] = (0.05, 0.25)
    ) -> Obj | None:
        """Put ``cat`` next to ``anchor`` along the same wall (nightstand by the bed)."""
        if anchor is None:
            return None
        side = self.side_of.get(anchor.id)
        w, d, h = self._size(cat)
        if cat == "lamp":  # a floor lamp
            h = round_mm(self.rng.uniform(1.4, 1.7))
        a = anchor.footprint
        for _ in range(6):
            g = float(self.rng.uniform(*gap))
            left = bool(self.rng.random() < 0.5)
            if side in (0, 2):
                x0 = a.xmin - g - w if left else a.xmax + g
                y0 = self.inner.ymin if side == 0 else self.inner.ymax - d
                fp = Rect(x0, y0, x0 + w, y0 + d)
            elif side in (1, 3):
                y0 = a.ymin - g - w if left else a.ymax + g
                x0 = self.inner.xmax - d if side == 1 else self.inner.xmin
                fp = Rect(x0, y0, x0 + d, y0 + w)
            else:
                return None
            if self._floor_free(fp, margin=0.02):
                o = self._add(cat, fp, 0.0, h, "floor")
                self.side_of[o.id] = side
                return o
        return None

    def nook(self, cat: str, walls: list[Rect]) -> Obj | None:
        """An alcove: a full-height wall stub out from a side near a corner, ``cat`` in the pocket.

        The stub (``NOOK_STUB_M`` long, ``WALL_THICKNESS`` thick) stands at right angles
        to one wall; the pocket between it and the corner's other wall holds ``cat`` at
        its back, so it is seen only through the pocket's opening: from few viewpoints.
        The stub is appended to ``walls``; the pocket and the floor in front of its
        opening are kept free of later furniture. ``None`` (nothing added) when the
        room has no corner clear of doorways for it.
        """
        w, d, h = self._size(cat)
        small, big = sorted((w, d))
        r = self.inner
        t = WALL_THICKNESS
        for _ in range(10):
            sx = 1.0 if self.rng.random() < 0.5 else -1.0  # the corner: +1 at xmin, -1 at xmax
            sy = 1.0 if self.rng.random() < 0.5 else -1.0
            cx = r.xmin if sx > 0 else r.xmax
            cy = r.ymin if sy > 0 else r.ymax
            stub_along_y = bool(self.rng.random() < 0.5)
            width = small + float(self.rng.uniform(*NOOK_SLACK_M))  # the pocket's opening
            length = max(float(self.rng.uniform(*NOOK_STUB_M)), big + 0.45)
            if stub_along_y:  # stub parallel to y at x = cx + sx * width; the pocket opens along y
                if r.w < width + t + 1.6 or r.h < length + 1.6:
                    continue
                sx0 = cx + sx * width
                stub = _span(sx0, sx0 + sx * t, cy, cy + sy * length)
                front = _span(cx, sx0 + sx * t, cy, cy + sy * (length + 0.9))
                fp = _span(cx + sx * 0.03, cx + sx * (0.03 + small), cy, cy + sy * big)
            else:
                if r.h < width + t + 1.6 or r.w < length + 1.6:
                    continue
                sy0 = cy + sy * width
                stub = _span(cx, cx + sx * length, sy0, sy0 + sy * t)
                front = _span(cx, cx + sx * (length + 0.9), cy, sy0 + sy * t)
                fp = _span(cx, cx + sx * big, cy + sy * 0.03, cy + sy * (0.03 + small))
            if any(front.grown(0.05).overlaps(k) for k in self.keepout) or not self._floor_free(fp):
                continue
            walls.append(Rect(*(round_mm(v) for v in (stub.xmin, stub.ymin, stub.xmax, stub.ymax))))
            self.keepout.append(front)
            return self._add(cat, fp, 0.0, h, "floor")
        return None

    def around(self, cat: str, table: Obj | None, k: int) -> list[Obj]:
        """Up to ``k`` chairs around a table, gaps 0.05-0.3 m (so they are next_to it)."""
        if table is None:
            return []
        out: list[Obj] = []
        t = table.footprint
        for j in self.rng.permutation(8)[: k * 2]:
            if len(out) >= k:
                break
            w, d, h = self._size(cat)
            g = float(self.rng.uniform(0.05, 0.3))
            side, half = int(j) % 4, int(j) // 4
            if side in (0, 2):
                cx = t.xmin + (0.25 + 0.5 * half) * t.w
                y0 = t.ymin - g - d if side == 0 else t.ymax + g
                fp = Rect(cx - w / 2, y0, cx + w / 2, y0 + d)
            else:
                cy = t.ymin + (0.25 + 0.5 * half) * t.h
                x0 = t.xmax + g if side == 1 else t.xmin - g - w
                fp = Rect(x0, cy - d / 2, x0 + w, cy + d / 2)
            if self._floor_free(fp, margin=0.03):
                out.append(self._add(cat, fp, 0.0, h, "floor"))
        return out


def _span(x0: float, x1: float, y0: float, y1: float) -> Rect:
    """The rectangle between two x and two y values given in any order."""
    return Rect(min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1))


def _maybe(rng: np.random.Generator, p: float) -> bool:
    return bool(rng.random() < p)


def furnish(pl: Placer) -> None:
    """Furnish ``pl``'s room from the recipe for its room type."""
    rng, t = pl.rng, pl.room.type
    outer = pl._outer_sides() or None
    if t == "bedroom":
        bed = pl.against_wall("bed")
        if bed is not None:
            for _ in range(int(rng.integers(1, 3))):
                ns = pl.beside("nightstand", bed)
                if _maybe(rng, 0.7):
                    pl.on("lamp", ns)
            for _ in range(int(rng.integers(0, 3))):
                pl.on("pillow", bed)
            if _maybe(rng, 0.6):
                pl.on_wall("painting", over=bed)
        if _maybe(rng, 0.6):
            pl.against_wall("wardrobe")
        if _maybe(rng, 0.5):
            dr = pl.against_wall("dresser")
            if _maybe(rng, 0.5):
                pl.on_wall("mirror", over=dr)
            if _maybe(rng, 0.4):
                pl.on("vase", dr)
        for cat, p in (
            ("chair", 0.3),
            ("desk", 0.2),
            ("trash_can", 0.2),
            ("shelving", 0.3),
            ("plant", 0.3),
        ):
            if _maybe(rng, p):
                pl.against_wall(cat)
        if _maybe(rng, 0.4):
            pl.free("rug", margin_wall=0.3)
        for cat, p in (("window", 0.85), ("clock", 0.3), ("painting", 0.3)):
            if _maybe(rng, p):
                pl.on_wall(cat, sides=outer if cat == "window" else None)
    elif t == "living_room":
        sofa = pl.against_wall("sofa")
        if sofa is not None:
            for _ in range(int(rng.integers(0, 3))):
                pl.on("pillow", sofa)
            if _maybe(rng, 0.5):
                pl.on_wall("painting", over=sofa)
            if _maybe(rng, 0.5):
                pl.beside("lamp", sofa)
        if _maybe(rng, 0.5):
            pl.free("rug", margin_wall=0.6)
        tbl = pl.free("table", margin_wall=0.9) if _maybe(rng, 0.8) else None
        for cat, p in (("plant", 0.5), ("vase", 0.3), ("book", 0.3)):
            if _maybe(rng, p):
                pl.on(cat, tbl)
        cab = pl.against_wall("cabinet") if _maybe(rng, 0.6) else None
        if _maybe(rng, 0.8):
            if cab is not None and _maybe(rng, 0.5):
                pl.on("tv", cab)
            else:
                pl.on_wall("tv")
        for _ in range(int(rng.integers(0, 3))):
            pl.against_wall("armchair")
        for cat, p in (("shelving", 0.6), ("plant", 0.6), ("stool", 0.3), ("bench", 0.2)):
            if _maybe(rng, p):
                pl.against_wall(cat)
        for cat, p in (
            ("window", 0.9),
            ("window", 0.4),
            ("clock", 0.4),
            ("painting", 0.4),
            ("mirror", 0.2),
        ):
            if _maybe(rng, p):
                pl.on_wall(cat, sides=outer if cat == "window" else None)
    elif t == "kitchen":
        for _ in range(int(rng.integers(1, 3))):
            ctr = pl.against_wall("counter")
            if _maybe(rng, 0.6):
                pl.on("microwave", ctr)
            if _maybe(rng, 0.5):
                pl.on("sink", ctr)
            if _maybe(rng, 0.2):
                pl.on("plant", ctr)
        pl.against_wall("fridge")
        for cat, p in (
            ("oven", 0.8),
            ("cabinet", 0.5),
            ("trash_can", 0.7),
            ("fire_extinguisher", 0.3),
            ("stool", 0.4),
        ):
            if _maybe(rng, p):
                pl.against_wall(cat)
        if _maybe(rng, 0.5):
            tbl = pl.free("table", margin_wall=0.8)
            pl.around("chair", tbl, int(rng.integers(2, 5)))
            if _maybe(rng, 0.4):
                pl.on("vase", tbl)
        for cat, p in (("window", 0.7), ("clock", 0.4), ("painting", 0.2)):
            if _maybe(rng, p):
                pl.on_wall(cat, sides=outer if cat == "window" else None)
    elif t == "bathroom":
        pl.against_wall("toilet")
        sink = pl.against_wall("sink")
        if _maybe(rng, 0.8):
            pl.on_wall("mirror", over=sink)
        for cat, p in (
            ("bathtub", 0.6),
            ("cabinet", 0.3),
            ("trash_can", 0.5),
            ("washing_machine", 0.3),
            ("plant", 0.2),
        ):
            if _maybe(rng, p):
                pl.against_wall(cat)
        for cat, p in (("towel", 0.7), ("towel", 0.3), ("window", 0.4)):
            if _maybe(rng, p):
                pl.on_wall(cat, sides=outer if cat == "window" else None)
    elif t == "corridor":
        for cat, p in (
            ("bench", 0.3),
            ("cabinet", 0.4),
            ("plant", 0.4),
            ("shelving", 0.3),
            ("fire_extinguisher", 0.4),
        ):
            if _maybe(rng, p):
                pl.against_wall(cat)
        for cat, p in (
            ("painting", 0.7),
            ("painting", 0.4),
            ("mirror", 0.3),
            ("clock", 0.3),
            ("window", 0.3),
        ):
            if _maybe(rng, p):
                pl.on_wall(cat, sides=outer if cat == "window" else None)
    elif t == "office":
        desk = pl.against_wall("desk")
        if desk is not None:
            if _maybe(rng, 0.8):
                pl.on("computer", desk)
            if _maybe(rng, 0.5):
                pl.on("lamp", desk)
            pl.around("chair", desk, 1)
            if _maybe(rng, 0.4):
                pl.on_wall("painting", over=desk)
        for _ in range(int(rng.integers(1, 3))):
            sh = pl.against_wall("shelving")
            if _maybe(rng, 0.4):
                pl.on("book", sh)
        for cat, p in (("cabinet", 0.5), ("plant", 0.5), ("trash_can", 0.5), ("armchair", 0.3)):
            if _maybe(rng, p):
                pl.against_wall(cat)
        for cat, p in (("window", 0.8), ("clock", 0.3), ("painting", 0.3)):
            if _maybe(rng, p):
                pl.on_wall(cat, sides=outer if cat == "window" else None)
    elif t == "dining_room":
        tbl = pl.free("table", margin_wall=0.9)
        pl.around("chair", tbl, int(rng.integers(2, 7)))
        for cat, p in (("vase", 0.4), ("plant", 0.4), ("book", 0.2)):
            if _maybe(rng, p):
                pl.on(cat, tbl)
        cab = pl.against_wall("cabinet") if _maybe(rng, 0.6) else None
        if _maybe(rng, 0.4):
            pl.on("lamp", cab)
        for cat, p in (("shelving", 0.3), ("plant", 0.5), ("stool", 0.2)):
            if _maybe(rng, p):
                pl.against_wall(cat)
        for cat, p in (("painting", 0.6), ("window", 0.7), ("clock", 0.3), ("mirror", 0.2)):
            if _maybe(rng, p):
                pl.on_wall(cat, sides=outer if cat == "window" else None)
