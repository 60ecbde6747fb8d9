"""Start-up: how long ``corelnav --help`` and ``corelnav inspect`` on a small log take to begin.

    .venv/bin/python benchmarks/startup.py [--samples N]

For each command, ``--samples`` runs (after one warm-up run, so the OS file cache is
warm) of the installed ``corelnav`` entry point in a fresh interpreter:

- ``wall_s``: the whole process, interpreter start to exit;
- ``import_s``: the time spent importing modules, from ``python -X importtime`` (the sum
  of the top-level imports' cumulative times), less what a bare ``python -c pass`` imports
  (the interpreter's own start-up: ``site``, ``encodings``). Aim: <= 0.3 s (issue 12).

The log is the golden ``relational-4-no-crossnode`` log (0.4 MB, 200 ticks). Prints its
figures as JSON last, with the machine's core count and the sample counts. The timed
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
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOG = ROOT / "tests" / "golden" / "relational-4-no-crossnode.mcap"
ENTRY = Path(sys.executable).parent / "corelnav"
#: the timed interpreters may cache bytecode, as an installed corelnav does, even where this
#: environment says not to write any (PYTHONDONTWRITEBYTECODE): a cache of their own, kept
#: for the run of the benchmark, so no import is timed compiling source
_PYC = tempfile.mkdtemp(prefix="corelnav-startup-pyc-")
atexit.register(shutil.rmtree, _PYC, True)
ENV = {**{k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}, "PYTHONPYCACHEPREFIX": _PYC}


def top_level_import_s(args: list[str], env: dict[str, str] | None = None) -> float:
    """Seconds of module imports in one run of ``python -X importtime ARGS`` (top-level cumulative sum;
    ``env``: the interpreter's environment, by default this benchmark's own bytecode cache)."""
    p = subprocess.run([sys.executable, "-X", "importtime", *args], capture_output=True, text=True, cwd=ROOT, timeout=120,
                       env=ENV if env is None else env)
    total_us = 0
    for line in p.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _self, cumulative, name = line[len("import time:"):].split("|", 2)
        if name.startswith(" ") and not name.startswith("  "):  # "| name": a top-level import
            total_us += int(cumulative)
    return total_us / 1e6


def _wall_s(args: list[str]) -> float:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, *args], capture_output=True, cwd=ROOT, timeout=120, env=ENV)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(args)} exited {p.returncode}: {p.stderr.decode()[-400:]}")
    return dt


def measure(args: list[str], samples: int, bare_import_s: float) -> dict[str, object]:
    _wall_s(args)  # warm-up
    walls = [_wall_s(args) for _ in range(samples)]
    imports = [max(0.0, top_level_import_s(args) - bare_import_s) for _ in range(samples)]
    return {
        "command": " ".join(["corelnav", *args[1:]]).replace(str(ROOT) + "/", ""),
        "samples": samples,
        "wall_s_p50": round(statistics.median(walls), 3),
        "wall_s_min": round(min(walls), 3),
        "import_s_p50": round(statistics.median(imports), 3),
        "import_s_max": round(max(imports), 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=10)
    args = ap.parse_args()
    bare = statistics.median(top_level_import_s(["-c", "pass"]) for _ in range(args.samples))
    bare_wall = statistics.median(_wall_s(["-c", "pass"]) for _ in range(args.samples))
    out = {
        "cores": os.cpu_count(),
        "bare_python": {"wall_s_p50": round(bare_wall, 3), "import_s_p50": round(bare, 3)},
        "help": measure([str(ENTRY), "--help"], args.samples, bare),
        "inspect": measure([str(ENTRY), "inspect", str(LOG)], args.samples, bare),
        "aim_import_s": 0.3,
    }
    print(json.dumps(out, sort_keys=True))


if __name__ == "__main__":
    main()
