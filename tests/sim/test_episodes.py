"""Generated suites: solvable, unambiguous, with distractors, deterministic, JSON-clean."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adapters.sim.episodes import (
    LARGE,
    LARGE_SUITES,
    SUITES,
    description_holds,
    generate_episode,
    generate_suite,
    partial_match,
)
from adapters.sim.metrics import success_viewpoint
from adapters.sim.motion import Collider, NavGrid
from adapters.sim.world import World
from engine.events.types import PREDICATE_ARITY
from engine.mission import Mission

N = 10


@pytest.fixture(scope="module", params=sorted(SUITES))
def suite(request: pytest.FixtureRequest) -> tuple[str, list[Mission]]:
    return request.param, generate_suite(request.param, N, seed=3)


def test_suite_episodes(suite: tuple[str, list[Mission]]) -> None:
    name, missions = suite
    kinds = SUITES[name]
    for i, m in enumerate(missions):
        assert (
            m.name == f"{name}-{i:04d}"
            and m.suite == name
            and m.budget_ticks == (LARGE.budget_ticks if name in LARGE_SUITES else 600)
            and len(m.robots) == 2
        )
        assert m.world is not None and m.ground_truth is not None
        w = World.from_dict(m.world)
        gt = m.ground_truth
        assert len(m.tasks) == len(kinds) and set(gt["tasks"]) == {t.id for t in m.tasks}
        assert len({t.target for t in m.tasks}) == len(m.tasks)  # distinct target categories
        g = NavGrid(w)
        col = Collider.of(w)
        labels = {int(g.labels[g.cell(r.start.x, r.start.y)]) for r in m.robots}
        assert len(labels) == 1 and -1 not in labels  # all starts connected
        comp = labels.pop()
        for r in m.robots:
            assert (
                float(col.clearance(np.array([r.start.x]), np.array([r.start.y]))[0]) >= 0.5 - 1e-9
            )
        for spec, kind in zip(m.tasks, kinds, strict=True):
            t = gt["tasks"][spec.id]
            assert t["category"] == spec.target
            assert (
                spec.text if spec.clauses else " ".join(spec.text.split()[-2:])
            ) in m.instruction
            vps = t["success_viewpoints"]
            assert vps, (m.name, spec.id)
            # every viewpoint is reachable from the starts and is a success viewpoint of some GT instance
            for x, y in vps[:: max(1, len(vps) // 15)]:
                assert int(g.labels[g.cell(x, y)]) == comp
                assert any(success_viewpoint(w, w.obj(i), x, y, col) for i in t["instances"])
            if kind == "object":
                assert not spec.clauses and not t["relational"] and t["support_kind"] == "none"
                assert sorted(t["instances"]) == sorted(o.id for o in w.of_category(spec.target))
                continue
            assert t["relational"] and spec.clauses and len(t["instances"]) == 1
            assert t["support_kind"] == kind or (
                kind == "relational" and t["support_kind"] in ("one", "multi")
            )
            multi = len(spec.clauses) >= 2 or spec.clauses[0].predicate == "between"
            assert multi == (t["support_kind"] == "multi")
            for c in spec.clauses:
                assert (
                    len(c.supports) == PREDICATE_ARITY[c.predicate]
                    and spec.target not in c.supports
                )
            target = w.obj(t["instances"][0])
            assert target.category == spec.target and description_holds(w, target, spec.clauses)
            others = [o for o in w.of_category(spec.target) if o.id != target.id]
            assert others and not any(description_holds(w, o, spec.clauses) for o in others)
            assert t["distractors"] and all(
                w.obj(d).category == spec.target and partial_match(w, w.obj(d), spec.clauses)
                for d in t["distractors"]
            )
        assert math.isfinite(gt["L"]) and gt["L"] > 0
        assert gt["region"] == ("same" if gt["region_distance"] < 5.0 else "cross")
        assert Mission.model_validate_json(m.model_dump_json()) == m


def test_deterministic_and_robot_counts() -> None:
    a = generate_episode("four-task", 2, 9, n_robots=3)
    assert a == generate_episode("four-task", 2, 9, n_robots=3)
    assert len(a.robots) == 3 and len(a.tasks) == 4
    assert len(generate_episode("four-task", 2, 9, n_robots=1).robots) == 1
    assert (
        generate_episode("mixed", 0, 1).instruction != generate_episode("mixed", 1, 1).instruction
    )
    with pytest.raises(ValueError):
        generate_episode("nope", 0, 0)
    with pytest.raises(ValueError):
        generate_episode("mixed", 0, 0, n_robots=5)


def test_L_is_a_lower_bound_of_any_route() -> None:
    # L (grid geodesic through the regions) is at least the straight-line distance to a region
    m = generate_episode("objnav2", 0, 4)
    gt = m.ground_truth
    assert gt is not None
    s = m.robots[0].start
    nearest = min(
        math.hypot(x - s.x, y - s.y)
        for t in gt["tasks"].values()
        for x, y in t["success_viewpoints"]
    )
    assert gt["L"] >= nearest - 0.15
