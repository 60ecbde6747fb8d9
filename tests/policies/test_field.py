"""Eq. 2: instance descriptions, compatibility a_j, the field H_tau, proposal scores s_n."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.events.base import Pose
from engine.events.types import TaskSpec
from engine.policies.config import FieldConfig
from engine.policies.field import (
    compatibility,
    field_at,
    field_grid,
    field_texts,
    instance_description,
    proposal_scores,
)
from engine.reducers.state import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    InstanceRecord,
    MissionState,
    ModelCache,
    OccupancyMap,
    TaskState,
    Topology,
    TopoNode,
    frozen_array,
)

RES = 0.1


def inst(iid: int, cat: str, x: float, y: float) -> InstanceRecord:
    pts = np.array([[x - 0.1, y - 0.1, 0.2], [x + 0.1, y + 0.1, 0.6]], dtype=np.float32)
    return InstanceRecord(iid, cat, pts, 1, 0, 0, frozenset({"r0"}))


def vec(*v: float) -> np.ndarray:
    return np.array(v, dtype=np.float32)


def make_state(embed: bool = True) -> MissionState:
    g = np.full((50, 50), FREE, dtype=np.int8)
    g[:, 40:] = UNKNOWN
    g[20, 10] = OCCUPIED
    occ = OccupancyMap(0.0, 0.0, RES, frozen_array(g), frozen_array(np.zeros(g.shape, np.uint8)))
    instances = {1: inst(1, "bed", 1.0, 1.0), 2: inst(2, "lamp", 1.5, 1.0), 3: inst(3, "sofa", 3.5, 3.5)}
    node = TopoNode(0, "r0", 1, Pose(x=2.0, y=2.0), frozenset({1, 2}), ("bed", "lamp"), ((1, (0,)), (2, (30,))), "a place with bed, lamp")
    task = TaskState(TaskSpec(id="t0", text="find the bed near the lamp", target="bed"))
    emb: dict[str, np.ndarray] = {}
    if embed:
        emb = {
            "find the bed near the lamp": vec(1, 0, 0),
            "bed": vec(1, 0, 0),
            "bed near lamp": vec(1, 1, 0),
            "lamp near bed": vec(0, 1, 0),
            "sofa": vec(0, 0, 1),
            "a place with bed, lamp": vec(1, 0, 1),
        }
    return MissionState(occupancy=occ, instances=instances, topology=Topology(nodes=(node,)), tasks=(task,), models=ModelCache(embeddings=emb))


def test_instance_description_lists_nearby_categories() -> None:
    s = make_state()
    assert instance_description(s, 1, 2.0) == "bed near lamp"
    assert instance_description(s, 3, 2.0) == "sofa"
    assert instance_description(s, 1, 5.0) == "bed near lamp, sofa"


def test_instance_description_is_canonical_the_nearest_few_named_alphabetically() -> None:
    """Under a noisy detector neighbours shift every tick; every distinct ``d_j`` is one
    embedding request, so the text names the ``most`` nearest categories in a fixed order."""
    s = make_state()
    s = replace(s, instances={**s.instances, 2: replace(s.instances[2], category="tv")})  # the near lamp is a tv now
    assert instance_description(s, 1, 5.0) == "bed near sofa, tv"  # nearest first would read "tv, sofa"
    assert instance_description(s, 1, 5.0, most=1) == "bed near tv"  # the nearest one only
    assert instance_description(s, 1, 5.0, most=0) == "bed"


def test_field_texts_cover_every_needed_embedding() -> None:
    s = make_state()
    texts = field_texts(s)
    assert texts == ["find the bed near the lamp", "bed", "a place with bed, lamp", "bed near lamp", "lamp near bed", "sofa"]


def test_compatibility_is_eq2() -> None:
    s = make_state()
    cfg = FieldConfig(lambda_n=0.4, lambda_o=0.6)
    a = compatibility(s, s.tasks[0], cfg)
    cn = 1 / math.sqrt(2)  # cos((1,0,0), (1,0,1))
    assert math.isclose(a[1], 0.4 * cn + 0.6 * (1 / math.sqrt(2)))
    assert math.isclose(a[2], 0.4 * cn + 0.6 * 0.0)
    assert math.isclose(a[3], 0.0)  # in no node: lambda_o * cos = 0


def test_missing_embeddings_contribute_zero() -> None:
    s = make_state(embed=False)
    cfg = FieldConfig()
    assert all(v == 0.0 for v in compatibility(s, s.tasks[0], cfg).values())
    assert not field_grid(s, s.tasks[0], cfg).any()
    assert proposal_scores(s, s.tasks[0]) == {0: 0.0}


def test_field_peaks_at_relevant_instance_and_is_zero_off_free_space() -> None:
    s = make_state()
    cfg = FieldConfig(sigma=0.5)
    grid = field_grid(s, s.tasks[0], cfg)
    assert s.occupancy is not None
    unknown_or_occ = s.occupancy.grid != FREE
    assert not grid[unknown_or_occ].any()
    r, c = np.unravel_index(int(np.argmax(grid)), grid.shape)
    assert s.occupancy.to_cell(1.0, 1.0) == (r, c) or math.dist(s.occupancy.to_xy(int(r), int(c)), (1.0, 1.0)) < 0.15
    pts = np.array([[1.05, 1.05], [3.5, 3.5], [4.5, 1.0], [0.05, 1.05]])
    h = field_at(s, s.tasks[0], pts, cfg)
    a1 = compatibility(s, s.tasks[0], cfg)[1]
    assert math.isclose(h[0], a1, rel_tol=0.05)
    assert h[1] < 1e-6  # sofa: zero compatibility
    assert h[2] == 0.0  # unknown cell
    d2 = math.dist((0.05, 1.05), (1.0, 1.0)) ** 2
    assert math.isclose(h[3], a1 * math.exp(-d2 / (2 * 0.25)), rel_tol=1e-6)


def test_proposal_scores() -> None:
    s = make_state()
    assert math.isclose(proposal_scores(s, s.tasks[0])[0], 1 / math.sqrt(2))


def reference_descriptions(state: MissionState, radius: float, most: int) -> dict[int, str]:
    """``d_j`` one instance at a time: its neighbours within ``radius`` (centres, rounded to
    a micrometre) of other categories by (distance, name), the first ``most`` distinct names
    in alphabetical order."""
    out = {}
    for j, rec in state.instances.items():
        cj = rec.center
        near = sorted((round(math.hypot(o.center[0] - cj[0], o.center[1] - cj[1]), 6), o.category) for k, o in state.instances.items()
                      if k != j and o.category != rec.category and round(math.hypot(o.center[0] - cj[0], o.center[1] - cj[1]), 6) <= radius)
        names: list[str] = []
        for _, cat in near:
            if cat not in names and len(names) < most:
                names.append(cat)
        out[j] = f"{rec.category} near {', '.join(sorted(names))}" if names else rec.category
    return out


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 100_000), n=st.integers(0, 25), most=st.integers(0, 4))
def test_instance_descriptions_of_all_instances_at_once_are_each_ones_definition(seed: int, n: int, most: int) -> None:
    rng = np.random.default_rng(seed)
    cats = ["bed", "lamp", "sofa", "tv", "chair", "table"]
    # coarse positions, so that equal distances (and equal categories at them) are common
    pts = rng.integers(0, 8, size=(n, 2)) * 0.5
    instances = {int(k) + 3: inst(int(k) + 3, cats[int(rng.integers(0, len(cats)))], float(x), float(y)) for k, (x, y) in enumerate(pts)}
    s = replace(make_state(), instances=instances)
    from engine.policies.field import _describe

    assert _describe(s, 2.0, most) == reference_descriptions(s, 2.0, most)
