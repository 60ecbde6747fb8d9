"""The shared fold: one snapshot per tick, the same state as the engine's fold, statuses."""

from __future__ import annotations

from pathlib import Path

from corelnav.viz.timeline import Judgment, evidence_image, instance_status, snapshots, verify_roi
from engine.events.log import read_log
from engine.events.types import VerificationJudged
from engine.hashing import state_hash
from engine.reducers import fold


def test_one_snapshot_per_tick_and_the_last_is_the_full_fold(viz_log: Path) -> None:
    events, _ = read_log(viz_log)
    snaps = list(snapshots(events))
    assert [s.tick for s in snaps] == sorted({e.tick for e in events})
    assert state_hash(snaps[-1].state) == state_hash(fold(events))
    assert snaps[-1].ended is not None
    # latest frames are kept per robot, new ones only on their tick
    robots = {r.id for r in snaps[-1].state.robots}
    assert set(snaps[-1].frames) == robots
    assert sum(len(s.new_frames) for s in snaps) == sum(1 for e in events if type(e).__name__ == "FrameObserved")


def test_judgments_carry_the_state_they_were_made_on(viz_log: Path) -> None:
    events, _ = read_log(viz_log)
    judged = [e for e in events if isinstance(e, VerificationJudged)]
    assert judged, "the fixture episode must verify something"
    got: list[Judgment] = [j for s in snapshots(events) for j in s.judgments]
    assert [j.event.seq for j in got] == [e.seq for e in judged]
    for j in got:
        assert j.state.seq == j.event.seq - 1  # folded up to, not including, the judgment
    img = evidence_image(got[-1], verify_roi(events))
    assert img is not None and img.ndim == 3 and img.shape[2] == 3 and int(img.std()) > 0


def test_statuses_follow_the_hypotheses(viz_log: Path) -> None:
    events, _ = read_log(viz_log)
    seen: set[str] = set()
    for s in snapshots(events):
        status = instance_status(s.state)
        assert set(status) == set(s.state.instances)
        for h in s.state.hypotheses:
            if h.target_id in status:
                assert status[h.target_id] != "none"
        seen |= set(status.values())
    assert {"uncertain", "verified", "none"} <= seen


def test_a_judgment_of_robots_that_shared_nothing_is_drawn_from_the_judging_robots_own_view() -> None:
    import dataclasses

    from engine.events.types import RobotTurnBegan

    golden = Path(__file__).resolve().parents[1] / "golden" / "mixed-2-vln-game-dual.mcap"
    events, _ = read_log(golden)
    turns: dict[int, str] = {}
    turn = None
    for e in events:
        turn = e.robot if isinstance(e, RobotTurnBegan) else (None if type(e).__name__ == "PolicyInvoked" else turn)
        if isinstance(e, VerificationJudged):
            assert turn is not None
            turns[e.seq] = turn
    got = [j for s in snapshots(events) for j in s.judgments]
    assert got and all(j.robot == turns[j.event.seq] for j in got)
    for j in got:
        assert j.judged_on is j.state.view(j.robot or "")  # its own view, whose ids the judgment names
        if j.event.target_id in j.judged_on.instances:
            assert j.judged_on.instances[j.event.target_id].observers == {j.robot}
    asked = [j for j in got if j.image_png is not None]  # VLN-Game's top view, as the verifier got it
    assert asked
    redrawn = evidence_image(dataclasses.replace(asked[0], image_png=None), verify_roi(events))
    assert redrawn is not None and int(redrawn.std()) > 0
