"""How fast does ``corelnav whatif`` reach its first new decision on a 600-tick two-robot log?

Records (or takes, ``--log``) a two-robot ``mixed`` mission with ``corelnav run`` for
``--ticks`` ticks (hash embedder), exactly as a user would: the run writes its snapshots
beside the log (``LOG.snap/``, every 10 ticks). Then, for each fork tick (50, 300 and the
last by default), it runs ``corelnav whatif LOG --from-tick K --ticks 1 --json`` in a fresh
process ``--samples`` times (after one warm-up) and reports, median over the samples:

* ``first_decision_s``  process launch to the fork's first decision (the issue's figure:
                        <= 1 s): interpreter start, imports, reading the log, the fork start;
* ``in_command_s``      the same from the start of the command's body (its imports included);
* ``fork_start_s``      the fork's own start (``engine.whatif``: snapshot, fold and
                        re-simulation of the ticks after it, prefix copy), and its parts;
* ``in_process_s``      ``engine.whatif.whatif`` called again in this process (imports and
                        caches warm: a session that scrubs a timeline), to the first decision;
* ``import_s``          the module imports of one such fork (``python -X importtime``, without a
                        bare interpreter's modules): the part of ``first_decision_s`` no fork start lowers;
* ``resident_first_decision_s``  the same command handed to a ``corelnav serve`` started by this
                        benchmark (``corelnav/resident.py``; its own socket): launch of the
                        ``corelnav whatif`` process to the first decision, which the server makes.
                        The fresh-process figures above set ``CORELNAV_NO_SERVE``, so a server the
                        user runs never answers them.

Also the cost of writing snapshots during ``run`` (the run's wall time with and without
them, ``--no-overhead`` skips the second run) and their size on disk. Python may not
write bytecode in this environment (``PYTHONDONTWRITEBYTECODE``); the timed processes get
a bytecode cache of their own, as an installed corelnav has.

Prints a few lines and the figures as JSON last.

    .venv/bin/python benchmarks/fork.py [--ticks 600] [--seed 0] [--log LOG] [--samples 3] [--no-overhead]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
ENTRY = Path(sys.executable).parent / "corelnav"


def _env(cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONDONTWRITEBYTECODE", "CORELNAV_SERVE_SOCKET")}
    env["PYTHONPYCACHEPREFIX"] = str(cache)
    env["CORELNAV_NO_SERVE"] = "1"
    return env


def _resident_env(env: dict[str, str], sock: Path) -> dict[str, str]:
    return {**{k: v for k, v in env.items() if k != "CORELNAV_NO_SERVE"}, "CORELNAV_SERVE_SOCKET": str(sock)}


def start_server(env: dict[str, str], sock: Path) -> subprocess.Popen[str]:
    """``corelnav serve`` on ``sock``, returned once it says it is ready."""
    from startup import start_server as start  # benchmarks/, this script's directory

    return start(_resident_env(env, sock))


def make_mission(work: Path, seed: int) -> Path:
    from adapters.sim.episodes import generate_suite

    mission = generate_suite("mixed", 1, seed, n_robots=2)[0]
    mission = mission.model_copy(update={"models": mission.models.model_copy(update={"embedder": "hash"})})
    path = work / "mission.json"
    path.write_text(mission.model_dump_json())
    return path


def run_log(mission: Path, out: Path, ticks: int, env: dict[str, str], snapshot_every: int = 10) -> float:
    t = time.perf_counter()
    subprocess.run([str(ENTRY), "run", str(mission), "--out", str(out), "--ticks", str(ticks), "--snapshot-every", str(snapshot_every),
                    "--json"], check=True, env=env, capture_output=True, cwd=ROOT)
    return time.perf_counter() - t


def fork_once(log: Path, tick: int, out: Path, env: dict[str, str]) -> dict[str, Any]:
    launched = time.time()
    p = subprocess.run([str(ENTRY), "whatif", str(log), "--from-tick", str(tick), "--ticks", "1", "--out", str(out), "--json"],
                       env=env, capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        raise SystemExit(f"whatif at tick {tick} failed ({p.returncode}): {p.stderr.strip()[-400:]}")
    info = json.loads(p.stdout.strip().splitlines()[-1])
    timing = dict(info["timing"])
    timing["first_decision_process_s"] = timing["first_decision_unix"] - launched
    return timing


def import_s(log: Path, tick: int, out: Path, env: dict[str, str]) -> float:
    """Seconds of module imports in one fork at ``tick`` (``python -X importtime``, counted as
    ``startup.py`` counts them, without a bare interpreter's modules): the floor under
    ``first_decision_s`` that no fork start can lower."""
    from startup import import_s as imports_of  # benchmarks/, this script's directory
    from startup import top_level_imports

    interpreter = frozenset(top_level_imports(["-c", "pass"], env))
    cmd = [str(ENTRY), "whatif", str(log), "--from-tick", str(tick), "--ticks", "1", "--out", str(out), "--json"]
    return round(imports_of(cmd, interpreter, env), 3)


def in_process(log: Path, tick: int, out: Path) -> float:
    from corelnav.backends import make_adapter
    from corelnav.providers import build_gateway
    from engine.events.rawlog import read_raw
    from engine.mission import mission_from_dict
    from engine.policies.presets import policy_from_log
    from engine.snapshots import SnapshotStore, snapshot_dir
    from engine.whatif import whatif

    t0 = time.perf_counter()
    first: list[float] = []
    raw = read_raw(log)
    start = raw.event(0)
    mission = mission_from_dict(start.mission)  # type: ignore[attr-defined]
    gateway = build_gateway(mission.models, mode="whatif", recorded=raw.recorded_answers())
    policy = policy_from_log(start.preset, start.policy)  # type: ignore[attr-defined]
    whatif(raw, tick, policy, make_adapter, gateway, out, parent_path=str(log), snapshots=SnapshotStore(snapshot_dir(log)), ticks=1,
           on_tick=lambda _s: first.append(time.perf_counter() - t0) if not first else None)
    return first[0]


def _median(rows: list[dict[str, Any]], key: str) -> float:
    return round(statistics.median(float(r[key]) for r in rows), 3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=600)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--log", type=Path, default=None, help="fork this log (its LOG.snap/ as it is) instead of recording one")
    ap.add_argument("--at", type=int, nargs="*", default=None, help="fork ticks (default: 50, 300 and the last)")
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--no-overhead", action="store_true", help="skip the run without snapshots (their cost during run)")
    args = ap.parse_args()

    from engine.events.rawlog import read_raw
    from engine.snapshots import snapshot_dir
    from engine.whatif import raw_last_tick

    work = Path(tempfile.mkdtemp(prefix="corelnav-fork-"))
    env = _env(work / "pycache")
    result: dict[str, Any] = {"benchmark": "fork", "cores": os.cpu_count(), "samples": args.samples}
    try:
        if args.log is None:
            mission = make_mission(work, args.seed)
            log = work / "parent.mcap"
            if not args.no_overhead:  # first: it also fills the bytecode cache both runs then use
                result["run_without_snapshots_s"] = round(run_log(mission, work / "bare.mcap", args.ticks, env, 0), 2)
            result["run_s"] = round(run_log(mission, log, args.ticks, env), 2)
        else:
            log = args.log
        raw = read_raw(log)
        last = raw_last_tick(raw)
        snap = snapshot_dir(log)
        files = [p for p in snap.rglob("*") if p.is_file()]
        result.update(log_mb=round(log.stat().st_size / 2**20, 2), events=len(raw.messages), last_tick=last,
                      robots=len(raw.event(0).mission["robots"]),  # type: ignore[attr-defined]
                      snapshots=len(list(snap.glob("*.json"))), snapshot_mb=round(sum(p.stat().st_size for p in files) / 2**20, 2))
        ticks = args.at if args.at else [t for t in (50, 300) if t < last] + [last]
        per_tick: dict[str, Any] = {}
        sock = Path(tempfile.mkdtemp(prefix="cn-", dir="/tmp")) / "s.sock"  # AF_UNIX paths are short
        server = start_server(env, sock)
        try:
            resident: dict[str, list[dict[str, Any]]] = {}
            for k in ticks:
                fork_once(log, k, work / "warm-r.mcap", _resident_env(env, sock))
                resident[str(k)] = [fork_once(log, k, work / f"r{k}-{i}.mcap", _resident_env(env, sock)) for i in range(args.samples)]
                if not all(r["resident"] for r in resident[str(k)]):
                    raise SystemExit("a fork meant for the server ran in its own process")
        finally:
            server.terminate()
            server.wait(timeout=60)
            shutil.rmtree(sock.parent, ignore_errors=True)
        for k in ticks:
            fork_once(log, k, work / "warm.mcap", env)  # warm-up: OS file cache, bytecode cache
            rows = [fork_once(log, k, work / f"f{k}-{i}.mcap", env) for i in range(args.samples)]
            in_proc = [in_process(log, k, work / f"p{k}-{i}.mcap") for i in range(args.samples)]
            per_tick[str(k)] = {
                "first_decision_s": _median(rows, "first_decision_process_s"),
                "in_command_s": _median(rows, "first_decision_s"),
                "fork_start_s": _median(rows, "start_s"),
                "parts_s": {p: _median(rows, p) for p in ("snapshot_s", "fold_and_resimulate_s", "copy_prefix_s")},
                "snapshot_tick": rows[0]["snapshot_tick"], "folded_events": rows[0]["folded_events"],
                "resimulated_ticks": rows[0]["resimulated_ticks"],
                "in_process_s": round(statistics.median(in_proc), 3),
                "import_s": import_s(log, k, work / f"i{k}.mcap", env),
                "resident_first_decision_s": _median(resident[str(k)], "first_decision_process_s"),
                "resident_in_command_s": _median(resident[str(k)], "first_decision_s"),
            }
        result["forks"] = per_tick
        result["worst_first_decision_s"] = max(v["first_decision_s"] for v in per_tick.values())
        result["worst_resident_first_decision_s"] = max(v["resident_first_decision_s"] for v in per_tick.values())
        result["target_s"] = 1.0
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"log: {result['events']} events, ticks 0..{result['last_tick']}, {result['robots']} robots, {result['log_mb']} MB; "
          f"{result['snapshots']} snapshots, {result['snapshot_mb']} MB")
    if "run_without_snapshots_s" in result:
        print(f"run: {result['run_s']} s with snapshots, {result['run_without_snapshots_s']} s without")
    for k, v in result["forks"].items():
        print(f"fork at {k}: first decision {v['first_decision_s']} s after launch ({v['in_command_s']} s in the command, "
              f"fork start {v['fork_start_s']} s from the snapshot at {v['snapshot_tick']}, imports {v['import_s']} s); "
              f"in process {v['in_process_s']} s; handed to corelnav serve {v['resident_first_decision_s']} s after launch")
    print(json.dumps(result, sort_keys=True))


if __name__ == "__main__":
    main()
