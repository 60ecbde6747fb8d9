"""Procedural single-floor houses: rooms, walls with doorways, and furniture boxes.

Why a home-grown scene model: Habitat/HM3D cannot be installed here, yet the engine
needs worlds where *relations* matter — several instances of a category spread over
rooms, objects standing on others, wall-mounted objects above furniture. Every piece
of geometry is a vertical prism (walls and axis-aligned object boxes) plus the floor
(z = 0) and the ceiling (z = ``WALL_HEIGHT``), which is what makes exact depth rendering
cheap (see ``render.py``).

Layout: the house rectangle is split recursively (binary space partition) into rooms;
every split line becomes a 0.1 m wall centred on the line and receives at least one
doorway (0.9-1.0 m) between two rooms of opposite sides, so every room is reachable.
Objects are placed from per-room-type recipes (bed against a wall with nightstands and
a painting above, chairs around a table, microwave on a counter, ...).

Everything is seeded with ``numpy.random.Generator`` from :func:`stable_seed`, never
the global RNG nor Python's salted ``hash()``, so the same seed gives the same world on
every machine. Coordinates are rounded to millimetres so JSON round-trips are exact.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from engine.policies.relations import Box

WALL_HEIGHT = 2.5
WALL_THICKNESS = 0.1
DOOR_MIN_WIDTH = 0.9
MIN_ROOM_SIDE = 2.6
ROOM_TYPES = ("bedroom", "living_room", "kitchen", "bathroom", "corridor", "office", "dining_room")
#: Objects whose box reaches below this height block the robot (rugs do not: see ``is_obstacle``).
OBSTACLE_MAX_ZMIN = 1.2


def stable_seed(*parts: object) -> int:
    """A 63-bit seed from any printable parts; stable across processes (unlike ``hash``)."""
    text = "\x1f".join(repr(p) for p in parts)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 1


def rng_for(*parts: object) -> np.random.Generator:
    return np.random.default_rng(stable_seed(*parts))


# ----------------------------------------------------------------------------- catalogue


@dataclass(frozen=True)
class CategorySpec:
    """Footprint (``w`` along the wall, ``d`` away from it) and height ranges, metres.

    ``mount``: ``floor`` (stands on the floor), ``wall`` (hangs on a wall; ``z`` is the
    range of its bottom height) or ``on`` (stands on another object).
    """

    w: tuple[float, float]
    d: tuple[float, float]
    h: tuple[float, float]
    mount: str = "floor"
    z: tuple[float, float] = (0.0, 0.0)


CATALOG: dict[str, CategorySpec] = {
    "bed": CategorySpec((1.4, 1.8), (1.9, 2.1), (0.5, 0.6)),
    "sofa": CategorySpec((1.8, 2.4), (0.85, 0.95), (0.8, 0.9)),
    "chair": CategorySpec((0.45, 0.55), (0.45, 0.55), (0.85, 1.0)),
    "stool": CategorySpec((0.35, 0.45), (0.35, 0.45), (0.45, 0.75)),
    "table": CategorySpec((1.2, 1.8), (0.8, 1.0), (0.72, 0.76)),
    "nightstand": CategorySpec((0.4, 0.5), (0.38, 0.45), (0.5, 0.6)),
    "lamp": CategorySpec((0.22, 0.3), (0.22, 0.3), (0.4, 0.6), "on"),
    "mirror": CategorySpec((0.5, 0.9), (0.04, 0.05), (0.7, 1.0), "wall", (1.0, 1.2)),
    "painting": CategorySpec((0.5, 1.2), (0.04, 0.05), (0.4, 0.8), "wall", (1.3, 1.6)),
    "window": CategorySpec((0.8, 1.6), (0.05, 0.06), (1.1, 1.2), "wall", (0.9, 1.0)),
    "tv": CategorySpec((0.9, 1.3), (0.06, 0.1), (0.55, 0.75), "wall", (1.0, 1.2)),
    "shelving": CategorySpec((0.8, 1.2), (0.35, 0.4), (1.6, 2.0)),
    "cabinet": CategorySpec((0.6, 1.2), (0.45, 0.6), (0.6, 0.9)),
    "plant": CategorySpec((0.35, 0.5), (0.35, 0.5), (0.6, 1.2)),
    "toilet": CategorySpec((0.38, 0.42), (0.65, 0.7), (0.75, 0.8)),
    "sink": CategorySpec((0.5, 0.8), (0.45, 0.55), (0.82, 0.88)),
    "counter": CategorySpec((1.2, 2.4), (0.6, 0.65), (0.88, 0.92)),
    "fridge": CategorySpec((0.7, 0.9), (0.68, 0.72), (1.7, 1.9)),
    "bathtub": CategorySpec((1.5, 1.7), (0.7, 0.8), (0.5, 0.6)),
    "desk": CategorySpec((1.0, 1.4), (0.6, 0.7), (0.74, 0.76)),
    "armchair": CategorySpec((0.8, 0.9), (0.8, 0.9), (0.85, 1.0)),
    "dresser": CategorySpec((0.9, 1.4), (0.45, 0.5), (0.8, 1.0)),
    "wardrobe": CategorySpec((1.0, 1.8), (0.55, 0.6), (1.9, 2.2)),
    "oven": CategorySpec((0.6, 0.6), (0.6, 0.62), (0.85, 0.9)),
    "microwave": CategorySpec((0.45, 0.5), (0.34, 0.36), (0.28, 0.3), "on"),
    "towel": CategorySpec((0.4, 0.6), (0.05, 0.06), (0.5, 0.7), "wall", (0.9, 1.1)),
    "rug": CategorySpec((1.6, 2.4), (1.2, 1.8), (0.01, 0.01)),
    "bench": CategorySpec((1.0, 1.5), (0.35, 0.45), (0.45, 0.48)),
    "trash_can": CategorySpec((0.28, 0.32), (0.28, 0.32), (0.4, 0.6)),
    "clock": CategorySpec((0.3, 0.35), (0.05, 0.06), (0.3, 0.35), "wall", (1.8, 1.95)),
    "pillow": CategorySpec((0.45, 0.55), (0.32, 0.38), (0.12, 0.16), "on"),
    "fire_extinguisher": CategorySpec((0.18, 0.2), (0.18, 0.2), (0.5, 0.6)),
    "washing_machine": CategorySpec((0.6, 0.6), (0.6, 0.62), (0.84, 0.86)),
    "computer": CategorySpec((0.45, 0.55), (0.18, 0.22), (0.35, 0.45), "on"),
    "book": CategorySpec((0.18, 0.24), (0.14, 0.18), (0.04, 0.06), "on"),
    "vase": CategorySpec((0.14, 0.18), (0.14, 0.18), (0.25, 0.35), "on"),
}
CATEGORIES: tuple[str, ...] = tuple(sorted(CATALOG))


def category_color(category: str) -> tuple[int, int, int]:
    """A flat RGB colour per category, stable across runs (hash of the name)."""
    d = hashlib.sha256(category.encode()).digest()
    return (60 + d[0] % 180, 60 + d[1] % 180, 60 + d[2] % 180)


# ----------------------------------------------------------------------------- model


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle in the floor plane (metres)."""

    xmin: float
    ymin: float
    xmax: float
    ymax: float

    @property
    def w(self) -> float:
        return self.xmax - self.xmin

    @property
    def h(self) -> float:
        return self.ymax - self.ymin

    @property
    def area(self) -> float:
        return self.w * self.h

    def contains(self, x: float, y: float) -> bool:
        return self.xmin <= x <= self.xmax and self.ymin <= y <= self.ymax

    def grown(self, m: float) -> Rect:
        return Rect(self.xmin - m, self.ymin - m, self.xmax + m, self.ymax + m)

    def overlaps(self, o: Rect) -> bool:
        return (
            self.xmin < o.xmax and o.xmin < self.xmax and self.ymin < o.ymax and o.ymin < self.ymax
        )


@dataclass(frozen=True)
class Room:
    id: int
    type: str
    rect: Rect

    @property
    def interior(self) -> Rect:
        """The free floor inside the walls (walls are centred on the room boundary)."""
        return self.rect.grown(-WALL_THICKNESS / 2)


@dataclass(frozen=True)
class Door:
    """A doorway gap centred at (x, y) in a wall running along ``axis`` ('x' or 'y')."""

    x: float
    y: float
    width: float
    axis: str
    rooms: tuple[int, int]


@dataclass(frozen=True)
class Obj:
    """An object instance: a box with an id (1..59999) and a canonical category.

    ``mount`` is floor / wall / on; ``parent`` is the id it stands on (0 if none).
    """

    id: int
    category: str
    box: Box
    room: int
    mount: str = "floor"
    parent: int = 0

    @property
    def footprint(self) -> Rect:
        return Rect(self.box.xmin, self.box.ymin, self.box.xmax, self.box.ymax)

    @property
    def is_obstacle(self) -> bool:
        """Floor-standing things block the robot; rugs (flat) and high wall objects do not."""
        return self.box.zmin < OBSTACLE_MAX_ZMIN and self.box.zmax > 0.05


def _r(v: float) -> float:
    return round(float(v), 3)


@dataclass(frozen=True)
class World:
    """A house: rooms, full-height walls (with doorway gaps), doors and object boxes."""

    seed: int
    width: float
    depth: float
    rooms: tuple[Room, ...]
    walls: tuple[Rect, ...]
    doors: tuple[Door, ...]
    objects: tuple[Obj, ...]
    height: float = WALL_HEIGHT
    _by_id: dict[int, Obj] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        self._by_id.update({o.id: o for o in self.objects})

    # -- queries
    def obj(self, oid: int) -> Obj:
        return self._by_id[oid]

    def has(self, oid: int) -> bool:
        return oid in self._by_id

    def of_category(self, category: str) -> list[Obj]:
        return [o for o in self.objects if o.category == category]

    def categories(self) -> dict[int, str]:
        return {o.id: o.category for o in self.objects}

    def room_at(self, x: float, y: float) -> Room | None:
        for r in self.rooms:
            if r.rect.contains(x, y):
                return r
        return None

    def obstacles(self) -> list[Rect]:
        """Footprints that block a robot: every wall plus floor-standing objects."""
        return list(self.walls) + [o.footprint for o in self.objects if o.is_obstacle]

    def floor_area(self) -> float:
        return sum(r.interior.area for r in self.rooms)

    def adjacent_rooms(self) -> set[tuple[int, int]]:
        """Room pairs joined by a doorway (both orders)."""
        pairs: set[tuple[int, int]] = set()
        for d in self.doors:
            pairs.add(d.rooms)
            pairs.add((d.rooms[1], d.rooms[0]))
        return pairs

    # -- serialization
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": "corelnav-sim-world/1",
            "seed": self.seed,
            "width": self.width,
            "depth": self.depth,
            "height": self.height,
            "rooms": [{"id": r.id, "type": r.type, "rect": _rect_list(r.rect)} for r in self.rooms],
            "walls": [_rect_list(w) for w in self.walls],
            "doors": [
                {"x": d.x, "y": d.y, "width": d.width, "axis": d.axis, "rooms": list(d.rooms)}
                for d in self.doors
            ],
            "objects": [
                {
                    "id": o.id,
                    "category": o.category,
                    "box": [o.box.xmin, o.box.ymin, o.box.zmin, o.box.xmax, o.box.ymax, o.box.zmax],
                    "room": o.room,
                    "mount": o.mount,
                    "parent": o.parent,
                }
                for o in self.objects
            ],
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> World:
        if d.get("format") != "corelnav-sim-world/1":
            raise ValueError(
                f"world: field 'format': expected 'corelnav-sim-world/1', got {d.get('format')!r}"
            )
        return World(
            seed=int(d["seed"]),
            width=float(d["width"]),
            depth=float(d["depth"]),
            height=float(d.get("height", WALL_HEIGHT)),
            rooms=tuple(
                Room(int(r["id"]), str(r["type"]), Rect(*map(float, r["rect"]))) for r in d["rooms"]
            ),
            walls=tuple(Rect(*map(float, w)) for w in d["walls"]),
            doors=tuple(
                Door(
                    float(x["x"]),
                    float(x["y"]),
                    float(x["width"]),
                    str(x["axis"]),
                    (int(x["rooms"][0]), int(x["rooms"][1])),
                )
                for x in d["doors"]
            ),
            objects=tuple(
                Obj(
                    int(o["id"]),
                    str(o["category"]),
                    Box(*map(float, o["box"])),
                    int(o["room"]),
                    str(o["mount"]),
                    int(o["parent"]),
                )
                for o in d["objects"]
            ),
        )

    def with_objects(self, objects: Sequence[Obj]) -> World:
        return World(
            self.seed,
            self.width,
            self.depth,
            self.rooms,
            self.walls,
            self.doors,
            tuple(objects),
            self.height,
        )

    # -- drawing
    def draw_topdown(
        self,
        path: str | Path,
        px_per_m: int = 50,
        poses: Iterable[tuple[float, float, float]] = (),
        highlight: Iterable[int] = (),
    ) -> np.ndarray:
        """Write a labelled top-down PNG (north = +y up) and return the RGB image."""
        import cv2

        hl = set(highlight)
        m = 0.5
        wpx, hpx = int((self.width + 2 * m) * px_per_m), int((self.depth + 2 * m) * px_per_m)
        img = np.full((hpx, wpx, 3), 255, np.uint8)

        def p(x: float, y: float) -> tuple[int, int]:
            return int(round((x + m) * px_per_m)), int(round((self.depth + m - y) * px_per_m))

        room_tint = {t: category_color("room:" + t) for t in ROOM_TYPES}
        for r in self.rooms:
            c = tuple(int(200 + v // 5) for v in room_tint[r.type])
            cv2.rectangle(img, p(r.rect.xmin, r.rect.ymax), p(r.rect.xmax, r.rect.ymin), c, -1)
            cv2.putText(
                img,
                r.type,
                p(r.rect.xmin + 0.15, r.rect.ymax - 0.35),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.4,
                (90, 90, 90),
                1,
            )
        for o in sorted(self.objects, key=lambda o: o.box.zmin):
            c = category_color(o.category)
            cv2.rectangle(img, p(o.box.xmin, o.box.ymax), p(o.box.xmax, o.box.ymin), c, -1)
            edge = (255, 0, 0) if o.id in hl else (40, 40, 40)
            cv2.rectangle(
                img,
                p(o.box.xmin, o.box.ymax),
                p(o.box.xmax, o.box.ymin),
                edge,
                2 if o.id in hl else 1,
            )
        for w in self.walls:
            cv2.rectangle(img, p(w.xmin, w.ymax), p(w.xmax, w.ymin), (0, 0, 0), -1)
        for o in self.objects:
            cx, cy = o.box.center_xy
            cv2.putText(
                img,
                f"{o.id}:{o.category}",
                p(cx - 0.2, cy),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.28,
                (0, 0, 0),
                1,
            )
        for x, y, yaw in poses:
            cv2.circle(img, p(x, y), int(0.18 * px_per_m), (0, 0, 255), 2)
            cv2.line(
                img, p(x, y), p(x + 0.35 * math.cos(yaw), y + 0.35 * math.sin(yaw)), (0, 0, 255), 2
            )
        cv2.imwrite(str(path), img[:, :, ::-1])
        return img


def _rect_list(r: Rect) -> list[float]:
    return [r.xmin, r.ymin, r.xmax, r.ymax]


# ----------------------------------------------------------------------------- visibility


def sight_blocked(walls: Sequence[Rect], p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """For segments p0[i] -> p1[i] (arrays ``(..., 2)``), True where any wall rect cuts them.

    Walls are full height, so line of sight at camera height is a 2-D question.
    """
    p0 = np.asarray(p0, float)
    p1 = np.asarray(p1, float)
    blocked = np.zeros(np.broadcast_shapes(p0.shape, p1.shape)[:-1], bool)
    if not walls:
        return blocked
    wr = np.array([[w.xmin, w.ymin, w.xmax, w.ymax] for w in walls], float)
    d = (p1 - p0)[..., None, :]
    o = p0[..., None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_lo = np.zeros(blocked.shape + (len(walls),))
        t_hi = np.ones_like(t_lo)
        for axis in (0, 1):
            da = d[..., axis]
            oa = o[..., axis]
            lo, hi = wr[:, axis], wr[:, axis + 2]
            inv = np.where(da != 0, 1.0 / np.where(da != 0, da, 1.0), np.inf)
            t1 = (lo - oa) * inv
            t2 = (hi - oa) * inv
            par = da == 0
            inside = (oa > lo) & (oa < hi)
            t1 = np.where(par, np.where(inside, -np.inf, np.inf), t1)
            t2 = np.where(par, np.where(inside, np.inf, -np.inf), t2)
            t_lo = np.maximum(t_lo, np.minimum(t1, t2))
            t_hi = np.minimum(t_hi, np.maximum(t1, t2))
    return np.asarray((t_lo < t_hi).any(axis=-1))


def sample_points(box: Box, inset: float = 0.01) -> np.ndarray:
    """Nine footprint points of a box (corners, edge midpoints, centre), inset slightly."""
    x0, x1 = box.xmin + inset, box.xmax - inset
    y0, y1 = box.ymin + inset, box.ymax - inset
    xs = (x0, (x0 + x1) / 2, x1)
    ys = (y0, (y0 + y1) / 2, y1)
    return np.array([(x, y) for x in xs for y in ys], float)


def footprint_distance(box: Box, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    dx = np.maximum(np.maximum(box.xmin - xs, xs - box.xmax), 0.0)
    dy = np.maximum(np.maximum(box.ymin - ys, ys - box.ymax), 0.0)
    return np.asarray(np.hypot(dx, dy))


def visible_from(world: World, obj: Obj, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """True where some part of ``obj``'s footprint is in line of sight (walls only)."""
    xs = np.asarray(xs, float).reshape(-1)
    ys = np.asarray(ys, float).reshape(-1)
    pts = sample_points(obj.box)
    if xs.size == 0:
        return np.zeros(0, bool)
    reach = Rect(
        min(xs.min(), obj.box.xmin),
        min(ys.min(), obj.box.ymin),
        max(xs.max(), obj.box.xmax),
        max(ys.max(), obj.box.ymax),
    )
    walls = [w for w in world.walls if w.overlaps(reach.grown(0.01))]
    p0 = np.stack([xs, ys], -1)[:, None, :]
    blocked = sight_blocked(
        walls,
        np.broadcast_to(p0, (xs.size, len(pts), 2)),
        np.broadcast_to(pts[None], (xs.size, len(pts), 2)),
    )
    return np.asarray((~blocked).any(axis=1))


# ----------------------------------------------------------------------------- generation


@dataclass
class _Node:
    rect: Rect
    children: tuple[_Node, _Node] | None = None
    axis: str = ""  # 'x': split line x = coord (a wall running along y); 'y': line y = coord
    coord: float = 0.0

    def leaves(self) -> list[_Node]:
        if self.children is None:
            return [self]
        return self.children[0].leaves() + self.children[1].leaves()


def _split_tree(rng: np.random.Generator, w: float, h: float, n: int) -> _Node | None:
    root = _Node(Rect(0.0, 0.0, w, h))
    for _ in range(n - 1):
        cands = [lf for lf in root.leaves() if max(lf.rect.w, lf.rect.h) >= 2 * MIN_ROOM_SIDE]
        if not cands:
            return None
        areas = np.array([c.rect.area for c in cands])
        node = cands[int(rng.choice(len(cands), p=areas / areas.sum()))]
        r = node.rect
        split_x = (
            r.w >= r.h
            if min(r.w, r.h) < 2 * MIN_ROOM_SIDE
            else bool(rng.random() < r.w / (r.w + r.h))
        )
        lo, hi = (r.xmin, r.xmax) if split_x else (r.ymin, r.ymax)
        c = round(float(rng.uniform(lo + MIN_ROOM_SIDE, hi - MIN_ROOM_SIDE)) * 20) / 20
        c = min(max(c, lo + MIN_ROOM_SIDE), hi - MIN_ROOM_SIDE)
        if split_x:
            a, b = Rect(r.xmin, r.ymin, c, r.ymax), Rect(c, r.ymin, r.xmax, r.ymax)
        else:
            a, b = Rect(r.xmin, r.ymin, r.xmax, c), Rect(r.xmin, c, r.xmax, r.ymax)
        node.children = (_Node(a), _Node(b))
        node.axis, node.coord = ("x" if split_x else "y"), c
    return root


def _internal(node: _Node) -> list[_Node]:
    if node.children is None:
        return []
    return [node] + _internal(node.children[0]) + _internal(node.children[1])


def _shared(a: Rect, b: Rect, axis: str, coord: float) -> tuple[float, float] | None:
    """The interval two rooms share along a split line, if they touch it from both sides."""
    if axis == "x":
        if not (abs(a.xmax - coord) < 1e-9 and abs(b.xmin - coord) < 1e-9):
            return None
        lo, hi = max(a.ymin, b.ymin), min(a.ymax, b.ymax)
    else:
        if not (abs(a.ymax - coord) < 1e-9 and abs(b.ymin - coord) < 1e-9):
            return None
        lo, hi = max(a.xmin, b.xmin), min(a.xmax, b.xmax)
    return (lo, hi) if hi - lo > 0 else None


def _assign_types(rng: np.random.Generator, rects: list[Rect]) -> list[str]:
    n = len(rects)
    order = sorted(range(n), key=lambda i: rects[i].area)  # small -> large
    types = [""] * n
    types[order[-1]] = "living_room"
    n_bath = 1 + int(n >= 8)
    for i in order[:n_bath]:
        types[i] = "bathroom"
    rest = [i for i in range(n) if not types[i]]
    rng.shuffle(rest)
    pool = ["kitchen", "bedroom"]
    extras = [
        "bedroom",
        "office",
        "dining_room",
        "corridor",
        "bedroom",
        "office",
        "dining_room",
        "corridor",
        "bedroom",
    ]
    pool += [extras[int(k)] for k in rng.permutation(len(extras))]
    # elongated rooms make natural corridors
    for i in rest:
        aspect = max(rects[i].w, rects[i].h) / min(rects[i].w, rects[i].h)
        if aspect > 2.2 and "corridor" in pool[2:]:
            types[i] = "corridor"
            pool.remove("corridor")
    for i in rest:
        if not types[i]:
            types[i] = pool.pop(0)
    return types


def _layout(
    rng: np.random.Generator, n: int
) -> tuple[float, float, list[Rect], list[Door], list[Rect]]:
    area = float(np.clip(n * rng.uniform(12.0, 30.0), 66.0, 390.0))
    for _ in range(200):
        aspect = float(rng.uniform(1.0, 1.7))
        w = round(math.sqrt(area * aspect) * 20) / 20
        h = round(area / w * 20) / 20
        root = _split_tree(rng, w, h, n)
        if root is not None:
            break
        area = min(area * 1.08, 390.0)
    else:  # pragma: no cover - the loop always finds a layout for 4..12 rooms
        raise RuntimeError("could not lay out rooms")
    leaves = root.leaves()
    rects = [lf.rect for lf in leaves]
    doors: list[Door] = []
    gaps: dict[int, list[tuple[float, float]]] = {}
    for k, node in enumerate(_internal(root)):
        assert node.children is not None
        left, right = node.children[0].leaves(), node.children[1].leaves()
        pairs = []
        for a in left:
            for b in right:
                s = _shared(a.rect, b.rect, node.axis, node.coord)
                if s is not None and s[1] - s[0] >= DOOR_MIN_WIDTH + 0.4:
                    pairs.append((leaves.index(a), leaves.index(b), s))
        if not pairs:
            raise RuntimeError(
                "split without a door site"
            )  # pragma: no cover - MIN_ROOM_SIDE guarantees one
        n_doors = 1 + int(len(pairs) > 1 and rng.random() < 0.3)
        for j in rng.permutation(len(pairs))[:n_doors]:
            ia, ib, (lo, hi) = pairs[int(j)]
            width = (
                math.floor(float(rng.uniform(DOOR_MIN_WIDTH, min(1.0, hi - lo - 0.4))) * 100) / 100
            )
            c = _r(lo + 0.2 + width / 2 + float(rng.random()) * max(0.0, hi - lo - 0.4 - width))
            gaps.setdefault(k, []).append((c - width / 2, c + width / 2))
            x, y = (node.coord, c) if node.axis == "x" else (c, node.coord)
            doors.append(Door(_r(x), _r(y), width, "y" if node.axis == "x" else "x", (ia, ib)))
    t = WALL_THICKNESS / 2
    walls = [
        Rect(-t, -t, w + t, t),
        Rect(-t, h - t, w + t, h + t),
        Rect(-t, -t, t, h + t),
        Rect(w - t, -t, w + t, h + t),
    ]
    for k, node in enumerate(_internal(root)):
        r = node.rect
        lo, hi = (r.ymin, r.ymax) if node.axis == "x" else (r.xmin, r.xmax)
        cuts = sorted(gaps.get(k, []))
        pieces, cur = [], lo
        for g0, g1 in cuts:
            pieces.append((cur, g0))
            cur = g1
        pieces.append((cur, hi))
        for p0, p1 in pieces:
            if p1 - p0 <= 1e-6:
                continue
            if node.axis == "x":
                walls.append(Rect(_r(node.coord - t), _r(p0), _r(node.coord + t), _r(p1)))
            else:
                walls.append(Rect(_r(p0), _r(node.coord - t), _r(p1), _r(node.coord + t)))
    return w, h, rects, doors, walls


class _Placer:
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
        return (_r(self.rng.uniform(*s.w)), _r(self.rng.uniform(*s.d)), _r(self.rng.uniform(*s.h)))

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
            Box(_r(fp.xmin), _r(fp.ymin), _r(z0), _r(fp.xmax), _r(fp.ymax), _r(z1)),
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
        z0 = _r(self.rng.uniform(*s.z))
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
            h = _r(self.rng.uniform(1.4, 1.7))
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


def _maybe(rng: np.random.Generator, p: float) -> bool:
    return bool(rng.random() < p)


def _furnish(pl: _Placer) -> None:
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


def generate_world(seed: int, n_rooms: int | None = None) -> World:
    """Build the house for ``seed`` (4-12 rooms unless ``n_rooms`` is given)."""
    rng = rng_for("world", seed)
    n = int(n_rooms) if n_rooms is not None else int(rng.integers(4, 13))
    if not 2 <= n <= 16:
        raise ValueError(f"n_rooms must be in 2..16, got {n}")
    w, h, rects, doors, walls = _layout(rng, n)
    types = _assign_types(rng, rects)
    rooms = [Room(i, types[i], rects[i]) for i in range(n)]
    objs: list[Obj] = []
    for room in rooms:
        mine = [d for d in doors if room.id in d.rooms]
        pl = _Placer(rng, w, h, room, mine, objs)
        _furnish(pl)
    return World(int(seed), w, h, tuple(rooms), tuple(walls), tuple(doors), tuple(objs))
