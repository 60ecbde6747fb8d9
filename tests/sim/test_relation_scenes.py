"""One hand-built scene per predicate: the relation holds for the target, fails for the
same-category distractor, and the distractor still matches part of the description."""

from __future__ import annotations

import pytest
from sim_scenes import box_world

from adapters.sim.episodes import _unique_with_distractors, clause_holds, partial_match
from engine.events.types import Clause

B = tuple[float, float, float, float, float, float]
SCENES: dict[str, tuple[str, B, B, list[tuple[str, B]], tuple[str, ...]]] = {
    # predicate: (category, target box, distractor box, supports, support categories)
    "near": (
        "chair",
        (2.0, 2.0, 0, 2.5, 2.5, 0.9),
        (2.0, 4.0, 0, 2.5, 4.5, 0.9),
        [("stool", (3.0, 2.0, 0, 3.4, 2.4, 0.6))],
        ("stool",),
    ),
    "next_to": (
        "chair",
        (2.0, 2.0, 0, 2.5, 2.5, 0.9),
        (2.0, 3.9, 0, 2.5, 4.4, 0.9),
        [("table", (2.0, 2.7, 0, 3.5, 3.2, 0.75))],
        ("table",),
    ),
    "under": (
        "rug",
        (2.0, 2.0, 0, 4.0, 3.5, 0.01),
        (4.5, 2.0, 0, 6.5, 3.5, 0.01),
        [("table", (2.5, 2.3, 0, 3.7, 3.2, 0.75))],
        ("table",),
    ),
    "on": (
        "lamp",
        (2.1, 2.1, 0.55, 2.35, 2.35, 1.0),
        (2.6, 2.1, 0, 2.9, 2.4, 1.5),
        [("nightstand", (2.0, 2.0, 0, 2.45, 2.45, 0.55))],
        ("nightstand",),
    ),
    "above": (
        "painting",
        (2.3, 0.05, 1.3, 3.2, 0.1, 1.9),
        (5.0, 0.05, 1.3, 5.9, 0.1, 1.9),
        [("sofa", (2.0, 0.05, 0, 4.2, 0.95, 0.85))],
        ("sofa",),
    ),
    "between": (
        "bed",
        (3.0, 0.05, 0, 4.6, 2.1, 0.55),
        (6.5, 5.0, 0, 8.1, 7.1, 0.55),
        [
            ("nightstand", (2.4, 0.05, 0, 2.85, 0.5, 0.55)),
            ("wardrobe", (4.8, 0.05, 0, 6.2, 0.65, 2.0)),
            ("nightstand", (6.0, 5.0, 0, 6.4, 5.4, 0.55)),
        ],
        ("nightstand", "wardrobe"),
    ),
}


@pytest.mark.parametrize("predicate", sorted(SCENES))
def test_predicate_scene(predicate: str) -> None:
    cat, tbox, dbox, supports, scats = SCENES[predicate]
    w = box_world([(cat, tbox), (cat, dbox), *supports])
    target, distractor = w.obj(1), w.obj(2)
    assert clause_holds(w, target, predicate, scats)
    assert not clause_holds(w, distractor, predicate, scats)
    clauses = (Clause(rho="c0", predicate=predicate, supports=scats),)  # type: ignore[arg-type]
    assert partial_match(w, distractor, clauses) and not partial_match(w, target, clauses)
    assert _unique_with_distractors(w, target, clauses) == (2,)


def test_two_clause_description_distractor_matches_one_clause() -> None:
    # "the chair near the stool and next to a table": the distractor is only near a stool
    w = box_world(
        [
            ("chair", (2.0, 2.0, 0, 2.5, 2.5, 0.9)),
            ("chair", (6.0, 6.0, 0, 6.5, 6.5, 0.9)),
            ("stool", (1.2, 2.0, 0, 1.6, 2.4, 0.6)),
            ("table", (2.0, 2.7, 0, 3.5, 3.2, 0.75)),
            ("stool", (6.9, 6.0, 0, 7.3, 6.4, 0.6)),
        ]
    )
    clauses = (
        Clause(rho="c0", predicate="near", supports=("stool",)),
        Clause(rho="c1", predicate="next_to", supports=("table",)),
    )
    assert clause_holds(w, w.obj(2), "near", ("stool",)) and not clause_holds(
        w, w.obj(2), "next_to", ("table",)
    )
    assert _unique_with_distractors(w, w.obj(1), clauses) == (2,)
    # a second chair that satisfies everything makes the description ambiguous
    w2 = box_world(
        [
            *[
                (
                    o.category,
                    (o.box.xmin, o.box.ymin, o.box.zmin, o.box.xmax, o.box.ymax, o.box.zmax),
                )
                for o in w.objects
            ],
            ("table", (6.0, 6.7, 0, 7.5, 7.2, 0.75)),
        ]
    )
    assert _unique_with_distractors(w2, w2.obj(1), clauses) is None
