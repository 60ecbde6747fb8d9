"""Running bench episodes: one job per (episode, method), local pool or Dask.

A job is plain data, and ``run_job`` is a pure function of it (world, starts, seed and
policy all derive from the job) and of the code, so the executor cannot change results:
the same episode gives the same ``digest`` whatever ran it. Every result names the code
that produced it (:func:`code_version`) and the tick budget it ran under
(:func:`budget_of`); both are part of the store's episode key.

The local pool's workers live for the whole bench (:class:`LocalPool`): each imports the
episode code and loads the embedder's model once, in its initializer
(:func:`warm_worker`), started while the session still plans the jobs, so no episode
pays for process start-up or model loading (issue 12). A result's ``worker`` says which
process ran it and how many models that process had loaded by then.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from functools import cache, lru_cache
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from engine.version import ENGINE_VERSION

#: seconds to wait for a Dask scheduler given with --scheduler before giving up
SCHEDULER_TIMEOUT_S = 5
#: what an episode's outcome is computed by, as (package, path inside it); a change to any
#: of these files changes :func:`code_version` and so the key of every episode
_CODE_SOURCES: tuple[tuple[str, str], ...] = (
    ("engine", "."),
    ("adapters", "."),
    ("corelnav", "providers.py"),
    ("corelnav", "bench/runner.py"),
)


class SchedulerError(Exception):
    """``--scheduler`` is malformed or no scheduler answers there (bad input: exit 2)."""


@cache
def code_version() -> str:
    """``ENGINE_VERSION+src.<12 hex>``: the engine version and a SHA-256 of the episode code's source.

    Like ``engine.snapshots.code_fingerprint`` (which covers only the folding code), it
    hashes every file's path and bytes, so an edit without a version bump still counts.
    Computed once per process (each worker computes its own, so a worker running other
    code says so in its results).
    """
    import importlib.util

    h = hashlib.sha256(f"corelnav-bench/{ENGINE_VERSION}".encode())
    for package, rel in _CODE_SOURCES:
        spec = importlib.util.find_spec(package)
        if spec is None or spec.origin is None:  # pragma: no cover - the packages are this one's
            continue
        root = Path(spec.origin).resolve().parent
        p = (root / rel).resolve()
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            h.update(f"{package}/{f.relative_to(root).as_posix()}".encode())
            h.update(f.read_bytes())
    return f"{ENGINE_VERSION}+src.{h.hexdigest()[:12]}"


def budget_of(ticks: int | None, mission: Any) -> int:
    """The tick budget an episode actually runs under (``engine.runtime.run_mission``'s rule)."""
    return int(mission.budget_ticks) if ticks is None else max(1, min(int(ticks), int(mission.budget_ticks)))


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
    #: the mission's detector model (``adapters/perception.py``): a profile and knobs
    perception: dict[str, Any] = field(default_factory=dict)
    #: hand the engine the episode's structured tasks (``--oracle-tasks``) instead of
    #: its instruction, which the engine then parses (``models.parser``)
    oracle_tasks: bool = False
    #: the parser of the instruction (``models.parser``: rules, llm; None: the mission's)
    parser: str | None = None


@lru_cache(maxsize=8)
def _generated(suite: str, index: int, seed: int, n_robots: int | None) -> Any:
    """``generate_episode``, once per process and episode: a job asks for its episode twice
    (:func:`episode_for`, :func:`mission_for`), and a world takes a good part of a second
    to build. Missions are frozen, and every caller copies before changing one."""
    from adapters.sim.episodes import generate_episode

    return generate_episode(suite, index, seed, n_robots=n_robots)


def episode_for(job: Job) -> Any:
    """The generated episode as the job runs it, its structured tasks still in it."""
    m = _generated(job.suite, job.index, job.seed, job.n_robots)
    if job.embedder is not None:
        m = m.model_copy(update={"models": m.models.model_copy(update={"embedder": job.embedder})})
    if job.parser is not None:
        m = m.model_copy(update={"models": m.models.model_copy(update={"parser": job.parser})})
    if job.perception:
        m = m.model_copy(update={"perception": dict(job.perception)})
    return m


def mission_for(job: Job) -> Any:
    """The mission the engine gets: the episode's instruction only (the engine parses it),
    or with ``oracle_tasks`` its structured tasks as well. Scoring reads the ground truth,
    which keeps the tasks either way."""
    m = episode_for(job)
    return m if job.oracle_tasks else m.model_copy(update={"tasks": ()})


def _signature(task: Any) -> tuple[str, tuple[tuple[str, tuple[str, ...]], ...]]:
    return (task.target, tuple(sorted((c.predicate, tuple(c.supports)) for c in task.clauses)))


def parse_quality(truth: Sequence[Any], state: Any, oracle: bool) -> dict[str, Any]:
    """Did the engine's parse of the instruction give the episode's tasks?

    ``ok``: the first successful ``parse_instruction`` answer has the ground truth's tasks,
    in order, each with the same target and the same clauses (predicate and supports;
    ids and wording aside). ``None`` with oracle tasks (nothing was parsed).
    """
    if oracle:
        return {"oracle": True, "ok": None}
    from engine.events.types import TaskSpec

    for answer in state.models.answers_of("parse_instruction"):
        if answer.ok:
            parsed = [TaskSpec.model_validate(t) for t in answer.payload.get("tasks", ())]
            ok = [_signature(t) for t in parsed] == [_signature(t) for t in truth]
            return {"oracle": False, "ok": ok, "tasks": len(parsed)}
    return {"oracle": False, "ok": False, "tasks": 0}


def mission_hash(mission: Any) -> str:
    return hashlib.sha256(json.dumps(mission.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()


#: the counts of a score's ``verification`` / ``association`` (adapters.sim.metrics) a result carries
_QUALITY_LISTS = ("verdicts", "duplicated", "unmatched")


def quality_of(score: dict[str, Any]) -> dict[str, dict[str, Any] | None]:
    """``verification`` and ``association`` of a score, counts and ratios only (no per-verdict
    or per-instance lists): what a result carries for the store and the tables."""
    out: dict[str, dict[str, Any] | None] = {}
    for name in ("verification", "association"):
        v = score.get(name)
        out[name] = {k: x for k, x in v.items() if k not in _QUALITY_LISTS} if isinstance(v, dict) else None
    return out


#: this process's part in a bench: the embedders its initializer warmed, the jobs it ran
_WORKER: dict[str, Any] = {"warmed": (), "jobs": 0}
#: what a worker imports before its first job: everything an episode runs (the
#: first episode of a cold process otherwise spent about a second importing)
EPISODE_MODULES = (
    "engine.runtime",
    "engine.policies.presets",
    "corelnav.backends",
    "corelnav.providers",
    "corelnav.extras",
    "adapters.sim.adapter",
    "adapters.perception",
    "adapters.models.embedders",
)


def warm_worker(embedders: Sequence[str]) -> None:
    """Pool initializer: import the episode code and load ``embedders``' models once.

    Runs in each worker process before its first job. Loading changes no answer (a
    model is the same whenever it is loaded): it only moves the wait out of the episodes.
    """
    for module in EPISODE_MODULES:
        importlib.import_module(module)
    from corelnav.providers import warm_embedder

    for name in embedders:
        warm_embedder(name)
    _WORKER["warmed"] = tuple(embedders)


def worker_info() -> dict[str, Any]:
    """Which process this is, what its initializer warmed, how many jobs it began, how
    many times it loaded MiniLM (1 in a warmed worker, whatever the number of jobs), and
    how many texts MiniLM embedded in a forward pass and how many the user's vector store
    answered (``adapters.models.vector_store``), over the worker's life so far."""
    embedders = sys.modules.get("adapters.models.embedders")
    counts = embedders.MiniLMEmbedder.counters() if embedders is not None else {"loads": 0, "passes": 0, "store_hits": 0}
    return {"pid": os.getpid(), "warmed": list(_WORKER["warmed"]), "jobs": int(_WORKER["jobs"]),
            **{f"minilm_{k}": v for k, v in counts.items()}}


def run_job(job: Job) -> dict[str, Any]:
    """Run one episode with one method; never raises (failures are results)."""
    t0 = time.perf_counter()
    _WORKER["jobs"] += 1
    base: dict[str, Any] = {"method": job.method, "suite": job.suite, "index": job.index, "seed": job.seed, "code_version": code_version()}
    try:
        from corelnav.backends import make_adapter
        from corelnav.providers import build_gateway, models_info
        from engine.policies.presets import make_policy, prepare_mission
        from engine.runtime import run_mission

        episode = episode_for(job)
        mission = mission_for(job)
        base.update(mission_name=mission.name, mission_hash=mission_hash(mission), n_robots=len(mission.robots),
                    budget_ticks=budget_of(job.ticks, mission))
        policy = make_policy(job.method, dict(job.overrides))
        run = prepare_mission(mission, policy.config)
        out = str(Path(job.logs_dir) / job.method / f"{mission.name}.mcap") if job.logs_dir else None
        res = run_mission(run, make_adapter(run), policy, build_gateway(run.models), out=out, ticks=job.ticks, models_info=models_info(run.models))
        base.update(status="ok", digest=res.digest, log_path=out, ticks=res.ticks, score=res.outcome.get("score") or {}, reason=res.reason)
        base.update(quality_of(base["score"]))
        base["parse"] = parse_quality(episode.tasks, res.state, job.oracle_tasks)
    except Exception as e:
        base.setdefault("mission_name", f"{job.suite}-{job.index:04d}")
        base.setdefault("mission_hash", "")
        base.setdefault("n_robots", job.n_robots or 0)
        base.setdefault("budget_ticks", job.ticks or 0)
        base.update(status="failed", error=f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}"[:4000], score={}, ticks=0)
    base["wall_s"] = time.perf_counter() - t0
    base["job"] = asdict(job)
    base["worker"] = worker_info()
    return base


ResultSink = Callable[[dict[str, Any]], None]


def _ready() -> int:
    """A no-op job: submitting one per worker starts the workers (their initializer) now."""
    return os.getpid()


def embedders_of(embedder: str | None) -> tuple[str, ...]:
    """The embedders a bench's workers warm: the one asked for, else the missions' default."""
    from engine.mission import ModelsSpec

    return (embedder or str(ModelsSpec().embedder),)


class LocalPool:
    """The bench's worker processes (spawned, ``workers`` of them), alive for the whole bench.

    Nothing starts until :meth:`start` (a bench whose episodes are all in the store
    starts no process); then every worker runs :func:`warm_worker` at once, while the
    caller goes on planning. ``workers <= 1`` runs jobs in this process.
    """

    def __init__(self, workers: int, embedders: Sequence[str] = ()) -> None:
        self.workers = workers
        self.embedders = tuple(embedders)
        self._executor: ProcessPoolExecutor | None = None

    def start(self) -> None:
        if self.workers <= 1 or self._executor is not None:
            return
        self._executor = ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn"),
                                             initializer=warm_worker, initargs=(self.embedders,))
        # the executor spawns a process per submit while none is idle: one no-op each
        for _ in range(self.workers):
            self._executor.submit(_ready)

    @property
    def executor(self) -> ProcessPoolExecutor:
        self.start()
        assert self._executor is not None, "a pool of one worker runs jobs in this process"
        return self._executor

    def close(self, cancel: bool = False) -> None:
        """Shut the workers down; ``cancel``: drop queued jobs and do not wait (an error or Ctrl-C)."""
        if self._executor is not None:
            self._executor.shutdown(wait=not cancel, cancel_futures=cancel)
            self._executor = None


def run_local(jobs: Sequence[Job], workers: int, sink: ResultSink, pool: LocalPool | None = None) -> None:
    """Run ``jobs`` on ``pool`` (closed here; by default a new one of ``workers``), results to ``sink``."""
    pool = pool if pool is not None else LocalPool(workers)
    if pool.workers <= 1:
        from engine.runtime import stop_point, stoppable

        with stoppable():  # a Ctrl-C between episodes stops the bench before the next, never fails one
            for job in jobs:
                stop_point()
                sink(run_job(job))
        return
    pending: set[Future[dict[str, Any]]] = set()
    it: Iterator[Job] = iter(jobs)
    try:
        for job in it:
            pending.add(pool.executor.submit(run_job, job))
            if len(pending) >= pool.workers * 2:
                break
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in sorted(done, key=id):
                sink(f.result())
            for job in it:
                pending.add(pool.executor.submit(run_job, job))
                if len(pending) >= pool.workers * 2:
                    break
    except BaseException:
        for f in pending:
            f.cancel()
        pool.close(cancel=True)
        raise
    pool.close()


def connect_scheduler(address: str) -> Any:
    """A ``distributed.Client`` of the scheduler at ``address``, or :class:`SchedulerError` within seconds.

    Its workers, if any have joined yet, must run this code (:func:`code_version`):
    episodes of other code would be stored under a key no rerun of this one matches.
    """
    import gc
    import socket
    import threading

    from distributed import Client
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import backends

    expected = "the tcp://HOST:PORT of a running Dask scheduler"

    def bad(why: object) -> SchedulerError:
        text = str(why).strip()
        return SchedulerError(f"--scheduler {address}: {text.splitlines()[0] if text else type(why).__name__}; expected {expected}")

    # Check first what needs no Client: a Client that fails to start lingers until it is
    # garbage-collected, and its __del__ can deadlock the next Client's start (distributed).
    try:
        scheme, loc = parse_address(address)
        if scheme not in backends:
            raise ValueError(f"unknown address scheme '{scheme}' (known: {', '.join(sorted(backends))})")
        if scheme in ("tcp", "tls"):
            host, port = parse_host_port(loc)
            if not 0 < int(port) < 65536:
                raise ValueError(f"port {port} out of range")
            socket.create_connection((host, int(port)), timeout=SCHEDULER_TIMEOUT_S).close()
    except (OSError, ValueError, TypeError) as e:
        raise bad(f"nothing answers there ({e})" if isinstance(e, OSError) else e) from None
    # Client's timeout bounds the connection, not the handshake: something that accepts
    # the connection and never answers would hang it, so the attempt has a deadline too.
    box: dict[str, Any] = {}

    def attempt() -> None:
        try:
            box["client"] = Client(address, timeout=SCHEDULER_TIMEOUT_S)
        except BaseException as e:  # handed to the caller
            box["error"] = e

    thread = threading.Thread(target=attempt, name="corelnav-scheduler-connect", daemon=True)
    thread.start()
    thread.join(2 * SCHEDULER_TIMEOUT_S)
    if thread.is_alive():
        raise bad(f"no Dask scheduler answered within {2 * SCHEDULER_TIMEOUT_S} s")
    if "error" in box:
        gc.collect()  # finalize the failed Client now, not inside the next one's start
        err = box["error"]
        if isinstance(err, OSError | ValueError | TypeError):
            raise bad(err) from None
        raise err
    client = box["client"]
    try:
        versions = client.run(code_version)
    except Exception as e:
        client.close()
        raise SchedulerError(f"--scheduler {address}: its workers cannot run corelnav ({type(e).__name__}: {e})") from None
    other = sorted({str(v) for v in versions.values()} - {code_version()})
    if other:
        client.close()
        raise SchedulerError(f"--scheduler {address}: its workers run corelnav code {', '.join(other)}, this is {code_version()}; "
                             "start the workers from the same code")
    return client


def run_dask(jobs: Sequence[Job], workers: int, scheduler: str | None, sink: ResultSink, client: Any = None) -> None:
    """Run on Dask: ``client`` (a connected scheduler, closed here), else ``scheduler``, else a LocalCluster."""
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if client is None and scheduler:
        client = connect_scheduler(scheduler)
    elif client is None:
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
