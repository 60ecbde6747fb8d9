"""``generate_world(seed)``: a whole procedural house from one seed.

The steps draw from one ``numpy`` generator in a fixed order — floor plan
(``layout.py``), room types, then furniture room by room (``furnish.py``) — so the
order of the calls below is part of what a seed means: changing it changes every world.
"""

from __future__ import annotations

from adapters.sim.furnish import Placer, furnish
from adapters.sim.layout import assign_types, layout
from adapters.sim.world import Obj, Room, World, rng_for


def generate_world(seed: int, n_rooms: int | None = None) -> World:
    """Build the house for ``seed`` (4-12 rooms unless ``n_rooms`` is given)."""
    rng = rng_for("world", seed)
    n = int(n_rooms) if n_rooms is not None else int(rng.integers(4, 13))
    if not 2 <= n <= 16:
        raise ValueError(f"n_rooms must be in 2..16, got {n}")
    w, h, rects, doors, walls = layout(rng, n)
    types = assign_types(rng, rects)
    rooms = [Room(i, types[i], rects[i]) for i in range(n)]
    objs: list[Obj] = []
    for room in rooms:
        mine = [d for d in doors if room.id in d.rooms]
        pl = Placer(rng, w, h, room, mine, objs)
        furnish(pl)
    return World(int(seed), w, h, tuple(rooms), tuple(walls), tuple(doors), tuple(objs))
