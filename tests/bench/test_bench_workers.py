"""Bench workers live for the whole bench and are warmed once (issue 12); the profile of a tick."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from corelnav.bench import runner
from corelnav.bench.profile import PARTS, profile_job, summarize
from corelnav.bench.runner import Job, LocalPool, run_local
from corelnav.bench.session import run_bench


def _jobs(n: int, ticks: int = 4) -> list[Job]:
    return [Job(suite="mixed", index=i, seed=5, n_robots=None, method="corelnav", ticks=ticks, embedder="hash") for i in range(n)]


def test_a_local_pool_runs_every_job_on_its_warmed_long_lived_workers() -> None:
    results: list[dict[str, Any]] = []
    run_local(_jobs(4), 2, results.append, pool=LocalPool(2, ("hash",)))
    assert [r["status"] for r in results] == ["ok"] * 4
    workers = {r["worker"]["pid"]: r["worker"] for r in results}
    assert 1 <= len(workers) <= 2  # two processes for four jobs: none started per episode
    assert all(r["worker"]["warmed"] == ["hash"] for r in results)  # each ran the initializer first
    assert max(w["jobs"] for w in workers.values()) >= 2  # a worker went on to its next job
    assert all(r["worker"]["minilm_loads"] == 0 for r in results)  # the hash embedder loads no model


def test_the_pool_gives_the_digests_of_a_run_in_this_process() -> None:
    pooled: list[dict[str, Any]] = []
    here: list[dict[str, Any]] = []
    run_local(_jobs(2), 2, pooled.append, pool=LocalPool(2, ("hash",)))
    run_local(_jobs(2), 1, here.append)
    assert sorted((r["index"], r["digest"]) for r in pooled) == sorted((r["index"], r["digest"]) for r in here)


def test_warm_worker_imports_the_episode_code_and_loads_each_embedder(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    warmed: list[str] = []
    monkeypatch.setattr("corelnav.providers.warm_embedder", warmed.append)
    monkeypatch.setitem(runner._WORKER, "warmed", ())
    runner.warm_worker(("minilm",))
    assert warmed == ["minilm"]
    assert all(m in sys.modules for m in runner.EPISODE_MODULES)
    assert runner.worker_info()["warmed"] == ["minilm"]


def test_a_bench_with_every_episode_stored_starts_no_worker(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    args: dict[str, Any] = dict(suite="mixed", methods=["corelnav"], episodes=2, seed=5, workers=2, executor="local", scheduler=None,
                                db=f"sqlite:///{tmp_path}/r.db", logs_dir=None, sizes=[None], ticks=4, embedder="hash", overrides={},
                                json_path=None, md_path=None)
    run_bench(**{**args, "workers": 1})
    starts: list[int] = []
    monkeypatch.setattr(LocalPool, "start", lambda self: starts.append(self.workers))
    res = run_bench(**args)
    assert res.resumed == 2 and res.ran == 0
    assert starts == []


def test_a_job_generates_its_episode_once(monkeypatch: pytest.MonkeyPatch) -> None:
    import adapters.sim.episodes as episodes

    calls: list[int] = []
    real = episodes.generate_episode

    def counting(suite: str, index: int, seed: int, n_robots: int | None = None) -> Any:
        calls.append(index)
        return real(suite, index, seed, n_robots=n_robots)

    monkeypatch.setattr(episodes, "generate_episode", counting)
    runner._generated.cache_clear()
    job = _jobs(1, ticks=2)[0]
    assert runner.run_job(job)["status"] == "ok"
    assert calls == [0]
    runner._generated.cache_clear()


def test_the_profile_splits_a_tick_into_parts_that_do_not_overlap(tmp_path: Path) -> None:
    prof = profile_job(_jobs(1, ticks=6)[0], out=tmp_path / "p.prof")
    assert prof["status"] == "ok" and (tmp_path / "p.prof").exists()
    parts = prof["parts"]
    assert set(parts) == {p.name for p in PARTS} | {"other"}
    outer = [v["share"] for k, v in parts.items() if "within" not in v]
    assert abs(sum(outer) - 1.0) < 0.02  # the outer parts and the rest make the episode
    for p in PARTS:
        if p.within:
            assert parts[p.name]["s"] <= parts[p.within]["s"] + 1e-6
    assert parts["policy.decide"]["s"] > 0 and parts["fold (reducers)"]["s"] > 0 and parts["adapter: render"]["s"] > 0
    assert prof["top_functions"] and all(f["own_s"] >= 0 for f in prof["top_functions"])


def test_a_part_counts_only_the_calls_made_by_its_caller() -> None:
    decide = ("/x/engine/policies/corelnav.py", 10, "decide")
    loop = ("/x/engine/runtime.py", 5, "decide_rounds")
    other = ("/x/engine/whatif.py", 7, "dry_run")
    stats = {decide: (2, 2, 0.5, 3.0, {loop: (1, 1, 0.2, 2.0), other: (1, 1, 0.3, 1.0)})}
    out = summarize(stats, total_s=4.0, ticks=2, parts=[PARTS[0]])
    assert out["parts"]["policy.decide"]["s"] == 2.0 and out["parts"]["policy.decide"]["ms_per_tick"] == 1000.0
    assert out["parts"]["other"]["s"] == 2.0


def test_a_signal_between_episodes_stops_an_in_process_bench_before_the_next_and_fails_none(monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C while no mission loop runs (an episode's set-up): the bench's handler only asks
    for a stop, and the bench stops before its next episode. It used to raise where it
    landed, where pydantic turned it into a serialization error: a *failed* episode, and
    the bench went on to the rest and exited 0."""
    import signal

    from corelnav.errors import _interrupt
    from engine.runtime import request_stop

    ran: list[int] = []

    def job_signalled_in_set_up(job: Job) -> dict[str, Any]:
        ran.append(job.index)
        if job.index == 0:
            try:
                _interrupt(signal.SIGINT, None)  # the handler, as a signal landing here runs it
            except KeyboardInterrupt:  # raised here, a serializer would have made it this:
                return {"index": job.index, "status": "failed"}
        return {"index": job.index, "status": "ok"}

    monkeypatch.setattr(runner, "run_job", job_signalled_in_set_up)
    results: list[dict[str, Any]] = []
    with pytest.raises(KeyboardInterrupt):
        run_local(_jobs(3), 1, results.append)
    assert ran == [0] and results == [{"index": 0, "status": "ok"}]  # the episode whole, none after it
    assert request_stop() is False  # nothing pending for whatever runs next
