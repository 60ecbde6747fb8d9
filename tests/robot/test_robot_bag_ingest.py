"""A bag written with rosbags from a simulated run is ingested into an engine log that
``corelnav inspect`` and ``corelnav replay --check`` accept."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from adapters.robot.ingest import BagAdapter, BagError, bag_ticks, load_bag
from adapters.sim.episodes import generate_episode
from corelnav.ingest import ingest_bag, write_bag
from corelnav.providers import build_gateway
from engine.events.base import Event
from engine.events.codec import content_digest
from engine.events.log import read_log
from engine.events.types import (
    ActionExecuted,
    CommandIssued,
    FrameObserved,
    MissionStarted,
    PanoramaCaptured,
)
from engine.mission import Mission, save_mission
from engine.policies.presets import make_policy

pytest.importorskip("rosbags")


def _digest(e: Event) -> str:
    return str(content_digest(e.content()).hexdigest())


def _mission() -> Mission:
    m = generate_episode("objnav2", 1, 0)
    return m.model_copy(update={"models": m.models.model_copy(update={"embedder": "hash"}), "budget_ticks": 60})


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_from_a_sim_run_is_ingested_inspected_and_replayed(tmp_path: Path, storage: str) -> None:
    from corelnav.cli import main
    from corelnav.robot_commands import ingest as ingest_cmd

    mission = _mission()
    bag = tmp_path / "run_bag"
    sim = write_bag(mission, bag, make_policy("corelnav"), build_gateway(mission.models), ticks=40, storage=storage)  # type: ignore[arg-type]
    mfile = tmp_path / "mission.json"
    save_mission(mission, mfile)
    out = tmp_path / "ingested.mcap"
    res = CliRunner().invoke(ingest_cmd, [str(bag), "--mission", str(mfile), "--out", str(out), "--json"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    events, report = read_log(out)
    assert not report.truncated and isinstance(events[0], MissionStarted)
    frames = [e for e in events if isinstance(e, FrameObserved)]
    # one synchronized frame per robot and tick, exactly as many ticks as the simulated run
    assert len(frames) == 2 * (sim.ticks + 1)
    assert {e.source for e in frames} == {"robot:r0", "robot:r1"}
    assert frames[0].stamp_ns is not None and frames[0].stamp_ns > 10**18  # the bag's clock
    assert [e for e in events if isinstance(e, PanoramaCaptured)]
    moved = sum(e.distance for e in events if isinstance(e, ActionExecuted))
    assert moved > 1.0
    assert [e for e in events if isinstance(e, CommandIssued)], "open loop: the policy still decides"

    info = CliRunner().invoke(main, ["inspect", str(out), "--json"], catch_exceptions=False)
    assert info.exit_code == 0, info.output
    summary = json.loads(info.output)
    assert summary["events"] == len(events) and summary["truncated"] is False
    check = CliRunner().invoke(main, ["replay", str(out), "--check", "--json"], catch_exceptions=False)
    assert check.exit_code == 0, check.output
    assert json.loads(check.output)["divergence"] is None


def test_bag_observations_match_the_simulator(tmp_path: Path) -> None:
    from adapters.sim.adapter import SimAdapter

    mission = _mission()
    bag = tmp_path / "b"
    write_bag(mission, bag, make_policy("corelnav"), build_gateway(mission.models), ticks=3)
    first = next(iter(bag_ticks(bag, mission)))
    sim = SimAdapter().start(mission)
    for a, b in zip(sim, first, strict=True):
        assert isinstance(a, FrameObserved) and isinstance(b, FrameObserved)
        assert np.array_equal(a.depth, b.depth) and np.array_equal(a.mask, b.mask) and a.detections == b.detections


def test_a_bag_without_the_missions_topics_is_refused(tmp_path: Path) -> None:
    mission = _mission()
    bag = tmp_path / "b"
    write_bag(mission, bag, make_policy("corelnav"), build_gateway(mission.models), ticks=2)
    other = mission.model_copy(update={"bridge": {"robots": [{"id": "r0", "namespace": "x"}, {"id": "r1", "namespace": "y"}]}})
    with pytest.raises(BagError, match="no topic"):
        load_bag(bag, other)
    with pytest.raises(BagError, match="no topic"):
        ingest_bag(bag, other, tmp_path / "o.mcap")
    with pytest.raises(BagError, match="not found"):
        ingest_bag(tmp_path / "missing", mission, tmp_path / "o.mcap")
    assert not (tmp_path / "o.mcap").exists(), "a refused bag writes no log"


def test_a_bag_is_served_open_loop(tmp_path: Path) -> None:
    """The adapter layer only serves observations: commands are recorded as ignored, never acted on."""
    mission = _mission()
    bag = tmp_path / "b"
    sim = write_bag(mission, bag, make_policy("corelnav"), build_gateway(mission.models), ticks=3)
    adapter = load_bag(bag, mission)
    assert isinstance(adapter, BagAdapter) and adapter.n_ticks == sim.ticks + 1
    first = adapter.start(mission)
    assert [e.robot for e in first if isinstance(e, FrameObserved)] == ["r0", "r1"]
    stop = CommandIssued(robot="r0", kind="stop", tick=1)
    later = adapter.execute([stop], 1)
    assert adapter.ignored == [stop]
    expected = list(bag_ticks(bag, mission))[1]
    assert [_digest(e) for e in later] == [_digest(e) for e in expected]
    assert adapter.execute([], adapter.n_ticks) == []


def test_ingest_command_refuses_a_missing_bag_with_exit_2(tmp_path: Path) -> None:
    from corelnav.robot_commands import ingest as ingest_cmd

    mfile = tmp_path / "mission.json"
    save_mission(_mission(), mfile)
    out = tmp_path / "o.mcap"
    res = CliRunner().invoke(ingest_cmd, [str(tmp_path / "missing"), "--mission", str(mfile), "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert len(res.output.strip().splitlines()) == 1 and "missing: bag not found" in res.output
    assert not out.exists()


def test_two_robots_giving_one_object_different_ids_in_a_bag_make_one_instance(tmp_path: Path) -> None:
    """Each robot's detector numbers its own tracks: the bag's ids are per-robot local.

    The bag is recorded through the detector model (``oracle``: per-robot trackers, no
    other error), so no id in it is shared by the two robots; ingest associates by 3-D
    evidence, and every object both robots detected is one instance holding both robots'
    tracks."""
    from adapters.perception import PerceivedAdapter, PerceptionSpec
    from adapters.robot.bag import BagRecorder
    from adapters.robot.config import bridge_spec
    from adapters.sim.adapter import SimAdapter
    from adapters.sim.generate import generate_world
    from adapters.sim.metrics import MATCH_MIN, match_world
    from engine.runtime import run_mission

    mission = _mission()
    bag = tmp_path / "b"
    rec = BagRecorder(PerceivedAdapter(SimAdapter(), PerceptionSpec(profile="oracle")), bridge_spec(mission), bag)
    try:
        run_mission(mission, rec, make_policy("corelnav"), build_gateway(mission.models), out=None, ticks=12)
    finally:
        rec.close()
    local: dict[str, set[int]] = {"r0": set(), "r1": set()}
    for tick in bag_ticks(bag, mission):
        for e in tick:
            if isinstance(e, FrameObserved):
                local[e.robot] |= {d.id for d in e.detections}
            elif isinstance(e, PanoramaCaptured):
                local[e.robot] |= {d.id for v in e.views for d in v.detections}
    assert local["r0"] and local["r1"] and local["r0"].isdisjoint(local["r1"]), "the bag's ids are per robot"

    state = ingest_bag(bag, mission, tmp_path / "o.mcap").state
    world = generate_world(mission.seed)
    by_object: dict[int, list[int]] = {}
    for iid, inst in sorted(state.instances.items()):
        oid, ov = match_world(world, points=inst.points)
        if oid is not None and ov >= MATCH_MIN:
            by_object.setdefault(oid, []).append(iid)
    shared = [iid for iid, inst in sorted(state.instances.items()) if inst.observers == {"r0", "r1"}]
    assert len(shared) >= 3, "the robots start side by side: they see the same objects"
    for iid in shared:
        inst = state.instances[iid]
        assert {r for r, _lid, _f, _l in inst.sources} == {"r0", "r1"}
        oid, ov = match_world(world, points=inst.points)
        assert oid is not None and ov >= MATCH_MIN
        assert by_object[oid] == [iid], f"world object #{oid} is one instance, not {by_object[oid]}"


class _Mislabelling:
    """An adapter wrapper whose r0 detector says 'spaceship' at one tick (a bad message in the bag)."""

    def __init__(self, inner: object, tick: int):
        self.inner, self.name, self.tick = inner, "sim", tick

    def _bad(self, events: list[Event], tick: int) -> list[Event]:
        out = []
        for e in events:
            if tick == self.tick and isinstance(e, FrameObserved) and e.robot == "r0" and e.detections:
                d = e.detections[0]
                e = e.model_copy(update={"detections": (d.model_copy(update={"category": "spaceship"}), *e.detections[1:])})
            out.append(e)
        return out

    def start(self, mission: Mission) -> list[Event]:
        return self._bad(self.inner.start(mission), 0)  # type: ignore[attr-defined]

    def execute(self, commands: list[CommandIssued], tick: int) -> list[Event]:
        return self._bad(self.inner.execute(commands, tick), tick)  # type: ignore[attr-defined]

    def close(self) -> None:
        self.inner.close()  # type: ignore[attr-defined]


def test_a_bad_detections_message_in_a_bag_is_refused_by_topic_and_index_and_ingest_goes_on(tmp_path: Path) -> None:
    """Issue 16's bad input through ingest: the refusal is an ``ObservationRejected``
    event naming the topic and the message's index; every other frame is ingested, and
    ``inspect`` says what was refused."""
    from adapters.robot.bag import BagRecorder
    from adapters.robot.config import bridge_spec
    from adapters.sim.adapter import SimAdapter
    from corelnav.cli import main
    from engine.events.types import ObservationRejected
    from engine.runtime import run_mission

    mission = _mission()
    bag = tmp_path / "b"
    rec = BagRecorder(_Mislabelling(SimAdapter(), tick=3), bridge_spec(mission), bag)  # type: ignore[arg-type]
    try:
        run_mission(mission, rec, make_policy("corelnav"), build_gateway(mission.models), out=None, ticks=8)
    finally:
        rec.close()
    out = tmp_path / "o.mcap"
    res = ingest_bag(bag, mission, out)
    events, _ = read_log(out)
    (rej,) = [e for e in events if isinstance(e, ObservationRejected)]
    assert rej.robot == "r0" and rej.stream == "detections"
    assert "category 'spaceship'" in rej.reason and "not in the vocabulary" in rej.reason
    assert rej.where is not None and rej.where.startswith("/r0/") and "message #3" in rej.where
    assert res.state.robot("r0").rejected == 1
    frames = [e for e in events if isinstance(e, FrameObserved)]
    assert sum(1 for e in frames if e.robot == "r1") == res.ticks + 1  # r1 lost nothing
    assert not any(d.category == "spaceship" for e in frames for d in e.detections)
    info = CliRunner().invoke(main, ["inspect", str(out)], catch_exceptions=False).output
    assert "r0: 1 message(s) refused" in info and "message #3" in info
    summary = json.loads(CliRunner().invoke(main, ["inspect", str(out), "--json"], catch_exceptions=False).output)
    assert summary["rejected_observations"]["r0"]["count"] == 1
    check = CliRunner().invoke(main, ["replay", str(out), "--check", "--json"], catch_exceptions=False)
    assert check.exit_code == 0 and json.loads(check.output)["divergence"] is None
