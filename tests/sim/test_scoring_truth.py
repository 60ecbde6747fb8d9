"""Scoring under association: engine instances matched to world objects by geometry,
failure reasons, verdict truth and association quality (issue 16, part 4)."""

from __future__ import annotations

import re
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from sim_scenes import box_world

from adapters.sim.metrics import (
    MATCH_MIN,
    association_quality,
    match_world,
    score,
    verdict_truth,
)
from engine.diff import task_timeline
from engine.events.base import Pose
from engine.events.types import (
    ActionExecuted,
    TargetAssigned,
    TaskClosed,
    TaskSpec,
    VerificationJudged,
    Waypoint,
)
from engine.mission import Mission, RobotSpec
from engine.reducers.state import InstanceRecord, MissionState, frozen_array

BED = (4.0, 4.0, 0.0, 6.0, 6.0, 0.5)
PILLOW = (4.2, 4.8, 0.5, 4.6, 5.2, 0.65)  # on the bed, near its x = 4 edge
BED2 = (1.0, 8.0, 0.0, 2.5, 9.5, 0.5)
CHAIR = (8.0, 1.0, 0.0, 8.5, 1.5, 0.9)
# world ids: bed 1, pillow 2, bed 3 (the distractor), chair 4
W = box_world([("bed", BED), ("pillow", PILLOW), ("bed", BED2), ("chair", CHAIR)])
GT: dict[str, Any] = {
    "tasks": {
        "t0": {"instances": [1], "category": "bed", "relational": True, "support_kind": "one", "distractors": [3]},
        "t1": {"instances": [2], "category": "pillow", "relational": False, "support_kind": "none", "distractors": []},
    },
    "region": "same",
    "L": 6.0,
}
M = Mission(
    name="m",
    instruction="find the bed by the wall and a pillow",
    tasks=(TaskSpec(id="t0", text="the bed", target="bed"), TaskSpec(id="t1", text="a pillow", target="pillow")),
    robots=(RobotSpec(id="r0", start=Pose(x=1.0, y=1.0)), RobotSpec(id="r1", start=Pose(x=9.0, y=9.0))),
    world=W.to_dict(),
    ground_truth=GT,
)


def observed(box: tuple[float, ...], grow: float = 0.025) -> tuple[float, float, float, float, float, float]:
    """A box as the engine observes it: the voxel surfaces, half a voxel beyond the object."""
    return (box[0] - grow, box[1] - grow, box[2] - grow, box[3] + grow, box[4] + grow, box[5] + grow)


def surface_points(box: tuple[float, ...], step: float = 0.05) -> np.ndarray:
    """Voxel centres on the visible (top and side) surfaces of a box."""
    xs = np.arange(box[0] + step / 2, box[3], step)
    ys = np.arange(box[1] + step / 2, box[4], step)
    zs = np.arange(box[2] + step / 2, box[5], step)
    top = [(x, y, box[5] - step / 2) for x in xs for y in ys]
    sides = [(x, y, z) for z in zs for x in xs for y in (ys[0], ys[-1])] + [(x, y, z) for z in zs for y in ys for x in (xs[0], xs[-1])]
    return frozen_array(np.array(top + sides, np.float32))


def record(iid: int, category: str, points: np.ndarray) -> InstanceRecord:
    return InstanceRecord(id=iid, category=category, points=frozen_array(np.asarray(points, np.float32)), n_obs=1, first_tick=0,
                          last_tick=0, observers=frozenset({"r0"}))


def at(robot: str, tick: int, x: float, y: float) -> ActionExecuted:
    return ActionExecuted(robot=robot, action="forward", distance=0.25, pose_gt=Pose(x=x, y=y), tick=tick, source="sim")


# --------------------------------------------------------------------------- matching


def test_a_pillow_on_a_bed_matches_the_pillow_and_the_bed_the_bed() -> None:
    oid, ov = match_world(W, box=observed(PILLOW))
    assert oid == 2 and ov >= 0.8  # the lattice's bottom layer, below the pillow's bottom, is the bed's
    oid, ov = match_world(W, box=observed(BED))
    assert oid == 1 and ov >= MATCH_MIN
    oid, ov = match_world(W, points=surface_points(PILLOW))
    assert oid == 2 and ov == pytest.approx(1.0)  # its bottom is inside the bed's box too: the smaller box wins
    assert match_world(W, box=(6.8, 6.8, 0.0, 7.2, 7.2, 0.5)) == (None, 0.0)  # empty floor


def test_points_near_no_object_abstain_up_to_half_of_them() -> None:
    """A thin window seen through depth noise: its points spread into the room, yet they
    name no other object; an instance mostly off every object matches none."""
    wall = box_world([("window", (0.0, 1.0, 1.0, 0.06, 2.0, 2.0))])
    on = np.array([(0.03, y, z) for y in np.linspace(1.05, 1.95, 10) for z in np.linspace(1.05, 1.95, 6)], np.float32)
    off = on + np.array([0.3, 0.0, 0.0], np.float32)  # 0.27 m into the room: nearer no box than 0.15 m
    assert match_world(wall, points=np.concatenate([on, off[:40]])) == (1, 1.0)  # 40 of 100 abstain
    oid, ov = match_world(wall, points=np.concatenate([on[:20], off]))  # 20 on it, 60 off
    assert oid == 1 and ov == pytest.approx(20 / 40) and ov >= MATCH_MIN  # the boundary: a quarter of all points
    oid, ov = match_world(wall, points=np.concatenate([on[:19], off]))
    assert ov < MATCH_MIN  # fewer than a quarter of its points on the window: no match


def test_points_inside_two_boxes_go_to_the_smaller_one() -> None:
    shelf = box_world([("bookshelf", (0.0, 0.0, 0.0, 1.0, 0.4, 1.8)), ("book", (0.2, 0.1, 0.9, 0.4, 0.3, 1.1))])
    book = np.array([(x, y, z) for x in (0.25, 0.35) for y in (0.15, 0.25) for z in (0.95, 1.05)], np.float32)
    assert match_world(shelf, points=book) == (2, 1.0)  # the book, though every point is inside the shelf too
    assert match_world(shelf, box=(0.0, 0.0, 0.0, 1.0, 0.4, 1.8))[0] == 1


def test_matching_is_deterministic_on_ties() -> None:
    twins = box_world([("cup", (1.0, 1.0, 0.0, 1.2, 1.2, 0.2)), ("cup", (1.2, 1.0, 0.0, 1.4, 1.2, 0.2))])
    straddle = (1.1, 1.0, 0.0, 1.3, 1.2, 0.2)  # half in each
    assert match_world(twins, box=straddle)[0] == match_world(twins, box=straddle)[0] == 1  # the lower id


# --------------------------------------------------------------------------- success and reasons


def test_a_correct_close_succeeds_though_the_engine_id_is_not_the_world_id() -> None:
    ev = [
        at("r1", 1, 3.4, 5.0),  # 0.8 m from the pillow's footprint, beside the bed
        TaskClosed(task="t1", robot="r1", instance=903, target_box=observed(PILLOW), tick=1),
        at("r0", 2, 5.0, 3.5),
        TaskClosed(task="t0", robot="r0", instance=3, target_box=observed(BED), tick=2),  # id 3 is a world bed, but not this one
    ]
    s = score(M, ev)
    assert s["tasks"]["t1"]["success"] and s["tasks"]["t1"]["object"] == 2 and s["tasks"]["t1"]["instance"] == 903
    assert s["tasks"]["t0"]["success"] and s["tasks"]["t0"]["object"] == 1  # the box, not the id
    assert s["success"] and s["tasks"]["t1"]["reason"] is None
    # without a box the engine state says where instance 903 is
    st = replace(MissionState(), instances={903: record(903, "pillow", surface_points(PILLOW))})
    no_box = [at("r1", 1, 3.4, 5.0), TaskClosed(task="t1", robot="r1", instance=903, tick=1)]
    assert score(M, no_box, state=st)["tasks"]["t1"]["success"]
    assert score(M, no_box, state=st)["tasks"]["t1"]["match"]["by"] == "state"
    assert not score(M, no_box)["tasks"]["t1"]["success"]  # no geometry, and 903 is no world id
    # with a state, an engine id is never read as a world id: 2 is the pillow's world id
    lost = [at("r1", 1, 3.4, 5.0), TaskClosed(task="t1", robot="r1", instance=2, tick=1)]
    t = score(M, lost, state=MissionState())["tasks"]["t1"]
    assert not t["success"] and t["reason"] == "wrong instance: closed an instance the log has no geometry for"
    assert score(M, lost)["tasks"]["t1"]["success"]  # a hand-written list without geometry: ids are world ids


def test_a_wrong_instance_says_which_one_was_right() -> None:
    ev = [at("r0", 1, 1.75, 7.5), TaskClosed(task="t0", robot="r0", instance=17, target_box=observed(BED2), tick=1)]
    t = score(M, ev)["tasks"]["t0"]
    assert not t["success"] and t["object"] == 3
    assert t["reason"] == "wrong instance: closed the bed at (1.8, 8.8) [world #3], the right one is #1 at (5.0, 5.0), 5.0 m away"
    nothing = [at("r0", 1, 7.0, 7.0), TaskClosed(task="t0", robot="r0", instance=17, target_box=(6.8, 6.8, 0.0, 7.2, 7.2, 0.5), tick=1)]
    r = score(M, nothing)["tasks"]["t0"]["reason"]
    assert r.startswith("wrong instance: closed an instance at (7.0, 7.0) that matches no world object") and "#1 at (5.0, 5.0)" in r


def test_a_close_from_1_5_m_reads_both_distances() -> None:
    # the held-out failure: the right pillow, closed from 1.5 m; viewpoints 0.5 m nearer existed
    ev = [at("r1", 1, 2.7, 5.0), TaskClosed(task="t1", robot="r1", instance=5, target_box=observed(PILLOW), tick=1)]
    t = score(M, ev)["tasks"]["t1"]
    assert not t["success"] and t["object"] == 2
    assert t["reason"] == ("outside the success distance: 1.50 m from the pillow (needs ≤ 1.0 m); "
                           "the nearest success viewpoint is 0.50 m from where the robot stopped")


def test_no_line_of_sight_and_never_reached() -> None:
    from adapters.sim.world import Rect

    walled = M.model_copy(update={"world": box_world([("bed", BED), ("pillow", PILLOW), ("bed", BED2), ("chair", CHAIR)],
                                                     walls=[Rect(3.6, 0.0, 3.7, 7.0)]).to_dict()})
    ev = [at("r0", 1, 3.35, 5.0), TaskClosed(task="t0", robot="r0", instance=8, target_box=observed(BED), tick=1)]
    r = score(walled, ev)["tasks"]["t0"]["reason"]
    # the nearest viewpoint is past the wall and clear of the bed (x >= 3.88, beyond a bed
    # corner), 1.27 m away: not where the robot stands (no sight) nor in the 0.3 m slot
    # between wall and bed (too narrow for its radius)
    assert r == ("no line of sight from where it stopped (0.65 m from the bed, a wall in between); "
                 "the nearest success viewpoint is 1.27 m from where the robot stopped")
    never = [
        VerificationJudged(task="t1", target_id=5, nodes=(0,), answer="YES", gate=True, target_box=observed(PILLOW), tick=40),
        TargetAssigned(task="t1", robot="r1", instance=5, approach=Waypoint(x=3.5, y=5.0), cost=4.0, tick=41),
    ]
    s = score(M, never)
    assert s["tasks"]["t1"]["reason"] == "verified at tick 40, never reached (assigned to r1 at tick 41)"
    assert s["tasks"]["t0"]["reason"] == "never closed"
    wrong = [VerificationJudged(task="t0", target_id=6, nodes=(0,), answer="YES", gate=True, target_box=observed(BED2), tick=7)]
    assert score(M, wrong)["tasks"]["t0"]["reason"] == (
        "verified at tick 7, never reached (the verified instance is the bed [world #3], not a right one)")


def test_the_timeline_carries_the_reason_at_the_closing_line() -> None:
    ev = [at("r1", 1, 2.7, 5.0), TaskClosed(task="t1", robot="r1", instance=5, target_box=observed(PILLOW), tick=1, seq=1)]
    tl = task_timeline(ev, score(M, ev))
    (closing,) = [st for st in tl["t1"] if st["what"] == "closed"]
    assert closing["success"] is False and closing["reason"].startswith("outside the success distance: 1.50 m")
    assert "reason" not in task_timeline(ev)["t1"][0]  # without a score: what the engine did only


def test_inspect_prints_the_reason_next_to_failed(capsys: pytest.CaptureFixture[str]) -> None:
    from corelnav.cli import _print_outcome, _print_timelines

    ev = [at("r1", 1, 2.7, 5.0), TaskClosed(task="t1", robot="r1", instance=5, target_box=observed(PILLOW), tick=1, seq=1)]
    s = score(M, ev)
    _print_outcome({"tasks": {"t1": {"status": "closed", "closed_by": "r1", "tick": 1, "instance": 5}}, "score": s})
    out = capsys.readouterr().out
    assert "task t1: closed by r1 at tick 1 (instance 5)  FAILED: outside the success distance: 1.50 m from the pillow (needs ≤ 1.0 m)" in out
    _print_timelines(task_timeline(ev, s), s)
    lines = capsys.readouterr().out.splitlines()
    assert any("closed" in ln and "FAILED: outside the success distance" in ln for ln in lines)  # --timeline, at the closing
    assert any("FAILED" in ln and "never closed" in ln for ln in lines)  # t0, in the timeline although it has no step


# --------------------------------------------------------------------------- verdict truth


def test_every_verdict_is_compared_with_the_truth() -> None:
    def judged(answer: str, box: tuple[float, ...] | None, task: str = "t0", target: int = 50, **kw: object) -> VerificationJudged:
        return VerificationJudged(task=task, target_id=target, nodes=(0,), answer=answer, gate=True,
                                  target_box=box, tick=3, **kw)

    ev = [
        judged("YES", observed(BED)),  # right target, accepted
        judged("YES", observed(BED2)),  # the distractor accepted: a false positive
        judged("NO", observed(BED2)),  # the distractor rejected
        judged("NO", observed(BED2)),
        judged("NO", observed(BED)),  # the right one rejected
        judged("UNCERTAIN", observed(BED)),
        judged("YES", None, target=777),  # no box, no state, no such world id: unscored
        judged("UNCERTAIN", observed(BED), transport_failure=True),  # never answered
        judged("YES", observed(PILLOW), task="t1"),
    ]
    v = verdict_truth(W, GT["tasks"], ev)
    assert {k: v[k] for k in ("judged", "yes_true", "yes_false", "no_true", "no_false", "uncertain", "unscored", "transport_failures")} == {
        "judged": 8, "yes_true": 2, "yes_false": 1, "no_true": 2, "no_false": 1, "uncertain": 1, "unscored": 1, "transport_failures": 1}
    assert v["precision"] == pytest.approx(2 / 3)
    assert v["false_positive_rate"] == pytest.approx(1 / 3)
    assert [x["correct"] for x in v["verdicts"]] == [True, False, False, False, True, True, None, True]
    assert score(M, ev)["verification"]["yes_false"] == 1


# --------------------------------------------------------------------------- association quality


def test_association_precision_recall_and_duplicates() -> None:
    bed = surface_points(BED)
    half_a, half_b = bed[bed[:, 0] < 5.0], bed[bed[:, 0] >= 5.0]
    st = replace(MissionState(), instances={
        1: record(1, "bed", half_a),  # bed #1, seen as two instances: one duplicate
        2: record(2, "bed", half_b),
        3: record(3, "sofa", surface_points(CHAIR)),  # the chair, mislabelled: still the chair
        4: record(4, "table", surface_points((6.8, 6.8, 0.0, 7.2, 7.2, 0.5))),  # nothing there
        5: record(5, "bed", surface_points(BED2)[:4]),  # 4 points on bed #3: too few to score or to count as seen
        6: record(6, "pillow", surface_points(PILLOW)),
    }, tentative={
        7: record(7, "bed", surface_points(BED2)),  # bed #3 was detected, but never confirmed: not recalled
    })
    a = association_quality(W, st)
    assert (a["instances"], a["tentative"], a["evaluated"], a["matched"]) == (6, 1, 5, 4)
    assert a["precision"] == pytest.approx(4 / 5) and a["label_accuracy"] == pytest.approx(3 / 4)
    assert a["observed_objects"] == 4 and a["recalled"] == 3 and a["recall"] == pytest.approx(3 / 4)
    assert a["duplicates"] == 1 and a["duplicate_instances"] == 1 and a["duplicated"] == {"1": [1, 2]}
    assert a["unmatched"] == [4]
    assert score(M, [], state=st)["association"]["duplicates"] == 1
    assert score(M, [])["association"] is None  # no state, no association quality


def test_points_beyond_the_margin_do_not_count_as_seen() -> None:
    far = replace(MissionState(), instances={1: record(1, "bed", surface_points((6.6, 6.6, 0.0, 7.0, 7.0, 0.5)))})
    a = association_quality(W, far)
    assert a["observed_objects"] == 0 and a["recall"] is None and a["precision"] == 0.0


def test_the_reason_names_distances_to_the_centimetre() -> None:
    ev = [at("r0", 1, 5.0, 2.48), TaskClosed(task="t0", robot="r0", instance=2, target_box=observed(BED), tick=1)]
    r = score(M, ev)["tasks"]["t0"]["reason"]
    m = re.match(r"outside the success distance: ([\d.]+) m from the bed \(needs ≤ 1.0 m\); the nearest success viewpoint is ([\d.]+) m", r)
    assert m is not None and m.group(1) == "1.52" and m.group(2) == "0.52"
