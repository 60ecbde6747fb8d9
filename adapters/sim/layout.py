"""The floor plan: binary-space-partition rooms, room types, walls and doorways.

Two plans: :func:`layout` (4-12 rooms, the original houses) and :func:`wing_layout`
(large homes of 300-800 m2: two wings either side of a spine corridor, the longer homes
with a cross corridor through one wing; rooms open onto the corridors).

The house rectangle is split recursively (binary space partition) into rooms; every
split line becomes a 0.1 m wall centred on the line and receives at least one doorway
(0.9-1.0 m) between two rooms of opposite sides, so every room is reachable. Room
types are then assigned by size and shape (:func:`assign_types`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from adapters.sim.world import WALL_THICKNESS, Door, Rect, round_mm

DOOR_MIN_WIDTH = 0.9
MIN_ROOM_SIDE = 2.6
#: a room along a corridor opens onto it with this probability (``_doors_and_walls``)
HALL_DOOR_P = 0.55
#: large homes (``wing_layout``): floor area, corridor width, cross-corridor threshold
LARGE_AREA_M2 = (300.0, 800.0)
HALL_WIDTH_M = (1.8, 2.2)
CROSS_HALL_MIN_W = 24.0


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
    return root if _grow(rng, root, n) else None


def _split(node: _Node, axis: str, c: float) -> tuple[_Node, _Node]:
    """Split ``node`` at line ``axis = c``; returns its two children (low side first)."""
    r = node.rect
    if axis == "x":
        a, b = Rect(r.xmin, r.ymin, c, r.ymax), Rect(c, r.ymin, r.xmax, r.ymax)
    else:
        a, b = Rect(r.xmin, r.ymin, r.xmax, c), Rect(r.xmin, c, r.xmax, r.ymax)
    node.children = (_Node(a), _Node(b))
    node.axis, node.coord = axis, c
    return node.children


def _grow(rng: np.random.Generator, root: _Node, n: int, frozen: frozenset[int] = frozenset()) -> bool:
    """Split leaves of ``root`` (never those whose ``id`` is in ``frozen``) until it has ``n``."""
    while len(root.leaves()) < n:
        cands = [
            lf
            for lf in root.leaves()
            if id(lf) not in frozen and max(lf.rect.w, lf.rect.h) >= 2 * MIN_ROOM_SIDE
        ]
        if not cands:
            return False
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
        _split(node, "x" if split_x else "y", c)
    return True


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


def assign_types(
    rng: np.random.Generator, rects: list[Rect], halls: Sequence[int] = ()
) -> list[str]:
    """A room type per rectangle: the largest is the living room, the smallest bathrooms.

    ``halls`` (large homes) are corridors already; such homes have more bathrooms and,
    past the first eleven rooms, further bedrooms, offices, dining and living rooms.
    """
    if halls:
        others = [i for i in range(len(rects)) if i not in set(halls)]
        inner = _assign(rng, [rects[i] for i in others], large=True)
        types = ["corridor"] * len(rects)
        for i, t in zip(others, inner, strict=True):
            types[i] = t
        return types
    return _assign(rng, rects, large=False)


def _assign(rng: np.random.Generator, rects: list[Rect], large: bool) -> list[str]:
    n = len(rects)
    order = sorted(range(n), key=lambda i: rects[i].area)  # small -> large
    types = [""] * n
    types[order[-1]] = "living_room"
    n_bath = 1 + int(n >= 8) + int(large)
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
    if large:  # the halls are the corridors already
        pool = [t for t in pool if t != "corridor"]
    if large:  # more rooms than the original pool: a second round of every type
        more = ["bedroom", "office", "dining_room", "living_room", "bedroom", "kitchen", "bedroom", "office"]
        while len(pool) < n:
            pool += [more[int(k)] for k in rng.permutation(len(more))]
    # elongated rooms make natural corridors
    for i in rest:
        aspect = max(rects[i].w, rects[i].h) / min(rects[i].w, rects[i].h)
        if aspect > 2.2 and "corridor" in pool[2:] and not large:
            types[i] = "corridor"
            pool.remove("corridor")
    for i in rest:
        if not types[i]:
            types[i] = pool.pop(0)
    return types


def layout(
    rng: np.random.Generator, n: int
) -> tuple[float, float, list[Rect], list[Door], list[Rect]]:
    """House size, room rectangles, doors and wall pieces for ``n`` rooms."""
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
    doors, walls = _doors_and_walls(rng, root, w, h)
    return w, h, [lf.rect for lf in root.leaves()], doors, walls


def _doors_and_walls(
    rng: np.random.Generator, root: _Node, w: float, h: float, halls: frozenset[int] = frozenset()
) -> tuple[list[Door], list[Rect]]:
    """Doors on every split line (so every room is reachable) and the wall pieces between them.

    A split with a hall (a leaf index in ``halls``) on one side is a corridor's wall: each
    room along it gets a door with probability ``HALL_DOOR_P`` (at least one door per
    split, and always one between two halls), as rooms open onto a corridor.
    """
    leaves = root.leaves()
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
        if halls and any(ia in halls or ib in halls for ia, ib, _ in pairs):
            picks = [
                j
                for j, (ia, ib, _) in enumerate(pairs)
                if (ia in halls and ib in halls) or rng.random() < HALL_DOOR_P
            ]
            chosen = picks or [int(rng.integers(len(pairs)))]
        else:
            n_doors = 1 + int(len(pairs) > 1 and rng.random() < 0.3)
            chosen = [int(j) for j in rng.permutation(len(pairs))[:n_doors]]
        for j in chosen:
            ia, ib, (lo, hi) = pairs[int(j)]
            width = (
                math.floor(float(rng.uniform(DOOR_MIN_WIDTH, min(1.0, hi - lo - 0.4))) * 100) / 100
            )
            c = round_mm(
                lo + 0.2 + width / 2 + float(rng.random()) * max(0.0, hi - lo - 0.4 - width)
            )
            gaps.setdefault(k, []).append((c - width / 2, c + width / 2))
            x, y = (node.coord, c) if node.axis == "x" else (c, node.coord)
            doors.append(
                Door(round_mm(x), round_mm(y), width, "y" if node.axis == "x" else "x", (ia, ib))
            )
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
                walls.append(
                    Rect(
                        round_mm(node.coord - t),
                        round_mm(p0),
                        round_mm(node.coord + t),
                        round_mm(p1),
                    )
                )
            else:
                walls.append(
                    Rect(
                        round_mm(p0),
                        round_mm(node.coord - t),
                        round_mm(p1),
                        round_mm(node.coord + t),
                    )
                )
    return doors, walls


def wing_layout(
    rng: np.random.Generator, n: int
) -> tuple[float, float, list[Rect], list[Door], list[Rect], list[int]]:
    """A large home of ``n`` rooms (corridors included): wings joined by corridors.

    The house is split by a spine corridor (``HALL_WIDTH_M`` wide, running along the
    long side) into a south and a north wing; a house at least ``CROSS_HALL_MIN_W``
    long also gets a cross corridor through the north wing. The wings are then split by
    the same binary space partition as :func:`layout` until there are ``n`` rooms.
    Returns what :func:`layout` does plus the corridors' room indices.
    """
    lo_a, hi_a = LARGE_AREA_M2
    for _ in range(200):
        area = float(np.clip(n * rng.uniform(24.0, 42.0), lo_a, hi_a))
        aspect = float(rng.uniform(1.3, 2.0))
        w = round(math.sqrt(area * aspect) * 20) / 20
        h = round(area / w * 20) / 20
        cw = round(float(rng.uniform(*HALL_WIDTH_M)) * 20) / 20
        ys = round(float(rng.uniform(0.4, 0.6)) * (h - cw) * 20) / 20
        if min(ys, h - ys - cw) < MIN_ROOM_SIDE:
            continue
        root = _Node(Rect(0.0, 0.0, w, h))
        south, rest = _split(root, "y", ys)
        spine, north = _split(rest, "y", ys + cw)
        halls = [spine]
        if w >= CROSS_HALL_MIN_W:
            xc = round(float(rng.uniform(0.35, 0.6)) * w * 20) / 20
            _west, east = _split(north, "x", xc)
            cross, _east = _split(east, "x", xc + cw)
            halls.append(cross)
        if _grow(rng, root, n, frozenset(id(hl) for hl in halls)):
            break
    else:  # pragma: no cover - 200 tries always find one for 10..24 rooms
        raise RuntimeError("could not lay out a large home")
    leaves = root.leaves()
    hall_ix = [leaves.index(hl) for hl in halls]
    doors, walls = _doors_and_walls(rng, root, w, h, frozenset(hall_ix))
    return w, h, [lf.rect for lf in leaves], doors, walls, hall_ix
