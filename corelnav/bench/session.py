"""A bench session: plan the jobs, skip what the store has, run, store, tabulate."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from corelnav.bench import store
from corelnav.bench.runner import Job, mission_for, mission_hash, run_dask, run_local
from corelnav.bench.tables import build_tables, to_markdown
from engine.policies.presets import preset_config


def plan_jobs(suite: str, methods: list[str], episodes: int, seed: int, sizes: list[int | None], logs_dir: str | None,
              ticks: int | None, embedder: str | None, overrides: dict[str, str]) -> list[Job]:
    jobs = []
    for n_robots in sizes:
        for i in range(episodes):
            for m in methods:
                logs = str(Path(logs_dir) / f"r{n_robots}") if (logs_dir and n_robots is not None) else logs_dir
                jobs.append(Job(suite=suite, index=i, seed=seed, n_robots=n_robots, method=m, overrides=dict(overrides), logs_dir=logs, ticks=ticks, embedder=embedder))
    return jobs


def _write_outputs(tables: dict[str, Any], episodes: list[dict[str, Any]], json_path: str | None, md_path: str | None) -> str:
    md = to_markdown(tables)
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps({"tables": tables, "episodes": episodes}, indent=1, sort_keys=True, default=str) + "\n")
    if md_path:
        Path(md_path).parent.mkdir(parents=True, exist_ok=True)
        Path(md_path).write_text(md)
    return md


def run_bench(suite: str, methods: list[str], episodes: int, seed: int, workers: int, executor: str, scheduler: str | None,
              db: str | None, logs_dir: str | None, sizes: list[int | None], ticks: int | None, embedder: str | None,
              overrides: dict[str, str], json_path: str | None, md_path: str | None, command: str = "") -> str:
    engine = store.open_store(db)
    run_id = store.new_run(engine, suite, methods, episodes, seed, executor, command)
    method_ids: dict[str, int] = {}
    for m in methods:
        from engine.policies.config import apply_overrides

        cfg = apply_overrides(preset_config(m), overrides)
        method_ids[m] = store.method_id(engine, m, cfg.model_dump(mode="json"))
    jobs = plan_jobs(suite, methods, episodes, seed, sizes, logs_dir, ticks, embedder, overrides)
    done = store.done_keys(engine, suite)
    todo: list[Job] = []
    episode_ids: dict[tuple[int, int | None], tuple[str, int]] = {}
    for job in jobs:
        key = (job.index, job.n_robots)
        if key not in episode_ids:
            mission = mission_for(job)
            episode_ids[key] = (mission_hash(mission), len(mission.robots))
        mhash, n = episode_ids[key]
        if (job.index, job.seed, n, mhash, method_ids[job.method]) not in done:
            todo.append(job)
    skipped = len(jobs) - len(todo)
    if skipped:
        print(f"resuming: {skipped} of {len(jobs)} episodes already in the store", file=sys.stderr)
    bar = tqdm(total=len(todo), desc=f"bench {suite}", unit="ep", file=sys.stderr, dynamic_ncols=True)

    def sink(result: dict[str, Any]) -> None:
        store.store_episode(engine, run_id, method_ids[result["method"]], result)
        bar.update(1)
        if result["status"] != "ok":
            bar.write(f"episode {result['mission_name']} ({result['method']}) failed: {str(result.get('error')).splitlines()[0]}")

    try:
        if executor == "dask":
            run_dask(todo, workers, scheduler, sink)
        else:
            run_local(todo, workers, sink)
    except KeyboardInterrupt:
        bar.close()
        print(f"interrupted: {bar.n} episodes stored this run; rerun the same command to resume", file=sys.stderr)
        raise SystemExit(130) from None
    bar.close()
    return report_tables(db, suite, methods, json_path, md_path, engine=engine)


def report_tables(db: str | None, suite: str | None, methods: list[str] | None, json_path: str | None, md_path: str | None,
                  engine: Any = None) -> str:
    engine = engine if engine is not None else store.open_store(db)
    episodes = store.load_episodes(engine, suite)
    if methods:
        episodes = [e for e in episodes if e["method"] in methods]
    tables = build_tables(episodes, methods)
    return _write_outputs(tables, episodes, json_path, md_path)
