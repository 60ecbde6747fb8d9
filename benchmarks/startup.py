"""Start-up: how long ``corelnav --help`` and ``corelnav inspect`` on a small log take to begin.

    .venv/bin/python benchmarks/startup.py [--samples N]

For each command, ``--samples`` runs (after one warm-up run, so the OS file cache is
warm) of the installed ``corelnav`` entry point in a fresh interpreter:

- ``wall_s``: the whole process, interpreter start to exit;
- ``import_s``: the time spent importing modules, from ``python -X importtime`` (the sum
  of the top-level imports' cumulative times), without the modules a bare ``python -c
  pass`` imports (the interpreter's own start-up: ``site``, ``encodings``; listed under
  ``bare_python``). Aim: <= 0.3 s (issue 12).

``inspect`` is measured three ways: ``inspect_first`` with the user's summary cache emptied
before every run (a log this code never summarized: every frame decoded, numpy, pydantic
and the event models imported), ``inspect_again`` with it kept (``corelnav.summary_cache``:
the summary of an intact log is found by the SHA-256 of its bytes), and
``inspect_first_served``, the cache emptied, with a ``corelnav serve`` running that the
inspect hands the summary to (``corelnav.resident``). The timed processes use a cache
directory of their own (``CORELNAV_CACHE_DIR``), never the user's, and see no server of
the user's (``CORELNAV_NO_SERVE``).

The log is the golden ``relational-4-no-crossnode`` log (0.4 MB, 40 ticks), recorded by
``tools/regen_golden.py`` with this version's encoder: its PNGs are unfiltered, so they
decode with ``zlib`` alone (``engine.events.codec.decode_plain_png``), and the file is
intact, so its records are read with ``struct`` (``engine.events.rawlog``): neither OpenCV
nor the mcap library is imported. ``inspect_first_older`` is ``inspect_first`` on a log an
older version wrote (``tests/golden/legacy/v1-mixed-2-corelnav.mcap``, 0.56 MB, 50 ticks,
schema v1 events upcast on reading), whose PNGs have row filters that only libpng
(OpenCV) reads: the price of such a log. Prints its figures as JSON last, with the machine's core count and the sample counts. The timed
processes cache bytecode (``PYTHONPYCACHEPREFIX``, a temporary folder) even where the
environment sets ``PYTHONDONTWRITEBYTECODE``, as an installed corelnav would.
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOG = ROOT / "tests" / "golden" / "relational-4-no-crossnode.mcap"
OLDER_LOG = ROOT / "tests" / "golden" / "legacy" / "v1-mixed-2-corelnav.mcap"
ENTRY = Path(sys.executable).parent / "corelnav"
#: the timed interpreters may cache bytecode, as an installed corelnav does, even where this
#: environment says not to write any (PYTHONDONTWRITEBYTECODE): a cache of their own, kept
#: for the run of the benchmark, so no import is timed compiling source
_PYC = tempfile.mkdtemp(prefix="corelnav-startup-pyc-")
atexit.register(shutil.rmtree, _PYC, True)
#: the timed processes' corelnav cache (summaries), emptied where a run must find none
_CACHE = tempfile.mkdtemp(prefix="corelnav-startup-cache-")
atexit.register(shutil.rmtree, _CACHE, True)
ENV = {**{k: v for k, v in os.environ.items() if k not in ("PYTHONDONTWRITEBYTECODE", "CORELNAV_SERVE_SOCKET")},
       "PYTHONPYCACHEPREFIX": _PYC, "CORELNAV_CACHE_DIR": _CACHE, "CORELNAV_NO_SERVE": "1"}
#: ENV with a ``corelnav serve`` of this benchmark's own (``inspect_first_served``)
_SOCK_DIR = tempfile.mkdtemp(prefix="cn-", dir="/tmp")  # AF_UNIX paths are short
atexit.register(shutil.rmtree, _SOCK_DIR, True)
SERVED_ENV = {**{k: v for k, v in ENV.items() if k != "CORELNAV_NO_SERVE"}, "CORELNAV_SERVE_SOCKET": str(Path(_SOCK_DIR) / "s.sock")}


def top_level_imports(args: list[str], env: dict[str, str] | None = None) -> dict[str, float]:
    """Seconds per top-level import (its cumulative time) in one run of ``python -X importtime ARGS``
    (``env``: the interpreter's environment, by default this benchmark's own bytecode cache)."""
    p = subprocess.run([sys.executable, "-X", "importtime", *args], capture_output=True, text=True, cwd=ROOT, timeout=120,
                       env=ENV if env is None else env)
    out: dict[str, float] = {}
    for line in p.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _self, cumulative, name = line[len("import time:"):].split("|", 2)
        if name.startswith(" ") and not name.startswith("  "):  # "| name": a top-level import
            out[name.strip()] = out.get(name.strip(), 0.0) + int(cumulative) / 1e6
    return out


def import_s(args: list[str], interpreter: frozenset[str], env: dict[str, str] | None = None) -> float:
    """Seconds of one run's imports, less the interpreter's own (``interpreter``: the top-level
    modules a bare ``python -c pass`` imports, ``site`` and ``encodings`` among them).

    The same modules of the same run are left out, rather than a bare run's time taken
    away: on this machine two runs a second apart can differ by a tenth.
    """
    return sum(t for name, t in top_level_imports(args, env).items() if name not in interpreter)


def _wall_s(args: list[str], env: dict[str, str] | None = None) -> float:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, *args], capture_output=True, cwd=ROOT, timeout=120, env=ENV if env is None else env)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(args)} exited {p.returncode}: {p.stderr.decode()[-400:]}")
    return dt


def _no_summaries() -> None:
    shutil.rmtree(Path(_CACHE) / "summaries", ignore_errors=True)


def measure(args: list[str], samples: int, interpreter: frozenset[str], before: Callable[[], None] = lambda: None,
            env: dict[str, str] | None = None) -> dict[str, object]:
    """``samples`` wall times and import times of ``python ARGS``; ``before``: run before each run."""
    before()
    _wall_s(args, env)  # warm-up

    def wall() -> float:
        before()
        return _wall_s(args, env)

    def imports() -> float:
        before()
        return import_s(args, interpreter, env)

    walls = [wall() for _ in range(samples)]
    imports_s = [imports() for _ in range(samples)]
    return {
        "command": " ".join(["corelnav", *args[1:]]).replace(str(ROOT) + "/", ""),
        "samples": samples,
        "wall_s_p50": round(statistics.median(walls), 3),
        "wall_s_min": round(min(walls), 3),
        "import_s_p50": round(statistics.median(imports_s), 3),
        "import_s_max": round(max(imports_s), 3),
    }


def start_server(env: dict[str, str]) -> subprocess.Popen[str]:
    """``corelnav serve`` on ``env``'s ``CORELNAV_SERVE_SOCKET``, returned once it says it is ready."""
    server = subprocess.Popen([str(ENTRY), "serve", "--idle-timeout", "600"], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True, cwd=ROOT)
    assert server.stderr is not None
    said = [server.stderr.readline()]
    while said[-1] and "serving whatif" not in said[-1]:  # said once it is ready (a warning may come first)
        said.append(server.stderr.readline())
    if not said[-1]:
        raise SystemExit(f"corelnav serve did not start: {''.join(said)[-400:]}")
    return server


def _served(run: Callable[[], dict[str, object]]) -> dict[str, object]:
    """``run`` while a ``corelnav serve`` listens on ``SERVED_ENV``'s socket."""
    server = start_server(SERVED_ENV)
    try:
        return run()
    finally:
        server.terminate()
        server.wait(timeout=60)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=10)
    args = ap.parse_args()
    bare_runs = [top_level_imports(["-c", "pass"]) for _ in range(args.samples)]
    interpreter = frozenset().union(*bare_runs)
    bare = statistics.median(sum(r.values()) for r in bare_runs)
    bare_wall = statistics.median(_wall_s(["-c", "pass"]) for _ in range(args.samples))
    out = {
        "cores": os.cpu_count(),
        "bare_python": {"wall_s_p50": round(bare_wall, 3), "import_s_p50": round(bare, 3), "modules": sorted(interpreter)},
        "help": measure([str(ENTRY), "--help"], args.samples, interpreter),
        "inspect_first": measure([str(ENTRY), "inspect", str(LOG)], args.samples, interpreter, before=_no_summaries),
        "inspect_first_older": measure([str(ENTRY), "inspect", str(OLDER_LOG)], args.samples, interpreter, before=_no_summaries),
        "inspect_again": measure([str(ENTRY), "inspect", str(LOG)], args.samples, interpreter),
        "inspect_first_served": _served(lambda: measure([str(ENTRY), "inspect", str(LOG)], args.samples, interpreter, before=_no_summaries,
                                                        env=SERVED_ENV)),
        "aim_import_s": 0.3,
    }
    print(json.dumps(out, sort_keys=True))


if __name__ == "__main__":
    main()
