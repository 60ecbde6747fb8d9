"""Large homes and their suites (issue 13): wings joined by corridors, alcoves that hide an
object from all but a few viewpoints, and the large suites' episode rules."""

from __future__ import annotations

import hashlib
import itertools
import json

import numpy as np
import pytest

from adapters.sim.episodes import LARGE, LARGE_SUITES, generate_suite
from adapters.sim.furnish import Placer
from adapters.sim.generate import generate_world
from adapters.sim.motion import NavGrid
from adapters.sim.world import WALL_THICKNESS, Rect, Room, World, visible_from
from engine.mission import Mission
from engine.relations import holds

SEEDS = range(6)


@pytest.fixture(scope="module")
def homes() -> list[World]:
    return [generate_world(s, scale="large") for s in SEEDS]


def test_the_standard_houses_did_not_change() -> None:
    """The large scale draws from its own stream: every standard world is as before."""
    h = hashlib.sha256()
    for seed in range(5):
        h.update(json.dumps(generate_world(seed).to_dict(), sort_keys=True).encode())
    assert h.hexdigest() == "ff1f47a7e68aaf15035e49a035005666f5677cd1a89435a1c4cb05e9c6cfa2b0"


def test_large_homes_are_wings_joined_by_corridors(homes: list[World]) -> None:
    for w in homes:
        assert 300.0 <= w.floor_area() <= 800.0 + 1e-6 and 14 <= len(w.rooms) <= 20
        halls = [r for r in w.rooms if r.type == "corridor"]
        spine = [r for r in halls if abs(r.rect.w - w.width) < 1e-6]  # runs the whole house
        assert len(spine) == 1 and 1.8 - 1e-9 <= spine[0].rect.h <= 2.2 + 1e-9
        wings = {r.id for r in w.rooms if r.rect.ymax <= spine[0].rect.ymin + 1e-9}
        assert wings and len(wings) < len(w.rooms) - len(halls)  # rooms on both sides
        # rooms open onto the corridors: every corridor has several doors
        for hall in halls:
            assert sum(hall.id in d.rooms for d in w.doors) >= 2
        g = NavGrid(w)
        main = max(set(g.labels[g.labels >= 0].tolist()), key=lambda k: int((g.labels == k).sum()))
        for r in w.rooms:  # every room reachable
            inner = r.interior.grown(-0.3)
            r0, c0 = g.cell(inner.xmin, inner.ymin)
            r1, c1 = g.cell(inner.xmax, inner.ymax)
            assert (g.labels[r0 : r1 + 1, c0 : c1 + 1] == main).any(), (w.seed, r.type)
        assert all(abs(min(x.w, x.h) - WALL_THICKNESS) < 1e-6 for x in w.walls)
    assert generate_world(3, scale="large") == homes[3]  # seeded
    with pytest.raises(ValueError):
        generate_world(0, scale="huge")  # type: ignore[arg-type]


def _room_cells(room: Rect, step: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = np.meshgrid(np.arange(room.xmin + 0.2, room.xmax - 0.2, step), np.arange(room.ymin + 0.2, room.ymax - 0.2, step))
    return xs.reshape(-1), ys.reshape(-1)


def test_an_alcove_hides_its_object_from_most_of_the_room() -> None:
    room = Room(0, "bedroom", Rect(0.0, 0.0, 6.0, 5.0))
    t = WALL_THICKNESS / 2
    outer = [Rect(-t, -t, 6 + t, t), Rect(-t, 5 - t, 6 + t, 5 + t), Rect(-t, -t, t, 5 + t), Rect(6 - t, -t, 6 + t, 5 + t)]
    for seed in range(5):
        objs: list = []
        stubs: list[Rect] = []
        pl = Placer(np.random.default_rng(seed), 6.0, 5.0, room, [], objs)
        o = pl.nook("plant", stubs)
        assert o is not None and len(stubs) == 1 and o.mount == "floor"
        stub = stubs[0]
        assert abs(min(stub.w, stub.h) - WALL_THICKNESS) < 1e-6 and 1.1 - 1e-6 <= max(stub.w, stub.h) <= 2.0
        hidden = World(0, 6.0, 5.0, (room,), tuple(outer + stubs), (), (o,))
        open_ = World(0, 6.0, 5.0, (room,), tuple(outer), (), (o,))
        xs, ys = _room_cells(room.rect)
        seen_hidden = float(visible_from(hidden, o, xs, ys).mean())
        seen_open = float(visible_from(open_, o, xs, ys).mean())
        assert seen_open > 0.95 and seen_hidden < 0.5, (seed, seen_open, seen_hidden)
        # later furniture keeps out of the pocket and the floor in front of its opening
        assert pl.free("table", margin_wall=0.0, tries=200) is None or not any(
            x.footprint.overlaps(o.footprint.grown(0.6)) for x in objs if x.category == "table"
        )
        assert any(o.footprint.overlaps(k) for k in pl.keepout)


def test_some_large_homes_have_alcoves(homes: list[World]) -> None:
    def is_stub(x: Rect, w: World) -> bool:  # a short wall standing inside one room
        return max(x.w, x.h) <= 2.0 and any(r.rect.grown(-0.01).overlaps(x) for r in w.rooms)

    assert sum(is_stub(x, w) for w in homes for x in w.walls) >= len(homes)


@pytest.fixture(scope="module", params=sorted(LARGE_SUITES))
def large_suite(request: pytest.FixtureRequest) -> tuple[str, list[Mission]]:
    return request.param, generate_suite(request.param, 6, seed=11)


def _witness_in_room(w: World, target_id: int, predicate: str, supports: tuple[str, ...]) -> bool:
    t = w.obj(target_id)
    pools = [[s for s in w.of_category(c) if s.id != t.id and s.room == t.room] for c in supports]
    return any(
        len({s.id for s in combo}) == len(combo) and holds(predicate, t.box, tuple(s.box for s in combo))
        for combo in itertools.product(*pools)
    )


def test_large_suites_follow_their_rules(large_suite: tuple[str, list[Mission]]) -> None:
    """(The standard checks, solvability and unique relational truth, run on these suites
    in ``test_episodes.py``.)"""
    name, missions = large_suite
    for m in missions:
        assert m.world is not None and m.ground_truth is not None
        w = World.from_dict(m.world)
        assert m.budget_ticks == LARGE.budget_ticks and m.map.size_m == LARGE.map_size_m
        cx = sum(r.start.x for r in m.robots) / len(m.robots)
        cy = sum(r.start.y for r in m.robots) / len(m.robots)
        assert max(cx, w.width - cx, cy, w.depth - cy) <= LARGE.map_size_m / 2 - 1.0  # the house fits the map
        for spec in m.tasks:
            gt = m.ground_truth["tasks"][spec.id]
            if not spec.clauses:
                assert len(gt["instances"]) <= LARGE.object_max_instances
                continue
            (tid,) = gt["instances"]
            assert all(_witness_in_room(w, tid, c.predicate, tuple(c.supports)) for c in spec.clauses)
            assert any(w.obj(d).room != w.obj(tid).room for d in gt["distractors"])
