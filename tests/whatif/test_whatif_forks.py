"""What-if forks on the simulator: reproduce, diverge, replay (issue 7)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from corelnav.cli import main
from engine.events.log import log_digest, read_log
from engine.whatif import fork_info, fork_prefix

TICKS = "45"


@pytest.fixture(scope="module")
def parent(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("whatif")
    res = CliRunner().invoke(main, ["episodes", "--suite", "mixed", "--episodes", "1", "--seed", "11", "--embedder", "hash", "--out", str(d)])
    assert res.exit_code == 0, res.output
    (mission,) = sorted(d.glob("*.json"))
    log = d / "parent.mcap"
    res = CliRunner().invoke(main, ["run", str(mission), "--out", str(log), "--ticks", TICKS])
    assert res.exit_code == 0, res.output
    return log


def _whatif(parent: Path, out: Path, *args: str) -> dict:
    res = CliRunner().invoke(main, ["whatif", str(parent), "--out", str(out), "--json", *args])
    assert res.exit_code == 0, res.output
    return json.loads(res.output)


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
