"""A bench session: plan the jobs, skip what the store has, run, store, tabulate.

The order is the one that writes nothing on bad input: ``--db`` is parsed, a
``--scheduler`` is connected (:class:`~corelnav.bench.runner.SchedulerError` within
seconds), and only then is the store opened (:class:`~corelnav.bench.store.StoreError`
if it cannot be) and the run recorded.

The tables a bench prints are those of the episodes it was asked for (its methods'
configs, its tick budget, this code), resumed ones included; ``report`` tabulates the
whole store, one row per method and config.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from tqdm import tqdm

from corelnav.bench import store
from corelnav.bench.runner import (
    Job,
    LocalPool,
    budget_of,
    code_version,
    connect_scheduler,
    embedders_of,
    mission_for,
    mission_hash,
    run_dask,
    run_local,
)
from corelnav.bench.tables import build_tables, to_markdown
from engine.policies.presets import preset_config


@dataclass(frozen=True)
class BenchResult:
    """What a bench did: its tables and how many of its episodes ran, failed or were resumed."""

    markdown: str
    episodes: int  # planned: episodes x methods x team sizes
    resumed: int  # already in the store
    ran: int  # run by this bench
    ok: int  # of the planned, stored with status ok (resumed or run now)
    failed: int  # of the planned, stored with status failed
    first_error: str | None = None

    def summary(self) -> dict[str, Any]:
        return {"episodes": self.episodes, "resumed": self.resumed, "ran": self.ran, "ok": self.ok, "failed": self.failed,
                "code_version": code_version()}


def plan_jobs(suite: str, methods: list[str], episodes: int, seed: int, sizes: list[int | None], logs_dir: str | None,
              ticks: int | None, embedder: str | None, overrides: dict[str, str],
              perception: dict[str, Any] | None = None, oracle_tasks: bool = False, parser: str | None = None) -> list[Job]:
    jobs = []
    for n_robots in sizes:
        for i in range(episodes):
            for m in methods:
                logs = str(Path(logs_dir) / f"r{n_robots}") if (logs_dir and n_robots is not None) else logs_dir
                jobs.append(Job(suite=suite, index=i, seed=seed, n_robots=n_robots, method=m, overrides=dict(overrides), logs_dir=logs, ticks=ticks, embedder=embedder,
                                perception=dict(perception or {}), oracle_tasks=oracle_tasks, parser=parser))
    return jobs


def _write_outputs(tables: dict[str, Any], episodes: list[dict[str, Any]], json_path: str | None, md_path: str | None,
                   summary: dict[str, Any]) -> str:
    md = to_markdown(tables)
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps({"summary": summary, "tables": tables, "episodes": episodes}, indent=1, sort_keys=True, default=str) + "\n")
    if md_path:
        Path(md_path).parent.mkdir(parents=True, exist_ok=True)
        Path(md_path).write_text(md)
    return md


def _first_line(text: Any) -> str:
    lines = str(text or "").strip().splitlines()
    return lines[0] if lines else "no error recorded"


def run_bench(suite: str, methods: list[str], episodes: int, seed: int, workers: int, executor: str, scheduler: str | None,
              db: str | None, logs_dir: str | None, sizes: list[int | None], ticks: int | None, embedder: str | None,
              overrides: dict[str, str], json_path: str | None, md_path: str | None, command: str = "",
              perception: dict[str, Any] | None = None, oracle_tasks: bool = False, parser: str | None = None) -> BenchResult:
    if not methods:
        raise ValueError("a bench needs at least one method")
    store.parse_url(db)  # a malformed --db fails before a scheduler is contacted
    client = connect_scheduler(scheduler) if executor == "dask" and scheduler else None
    try:
        engine = store.open_store(db)
        return _run(engine, client, suite, methods, episodes, seed, workers, executor, scheduler, sizes, logs_dir, ticks, embedder,
                    overrides, json_path, md_path, command, perception, oracle_tasks, parser)
    finally:
        if client is not None:
            client.close()  # run_dask closes it too; closing twice is harmless


def _run(engine: Any, client: Any, suite: str, methods: list[str], episodes: int, seed: int, workers: int, executor: str,
         scheduler: str | None, sizes: list[int | None], logs_dir: str | None, ticks: int | None, embedder: str | None,
         overrides: dict[str, str], json_path: str | None, md_path: str | None, command: str,
         perception: dict[str, Any] | None = None, oracle_tasks: bool = False, parser: str | None = None) -> BenchResult:
    from engine.policies.config import apply_overrides

    method_ids: dict[str, int] = {}
    for m in methods:
        cfg = apply_overrides(preset_config(m), overrides)
        method_ids[m] = store.method_id(engine, m, cfg.model_dump(mode="json"))
    version = code_version()
    jobs = plan_jobs(suite, methods, episodes, seed, sizes, logs_dir, ticks, embedder, overrides, perception, oracle_tasks, parser)
    done = store.done_keys(engine, suite)
    # the local workers start (and load their models) at the first episode to run,
    # while the rest is planned: generating the missions takes seconds too
    pool = LocalPool(workers, embedders_of(embedder)) if executor != "dask" else None
    try:
        return _plan_and_run(engine, client, suite, methods, episodes, seed, workers, executor, scheduler, jobs, done, method_ids,
                             version, json_path, md_path, command, pool)
    finally:
        if pool is not None:
            pool.close(cancel=True)  # after run_local closed it, nothing is left to do


def _plan_and_run(engine: Any, client: Any, suite: str, methods: list[str], episodes: int, seed: int, workers: int, executor: str,
                  scheduler: str | None, jobs: list[Job], done: dict[store.EpisodeKey, str], method_ids: dict[str, int], version: str,
                  json_path: str | None, md_path: str | None, command: str, pool: LocalPool | None) -> BenchResult:
    missions: dict[tuple[int, int | None], tuple[str, int, int]] = {}
    planned: dict[tuple[int, int | None, str], store.EpisodeKey] = {}
    todo: list[Job] = []
    resumed_ok = resumed_failed = 0
    for job in jobs:
        if (job.index, job.n_robots) not in missions:
            mission = mission_for(job)
            missions[(job.index, job.n_robots)] = (mission_hash(mission), len(mission.robots), budget_of(job.ticks, mission))
        mhash, n, budget = missions[(job.index, job.n_robots)]
        key: store.EpisodeKey = (job.index, job.seed, n, mhash, method_ids[job.method], budget, version)
        planned[(job.index, job.n_robots, job.method)] = key
        status = done.get(key)
        if status is None:
            todo.append(job)
            if pool is not None:
                pool.start()  # no-op after the first
        elif status == "ok":
            resumed_ok += 1
        else:
            resumed_failed += 1
    skipped = len(jobs) - len(todo)
    if skipped:
        print(f"resuming: {skipped} of {len(jobs)} episodes already in the store", file=sys.stderr)
    run_id = store.new_run(engine, suite, methods, episodes, seed, executor, command)
    bar = tqdm(total=len(todo), desc=f"bench {suite}", unit="ep", file=sys.stderr, dynamic_ncols=True)
    counts = {"ok": 0, "failed": 0}
    strays: dict[str, int] = {}  # episodes stored under another key than planned, by why
    first_error: list[str] = []

    def sink(result: dict[str, Any]) -> None:
        job = result["job"]
        key = planned[(job["index"], job["n_robots"], job["method"])]
        _, _, n, mhash, mid, budget, _ = key
        if result["status"] != "ok":  # stored under the planned key, so a rerun resumes it rather than repeating it
            result.update(n_robots=n, mission_hash=mhash, budget_ticks=budget)
        got = (job["index"], job["seed"], result["n_robots"], result["mission_hash"], mid, result["budget_ticks"], result["code_version"])
        if got != key:
            why = f"code {got[6]}" if got[6] != version else "another mission or tick budget than planned"
            strays[why] = strays.get(why, 0) + 1
        store.store_episode(engine, run_id, mid, result)
        bar.update(1)
        if result["status"] == "ok":
            counts["ok"] += 1
        else:
            counts["failed"] += 1
            first_error.append(_first_line(result.get("error")))
            bar.write(f"episode {result['mission_name']} ({result['method']}) failed: {first_error[-1]}")

    try:
        if executor == "dask":
            run_dask(todo, workers, scheduler, sink, client=client)
        else:
            run_local(todo, workers, sink, pool=pool)
    except KeyboardInterrupt:
        bar.close()
        print(f"interrupted: {bar.n} episodes stored this run; rerun the same command to resume", file=sys.stderr)
        raise SystemExit(130) from None
    bar.close()
    for why, k in sorted(strays.items()):
        print(f"warning: {k} episodes ran on {why} (this is {version}): they are stored under that key and left out of "
              "these tables", file=sys.stderr)
    keys = set(planned.values())
    eps = [e for e in store.load_episodes(engine, suite) if store.episode_key(e) in keys]
    first_error += [_first_line(e["error"]) for e in eps if e["status"] != "ok"][:1]  # a resumed failure's, if none ran now
    result = BenchResult(markdown="", episodes=len(jobs), resumed=skipped, ran=len(todo), ok=resumed_ok + counts["ok"],
                         failed=resumed_failed + counts["failed"], first_error=first_error[0] if first_error else None)
    tables = build_tables(eps, methods, store.load_configs(engine))
    return replace(result, markdown=_write_outputs(tables, eps, json_path, md_path, result.summary()))


def report_tables(db: str | None, suite: str | None, methods: list[str] | None, json_path: str | None, md_path: str | None,
                  engine: Any = None) -> str:
    """The tables of every episode stored (one row per method and config); writes nothing to the store."""
    engine = engine if engine is not None else store.open_store(db, create=False)
    episodes = store.load_episodes(engine, suite)
    if methods:
        episodes = [e for e in episodes if e["method"] in methods]
    tables = build_tables(episodes, methods, store.load_configs(engine))
    failed = sum(e["status"] != "ok" for e in episodes)
    summary = {"episodes": len(episodes), "ok": len(episodes) - failed, "failed": failed}
    return _write_outputs(tables, episodes, json_path, md_path, summary)
