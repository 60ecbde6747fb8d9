"""Generated houses: determinism, structure, priors and exact JSON round trips."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
from hypothesis import given, settings
from hypothesis import strategies as st

from adapters.sim.catalog import CATALOG, CATEGORIES
from adapters.sim.generate import generate_world
from adapters.sim.motion import NavGrid
from adapters.sim.world import ROOM_TYPES, WALL_THICKNESS, World


@settings(max_examples=8, deadline=None)
@given(st.integers(min_value=0, max_value=2**31 - 1))
def test_same_seed_same_world_and_exact_json(seed: int) -> None:
    a, b = generate_world(seed), generate_world(seed)
    assert a == b
    d = json.loads(json.dumps(a.to_dict()))
    assert World.from_dict(d) == a
    assert World.from_dict(d).to_dict() == a.to_dict()


def test_different_seeds_differ() -> None:
    assert generate_world(1).to_dict() != generate_world(2).to_dict()


def test_structure_over_seeds() -> None:
    for seed in range(12):
        w = generate_world(seed)
        assert 4 <= len(w.rooms) <= 12
        assert 55.0 <= w.floor_area() <= 400.0
        assert {r.type for r in w.rooms} <= set(ROOM_TYPES)
        assert all(
            abs(min(x.xmax - x.xmin, x.ymax - x.ymin) - WALL_THICKNESS) < 1e-6 for x in w.walls
        )
        assert all(d.width >= 0.9 for d in w.doors) and len(w.doors) >= len(w.rooms) - 1
        ids = [o.id for o in w.objects]
        assert len(set(ids)) == len(ids) and min(ids) >= 1 and max(ids) < 60000
        assert all(o.category in CATALOG for o in w.objects)
        for o in w.objects:
            b = o.box
            assert b.xmin < b.xmax and b.ymin < b.ymax and 0.0 <= b.zmin < b.zmax <= w.height
            if o.mount == "on":
                assert abs(b.zmin - w.obj(o.parent).box.zmax) < 1e-9
            if o.category in ("painting", "mirror", "window", "tv", "clock") and o.mount == "wall":
                assert b.zmin >= 0.85
        # every room is reachable: one navigable component touches every room
        g = NavGrid(w)
        main = max(set(g.labels[g.labels >= 0].tolist()), key=lambda k: int((g.labels == k).sum()))
        for r in w.rooms:
            inner = r.interior.grown(-0.3)
            r0, c0 = g.cell(inner.xmin, inner.ymin)
            r1, c1 = g.cell(inner.xmax, inner.ymax)
            assert (g.labels[r0 : r1 + 1, c0 : c1 + 1] == main).any(), (seed, r.type)


def test_catalog_and_priors() -> None:
    assert len(CATEGORIES) >= 30 and all(c == c.lower() and " " not in c for c in CATEGORIES)
    counts: dict[str, set[int]] = {}
    stacked = set()
    for seed in range(10):
        w = generate_world(seed)
        for o in w.objects:
            counts.setdefault(o.category, set()).add(o.room)
            if o.mount == "on":
                stacked.add((o.category, w.obj(o.parent).category))
    assert len(counts["chair"]) >= 2 and len(counts["window"]) >= 2  # several rooms hold them
    assert ("lamp", "nightstand") in stacked and ("microwave", "counter") in stacked
    for seed in range(5):  # room-type priors: toilets in bathrooms, beds in bedrooms
        w = generate_world(seed)
        kind = {r.id: r.type for r in w.rooms}
        assert all(kind[o.room] == "bathroom" for o in w.of_category("toilet"))
        assert all(kind[o.room] == "bedroom" for o in w.of_category("bed"))


def test_draw_topdown(tmp_path: Path) -> None:
    w = generate_world(3)
    p = tmp_path / "w.png"
    img = w.draw_topdown(p, poses=[(2.0, 2.0, 0.5)], highlight=[w.objects[0].id])
    back = cv2.imread(str(p))
    assert back is not None and back.shape == img.shape and img.std() > 10
