"""The floor plan: binary-space-partition rooms, room types, walls and doorways.

The house rectangle is split recursively (binary space partition) into rooms; every
split line becomes a 0.1 m wall centred on the line and receives at least one doorway
(0.9-1.0 m) between two rooms of opposite sides, so every room is reachable. Room
types are then assigned by size and shape (:func:`assign_types`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adapters.sim.world import WALL_THICKNESS, Door, Rect, round_mm

DOOR_MIN_WIDTH = 0.9
MIN_ROOM_SIDE = 2.6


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


def assign_types(rng: np.random.Generator, rects: list[Rect]) -> list[str]:
    """A room type per rectangle: the largest is the living room, the smallest bathrooms."""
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
    return w, h, rects, doors, walls
