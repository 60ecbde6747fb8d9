"""The paper's tables from stored episodes, with paired bootstrap confidence intervals.

Figures (paper Sec. IV-A.3): SR = (1/N) sum_i S_i over episodes (an episode succeeds
only when all its subtasks do); object and relational SR over the subtasks of that
kind; SPL = (1/N) sum_i S_i L_i / max(L_i, P_i) (Eq. 7, P_i = every robot's path
summed); tokens per episode (the paper reports thousands).

* Table I  — same-region and cross-region SR and SPL (5 m geodesic threshold).
* Table II — object SR, relational SR, overall SR, SPL, tokens per episode.
* Table III — SR and SPL of episodes whose relational subtasks are one-support vs
  multi-support (an episode with any multi-support clause set counts as multi).
* Team size — SR and SPL per team size, when the store holds several.

Differences between a method and the reference method (the first one named) come with
a paired bootstrap 95% CI over the episodes both ran (resampling episodes, 2000 draws,
fixed seed): ratio metrics are recomputed as ratios of sums inside every draw.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

BOOTSTRAP_DRAWS = 2000
BOOTSTRAP_SEED = 20261212

Episode = dict[str, Any]
#: a metric maps one episode to (numerator, denominator); the figure is sum(num)/sum(den)
Metric = Callable[[Episode], tuple[float, float]]


def _subtasks(ep: Episode, relational: bool) -> list[dict[str, Any]]:
    return [s for s in ep["subtasks"] if bool(s["relational"]) == relational]


def object_sr(ep: Episode) -> tuple[float, float]:
    st = _subtasks(ep, False)
    return (float(sum(s["success"] for s in st)), float(len(st)))


def relational_sr(ep: Episode) -> tuple[float, float]:
    st = _subtasks(ep, True)
    return (float(sum(s["success"] for s in st)), float(len(st)))


def overall_sr(ep: Episode) -> tuple[float, float]:
    return (float(bool(ep["success"])), 1.0)


def spl(ep: Episode) -> tuple[float, float]:
    return (float(ep["spl"]), 1.0)


def tokens(ep: Episode) -> tuple[float, float]:
    return (float(ep["tokens"]), 1.0)


METRICS: dict[str, Metric] = {
    "object_sr": object_sr,
    "relational_sr": relational_sr,
    "sr": overall_sr,
    "spl": spl,
    "tokens": tokens,
}


def episode_key(ep: Episode) -> tuple[Any, ...]:
    return (ep["suite"], ep["index"], ep["seed"], ep["n_robots"], ep["mission_hash"])


def figure(episodes: Sequence[Episode], metric: Metric) -> float | None:
    num = den = 0.0
    for ep in episodes:
        n, d = metric(ep)
        num += n
        den += d
    return num / den if den > 0 else None


def paired_bootstrap(a: Sequence[Episode], b: Sequence[Episode], metric: Metric) -> dict[str, float] | None:
    """CI of figure(a) - figure(b) over the shared episodes (paired by episode key)."""
    ka = {episode_key(e): e for e in a}
    kb = {episode_key(e): e for e in b}
    keys = sorted(set(ka) & set(kb))
    if len(keys) < 2:
        return None
    na = np.array([metric(ka[k]) for k in keys])
    nb = np.array([metric(kb[k]) for k in keys])
    if na[:, 1].sum() == 0 or nb[:, 1].sum() == 0:
        return None
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    idx = rng.integers(0, len(keys), size=(BOOTSTRAP_DRAWS, len(keys)))
    with np.errstate(invalid="ignore", divide="ignore"):
        fa = na[idx, 0].sum(axis=1) / na[idx, 1].sum(axis=1)
        fb = nb[idx, 0].sum(axis=1) / nb[idx, 1].sum(axis=1)
    d = fa - fb
    d = d[np.isfinite(d)]
    if d.size == 0:
        return None
    point = na[:, 0].sum() / na[:, 1].sum() - nb[:, 0].sum() / nb[:, 1].sum()
    return {"diff": float(point), "lo": float(np.percentile(d, 2.5)), "hi": float(np.percentile(d, 97.5)), "n": len(keys)}


def by_method(episodes: Sequence[Episode]) -> dict[str, list[Episode]]:
    out: dict[str, list[Episode]] = {}
    for ep in episodes:
        out.setdefault(ep["method"], []).append(ep)
    return out


def support_class(ep: Episode) -> str | None:
    kinds = {s["support_kind"] for s in ep["subtasks"] if s["relational"]}
    if not kinds:
        return None
    return "multi" if "multi" in kinds else "one"


def _region_is(region: str) -> Callable[[Episode], bool]:
    return lambda e: bool(e["region"] == region)


def _class_is(cls: str) -> Callable[[Episode], bool]:
    return lambda e: support_class(e) == cls


def build_tables(episodes: Sequence[Episode], methods: Sequence[str] | None = None) -> dict[str, Any]:
    groups = by_method(episodes)  # failed episodes count as failures (success False, SPL 0)
    order = [m for m in (methods or list(groups)) if m in groups]
    ref = order[0] if order else None

    def row(eps: Sequence[Episode]) -> dict[str, float | None]:
        return {name: figure(eps, fn) for name, fn in METRICS.items()}

    def diffs(m: str, subset: Callable[[Episode], bool], names: Sequence[str]) -> dict[str, Any]:
        if ref is None or m == ref:
            return {}
        a = [e for e in groups[m] if subset(e)]
        b = [e for e in groups[ref] if subset(e)]
        return {n: paired_bootstrap(a, b, METRICS[n]) for n in names}

    every: Callable[[Episode], bool] = lambda e: True  # noqa: E731
    table2 = {m: {**row(groups[m]), "episodes": len(groups[m]), "failed": sum(e["status"] != "ok" for e in groups[m]),
                  "vs_ref": diffs(m, every, ["object_sr", "relational_sr", "sr", "spl"])} for m in order}
    table1: dict[str, Any] = {}
    for m in order:
        table1[m] = {}
        for region in ("same", "cross"):
            eps = [e for e in groups[m] if e["region"] == region]
            table1[m][region] = {"sr": figure(eps, overall_sr), "spl": figure(eps, spl), "episodes": len(eps),
                                 "vs_ref": diffs(m, _region_is(region), ["sr", "spl"])}
    table3: dict[str, Any] = {}
    for m in order:
        table3[m] = {}
        for cls in ("one", "multi"):
            eps = [e for e in groups[m] if support_class(e) == cls]
            table3[m][cls] = {"sr": figure(eps, overall_sr), "spl": figure(eps, spl), "episodes": len(eps),
                              "vs_ref": diffs(m, _class_is(cls), ["sr", "spl"])}
    team: dict[str, Any] = {}
    sizes = sorted({e["n_robots"] for e in episodes})
    if len(sizes) > 1:
        for m in order:
            team[m] = {str(n): {"sr": figure([e for e in groups[m] if e["n_robots"] == n], overall_sr),
                                "spl": figure([e for e in groups[m] if e["n_robots"] == n], spl),
                                "episodes": sum(e["n_robots"] == n for e in groups[m])} for n in sizes}
    return {"reference": ref, "methods": order, "table1": table1, "table2": table2, "table3": table3, "team_size": team}


def _f(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _ci(d: dict[str, float] | None) -> str:
    if not d:
        return ""
    return f" ({d['diff']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}])"


def to_markdown(tables: dict[str, Any]) -> str:
    ref = tables["reference"]
    lines = [f"Differences are against `{ref}`: (Δ [95% paired bootstrap CI]).", ""]
    lines += ["**Table II — mixed multi-task navigation**", "",
              "| Method | Object SR | Relational SR | Overall SR | SPL | Tokens/Ep. | Episodes |",
              "|---|---|---|---|---|---|---|"]
    for m, r in tables["table2"].items():
        v = r.get("vs_ref", {})
        lines.append(f"| {m} | {_f(r['object_sr'])}{_ci(v.get('object_sr'))} | {_f(r['relational_sr'])}{_ci(v.get('relational_sr'))} | "
                     f"{_f(r['sr'])}{_ci(v.get('sr'))} | {_f(r['spl'])}{_ci(v.get('spl'))} | {_f(r['tokens'], 1)} | {r['episodes']} |")
    lines += ["", "**Table I — by spatial distribution**", "",
              "| Method | Same-region SR | Same-region SPL | Cross-region SR | Cross-region SPL |", "|---|---|---|---|---|"]
    for m, r in tables["table1"].items():
        s, c = r["same"], r["cross"]
        lines.append(f"| {m} | {_f(s['sr'])}{_ci(s['vs_ref'].get('sr'))} | {_f(s['spl'])} | {_f(c['sr'])}{_ci(c['vs_ref'].get('sr'))} | {_f(c['spl'])} |")
    lines += ["", "**Table III — by relation complexity**", "",
              "| Method | 1-Support SR | 1-Support SPL | Multi-Support SR | Multi-Support SPL |", "|---|---|---|---|---|"]
    for m, r in tables["table3"].items():
        o, mu = r["one"], r["multi"]
        lines.append(f"| {m} | {_f(o['sr'])}{_ci(o['vs_ref'].get('sr'))} | {_f(o['spl'])} | {_f(mu['sr'])}{_ci(mu['vs_ref'].get('sr'))} | {_f(mu['spl'])} |")
    if tables["team_size"]:
        sizes = sorted({n for r in tables["team_size"].values() for n in r}, key=int)
        lines += ["", "**Team size**", "", "| Method | " + " | ".join(f"{n} robots SR / SPL" for n in sizes) + " |",
                  "|---|" + "---|" * len(sizes)]
        for m, r in tables["team_size"].items():
            lines.append(f"| {m} | " + " | ".join(f"{_f(r[n]['sr'])} / {_f(r[n]['spl'])}" for n in sizes) + " |")
    return "\n".join(line.rstrip() for line in lines) + "\n"
