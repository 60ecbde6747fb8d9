"""Where a bench episode's time goes: cProfile of one job, folded into the parts of a tick.

``benchmarks/throughput.py`` prints this beside its rate (issue 12), so a slow bench
says which part to look at. The parts are the mission loop's own calls
(``engine/runtime.py``): the policy's ``decide``, the model gateway, the reducers'
fold, the adapter (simulator rendering and the perception model), the log writer and
the run digest; each is the cumulative time of that call *from the loop*, so the parts
do not overlap (the policy folding its own decisions counts as the policy's). The
profile runs in this process, apart from the timed bench: cProfile's overhead inflates
Python-heavy parts, so shares, not seconds, are the figures to compare.
"""

from __future__ import annotations

import cProfile
import pstats
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from corelnav.bench.runner import Job, run_job

#: how many of the costliest functions (by their own time) the profile lists
TOP_FUNCTIONS = 15

_Key = tuple[str, int, str]  # pstats: (file, line, function)


@dataclass(frozen=True)
class Part:
    """A part of a tick: calls of ``function`` defined in a file ending ``file`` (made by a
    caller matching ``caller_file``/``caller``, when given), their cumulative time."""

    name: str
    file: str
    function: str
    caller_file: str | None = None
    caller: str | None = None
    #: the part this one is inside of (its share is of the episode all the same)
    within: str | None = None


PARTS: tuple[Part, ...] = (
    Part("policy.decide", "engine/policies/", "decide", "engine/runtime.py", "decide_rounds"),
    Part("models (gateway)", "engine/gateway.py", "resolve", "engine/runtime.py", "decide_rounds"),
    Part("fold (reducers)", "engine/reducers/__init__.py", "reduce", "engine/runtime.py", "record"),
    Part("fold: occupancy", "engine/reducers/occupancy.py", "fold_frames", within="fold (reducers)"),
    Part("fold: association", "engine/reducers/association.py", "fold_view", within="fold (reducers)"),
    Part("adapter.execute", "adapters/perception.py", "execute", "engine/runtime.py", "run_loop"),
    Part("adapter: render", "adapters/sim/render.py", "render", within="adapter.execute"),
    Part("adapter: perception", "adapters/perception.py", "_perceive", within="adapter.execute"),
    Part("log.append", "engine/events/log.py", "append", "engine/runtime.py", "_append"),
    Part("log: array encoding", "engine/events/codec.py", "encode_array", within="log.append"),
    Part("log.flush", "engine/events/log.py", "flush"),
    Part("digest", "engine/events/codec.py", "content_digest", "engine/events/base.py", None),
    Part("adapter.start", "adapters/perception.py", "start", "engine/runtime.py", "prologue"),
    Part("score", "adapters/sim/adapter.py", "score", "engine/runtime.py", "_end"),
)
#: the checkout's root: profile entries under it are named relative to it
_ROOT = Path(__file__).resolve().parents[2].as_posix() + "/"


def _matches(key: _Key, file: str, function: str | None) -> bool:
    path = key[0].replace("\\", "/")
    in_file = path.endswith(file) if file.endswith(".py") else f"/{file}" in path
    return in_file and (function is None or key[2] == function)


def part_seconds(stats: dict[_Key, Any], part: Part) -> float:
    """Cumulative seconds of ``part``'s calls (only those made by its caller, if it names one)."""
    total = 0.0
    for key, (_cc, _nc, _tt, ct, callers) in stats.items():
        if not _matches(key, part.file, part.function):
            continue
        if part.caller_file is None:
            total += ct
            continue
        total += sum(c[3] for ck, c in callers.items() if _matches(ck, part.caller_file, part.caller))
    return total


def _where(key: _Key) -> str:
    """``file:line(function)``, the file relative to the checkout or to site-packages."""
    path = key[0].replace("\\", "/")
    if "/site-packages/" in path:
        path = path.split("/site-packages/", 1)[1]
    elif path.startswith(_ROOT):
        path = path[len(_ROOT):]
    return f"{path}:{key[1]}({key[2]})"


def summarize(stats: dict[_Key, Any], total_s: float, ticks: int, parts: Sequence[Part] = PARTS, top: int = TOP_FUNCTIONS) -> dict[str, Any]:
    """The parts' shares of ``total_s`` (and milliseconds per tick), the rest as ``other``,
    and the ``top`` functions by their own time."""
    per_tick = max(1, ticks)
    shares: dict[str, dict[str, Any]] = {}
    outer = 0.0
    for part in parts:
        s = part_seconds(stats, part)
        if part.within is None:
            outer += s
        shares[part.name] = {"s": round(s, 3), "share": round(s / total_s, 4) if total_s > 0 else 0.0,
                             "ms_per_tick": round(1000.0 * s / per_tick, 2), **({"within": part.within} if part.within else {})}
    rest = max(0.0, total_s - outer)
    shares["other"] = {"s": round(rest, 3), "share": round(rest / total_s, 4) if total_s > 0 else 0.0,
                       "ms_per_tick": round(1000.0 * rest / per_tick, 2)}
    own = sorted(stats.items(), key=lambda kv: -kv[1][2])[:top]
    functions = [{"function": _where(k), "own_s": round(v[2], 3), "share": round(v[2] / total_s, 4) if total_s > 0 else 0.0,
                  "calls": int(v[1])} for k, v in own]
    return {"parts": shares, "top_functions": functions}


def profile_job(job: Job, out: str | Path | None = None) -> dict[str, Any]:
    """Run ``job`` once under cProfile in this process; its status, ticks, wall time and
    :func:`summarize`. ``out``: also write the raw profile there (``pstats`` format)."""
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    try:
        result = run_job(job)
    finally:
        prof.disable()
    wall = time.perf_counter() - t0
    if out is not None:
        prof.dump_stats(str(out))
    stats: dict[_Key, Any] = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    return {"episode": result.get("mission_name"), "status": result["status"], "ticks": int(result.get("ticks", 0)),
            "wall_s": round(wall, 2), **summarize(stats, wall, int(result.get("ticks", 0)))}
