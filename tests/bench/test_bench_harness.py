"""The bench harness: tables from the store, resumable, executor-independent digests."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from corelnav.bench import runner, store
from corelnav.bench.session import report_tables, run_bench
from corelnav.bench.tables import build_tables, overall_sr, paired_bootstrap
from corelnav.cli import main

ARGS = dict(suite="mixed", seed=5, ticks=20, embedder="hash", overrides={}, sizes=[None], scheduler=None)


def _bench(tmp_path: Path, methods: list[str], episodes: int, workers: int = 1, executor: str = "local", db: str | None = None) -> str:
    return run_bench(methods=methods, episodes=episodes, workers=workers, executor=executor, db=db or f"sqlite:///{tmp_path}/r.db",
                     logs_dir=str(tmp_path / "logs"), json_path=str(tmp_path / "t.json"), md_path=str(tmp_path / "t.md"), **ARGS)  # type: ignore[arg-type]


def _count(db: str) -> int:
    with Session(store.open_store(db)) as s:
        return int(s.scalar(select(func.count()).select_from(store.EpisodeRow)) or 0)


def test_bench_prints_table_ii_and_report_rebuilds_it_from_the_store(tmp_path: Path) -> None:
    md = _bench(tmp_path, ["corelnav", "embedding"], episodes=2)
    assert "Table II" in md and "| corelnav |" in md and "| embedding |" in md
    data = json.loads((tmp_path / "t.json").read_text())
    assert {e["method"] for e in data["episodes"]} == {"corelnav", "embedding"} and len(data["episodes"]) == 4
    assert all(Path(e["log_path"]).exists() for e in data["episodes"])
    again = report_tables(f"sqlite:///{tmp_path}/r.db", "mixed", ["corelnav", "embedding"], None, None)
    assert again == md
    res = CliRunner().invoke(main, ["report", "--db", f"sqlite:///{tmp_path}/r.db", "--suite", "mixed", "--methods", "corelnav,embedding"])
    assert res.exit_code == 0 and res.output.strip() == md.strip()


def test_a_resumed_bench_skips_stored_episodes_and_never_duplicates(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path}/r.db"
    _bench(tmp_path, ["corelnav"], episodes=1, db=db)
    assert _count(db) == 1
    _bench(tmp_path, ["corelnav"], episodes=2, db=db)
    assert _count(db) == 2
    _bench(tmp_path, ["corelnav"], episodes=2, db=db)
    assert _count(db) == 2


def test_local_pool_and_dask_give_identical_digests(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    a = tmp_path / "a"
    b = tmp_path / "b"
    a.mkdir()
    b.mkdir()
    _bench(a, ["corelnav"], episodes=2, workers=2, executor="local")
    _bench(b, ["corelnav"], episodes=2, workers=2, executor="dask")
    da = {(e["index"], e["method"]): e["digest"] for e in json.loads((a / "t.json").read_text())["episodes"]}
    db_ = {(e["index"], e["method"]): e["digest"] for e in json.loads((b / "t.json").read_text())["episodes"]}
    assert da == db_ and len(da) == 2 and all(da.values())


def test_a_failing_episode_is_recorded_and_the_run_goes_on(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = runner.mission_for

    def flaky(job: runner.Job):  # type: ignore[no-untyped-def]
        if job.index == 0:
            raise RuntimeError("world generator exploded")
        return real(job)

    # the session plans with the real generator; the episode run itself fails
    monkeypatch.setattr(runner, "mission_for", flaky)
    monkeypatch.setattr("corelnav.bench.session.mission_for", real)
    _bench(tmp_path, ["corelnav"], episodes=2)
    rows = store.load_episodes(store.open_store(f"sqlite:///{tmp_path}/r.db"))
    status = {r["index"]: r["status"] for r in rows}
    assert status == {0: "failed", 1: "ok"}
    assert "world generator exploded" in next(r["error"] for r in rows if r["index"] == 0)


def test_an_episode_is_stored_whole_or_not_at_all(tmp_path: Path) -> None:
    engine = store.open_store(f"sqlite:///{tmp_path}/r.db")
    run_id = store.new_run(engine, "mixed", ["corelnav"], 1, 0, "local", "")
    mid = store.method_id(engine, "corelnav", {"x": 1})
    bad = {"method": "corelnav", "suite": "mixed", "index": 0, "seed": 0, "n_robots": 2, "mission_name": "m", "mission_hash": "h",
           "status": "ok", "score": {"tasks": {"t0": {"relational": False, "success": True, "tick": 3},
                                              "t1": {"relational": True, "success": True, "tick": object()}}}}
    from sqlalchemy.exc import StatementError

    with pytest.raises(StatementError):
        store.store_episode(engine, run_id, mid, bad)  # the second subtask cannot be written
    assert store.load_episodes(engine) == []


def test_paired_bootstrap_brackets_a_known_difference() -> None:
    def ep(i: int, ok: bool, m: str) -> dict:
        return {"method": m, "suite": "s", "index": i, "seed": 0, "n_robots": 2, "mission_hash": str(i), "success": ok, "spl": 0.0,
                "tokens": 0, "region": "same", "status": "ok", "subtasks": []}

    a = [ep(i, i % 10 < 8, "a") for i in range(100)]
    b = [ep(i, i % 10 < 5, "b") for i in range(100)]
    ci = paired_bootstrap(a, b, overall_sr)
    assert ci is not None and ci["diff"] == pytest.approx(0.3)
    assert ci["lo"] < 0.3 < ci["hi"] and ci["lo"] > 0.15
    tables = build_tables(a + b, ["a", "b"])
    assert tables["table2"]["b"]["vs_ref"]["sr"]["diff"] == pytest.approx(-0.3)


def test_ctrl_c_leaves_whole_episodes_and_the_rerun_completes_without_duplicates(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys
    import time

    db = f"sqlite:///{tmp_path}/r.db"
    cmd = [sys.executable, "-m", "corelnav.cli", "bench", "--suite", "mixed", "--methods", "corelnav", "--episodes", "4", "--seed", "5",
           "--workers", "1", "--ticks", "30", "--embedder", "hash", "--db", db, "--logs", str(tmp_path / "logs")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None and _count(db) < 1:
            time.sleep(0.2)
        assert proc.poll() is None, "bench finished before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0 and "rerun the same command to resume" in err
    stored = store.load_episodes(store.open_store(db))
    assert 1 <= len(stored) < 4
    assert all(e["status"] == "ok" and len(e["subtasks"]) == 2 for e in stored)  # whole episodes only
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"resuming: {len(stored)} of 4" in done.stderr
    final = store.load_episodes(store.open_store(db))
    assert sorted(e["index"] for e in final) == [0, 1, 2, 3]


def test_team_size_sweep_tabulates_each_size(tmp_path: Path) -> None:
    md = run_bench(suite="four-task", methods=["corelnav"], episodes=1, seed=2, workers=1, executor="local", scheduler=None,
                   db=f"sqlite:///{tmp_path}/r.db", logs_dir=str(tmp_path / "logs"), sizes=[1, 3], ticks=10, embedder="hash",
                   overrides={}, json_path=str(tmp_path / "t.json"), md_path=None)
    assert "**Team size**" in md and "1 robots" in md and "3 robots" in md
    eps = json.loads((tmp_path / "t.json").read_text())["episodes"]
    assert sorted(e["n_robots"] for e in eps) == [1, 3]
    assert sorted(Path(e["log_path"]).parent.parent.name for e in eps) == ["r1", "r3"]
