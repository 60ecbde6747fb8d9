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
* Quality — verification precision (YES on a right target / YES) and false-positive
  rate (YES / decisive verdicts on wrong targets), association precision, recall and
  duplicated objects per episode (``adapters.sim.metrics``), pooled as ratios of sums
  over the episodes that carry the counts; in the markdown only when some do.

Rows: one per method *and* config — (method, config hash, tick budget, code version) —
never an average across configs. A row is labelled with the method's name; when the
method has several configs among the episodes, with a short config id and the settings
in which its configs differ (``corelnav [cfg 3fa2: joint.delta_h=1]``); when the tick
budgets or code versions of the rows differ, with those too (``ticks 20``,
``code 0.1.0+src.…``).

Differences between a row and the reference row (the first of the first method named)
come with a paired bootstrap 95% CI over the episodes both ran (resampling episodes,
2000 draws, fixed seed; one draw resamples the same episodes for both rows): ratio
metrics are recomputed as ratios of sums inside every draw.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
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


def parse_accuracy(ep: Episode) -> tuple[float, float]:
    """Episodes whose parsed tasks equal the ground truth / episodes whose instruction was
    parsed (``runner.parse_quality``); oracle-task episodes count in neither."""
    p = ep.get("parse")
    if not isinstance(p, dict) or p.get("oracle", True):
        return (0.0, 0.0)
    return (float(bool(p.get("ok"))), 1.0)


METRICS: dict[str, Metric] = {
    "object_sr": object_sr,
    "relational_sr": relational_sr,
    "sr": overall_sr,
    "spl": spl,
    "tokens": tokens,
    "parse": parse_accuracy,
}


def _section(ep: Episode, name: str) -> dict[str, Any]:
    """An episode's ``verification`` / ``association`` counts (``adapters.sim.metrics``): its own
    field (a stored episode) or its score's (a runner result); {} where it has none."""
    v = ep.get(name)
    if v is None:
        v = (ep.get("score") or {}).get(name)
    return v if isinstance(v, dict) else {}


def verification_precision(ep: Episode) -> tuple[float, float]:
    """YES verdicts on a right target / all YES verdicts (pooled over episodes)."""
    v = _section(ep, "verification")
    return (float(v.get("yes_true", 0)), float(v.get("yes_true", 0) + v.get("yes_false", 0)))


def verification_fpr(ep: Episode) -> tuple[float, float]:
    """YES on a wrong target / decisive (YES or NO) verdicts on wrong targets."""
    v = _section(ep, "verification")
    return (float(v.get("yes_false", 0)), float(v.get("yes_false", 0) + v.get("no_true", 0)))


def association_precision(ep: Episode) -> tuple[float, float]:
    """Engine instances that are a world object / instances scored."""
    a = _section(ep, "association")
    return (float(a.get("matched", 0)), float(a.get("evaluated", 0)))


def association_recall(ep: Episode) -> tuple[float, float]:
    """Observed world objects some instance is / observed world objects."""
    a = _section(ep, "association")
    return (float(a.get("recalled", 0)), float(a.get("observed_objects", 0)))


def association_duplicates(ep: Episode) -> tuple[float, float]:
    """World objects held by more than one instance, per episode (episodes without the counts left out)."""
    a = _section(ep, "association")
    return (float(a.get("duplicates", 0)), 1.0) if a else (0.0, 0.0)


#: verification and association quality (``adapters.sim.metrics``): ratios of sums over
#: the episodes that carry the counts (a figure is None where none does)
QUALITY: dict[str, Metric] = {
    "verify_precision": verification_precision,
    "verify_fpr": verification_fpr,
    "assoc_precision": association_precision,
    "assoc_recall": association_recall,
    "assoc_duplicates": association_duplicates,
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


@dataclass(frozen=True)
class Row:
    """The episodes of one method under one config, tick budget and code version."""

    label: str
    method: str
    config_hash: str | None
    budget_ticks: int | None
    code_version: str | None
    differs: dict[str, Any]  # the settings in which this config differs from the method's others
    episodes: list[Episode]

    def info(self) -> dict[str, Any]:
        return {"method": self.method, "config_hash": self.config_hash, "budget_ticks": self.budget_ticks,
                "code_version": self.code_version, "differs": self.differs, "episodes": len(self.episodes)}


def _flatten(cfg: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in cfg.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _value(v: Any) -> str:
    return v if isinstance(v, str) else json.dumps(v, sort_keys=True)


def _short_ids(hashes: Sequence[str]) -> dict[str, str]:
    """The shortest prefix (at least 4 hex) that tells the hashes apart."""
    n = 4
    while n < 64 and len({h[:n] for h in hashes}) < len(set(hashes)):
        n += 1
    return {h: h[:n] for h in hashes}


def _config_parts(hashes: Sequence[str], configs: Mapping[str, Mapping[str, Any]]) -> dict[str, tuple[str, dict[str, Any]]]:
    """hash -> (``cfg 3fa2: key=value, ...``, {key: value}) for the keys whose values differ."""
    flat = {h: _flatten(configs[h]) for h in hashes if h in configs}
    keys = sorted({k for f in flat.values() for k in f})
    differ = [k for k in keys if len({json.dumps(f.get(k), sort_keys=True) for f in flat.values()}) > 1]
    ids = _short_ids(hashes)
    out: dict[str, tuple[str, dict[str, Any]]] = {}
    for h in hashes:
        diff = {k: flat[h].get(k) for k in differ} if h in flat else {}
        shown = [f"{k}={_value(v)}" for k, v in diff.items()]
        if len(shown) > 3:
            shown = [*shown[:3], f"+{len(shown) - 3} more"]
        out[h] = (f"cfg {ids[h]}" + (f": {', '.join(shown)}" if shown else ""), diff)
    return out


def group_rows(episodes: Sequence[Episode], methods: Sequence[str] | None = None,
               configs: Mapping[str, Mapping[str, Any]] | None = None) -> list[Row]:
    """The table rows: methods in the order named (else of first appearance), configs in order of first appearance."""
    buckets: dict[tuple[Any, ...], list[Episode]] = {}
    for ep in episodes:
        buckets.setdefault((ep["method"], ep.get("config_hash"), ep.get("budget_ticks"), ep.get("code_version")), []).append(ep)
    names = [m for m in dict.fromkeys(methods or [k[0] for k in buckets]) if any(k[0] == m for k in buckets)]
    ticks_differ = len({k[2] for k in buckets}) > 1
    code_differ = len({k[3] for k in buckets}) > 1
    rows: list[Row] = []
    for m in names:
        keys = [k for k in buckets if k[0] == m]
        hashes = [str(h) for h in dict.fromkeys(k[1] for k in keys) if h is not None]
        cfg = _config_parts(hashes, configs or {}) if len(hashes) > 1 else {}
        for k in keys:
            parts = []
            if k[1] in cfg:
                parts.append(cfg[k[1]][0])
            if ticks_differ:
                parts.append(f"ticks {k[2]}")
            if code_differ:
                parts.append(f"code {k[3]}")
            label = f"{m} [{'; '.join(parts)}]" if parts else m
            rows.append(Row(label, m, k[1], k[2], k[3], cfg[k[1]][1] if k[1] in cfg else {}, buckets[k]))
    return rows


def support_class(ep: Episode) -> str | None:
    kinds = {s["support_kind"] for s in ep["subtasks"] if s["relational"]}
    if not kinds:
        return None
    return "multi" if "multi" in kinds else "one"


def _region_is(region: str) -> Callable[[Episode], bool]:
    return lambda e: bool(e["region"] == region)


def _class_is(cls: str) -> Callable[[Episode], bool]:
    return lambda e: support_class(e) == cls


def build_tables(episodes: Sequence[Episode], methods: Sequence[str] | None = None,
                 configs: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
    """Every table, keyed by row label (:func:`group_rows`); ``configs`` maps config hash -> config."""
    rows = group_rows(episodes, methods, configs)
    groups = {r.label: r.episodes for r in rows}  # failed episodes count as failures (success False, SPL 0)
    order = [r.label for r in rows]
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
    return {"reference": ref, "methods": order, "rows": {r.label: r.info() for r in rows},
            "table1": table1, "table2": table2, "table3": table3, "team_size": team,
            "quality": {m: {**{n: figure(groups[m], fn) for n, fn in QUALITY.items()},
                            "vs_ref": {} if ref is None or m == ref else {n: paired_bootstrap(groups[m], groups[ref], fn) for n, fn in QUALITY.items()}}
                        for m in order}}


def _f(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _ci(d: dict[str, float] | None) -> str:
    if not d:
        return ""
    return f" ({d['diff']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}])"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def to_markdown(tables: dict[str, Any]) -> str:
    ref = tables["reference"]
    lines = [f"Differences are against `{ref}`: (Δ [95% paired bootstrap CI]).", ""]
    lines += ["**Table II — mixed multi-task navigation**", "",
              "| Method | Object SR | Relational SR | Overall SR | SPL | Tokens/Ep. | Parsed | Episodes |",
              "|---|---|---|---|---|---|---|---|"]
    for m, r in tables["table2"].items():
        v = r.get("vs_ref", {})
        count = f"{r['episodes']} ({r['failed']} failed)" if r.get("failed") else f"{r['episodes']}"
        lines.append(f"| {_cell(m)} | {_f(r['object_sr'])}{_ci(v.get('object_sr'))} | {_f(r['relational_sr'])}{_ci(v.get('relational_sr'))} | "
                     f"{_f(r['sr'])}{_ci(v.get('sr'))} | {_f(r['spl'])}{_ci(v.get('spl'))} | {_f(r['tokens'], 1)} | {_f(r.get('parse'))} | {count} |")
    lines += ["", "**Table I — by spatial distribution**", "",
              "| Method | Same-region SR | Same-region SPL | Cross-region SR | Cross-region SPL |", "|---|---|---|---|---|"]
    for m, r in tables["table1"].items():
        s, c = r["same"], r["cross"]
        lines.append(f"| {_cell(m)} | {_f(s['sr'])}{_ci(s['vs_ref'].get('sr'))} | {_f(s['spl'])} | {_f(c['sr'])}{_ci(c['vs_ref'].get('sr'))} | {_f(c['spl'])} |")
    lines += ["", "**Table III — by relation complexity**", "",
              "| Method | 1-Support SR | 1-Support SPL | Multi-Support SR | Multi-Support SPL |", "|---|---|---|---|---|"]
    for m, r in tables["table3"].items():
        o, mu = r["one"], r["multi"]
        lines.append(f"| {_cell(m)} | {_f(o['sr'])}{_ci(o['vs_ref'].get('sr'))} | {_f(o['spl'])} | {_f(mu['sr'])}{_ci(mu['vs_ref'].get('sr'))} | {_f(mu['spl'])} |")
    if tables["team_size"]:
        sizes = sorted({n for r in tables["team_size"].values() for n in r}, key=int)
        lines += ["", "**Team size**", "", "| Method | " + " | ".join(f"{n} robots SR / SPL" for n in sizes) + " |",
                  "|---|" + "---|" * len(sizes)]
        for m, r in tables["team_size"].items():
            lines.append(f"| {_cell(m)} | " + " | ".join(f"{_f(r[n]['sr'])} / {_f(r[n]['spl'])}" for n in sizes) + " |")
    quality = tables.get("quality") or {}
    if any(v is not None for r in quality.values() for k, v in r.items() if k != "vs_ref"):
        lines += ["", "**Verification and association quality** (verdicts and engine instances against the simulator's truth)", "",
                  "| Method | Verify precision | Verify FPR | Assoc. precision | Assoc. recall | Duplicates/Ep. |", "|---|---|---|---|---|---|"]
        for m, r in quality.items():
            v = r.get("vs_ref", {})
            lines.append(f"| {_cell(m)} | {_f(r['verify_precision'])}{_ci(v.get('verify_precision'))} | {_f(r['verify_fpr'])}{_ci(v.get('verify_fpr'))} | "
                         f"{_f(r['assoc_precision'])}{_ci(v.get('assoc_precision'))} | {_f(r['assoc_recall'])}{_ci(v.get('assoc_recall'))} | "
                         f"{_f(r['assoc_duplicates'], 2)}{_ci(v.get('assoc_duplicates'))} |")
    return "\n".join(line.rstrip() for line in lines) + "\n"
