"""Running bench episodes: one job per (episode, method), local pool or Dask.

A job is plain data, and ``run_job`` is a pure function of it (world, starts, seed and
policy all derive from the job), so the executor cannot change results: the same
episode gives the same ``digest`` whatever ran it.
"""

from __future__ import annotations

import hashlib
import json
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Job:
    suite: str
    index: int
    seed: int
    n_robots: int | None
    method: str
    overrides: dict[str, str] = field(default_factory=dict)
    logs_dir: str | None = None
    ticks: int | None = None
    embedder: str | None = None


def mission_for(job: Job) -> Any:
    from adapters.sim.episodes import generate_episode

    m = generate_episode(job.suite, job.index, job.seed, n_robots=job.n_robots)
    if job.embedder is not None:
        m = m.model_copy(update={"models": m.models.model_copy(update={"embedder": job.embedder})})
    return m


def mission_hash(mission: Any) -> str:
    return hashlib.sha256(json.dumps(mission.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()


def run_job(job: Job) -> dict[str, Any]:
    """Run one episode with one method; never raises (failures are results)."""
    t0 = time.perf_counter()
    base: dict[str, Any] = {"method": job.method, "suite": job.suite, "index": job.index, "seed": job.seed}
    try:
        from adapters.sim.adapter import SimAdapter
        from corelnav.providers import build_gateway, models_info
        from engine.policies.presets import make_policy, prepare_mission
        from engine.runtime import run_mission

        mission = mission_for(job)
        base.update(mission_name=mission.name, mission_hash=mission_hash(mission), n_robots=len(mission.robots))
        policy = make_policy(job.method, dict(job.overrides))
        run = prepare_mission(mission, policy.config)
        out = str(Path(job.logs_dir) / job.method / f"{mission.name}.mcap") if job.logs_dir else None
        res = run_mission(run, SimAdapter(), policy, build_gateway(run.models), out=out, ticks=job.ticks, models_info=models_info(run.models))
        base.update(status="ok", digest=res.digest, log_path=out, ticks=res.ticks, score=res.outcome.get("score") or {}, reason=res.reason)
    except Exception as e:
        base.setdefault("mission_name", f"{job.suite}-{job.index:04d}")
        base.setdefault("mission_hash", "")
        base.setdefault("n_robots", job.n_robots or 0)
        base.update(status="failed", error=f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}"[:4000], score={}, ticks=0)
    base["wall_s"] = time.perf_counter() - t0
    base["job"] = asdict(job)
    return base


ResultSink = Callable[[dict[str, Any]], None]


def run_local(jobs: Sequence[Job], workers: int, sink: ResultSink) -> None:
    if workers <= 1:
        for job in jobs:
            sink(run_job(job))
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        pending: set[Future[dict[str, Any]]] = set()
        it: Iterator[Job] = iter(jobs)
        try:
            for job in it:
                pending.add(pool.submit(run_job, job))
                if len(pending) >= workers * 2:
                    break
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in sorted(done, key=id):
                    sink(f.result())
                for job in it:
                    pending.add(pool.submit(run_job, job))
                    if len(pending) >= workers * 2:
                        break
        except BaseException:
            for f in pending:
                f.cancel()
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def run_dask(jobs: Sequence[Job], workers: int, scheduler: str | None, sink: ResultSink) -> None:
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=40)
        client = Client(cluster)
    try:
        futures = [client.submit(run_job, job, pure=False) for job in jobs]
        try:
            for fut in as_completed(futures):
                sink(fut.result())
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
