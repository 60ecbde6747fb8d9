"""``generate_world(seed)``: a whole procedural house from one seed.

The steps draw from one ``numpy`` generator in a fixed order — floor plan
(``layout.py``), room types, then furniture room by room (``furnish.py``) — so the
order of the calls below is part of what a seed means: changing it changes every world.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from adapters.sim.furnish import NOOK_CATEGORIES, Placer, furnish
from adapters.sim.layout import assign_types, layout, wing_layout
from adapters.sim.motion import unreachable_rooms
from adapters.sim.world import Obj, Rect, Room, World, rng_for

Scale = Literal["standard", "large"]
SCALES: tuple[Scale, ...] = ("standard", "large")
#: rooms of a large home (corridors included) unless ``n_rooms`` is given
LARGE_ROOMS = (14, 21)
#: the chance that a room of a large home (not a corridor) has an alcove
NOOK_P = 0.4
#: streams tried per seed for a large home with every room reachable
LARGE_ATTEMPTS = 20


def generate_world(seed: int, n_rooms: int | None = None, scale: Scale = "standard") -> World:
    """Build the house for ``seed``.

    ``standard``: 4-12 rooms (``layout``). ``large``: 14-20 rooms over 300-800 m2, two
    wings joined by corridors (``wing_layout``), and alcoves (``Placer.nook``) that
    hide an object from all but a few viewpoints. The two scales draw from different
    streams, so adding the large one changed no standard house. With 14-20 furnished
    rooms a bed now and then walls off part of a room beyond its door; such a home is
    drawn again (the next of ``LARGE_ATTEMPTS`` streams of the seed), so every room of a
    large home is reachable.
    """
    if scale not in SCALES:
        raise ValueError(f"scale must be one of {SCALES}, got {scale!r}")
    if scale == "standard":
        return _build(seed, n_rooms, rng_for("world", seed), large=False)
    for attempt in range(LARGE_ATTEMPTS):
        w = _build(seed, n_rooms, rng_for("world-large", seed, attempt), large=True)
        if not unreachable_rooms(w):
            return w
    raise RuntimeError(f"no large home for seed {seed} without a walled-off room")  # pragma: no cover


def _build(seed: int, n_rooms: int | None, rng: np.random.Generator, large: bool) -> World:
    scale = "large" if large else "standard"
    lo, hi = LARGE_ROOMS if large else (4, 13)
    n = int(n_rooms) if n_rooms is not None else int(rng.integers(lo, hi))
    bounds = (10, 24) if large else (2, 16)
    if not bounds[0] <= n <= bounds[1]:
        raise ValueError(f"n_rooms must be in {bounds[0]}..{bounds[1]} for {scale} houses, got {n}")
    if large:
        w, h, rects, doors, walls, halls = wing_layout(rng, n)
        types = assign_types(rng, rects, halls)
    else:
        w, h, rects, doors, walls = layout(rng, n)
        types = assign_types(rng, rects)
    rooms = [Room(i, types[i], rects[i]) for i in range(n)]
    objs: list[Obj] = []
    stubs: list[Rect] = []
    for room in rooms:
        mine = [d for d in doors if room.id in d.rooms]
        pl = Placer(rng, w, h, room, mine, objs)
        if large and room.type != "corridor" and rng.random() < NOOK_P:
            pl.nook(NOOK_CATEGORIES[int(rng.integers(len(NOOK_CATEGORIES)))], stubs)
        furnish(pl)
    return World(int(seed), w, h, tuple(rooms), tuple(walls + stubs), tuple(doors), tuple(objs))
