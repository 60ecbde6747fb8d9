"""What-if forks on the simulator: reproduce, diverge, replay (issue 7)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from corelnav.cli import main
from engine.events.log import log_digest, read_log
from engine.whatif import fork_info, fork_prefix


def _whatif(parent: Path, out: Path, *args: str) -> dict:
    res = CliRunner().invoke(main, ["whatif", str(parent), "--out", str(out), "--json", *args])
    assert res.exit_code == 0, res.output
    return json.loads(res.output.strip().splitlines()[-1])  # warnings (stderr) may come before


def test_fork_from_tick_0_with_the_logged_policy_is_the_original_run(parent: Path, tmp_path: Path) -> None:
    info = _whatif(parent, tmp_path / "f.mcap", "--from-tick", "0")
    assert info["digest"] == info["parent_digest"] == log_digest(read_log(parent)[0])
    assert info["first_difference"] is None


def test_fork_midway_with_the_logged_policy_is_the_original_run_too(parent: Path, tmp_path: Path) -> None:
    info = _whatif(parent, tmp_path / "f.mcap", "--from-tick", "20")
    assert info["digest"] == info["parent_digest"]


def test_an_altered_fork_diverges_names_the_decision_and_replays_cleanly(parent: Path, tmp_path: Path) -> None:
    out = tmp_path / "alt.mcap"
    info = _whatif(parent, out, "--from-tick", "10", "--set", "planning.node_spacing_m=0.6")
    assert info["digest"] != info["parent_digest"]
    diff = info["first_difference"]
    assert diff is not None and diff["tick_a"] >= 10 and diff["event_a"] is not None
    events, report = read_log(out)
    fork = fork_info(report.metadata)
    assert fork is not None and fork["from_tick"] == 10 and fork["parent_digest"] == info["parent_digest"]
    parent_events, _ = read_log(parent)
    n = len(fork_prefix(parent_events, 10))
    # the shared past is the parent's (MissionStarted differs: it names the fork's policy)
    assert log_digest(events[1:n]) == log_digest(parent_events[1:n])
    assert events[0].policy != parent_events[0].policy
    res = CliRunner().invoke(main, ["replay", str(out), "--check", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["divergence"] is None


def test_fork_beyond_the_log_is_bad_input(parent: Path, tmp_path: Path) -> None:
    res = CliRunner().invoke(main, ["whatif", str(parent), "--from-tick", "999", "--out", str(tmp_path / "x.mcap")])
    assert res.exit_code == 2 and "999" in res.output


def test_diff_reports_identical_runs_and_timelines(parent: Path, tmp_path: Path) -> None:
    _whatif(parent, tmp_path / "same.mcap", "--from-tick", "0")
    res = CliRunner().invoke(main, ["diff", str(parent), str(tmp_path / "same.mcap"), "--json"])
    info = json.loads(res.output)
    assert info["digest_a"] == info["digest_b"] and info["first_difference"] is None
    assert info["timelines"]["a"] == info["timelines"]["b"]


# ----------------------------------------------------------------------------- fork start (issue 12)


def test_run_writes_snapshots_every_tenth_tick_and_one_at_the_end(parent: Path) -> None:
    from engine.events.rawlog import read_raw
    from engine.snapshots import SnapshotStore, raw_prefix_end, snapshot_dir

    raw = read_raw(parent)
    entries = sorted(SnapshotStore(snapshot_dir(parent)).entries(), key=lambda e: e.n)
    assert [e.tick for e in entries] == [10, 20, 30, 40, max(e.tick for e in read_log(parent)[0])]  # and the last tick
    assert [e.n for e in entries[:-1]] == [raw_prefix_end(raw, t) for t in (10, 20, 30, 40)]
    assert entries[-1].n == len(raw.messages)  # the whole run's digests: the parent digest without decoding


@pytest.mark.parametrize("tick", [1, 9, 10, 23, 40, 44])
def test_a_fork_at_any_tick_starts_from_the_nearest_snapshot_and_is_the_original_run(parent: Path, tmp_path: Path,
                                                                                      tick: int) -> None:
    info = _whatif(parent, tmp_path / "f.mcap", "--from-tick", str(tick))
    assert info["digest"] == info["parent_digest"] == log_digest(read_log(parent)[0])
    assert info["first_difference"] is None
    timing = info["timing"]
    nearest = max((t for t in (10, 20, 30, 40) if t <= tick), default=None)
    assert timing["snapshot_tick"] == nearest
    # the simulator was restored there, not re-simulated from tick 0
    assert timing["resimulated_ticks"] == tick - (nearest or 0)
    assert timing["first_decision_s"] > 0


def test_the_fork_copies_the_parents_prefix_byte_for_byte(parent: Path, tmp_path: Path) -> None:
    from engine.events.rawlog import read_raw
    from engine.snapshots import raw_prefix_end

    out = tmp_path / "alt.mcap"
    _whatif(parent, out, "--from-tick", "27", "--set", "planning.node_spacing_m=0.6")
    p, f = read_raw(parent), read_raw(out)
    n = raw_prefix_end(p, 27)
    assert [m.data for m in f.messages[1:n]] == [m.data for m in p.messages[1:n]]
    assert [(m.log_time, m.publish_time, m.sequence) for m in f.messages[1:n]] == \
           [(m.log_time, m.publish_time, m.sequence) for m in p.messages[1:n]]
    # and the whole fork reads back intact, its digest that of its decoded content
    events, report = read_log(out)
    assert report.intact, report.integrity


def test_without_snapshots_a_fork_resimulates_and_leaves_snapshots_for_the_next(parent: Path, tmp_path: Path) -> None:
    import shutil

    from engine.snapshots import snapshot_dir

    copy = tmp_path / "bare.mcap"
    shutil.copy(parent, copy)
    assert not snapshot_dir(copy).exists()
    first = _whatif(copy, tmp_path / "a.mcap", "--from-tick", "33")
    assert first["timing"]["snapshot_tick"] is None and first["timing"]["resimulated_ticks"] == 33
    assert first["digest"] == first["parent_digest"]
    second = _whatif(copy, tmp_path / "b.mcap", "--from-tick", "33")
    assert second["timing"]["snapshot_tick"] == 30 and second["timing"]["resimulated_ticks"] == 3  # restored
    assert second["digest"] == first["digest"]


def test_an_adapter_record_of_another_version_falls_back_to_resimulating(parent: Path, tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    import adapters.sim.adapter as sim

    monkeypatch.setattr(sim, "SNAPSHOT_FORMAT", sim.SNAPSHOT_FORMAT + 1)
    info = _whatif(parent, tmp_path / "f.mcap", "--from-tick", "25")
    assert info["timing"]["resimulated_ticks"] == 25 and info["digest"] == info["parent_digest"]


def test_whatif_ticks_limits_the_continuation(parent: Path, tmp_path: Path) -> None:
    info = _whatif(parent, tmp_path / "f.mcap", "--from-tick", "12", "--ticks", "3")
    events, _ = read_log(tmp_path / "f.mcap")
    assert max(e.tick for e in events) == 15 and info["outcome"]["ticks"] == 15


def test_a_rerun_to_the_same_log_replaces_its_snapshots_and_none_can_be_asked_for(parent: Path, tmp_path: Path) -> None:
    from engine.events.log import read_log as _read
    from engine.snapshots import SnapshotStore, snapshot_dir

    mission = tmp_path / "m.json"
    mission.write_text(json.dumps(_read(parent)[0][0].mission))  # type: ignore[attr-defined]
    out = tmp_path / "r.mcap"
    for ticks in ("25", "12"):
        res = CliRunner().invoke(main, ["run", str(mission), "--out", str(out), "--ticks", ticks])
        assert res.exit_code == 0, res.output
    # the second run's only: ticks 10 and its end (the first run's 20 and 24 are gone)
    assert sorted(e.tick for e in SnapshotStore(snapshot_dir(out)).entries()) == [10, 11]
    bare = tmp_path / "bare.mcap"
    res = CliRunner().invoke(main, ["run", str(mission), "--out", str(bare), "--ticks", "12", "--snapshot-every", "0"])
    assert res.exit_code == 0 and not snapshot_dir(bare).exists()


def test_recorded_answers_are_decoded_only_when_a_fork_is_served_them(parent: Path) -> None:
    """The gateway indexes a log's answers by request key from their JSON; an answer is
    decoded (validated, vectors and all) only when served, and is then the logged event."""
    from engine.events.rawlog import read_raw
    from engine.events.types import ModelRequested, ModelResponded
    from engine.gateway import Gateway

    raw = read_raw(parent)
    answers = raw.recorded_answers()
    assert len(answers) == sum(m.type_name == "ModelResponded" for m in raw.messages) > 0
    gateway = Gateway([], mode="replay", recorded=answers)
    assert raw._decoded == {}  # indexing decoded nothing
    served = answers[-1]
    logged = served.answer()
    assert isinstance(logged, ModelResponded) and logged.key == served.key
    req = next(e for e in raw.where(["ModelRequested"]) if isinstance(e, ModelRequested) and e.key == served.key)
    decoded_before = set(raw._decoded)
    got = gateway.resolve(req, tick=req.tick)
    assert got.key == logged.key and got.payload == logged.payload and got.request_id == req.request_id
    # only that answer was decoded for the gateway (besides the requests read here)
    assert {i for i in set(raw._decoded) - decoded_before if raw.messages[i].type_name == "ModelResponded"} <= {served.index}
