"""The bench harness: tables from the store, resumable, executor-independent digests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from corelnav.bench import runner, store
from corelnav.bench.session import BenchResult, report_tables, run_bench
from corelnav.bench.tables import build_tables, overall_sr, paired_bootstrap, to_markdown
from corelnav.cli import main

ARGS = dict(suite="mixed", seed=5, ticks=20, embedder="hash", overrides={}, sizes=[None], scheduler=None)


def _bench(tmp_path: Path, methods: list[str], episodes: int, workers: int = 1, executor: str = "local", db: str | None = None) -> str:
    return run_bench(methods=methods, episodes=episodes, workers=workers, executor=executor, db=db or f"sqlite:///{tmp_path}/r.db",
                     logs_dir=str(tmp_path / "logs"), json_path=str(tmp_path / "t.json"), md_path=str(tmp_path / "t.md"), **ARGS).markdown  # type: ignore[arg-type]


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
    md = _bench(tmp_path, ["corelnav"], episodes=2)
    rows = store.load_episodes(store.open_store(f"sqlite:///{tmp_path}/r.db"))
    status = {r["index"]: r["status"] for r in rows}
    assert status == {0: "failed", 1: "ok"}
    assert "world generator exploded" in next(r["error"] for r in rows if r["index"] == 0)
    assert "| 2 (1 failed) |" in md
    summary = json.loads((tmp_path / "t.json").read_text())["summary"]
    assert (summary["episodes"], summary["ok"], summary["failed"]) == (2, 1, 1)
    # the failure is stored under the planned key: a rerun resumes it instead of adding another row
    _bench(tmp_path, ["corelnav"], episodes=2)
    assert _count(f"sqlite:///{tmp_path}/r.db") == 2


def test_an_episode_is_stored_whole_or_not_at_all(tmp_path: Path) -> None:
    engine = store.open_store(f"sqlite:///{tmp_path}/r.db")
    run_id = store.new_run(engine, "mixed", ["corelnav"], 1, 0, "local", "")
    mid = store.method_id(engine, "corelnav", {"x": 1})
    bad = {"method": "corelnav", "suite": "mixed", "index": 0, "seed": 0, "n_robots": 2, "mission_name": "m", "mission_hash": "h",
           "budget_ticks": 20, "code_version": "v", "status": "ok", "score": {"tasks": {"t0": {"relational": False, "success": True, "tick": 3},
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


@pytest.mark.parametrize("signum", ["SIGINT", "SIGTERM"])
def test_ctrl_c_leaves_whole_episodes_and_the_rerun_completes_without_duplicates(tmp_path: Path, signum: str) -> None:
    """Ctrl-C, or a ``kill`` (SIGTERM, as Ctrl-C: ``corelnav.errors.interruptible``)."""
    import signal
    import subprocess
    import sys
    import time

    db = f"sqlite:///{tmp_path}/r.db"
    cmd = [sys.executable, "-m", "corelnav.cli", "bench", "--suite", "mixed", "--methods", "corelnav", "--episodes", "4", "--seed", "5",
           "--workers", "1", "--ticks", "30", "--embedder", "hash", "--db", db, "--logs", str(tmp_path / "logs")]
    # Ctrl-C at a terminal: SIGINT at its default in the child, even where this suite runs
    # with it ignored (a background job of a shell without job control: `make test &`),
    # which Python would inherit and honour by never raising KeyboardInterrupt
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None and _count(db) < 1:
            time.sleep(0.2)
        assert proc.poll() is None, "bench finished before it could be interrupted"
        proc.send_signal(getattr(signal, signum))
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
                   overrides={}, json_path=str(tmp_path / "t.json"), md_path=None).markdown
    assert "**Team size**" in md and "1 robots" in md and "3 robots" in md
    eps = json.loads((tmp_path / "t.json").read_text())["episodes"]
    assert sorted(e["n_robots"] for e in eps) == [1, 3]
    assert sorted(Path(e["log_path"]).parent.parent.name for e in eps) == ["r1", "r3"]


# --------------------------------------------------------------------------- the episode key


def _run(tmp_path: Path, methods: list[str], **kw: object) -> BenchResult:
    args = {**ARGS, "episodes": 1, "workers": 1, "executor": "local", "db": f"sqlite:///{tmp_path}/r.db", "logs_dir": str(tmp_path / "logs"),
            "json_path": str(tmp_path / "t.json"), "md_path": None, **kw}
    return run_bench(methods=methods, **args)  # type: ignore[arg-type]


def _report(tmp_path: Path, *extra: str) -> str:
    res = CliRunner().invoke(main, ["report", "--db", f"sqlite:///{tmp_path}/r.db", *extra])
    assert res.exit_code == 0, res.output
    return res.output


def _table2_rows(md: str) -> list[str]:
    block = md.split("**Table II")[1].split("**Table I ")[0]
    return [line.split(" | ")[0].removeprefix("| ") for line in block.splitlines() if line.startswith("| ") and not line.startswith("| Method")]


def test_a_changed_set_runs_the_episode_again_and_report_shows_one_row_per_config(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path}/r.db"
    _run(tmp_path, ["corelnav"])
    assert _count(db) == 1
    again = _run(tmp_path, ["corelnav"], overrides={"joint.delta_h": "1"})
    assert _count(db) == 2 and again.ran == 1 and again.resumed == 0  # not served from the old config's row
    assert _table2_rows(again.markdown) == ["corelnav"]  # a bench tabulates what it was asked for
    rows = _table2_rows(_report(tmp_path))
    assert len(rows) == 2 and all(r.startswith("corelnav [cfg ") for r in rows)
    assert sum("joint.delta_h=1" in r for r in rows) == 1 and sum("joint.delta_h=2.0" in r for r in rows) == 1
    # the same --set again resumes
    assert _run(tmp_path, ["corelnav"], overrides={"joint.delta_h": "1"}).resumed == 1 and _count(db) == 2


def test_a_changed_tick_budget_runs_the_episode_again(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path}/r.db"
    _run(tmp_path, ["corelnav"], ticks=20)
    assert _run(tmp_path, ["corelnav"], ticks=20).ran == 0 and _count(db) == 1
    assert _run(tmp_path, ["corelnav"], ticks=25).ran == 1 and _count(db) == 2
    rows = {e["budget_ticks"] for e in store.load_episodes(store.open_store(db))}
    assert rows == {20, 25}
    assert sorted(_table2_rows(_report(tmp_path))) == ["corelnav [ticks 20]", "corelnav [ticks 25]"]


def test_the_tick_budget_in_the_key_is_the_one_the_episode_runs_under() -> None:
    from types import SimpleNamespace

    m = SimpleNamespace(budget_ticks=600)
    assert runner.budget_of(None, m) == runner.budget_of(600, m) == runner.budget_of(900, m) == 600
    assert runner.budget_of(20, m) == 20


def test_a_code_change_runs_the_episode_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    db = f"sqlite:///{tmp_path}/r.db"
    _run(tmp_path, ["corelnav"])
    this = runner.code_version()
    for target in ("corelnav.bench.runner.code_version", "corelnav.bench.session.code_version"):
        monkeypatch.setattr(target, lambda: "0.0.0+src.someoneelse")
    assert _run(tmp_path, ["corelnav"]).ran == 1 and _count(db) == 2
    assert {e["code_version"] for e in store.load_episodes(store.open_store(db))} == {this, "0.0.0+src.someoneelse"}
    rows = _table2_rows(_report(tmp_path))
    assert len(rows) == 2 and all(r.startswith("corelnav [code ") for r in rows)


def test_code_version_follows_the_source(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pkg = tmp_path / "corelnav_fake_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(runner, "_CODE_SOURCES", (("corelnav_fake_pkg", "."),))
    runner.code_version.cache_clear()
    try:
        before = runner.code_version()
        runner.code_version.cache_clear()
        assert runner.code_version() == before  # deterministic
        (pkg / "__init__.py").write_text("X = 2\n")
        runner.code_version.cache_clear()
        after = runner.code_version()
    finally:
        runner.code_version.cache_clear()
    assert after != before and before.startswith(runner.ENGINE_VERSION + "+src.")


def test_two_presets_with_one_config_are_two_methods(tmp_path: Path) -> None:
    res = _run(tmp_path, ["greedy", "corelnav"], overrides={"exploration.strategy": "greedy"})
    assert res.ran == 2 and _count(f"sqlite:///{tmp_path}/r.db") == 2
    assert _table2_rows(res.markdown) == ["greedy", "corelnav"]


def _ep(i: int, method: str, chash: str, ok: bool, ticks: int = 20, code: str = "v1") -> dict:
    return {"method": method, "config_hash": chash, "budget_ticks": ticks, "code_version": code, "suite": "s", "index": i, "seed": 0,
            "n_robots": 2, "mission_hash": str(i), "success": ok, "spl": float(ok), "tokens": 0, "region": "same", "status": "ok",
            "subtasks": []}


def test_two_configs_of_one_method_are_two_rows_never_averaged() -> None:
    h1, h2 = "3fa2" + "0" * 60, "9b1c" + "1" * 60
    configs = {h1: {"joint": {"delta_h": 2.0, "w_u": 1.0}}, h2: {"joint": {"delta_h": 1, "w_u": 1.0}}}
    eps = [_ep(i, "corelnav", h1, True) for i in range(4)] + [_ep(i, "corelnav", h2, False) for i in range(4)]
    eps += [_ep(i, "embedding", "e" * 64, i < 2) for i in range(4)]
    t = build_tables(eps, ["corelnav", "embedding"], configs)
    assert t["methods"] == ["corelnav [cfg 3fa2: joint.delta_h=2.0]", "corelnav [cfg 9b1c: joint.delta_h=1]", "embedding"]
    sr = {label: r["sr"] for label, r in t["table2"].items()}
    assert sr == {"corelnav [cfg 3fa2: joint.delta_h=2.0]": 1.0, "corelnav [cfg 9b1c: joint.delta_h=1]": 0.0, "embedding": 0.5}
    assert t["rows"]["corelnav [cfg 9b1c: joint.delta_h=1]"]["config_hash"] == h2
    assert t["table2"]["embedding"]["vs_ref"]["sr"]["diff"] == pytest.approx(-0.5)  # against the first row, not a blend
    md = to_markdown(t)
    assert "| corelnav [cfg 3fa2: joint.delta_h=2.0] |" in md and "| corelnav [cfg 9b1c: joint.delta_h=1] |" in md
    # one config per method: plain names; a tick budget that differs between rows is said
    assert build_tables([_ep(0, "a", h1, True), _ep(0, "b", h2, True)])["methods"] == ["a", "b"]
    assert build_tables([_ep(0, "a", h1, True, ticks=20), _ep(0, "b", h2, True, ticks=30)])["methods"] == ["a [ticks 20]", "b [ticks 30]"]


def test_paired_bootstrap_resamples_episodes_jointly() -> None:
    """One draw resamples the same episodes for both methods: perfectly paired results give a zero-width CI."""
    rng = np.random.default_rng(7)
    base = rng.random(200) < 0.5
    a = [_ep(i, "a", "a", bool(ok)) for i, ok in enumerate(base)]
    b = [_ep(i, "b", "b", bool(ok)) for i, ok in enumerate(base)]
    ci = paired_bootstrap(a, b, overall_sr)
    assert ci is not None and ci["diff"] == 0.0 and ci["lo"] == 0.0 and ci["hi"] == 0.0
    # a better on 20 episodes, never worse: every joint draw has a difference >= 0 (resampling
    # each method on its own would put about half the draws' mass of the noise below zero)
    better = base.copy()
    better[np.flatnonzero(~base)[:20]] = True
    a2 = [_ep(i, "a", "a", bool(ok)) for i, ok in enumerate(better)]
    ci = paired_bootstrap(a2, b, overall_sr)
    assert ci is not None and ci["diff"] == pytest.approx(0.1) and ci["lo"] > 0.0 and ci["hi"] - ci["lo"] < 0.1


# --------------------------------------------------------------------------- the store's layout


def _old_layout_store(path: Path) -> None:
    import sqlite3

    with sqlite3.connect(path) as c:  # the first layout: no store_meta, no budget or code version per episode
        c.execute("CREATE TABLE method_configs (id INTEGER PRIMARY KEY, name VARCHAR(64), config_hash VARCHAR(64) UNIQUE, config JSON)")
        c.execute("CREATE TABLE episodes (id INTEGER PRIMARY KEY, run_id INTEGER, method_id INTEGER, method VARCHAR(64), suite VARCHAR(64), "
                  "episode_index INTEGER, seed INTEGER, n_robots INTEGER, mission_hash VARCHAR(64), status VARCHAR(16))")
        c.execute("INSERT INTO episodes VALUES (1, 1, 1, 'corelnav', 'mixed', 0, 5, 2, 'h', 'ok')")


def test_a_store_of_the_old_layout_is_refused_with_exit_2_and_left_alone(tmp_path: Path) -> None:
    path = tmp_path / "old.db"
    _old_layout_store(path)
    before = path.read_bytes()
    with pytest.raises(store.StoreError, match="older corelnav.*use a new --db"):
        store.open_store(f"sqlite:///{path}")
    for cmd in (["bench", "--suite", "mixed", "--methods", "corelnav", "--episodes", "1", "--embedder", "hash", "--db", f"sqlite:///{path}",
                 "--logs", str(tmp_path / "logs")],
                ["report", "--db", f"sqlite:///{path}"]):
        res = CliRunner().invoke(main, cmd)
        assert res.exit_code == 2, res.output
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("corelnav: error: --db ") and "use a new --db" in lines[0]
    assert path.read_bytes() == before and not (tmp_path / "logs").exists()


def test_a_new_store_records_its_layout(tmp_path: Path) -> None:
    engine = store.open_store(f"sqlite:///{tmp_path}/r.db")
    with Session(engine) as s:
        assert s.get(store.StoreMeta, "schema").value == str(store.SCHEMA_VERSION)  # type: ignore[union-attr]
    store.open_store(f"sqlite:///{tmp_path}/r.db")  # reopening is fine
