"""Robust standardization (Sec. III-E), evidence E_n(h) and its aggregate (Eq. 6)."""

from __future__ import annotations

import base64
import math
from dataclasses import replace

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from verif_scene import box_points, inst, make_state, node

from engine.events.types import Clause, TaskSpec
from engine.policies.candidates import candidate_nodes, standardize
from engine.policies.config import VerifyConfig
from engine.policies.evidence import build_evidence, node_roi, render_evidence
from engine.policies.verification import request_payload

TASK = TaskSpec(id="t0", text="the bed near a lamp", target="bed", clauses=(Clause(rho="c0", predicate="near", supports=("lamp",)),))


def test_robust_z_on_hand_numbers() -> None:
    scores = {0: 0.1, 1: 0.2, 2: 0.3, 3: 0.9}
    st_ = standardize(scores, 1e-3)
    # q_0.30 of [0.1, 0.2, 0.3, 0.9] (linear) = 0.1 + 0.9 * 0.1 = 0.19
    assert math.isclose(st_.b, 0.19)
    # |s - b| = [0.09, 0.01, 0.11, 0.71] -> median 0.10 -> r = 0.14826
    assert math.isclose(st_.r, 0.14826)
    assert math.isclose(st_.z[3], 0.71 / 0.14826)
    assert math.isclose(st_.z[2], 0.11 / 0.14826)
    cands = candidate_nodes(scores, VerifyConfig(theta_s=0.25, theta_z=0.5))
    assert [c.node for c in cands] == [3, 2]  # s > 0.25 and z > 0.5, best first


def test_constant_scores_use_eps_and_give_no_candidates() -> None:
    st_ = standardize({0: 0.7, 1: 0.7}, 1e-3)
    assert st_.r == 1e-3 and st_.z == {0: 0.0, 1: 0.0}
    assert candidate_nodes({0: 0.7, 1: 0.7}, VerifyConfig()) == []


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=3, max_size=12),
    st.floats(0.5, 3.0),
    st.floats(-1.0, 1.0),
)
def test_z_is_invariant_to_affine_rescaling(values: list[float], a: float, c: float) -> None:
    scores = dict(enumerate(values))
    base = standardize(scores, 1e-12)
    if base.r <= 1e-9:
        return
    moved = standardize({k: a * v + c for k, v in scores.items()}, 1e-12)
    for k in scores:
        assert math.isclose(base.z[k], moved.z[k], rel_tol=1e-6, abs_tol=1e-6)


def scene():
    instances = [
        inst(10, "bed", (3.0, 3.0, 0.0, 4.0, 4.5, 0.6)),
        inst(1, "lamp", (4.3, 3.5, 0.0, 4.6, 3.8, 1.5)),
        inst(2, "chair", (0.2, 0.2, 0.0, 0.6, 0.6, 0.9)),  # far away: outside every ROI
        inst(3, "plant", (2.2, 3.4, 0.0, 2.5, 3.7, 0.8)),  # inside the ROI, not seen from node 0
    ]
    return make_state([TASK], instances, [node(0, 3.5, 6.5, {10, 1, 2}), node(1, 6.0, 3.7, {10})])


def test_roi_is_oriented_along_the_bearing_and_holds_the_target() -> None:
    s = scene()
    roi = node_roi(s.topology.node(0), (3.5, 3.75), 4.0)
    assert math.isclose(roi.yaw, -math.pi / 2, abs_tol=1e-3)
    assert roi.contains(np.array([[3.5, 3.75]]))[0]
    # 1.9 m beside the target along v is inside, 2.1 m is not
    assert roi.contains(np.array([[3.5 + 1.9, roi.cy]]))[0] and not roi.contains(np.array([[3.5 + 2.1, roi.cy]]))[0]


def test_single_node_evidence_rows() -> None:
    s = scene()
    ev = build_evidence(s, TASK, 10, (0,), False, 4.0)
    rows = {r["id"]: r for r in ev.rows}
    assert set(rows) == {10, 1}  # the chair is outside the ROI, the plant not in I_0
    assert rows[10]["target"] and not rows[1]["target"]
    # the rows box the surfaces: half a voxel beyond the points' centres (verify.surface_rows)
    assert rows[1]["z_range"] == [0.0, 1.5] and rows[1]["height"] == 1.5
    assert rows[10]["bbox"] == [3.0, 3.0, 0.0, 4.0, 4.5, 0.6]
    legacy = {r["id"]: r for r in build_evidence(s, TASK, 10, (0,), False, 4.0, surface_rows=False).rows}
    assert legacy[10]["bbox"] == [3.025, 3.025, 0.025, 3.975, 4.475, 0.575]  # how logs before it were verified


def test_lamp_on_a_nightstand_beside_the_bed_is_not_above_the_bed() -> None:
    """A bed 0.60 m high, a lamp on a 0.50 m nightstand beside it: ``under(bed, lamp)`` is false.

    The world's boxes give a gap of -0.10 m (beyond VERTICAL_TOL); boxes of voxel centres
    gave -0.05 m, exactly the tolerance, and the geometric verifier said YES at oracle.
    """
    from adapters.models.geometric import verify

    under = TaskSpec(id="t0", text="the bed under a lamp", target="bed", clauses=(Clause(rho="c0", predicate="under", supports=("lamp",)),))
    bed = inst(10, "bed", (3.0, 3.0, 0.0, 5.0, 4.5, 0.6))
    stand = inst(2, "nightstand", (5.0, 4.5, 0.0, 5.5, 5.0, 0.5))
    lamp = inst(1, "lamp", (5.1, 4.6, 0.5, 5.4, 4.9, 0.9))  # its grown footprint reaches over the bed's
    s = make_state([under], [bed, stand, lamp], [node(0, 4.0, 6.5, {10, 1, 2})])

    def answer(surface: bool) -> str:
        ev = build_evidence(s, under, 10, (0,), False, 4.0, surface_rows=surface)
        return str(verify(request_payload(s, ev, False, 64))["answer"])

    assert answer(True) == "NO"
    assert answer(False) == "YES"  # the old centres' boxes: the false YES


def test_a_lamp_standing_on_a_cabinet_is_above_it_although_its_boxes_meet_a_voxel_deep() -> None:
    """A lamp on a cabinet whose top points fall in the next voxel up: the rows meet 5 cm deep.

    Touching surfaces read a gap of 0 or -1 voxel (each bound can land in the next voxel),
    and -1 voxel is exactly ``VERTICAL_TOL``. The request states the rows' resolution
    (``verify.send_resolution``) and the geometric verifier allows half a voxel more: YES.
    Without it (logs recorded before) the verdict is NO, as it was in a realistic episode.
    """
    from adapters.models.geometric import verify

    under = TaskSpec(id="t0", text="the cabinet under a lamp", target="cabinet", clauses=(Clause(rho="c0", predicate="under", supports=("lamp",)),))
    above = TaskSpec(id="t1", text="the lamp above a cabinet", target="lamp", clauses=(Clause(rho="c0", predicate="above", supports=("cabinet",)),))
    on = TaskSpec(id="t2", text="the lamp on a cabinet", target="lamp", clauses=(Clause(rho="c0", predicate="on", supports=("cabinet",)),))
    # its top is 0.85 m; its top points fall in the voxel [0.85, 0.90) (depth noise). In
    # floats 0.85 - 0.90 is a hair below -0.05, so without the slack the test fails
    cabinet = inst(10, "cabinet", (3.0, 3.0, 0.0, 3.6, 3.5, 0.90))
    lamp = inst(1, "lamp", (3.1, 3.1, 0.85, 3.4, 3.4, 1.2))
    s = make_state([under, above, on], [cabinet, lamp], [node(0, 3.3, 5.5, {10, 1})])

    def answer(task: TaskSpec, target: int, send_resolution: bool) -> str:
        ev = build_evidence(s, task, target, (0,), False, 4.0)
        boxes = ev.boxes()
        assert math.isclose(boxes[1].zmin - boxes[10].zmax, -0.05, abs_tol=1e-9)  # one voxel deep
        return str(verify(request_payload(s, ev, False, 64, send_resolution))["answer"])

    assert answer(under, 10, True) == "YES"
    assert answer(above, 1, True) == "YES"
    assert answer(under, 10, False) == "NO"  # rounding at exactly -VERTICAL_TOL
    assert answer(on, 1, True) == "YES"
    assert request_payload(s, build_evidence(s, under, 10, (0,), False, 4.0), False, 64)["resolution_m"] == 0.05


def test_aggregate_uses_live_points_and_union_of_rois() -> None:
    s = scene()
    agg = build_evidence(s, TASK, 10, (0, 1), True, 4.0)
    assert {r["id"] for r in agg.rows} == {10, 1, 3}  # plant enters: P_live ∩ R_h, any observer
    # evidence observed after the nodes were made enters the aggregate
    # bounds=None: the record derives its box from the grown cache, as the reducers' records do
    grown = replace(s.instances[1], points=np.concatenate([s.instances[1].points, box_points(4.3, 3.5, 1.5, 4.6, 3.8, 1.9)]), bounds=None)
    s2 = replace(s, instances={**s.instances, 1: grown})
    agg2 = build_evidence(s2, TASK, 10, (0, 1), True, 4.0)
    lamp = next(r for r in agg2.rows if r["id"] == 1)
    assert lamp["z_range"][1] == 1.9


def test_evidence_and_render_are_deterministic() -> None:
    s = scene()
    a = build_evidence(s, TASK, 10, (0, 1), True, 4.0)
    b = build_evidence(s, TASK, 10, (0, 1), True, 4.0)
    assert a == b
    img1, img2 = render_evidence(s, a), render_evidence(s, b)
    assert img1.shape == (256, 256, 3) and img1.dtype == np.uint8
    assert np.array_equal(img1, img2)
    assert ((img1[:, :, 0] == 230) & (img1[:, :, 1] == 25)).any()  # the target is drawn red
    single = render_evidence(s, build_evidence(s, TASK, 10, (0,), False, 4.0))
    assert (single == 0).all(axis=2).mean() < 0.01  # a single ROI fills its own image (black = labels only)
    p1 = request_payload(s, a, True, 256)
    p2 = request_payload(s, b, True, 256)
    assert p1 == p2
    png = cv2.imdecode(np.frombuffer(base64.b64decode(p1["image_png_b64"]), np.uint8), cv2.IMREAD_COLOR)
    assert png is not None
    assert np.array_equal(png[:, :, ::-1], img1)
    assert set(p1) == {"task", "target_id", "instances", "roi", "aggregated", "resolution_m", "image_png_b64"}
    assert "resolution_m" not in request_payload(s, a, True, 256, send_resolution=False)  # as logs before it asked
    assert "image_png_b64" not in request_payload(s, a, False, 256)


def test_aggregate_region_is_the_union_of_every_nodes_roi() -> None:
    """Eq. 6: ``R_h = U_n ROI_n``. A box seen only inside node 1's region (outside node 0's)
    enters the aggregate; with node 0's region alone it would not."""
    s = scene()
    box = inst(4, "box", (5.7, 1.9, 0.0, 5.9, 2.1, 0.3))
    s = replace(s, instances={**s.instances, 4: box})
    r0 = node_roi(s.topology.node(0), (3.5, 3.75), 4.0)
    r1 = node_roi(s.topology.node(1), (3.5, 3.75), 4.0)
    centre = np.array([[5.8, 2.0]])
    assert not r0.contains(centre)[0] and r1.contains(centre)[0]
    agg = build_evidence(s, TASK, 10, (0, 1), True, 4.0)
    assert 4 in {r["id"] for r in agg.rows}
    assert 4 not in {r["id"] for r in build_evidence(s, TASK, 10, (0,), True, 4.0).rows}
    assert {roi.node for roi in agg.rois} == {0, 1}
