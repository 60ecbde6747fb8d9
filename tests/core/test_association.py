"""Association: detections without shared ids become one instance per physical object.

Specifications (issue 16): two robots seeing one object under different local ids make
one instance; a track switch makes no second instance; two same-category objects 0.5 m
apart stay two; a mislabelled first sighting is outvoted; a tracker id reused for a far
object makes a new instance; instances that turn out to overlap are merged and every
reference to the merged-away id is renamed; the result never depends on detection
order, process or hash seed; the reducers stay pure.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from assoc_scene import frame, started
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from engine.events.base import Pose
from engine.events.types import FrameObserved, TaskSpec, TasksRegistered
from engine.hashing import state_hash
from engine.reducers import fold, reduce
from engine.reducers.association import (
    merge_now,
    overlap,
    robust_bounds,
    surface_bounds,
    voxel_keys,
)
from engine.reducers.rules import rules_from_policy
from engine.reducers.state import Hypothesis, InstanceRecord, MissionState

BED = (3.0, -0.8, 0.0, 5.0, 0.8, 0.6)
SOFA_A = (3.0, -1.7, 0.0, 3.8, -0.9, 0.8)
SOFA_B = (3.0, -0.4, 0.0, 3.8, 0.4, 0.8)  # 0.5 m beside SOFA_A


def _every(s: MissionState) -> dict[int, InstanceRecord]:
    """``I_t`` and the tentative instances (one view makes an instance tentative)."""
    return {**s.instances, **s.tentative}


def _categories(s: MissionState) -> list[str]:
    return sorted(i.category for i in _every(s).values())


def test_two_robots_seeing_one_object_under_different_local_ids_make_one_instance() -> None:
    s = started()
    s = reduce(s, frame("r0", Pose(x=0.0, y=0.0), [(5, "bed", BED)]))
    s = reduce(s, frame("r1", Pose(x=0.0, y=1.0, yaw=-0.3), [(41, "bed", BED)]))
    assert len(s.instances) == 1
    (inst,) = s.instances.values()
    assert inst.observers == {"r0", "r1"}
    assert {(r, lid) for r, lid, _f, _l in inst.sources} == {("r0", 5), ("r1", 41)}
    assert inst.id == 1 and s.next_instance == 2  # the engine's id, not a detector's


def test_a_track_switch_makes_no_second_instance() -> None:
    s = started()
    s = reduce(s, frame("r0", Pose(x=0.0, y=0.0), [(5, "bed", BED)], tick=0))
    s = reduce(s, frame("r0", Pose(x=0.5, y=0.0), [(6, "bed", BED)], tick=1))  # tracker gave a new id
    assert len(s.instances) == 1
    (inst,) = s.instances.values()
    assert {lid for _r, lid, _f, _l in inst.sources} == {5, 6}
    assert any("overlap" in why for _t, _r, lid, why in inst.why if lid == 6)


def test_two_same_category_objects_half_a_metre_apart_stay_two() -> None:
    s = started()
    s = reduce(s, frame("r0", Pose(x=0.0, y=-0.6), [(1, "sofa", SOFA_A), (2, "sofa", SOFA_B)], tick=0))
    s = reduce(s, frame("r1", Pose(x=0.2, y=-0.4), [(7, "sofa", SOFA_A), (8, "sofa", SOFA_B)], tick=0))
    assert _categories(s) == ["sofa", "sofa"]
    s = merge_now(s, 10)
    assert len(s.instances) == 2


def test_a_mislabelled_first_sighting_is_corrected_by_later_votes() -> None:
    """An armchair first detected as a sofa (a look-alike) is an armchair after later views."""
    s = started()
    s = reduce(s, frame("r0", Pose(x=0.0, y=0.0), [(5, "sofa", SOFA_A)], tick=0, score=0.4))
    assert _categories(s) == ["sofa"]
    for t in range(1, 4):
        s = reduce(s, frame("r1", Pose(x=0.1 * t, y=-0.5), [(20 + t, "armchair", SOFA_A)], tick=t, score=0.8))
    (inst,) = s.instances.values()
    assert inst.category == "armchair"
    assert dict(inst.votes)["sofa"] == 0.4 and dict(inst.votes)["armchair"] > 2.0


def test_an_unlike_label_on_the_same_spot_is_another_instance() -> None:
    """A lamp standing where a bed was seen is not absorbed by the bed (labels unlike)."""
    s = started()
    s = reduce(s, frame("r0", Pose(x=0.0, y=0.0), [(5, "bed", BED)], tick=0))
    s = reduce(s, frame("r1", Pose(x=0.0, y=0.2), [(9, "oven", BED)], tick=0))
    assert _categories(s) == ["bed", "oven"]


def test_a_reused_tracker_id_on_a_far_object_makes_a_new_instance() -> None:
    s = started()
    s = reduce(s, frame("r0", Pose(x=0.0, y=0.0), [(5, "sofa", SOFA_A)], tick=0))
    far = (3.0, 3.0, 0.0, 3.8, 3.8, 0.8)
    s = reduce(s, frame("r0", Pose(x=0.0, y=3.4), [(5, "sofa", far)], tick=1))
    assert len(_every(s)) == 2


def test_overlapping_instances_are_merged_and_references_renamed() -> None:
    """Two robots first see disjoint ends of a long bed (two instances); a later view of
    the whole bed joins one of them; the merge pass makes them one and renames the
    hypothesis and the task that named the other id."""
    s = started()
    left = (3.0, -1.5, 0.0, 5.0, -0.4, 0.6)
    right = (3.0, 0.4, 0.0, 5.0, 1.5, 0.6)
    s = reduce(s, frame("r0", Pose(x=0.0, y=-1.0), [(1, "bed", left)], tick=0))
    s = reduce(s, frame("r1", Pose(x=0.0, y=1.0), [(2, "bed", right)], tick=0))
    s = reduce(s, frame("r1", Pose(x=0.1, y=1.0), [(2, "bed", right)], tick=1))  # #2 confirmed, #1 tentative
    assert sorted(s.instances) == [2] and sorted(s.tentative) == [1]
    s = reduce(s, TasksRegistered(tasks=(TaskSpec(id="t0", text="a bed", target="bed"),)))
    s = replace(s, hypotheses=(Hypothesis(task="t0", target_id=2, nodes=(0,)),))
    s = reduce(s, frame("r0", Pose(x=0.0, y=0.0), [(3, "bed", (3.0, -1.5, 0.0, 5.0, 1.5, 0.6))], tick=2))
    before = len(_every(s))
    s = merge_now(s, 10)
    assert len(_every(s)) < before
    # the survivor is the lower id (#1, tentative before) and is confirmed: it absorbed #2
    assert sorted(s.instances) == [1] and not s.tentative
    assert all(h.target_id == 1 for h in s.hypotheses)
    assert 2 in s.instances[1].merged
    assert all(g in s.instances for g, _t in s.tracks.values())


def test_one_view_makes_a_tentative_instance_that_a_second_view_confirms() -> None:
    """A detector's false positive is one blob in one image: it must not reach ``I_t``."""
    s = reduce(started(), frame("r0", Pose(x=0.0, y=0.0), [(5, "bed", BED)], tick=0))
    assert not s.instances and sorted(s.tentative) == [1]
    s = reduce(s, frame("r0", Pose(x=0.2, y=0.0), [(5, "bed", BED)], tick=1))
    assert sorted(s.instances) == [1] and not s.tentative
    assert any(why.startswith("confirmed: 2 views") for _t, _r, _l, why in s.instances[1].why)


def test_weak_detections_stay_tentative_until_their_scores_add_up() -> None:
    """``assoc_confirm_support``: two views of score 0.2 are not enough, a third of 0.2 is."""
    s = started()
    for t in range(2):
        s = reduce(s, frame("r0", Pose(x=0.1 * t, y=0.0), [(5, "bed", BED)], tick=t, score=0.2))
    assert not s.instances and s.tentative[1].n_obs == 2
    s = reduce(s, frame("r0", Pose(x=0.2, y=0.0), [(5, "bed", BED)], tick=2, score=0.2))
    assert sorted(s.instances) == [1]


def test_a_log_from_before_confirmation_folds_every_detection_at_once() -> None:
    """An older engine had no tentative stage: its logs (no ``assoc_confirm_*`` key) fold as it did."""
    old = rules_from_policy({"mapping": {"voxel_m": 0.05}})
    assert (old.assoc_confirm_obs, old.assoc_confirm_support) == (1, 0.0)
    s = reduce(replace(started(), rules=old), frame("r0", Pose(x=0.0, y=0.0), [(5, "bed", BED)], tick=0))
    assert sorted(s.instances) == [1] and not s.tentative


def test_overlap_counts_voxels_within_one_voxel() -> None:
    a = voxel_keys(np.array([[0.01, 0.01, 0.01], [0.06, 0.01, 0.01]], np.float32), 0.05)
    b = voxel_keys(np.array([[0.11, 0.01, 0.01]], np.float32), 0.05)  # neighbour of the second
    c = voxel_keys(np.array([[0.51, 0.01, 0.01]], np.float32), 0.05)
    assert overlap(a, b) == 0.5 and overlap(a, c) == 0.0


SCENE = [(1, "bed", BED), (2, "sofa", SOFA_A)]


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(order=st.permutations([0, 1]), lids=st.lists(st.integers(1, 60000), min_size=2, max_size=2, unique=True))
def test_association_depends_on_geometry_not_on_ids_or_order(order: list[int], lids: list[int]) -> None:
    """Other local ids and another detection order give the same instances (ids and all)."""
    base = started()
    ref = reduce(base, frame("r0", Pose(x=0.0, y=0.0), SCENE))
    ref = reduce(ref, frame("r1", Pose(x=0.0, y=0.5), SCENE))
    boxes = [(lids[i], SCENE[i][1], SCENE[i][2]) for i in order]
    f0 = frame("r0", Pose(x=0.0, y=0.0), boxes)
    f0 = f0.model_copy(update={"detections": tuple(reversed(f0.detections))})
    other = reduce(reduce(base, f0), frame("r1", Pose(x=0.0, y=0.5), SCENE))
    key = lambda s: sorted((i.id, i.category, i.points.tobytes()) for i in s.instances.values())  # noqa: E731
    assert key(other) == key(ref)


def test_the_reducer_does_not_mutate_its_input() -> None:
    s = reduce(started(), frame("r0", Pose(x=0.0, y=0.0), SCENE))
    h = state_hash(s)
    reduce(s, frame("r1", Pose(x=0.0, y=0.5), [(3, "bed", BED)], tick=1))
    merge_now(s, 10)
    assert state_hash(s) == h
    assert all(not i.points.flags.writeable for i in s.instances.values())


def test_association_is_identical_across_processes_and_hash_seeds() -> None:
    code = (
        "import sys; sys.path.insert(0, 'tests/core')\n"
        "from assoc_scene import frame, started\n"
        "from engine.events.base import Pose\n"
        "from engine.hashing import state_hash\n"
        "from engine.reducers import reduce\n"
        "from test_association import SCENE\n"
        "s = started()\n"
        "for t in range(3):\n"
        "    s = reduce(s, frame('r0', Pose(x=0.1 * t, y=0.0), SCENE, tick=t))\n"
        "    s = reduce(s, frame('r1', Pose(x=0.0, y=0.5 - 0.1 * t), [(9 + t, c, b) for _l, c, b in SCENE], tick=t))\n"
        "print(state_hash(s))\n"
    )
    root = Path(__file__).resolve().parents[2]
    outs = set()
    for seed in ("0", "1", "12345"):
        env = {"PYTHONHASHSEED": seed, "PATH": "/usr/bin:/bin"}
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, env=env, timeout=120)
        assert p.returncode == 0, p.stderr
        outs.add(p.stdout.strip())
    assert len(outs) == 1


def test_fold_of_frames_is_the_same_as_reducing_one_by_one() -> None:
    events = [frame("r0", Pose(x=0.0, y=0.0), SCENE, tick=0), frame("r1", Pose(x=0.0, y=0.5), SCENE, tick=0)]
    assert state_hash(fold(events, started())) == state_hash(reduce(reduce(started(), events[0]), events[1]))


def test_robust_bounds_leave_out_stray_voxels_but_never_an_objects_own_faces() -> None:
    """``mapping.assoc_trim``: per axis the k-th extreme voxel centres, k = floor(trim * K)."""
    g = np.arange(0.025, 1.0, 0.05)
    face = np.array([(x, y, 0.025) for x in g for y in g], np.float32)  # a 1 m x 1 m slab: 400 voxels
    strays = np.array([(1.6, 0.5, 0.025), (0.5, -0.7, 0.025), (0.5, 0.5, 0.925)], np.float32)
    pts = np.concatenate([face, strays])
    assert surface_bounds(face, 0.05) == robust_bounds(face, 0.05, 0.02)  # dense faces stay in
    lo_x, lo_y, _z0, hi_x, hi_y, hi_z = robust_bounds(pts, 0.05, 0.02)
    assert (lo_x, lo_y, hi_x, hi_y, hi_z) == pytest.approx((0.0, 0.0, 1.0, 1.0, 0.05), abs=1e-6)
    assert surface_bounds(pts, 0.05)[3] > 1.6  # what an untrimmed box spans
    assert robust_bounds(pts[:40], 0.05, 0.02) == surface_bounds(pts[:40], 0.05)  # too few voxels to trim
    assert robust_bounds(pts, 0.05, 0.0) == surface_bounds(pts, 0.05)


def _bleeding_frame(robot: str, pose: Pose, tick: int, bleed: bool = True) -> FrameObserved:
    """The bed, its mask bleeding onto a thin post beside its near corner, at the bed's depth."""
    post = (3.0, 0.85, 0.0, 3.05, 0.9, 0.25)
    ev = frame(robot, pose, [(5, "bed", BED), (9, "post", post)] if bleed else [(5, "bed", BED)], tick=tick)
    mask = np.where(ev.mask == 9, np.uint16(5), ev.mask)
    return ev.model_copy(update={"mask": mask, "detections": tuple(d for d in ev.detections if d.id == 5)})


def test_a_bleeding_mask_leaves_the_instance_box_and_footprint_on_the_object() -> None:
    """The box and ``core_points`` (footprints, verification evidence) leave out the bleed;
    ``points`` keeps it for association; a log from before trimming folds untrimmed."""
    s, clean = started(), started()
    for t in range(3):
        s = reduce(s, _bleeding_frame("r0", Pose(x=0.1 * t, y=0.0), t))
        clean = reduce(clean, _bleeding_frame("r0", Pose(x=0.1 * t, y=0.0), t, bleed=False))
    (inst,), (seen,) = s.instances.values(), clean.instances.values()
    assert float(inst.points[:, 1].max()) > BED[4]  # the bleed is in the cache ...
    assert inst.bbox == pytest.approx(seen.bbox, abs=1e-6)  # ... not in the box
    assert float(inst.core_points[:, 1].max()) < BED[4]
    assert rules_from_policy({"mapping": {"voxel_m": 0.05}}).assoc_trim == 0.0
    old = replace(started(), rules=replace(started().rules, assoc_trim=0.0))
    for t in range(3):
        old = reduce(old, _bleeding_frame("r0", Pose(x=0.1 * t, y=0.0), t))
    assert next(iter(old.instances.values())).bbox[4] > BED[4] + 0.05


# ----------------------------------------------------------------------------- merging under drift


def _slab(box: tuple[float, ...], step: float = 0.05) -> np.ndarray:
    """Voxel centres on the top face and the four sides of a box (what views of it leave)."""
    xs = np.arange(box[0] + step / 2, box[3], step)
    ys = np.arange(box[1] + step / 2, box[4], step)
    zs = np.arange(box[2] + step / 2, box[5], step)
    pts = {(x, y, zs[-1]) for x in xs for y in ys}
    pts |= {(x, y, z) for x in (xs[0], xs[-1]) for y in ys for z in zs}
    pts |= {(x, y, z) for y in (ys[0], ys[-1]) for x in xs for z in zs}
    return np.array(sorted(pts), np.float32)


def _record(iid: int, category: str, pts: np.ndarray) -> InstanceRecord:
    keys = voxel_keys(pts, 0.05)
    from engine.reducers.association import keys_to_points

    centres = keys_to_points(keys, 0.05)
    return InstanceRecord(id=iid, category=category, points=centres, n_obs=3, first_tick=0, last_tick=0,
                          observers=frozenset({"r0"}), bounds=surface_bounds(centres, 0.05), keys=keys, votes=((category, 2.0),))


def _merged(instances: list[InstanceRecord], **rules: float) -> list[int]:
    from engine.reducers.association import merge_pass

    out, _renamed = merge_pass({i.id: i for i in instances}, replace(started().rules, **rules), 10)  # type: ignore[arg-type]
    return sorted(out)


TABLE = (2.0, 0.0, 0.0, 3.2, 0.8, 0.75)


def test_two_views_of_one_table_apart_by_drift_merge_within_two_voxels() -> None:
    """Robot r1 saw the table 8 cm off (its drift): no voxel of its view is within one voxel
    of r0's, all are within two (``assoc_merge_reach``). A log from before folds with one."""
    a = _record(1, "table", _slab(TABLE))
    shifted = _slab(TABLE) + np.array([0.08, 0.08, 0.0], np.float32)
    b = _record(2, "table", shifted)
    assert overlap(b.keys, a.keys, 1) < 0.5 <= overlap(b.keys, a.keys, 2)  # type: ignore[arg-type]
    assert _merged([a, b]) == [1]
    assert _merged([a, b], assoc_merge_reach=1, assoc_merge_inside=0.0) == [1, 2]
    old = rules_from_policy({"mapping": {"voxel_m": 0.05}})
    assert (old.assoc_merge_reach, old.assoc_merge_inside) == (1, 0.0)


def test_a_fragment_inside_an_instances_box_merges_on_a_quarter_of_its_voxels() -> None:
    """A fragment 8 cm off, 25-50 % of its voxels near the table's (below
    ``assoc_merge_overlap``), 87 % of its box inside the table's: it merges, and it stays
    apart when less of its box than ``assoc_merge_inside`` would have to be inside."""
    from engine.reducers.association import box_inside

    a = _record(1, "table", _slab(TABLE))
    frag = _record(2, "table", _slab((2.4, 0.2, 0.0, 2.8, 0.6, 0.75)) + np.array([0.0, 0.0, 0.08], np.float32))
    ov = overlap(frag.keys, a.keys, 2)  # type: ignore[arg-type]
    assert 0.25 <= ov < 0.5
    assert frag.bounds is not None and a.bounds is not None
    assert box_inside(frag.bounds, a.bounds) == pytest.approx(0.867, abs=1e-3)
    assert _merged([a, frag]) == [1]
    assert _merged([a, frag], assoc_merge_inside=0.0) == [1, 2]
    assert _merged([a, frag], assoc_merge_inside=0.9) == [1, 2]
    assert _merged([a, frag], assoc_min_overlap=0.4) == [1, 2]  # the voxels must still meet


def test_two_stools_a_hand_apart_stay_two_under_the_wider_merge() -> None:
    """Same category, 15 cm apart: only their facing sides are within two voxels."""
    left = _record(1, "stool", _slab((2.0, 0.0, 0.0, 2.4, 0.4, 0.45)))
    right = _record(2, "stool", _slab((2.55, 0.0, 0.0, 2.95, 0.4, 0.45)))
    assert _merged([left, right]) == [1, 2]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    xs=st.lists(st.floats(2.0, 4.0), min_size=1, max_size=4),
    noise=st.integers(0, 2**31 - 1),
    bleed=st.booleans(),
)
def test_a_frames_views_are_each_detections_own_back_projection(xs: list[float], noise: int, bleed: bool) -> None:
    """``_views`` (one pass over the frame) gives each detection exactly the voxels that
    filtering its own pixels by depth (``_depth_inliers``) and voxelizing them gives."""
    from engine.reducers.association import _depth_inliers, _views, keys_to_points
    from engine.reducers.geometry import backproject

    boxes = [(i + 1, "box", (x, -1.5 + i * 0.8, 0.0, x + 0.5, -1.1 + i * 0.8, 0.4 + 0.1 * i)) for i, x in enumerate(xs)]
    f = frame("r0", Pose(x=0.0, y=0.0), boxes)
    rng = np.random.default_rng(noise)
    depth = f.depth.astype(np.int64) + rng.integers(-40, 40, f.depth.shape) * (f.depth > 0)
    mask = f.mask.copy()
    if bleed:  # a few background pixels carry the first box's id
        mask[rng.integers(0, mask.shape[0], 30), rng.integers(0, mask.shape[1], 30)] = 1
    depth = np.clip(depth, 0, 65535).astype(np.uint16)
    rules = started().rules
    views = _views(depth, mask, f.detections, f.camera, f.pose, rules) or []
    got = {lid: keys for _k, _c, lid, _n, _d, keys, _p, _b in views}
    for lid, _cat, _box in boxes:
        pts, pix = backproject(depth, f.camera, f.pose, mask=mask == lid, stride=rules.pixel_stride)
        if pts.shape[0] < rules.min_pixels:
            assert lid not in got
            continue
        keep = _depth_inliers(depth[pix[:, 0], pix[:, 1]].astype(np.float64) / 1000.0, rules)
        if int(keep.sum()) < rules.min_pixels:
            assert lid not in got
            continue
        want = voxel_keys(pts[keep], rules.voxel_m)
        assert np.array_equal(got[lid], want)
    for _k, _c, _lid, _n, _d, keys, pts_, box in views:
        assert np.array_equal(pts_, keys_to_points(keys, rules.voxel_m))
        assert box == surface_bounds(pts_, rules.voxel_m)  # the frame's one reduction, exactly


def test_every_instance_box_is_the_trimmed_box_of_its_own_points() -> None:
    """``bounds == robust_bounds(points)`` for every record association makes or joins.

    A view that adds no voxel keeps the record's box without recomputing it; that is
    only right while this holds. A bed whose mask bleeds (so trimming matters), seen
    again from where it was and from a little aside, by two robots.
    """
    s, shortcut = started(), 0
    for t in range(8):
        pose = Pose(x=0.1 * (t // 3), y=0.0)  # three views from each pose
        before = {i: r.bounds for i, r in _every(s).items()}
        s = reduce(s, _bleeding_frame("r0" if t % 2 else "r1", pose, t))
        shortcut += sum(1 for i, r in _every(s).items() if before.get(i) is r.bounds)
        for inst in _every(s).values():
            assert inst.bounds == robust_bounds(inst.points, s.rules.voxel_m, s.rules.assoc_trim)
            assert inst.bounds != surface_bounds(inst.points, s.rules.voxel_m)  # the bleed is trimmed
    assert shortcut >= 4  # views that added nothing kept their box
