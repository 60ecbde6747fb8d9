"""``inspect --timeline`` says what each named instance is made of and why (association)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from corelnav.cli import main


@pytest.fixture(scope="module")
def run_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("m")
    res = CliRunner().invoke(main, ["episodes", "--suite", "mixed", "--episodes", "1", "--seed", "3", "--embedder", "hash", "--out", str(d)])
    assert res.exit_code == 0, res.output
    (mission,) = sorted(d.glob("*.json"))
    log = d / "run.mcap"
    res = CliRunner().invoke(main, ["run", str(mission), "--out", str(log), "--ticks", "80"])
    assert res.exit_code == 0, res.output
    return log


def test_timeline_json_tells_each_named_instances_tracks_and_why(run_log: Path) -> None:
    info = json.loads(CliRunner().invoke(main, ["inspect", str(run_log), "--timeline", "--json"]).output)
    named = {str(st["instance"]) for steps in info["timelines"].values() for st in steps}
    assert named and set(info["instances"]) == named
    for story in info["instances"].values():
        assert story["sources"] and all(s["robot"] in ("r0", "r1") for s in story["sources"])
        assert story["why"][0]["how"] == "new" or story["merged"]
        assert story["category"] in story["votes"]


def test_timeline_text_prints_the_provenance(run_log: Path) -> None:
    out = CliRunner().invoke(main, ["inspect", str(run_log), "--timeline"]).output
    assert "instances named above" in out and "tracks: r" in out and ": new" in out
    plain = CliRunner().invoke(main, ["inspect", str(run_log), "--json"]).output
    assert "instances" not in json.loads(plain)  # only with --timeline (it folds the log)


def test_rescore_scores_the_run_with_this_version_instead_of_the_recorded_score(run_log: Path, tmp_path: Path) -> None:
    """A log keeps the score its run recorded; after a scoring fix ``--rescore`` reads it anew."""
    from engine.events.log import LogWriter, read_log
    from engine.events.types import MissionEnded

    events, _ = read_log(run_log)
    end = events[-1]
    assert isinstance(end, MissionEnded)
    fresh = json.loads(CliRunner().invoke(main, ["inspect", str(run_log), "--json"]).output)["outcome"]["score"]
    stale = json.loads(json.dumps(end.outcome))
    for t in stale["score"]["tasks"].values():
        t["success"], t["reason"] = False, "a reason an older scorer gave"
    old_log = tmp_path / "old.mcap"
    with LogWriter(old_log) as w:
        for e in (*events[:-1], end.model_copy(update={"outcome": stale})):
            w.append(e)
    recorded = json.loads(CliRunner().invoke(main, ["inspect", str(old_log), "--json"]).output)["outcome"]
    assert "rescored" not in recorded and all(t["reason"] == "a reason an older scorer gave" for t in recorded["score"]["tasks"].values())
    res = CliRunner().invoke(main, ["inspect", str(old_log), "--json", "--rescore"])
    assert res.exit_code == 0, res.output
    again = json.loads(res.output)["outcome"]
    assert again["rescored"] is True
    assert {k: (t["success"], t["reason"]) for k, t in again["score"]["tasks"].items()} == {
        k: (t["success"], t["reason"]) for k, t in fresh["tasks"].items()
    }
    text = CliRunner().invoke(main, ["inspect", str(old_log), "--rescore"]).output
    assert "scored by this version's scorer" in text and "a reason an older scorer gave" not in text
