"""The difficulty report (issue 13): how hard a suite's episodes are, and whether the
stored bench results tell methods apart (``corelnav episodes --stats``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from click.testing import CliRunner

from adapters.sim.episodes import generate_suite
from corelnav.bench import difficulty, store
from corelnav.bench.runner import code_version
from corelnav.cli import main


def _ep(method: str, index: int, success: bool, ticks: int, status: str = "ok", seed: int = 4, version: str = "v") -> dict[str, Any]:
    return {"method": method, "index": index, "seed": seed, "n_robots": 2, "status": status, "success": success, "ticks": ticks,
            "budget_ticks": 900, "code_version": version}


def test_suite_stats_are_the_missions_own_figures() -> None:
    missions = generate_suite("mixed-large", 3, seed=2)
    st = difficulty.suite_stats(missions)
    areas = [m.world["width"] * m.world["depth"] for m in missions if m.world]
    Ls = [m.ground_truth["L"] for m in missions if m.ground_truth]
    assert st["episodes"] == 3 and st["suite"] == "mixed-large" and st["budget_ticks"] == [900]
    assert st["area_m2"] == {"mean": sum(areas) / 3, "min": min(areas), "max": max(areas)}
    assert st["L_m"]["mean"] == sum(Ls) / 3
    cross = sum(m.ground_truth["region"] == "cross" for m in missions if m.ground_truth)
    assert st["cross_region"] == cross / 3
    assert st["object_goal_instances"]["max"] <= 2  # one object goal per episode, at most two instances


def test_sr_spread_ticks_and_failures() -> None:
    eps = [_ep("a", 0, True, 300), _ep("a", 1, True, 500), _ep("b", 0, False, 900), _ep("b", 1, True, 100, status="failed")]
    st = difficulty.method_stats(eps)
    assert st["methods"]["a"] == {"episodes": 2, "failed": 0, "sr": 1.0, "ticks_mean": 400.0, "budget_ticks": [900]}
    # a failed episode is a failure, and its ticks are not in the mean
    assert st["methods"]["b"]["sr"] == 0.0 and st["methods"]["b"]["failed"] == 1 and st["methods"]["b"]["ticks_mean"] == 900.0
    assert st["sr_spread"] == 1.0
    assert difficulty.method_stats(eps[:2])["sr_spread"] is None  # one method: nothing to spread


def test_only_the_generated_range_run_by_this_code_counts_the_newest_kept() -> None:
    eps = [_ep("a", 0, False, 10), _ep("a", 0, True, 20), _ep("a", 5, True, 30), _ep("a", 1, True, 40, seed=9),
           _ep("a", 1, True, 50, version="old")]
    kept = difficulty.latest(eps, seed=4, n=3, code_version="v")
    assert [(e["index"], e["ticks"]) for e in kept] == [(0, 20)]


def test_episodes_stats_reads_the_store(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path}/r.db"
    engine = store.open_store(db)
    run = store.new_run(engine, "relational-large", ["corelnav", "single-agent"], 2, 7, "local", "test")
    for method, wins in (("corelnav", (True, True)), ("single-agent", (False, True))):
        mid = store.method_id(engine, method, {"name": method})
        for i, ok in enumerate(wins):
            store.store_episode(engine, run, mid, {
                "method": method, "suite": "relational-large", "index": i, "seed": 7, "n_robots": 2, "mission_name": f"m{i}",
                "mission_hash": "h", "budget_ticks": 900, "code_version": code_version(), "status": "ok", "ticks": 400 + 100 * i,
                "score": {"success": ok, "tasks": {}},
            })
    res = CliRunner().invoke(main, ["episodes", "--suite", "relational-large", "--episodes", "2", "--seed", "7", "--stats", "--db", db])
    assert res.exit_code == 0, res.output
    assert "Difficulty — relational-large" in res.output and "SR spread between methods: 0.500" in res.output
    assert "| corelnav | 2 | 1.000 | 450.0 | 900 |" in res.output and "| single-agent | 2 | 0.500 | 450.0 | 900 |" in res.output
    other = CliRunner().invoke(main, ["episodes", "--suite", "relational-large", "--episodes", "2", "--seed", "8", "--stats", "--db", db])
    assert other.exit_code == 0 and "No stored bench episodes" in other.output
    bare = CliRunner().invoke(main, ["episodes", "--suite", "objnav2", "--episodes", "1"])
    assert bare.exit_code == 2 and "--out DIRECTORY" in bare.output
