"""How hard a suite is, and whether it tells methods apart (issue 13's difficulty report).

Two halves, one per source of truth:

* :func:`suite_stats` reads the generated missions: house sizes (floor area, rooms),
  the geodesic optimum ``L`` and the distance between the first two tasks' success
  regions (``adapters/sim/episodes.py`` computes both on the 0.1 m navigation grid),
  the share of cross-region episodes, instances per object goal and distractors per
  relational goal, and the tick budget.
* :func:`method_stats` reads stored bench episodes (``corelnav/bench/store.py``): per
  method the episodes, success rate and the mean ticks used, and the SR *spread*: the
  best method's SR minus the worst's. A suite where every method is at SR 1.0, or
  where the spread is 0, cannot rank methods by success.

Neither reads anything a policy could: this is scoring-side reporting.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from engine.mission import Mission

Episode = dict[str, Any]


def _summary(values: Sequence[float]) -> dict[str, float] | None:
    if not values:
        return None
    return {"mean": sum(values) / len(values), "min": min(values), "max": max(values)}


def suite_stats(missions: Sequence[Mission]) -> dict[str, Any]:
    """House sizes, geodesic distances and goal statistics of generated missions."""
    areas: list[float] = []
    rooms: list[float] = []
    objects: list[float] = []
    L: list[float] = []
    region: list[float] = []
    instances: list[float] = []
    distractors: list[float] = []
    cross = 0
    for m in missions:
        if m.world is not None:
            areas.append(float(m.world["width"]) * float(m.world["depth"]))
            rooms.append(float(len(m.world["rooms"])))
            objects.append(float(len(m.world["objects"])))
        gt = m.ground_truth or {}
        if "L" in gt:
            L.append(float(gt["L"]))
            region.append(float(gt.get("region_distance", 0.0)))
            cross += gt.get("region") == "cross"
        for t in (gt.get("tasks") or {}).values():
            if t.get("relational"):
                distractors.append(float(len(t.get("distractors", ()))))
            else:
                instances.append(float(len(t.get("instances", ()))))
    return {
        "episodes": len(missions),
        "suite": missions[0].suite if missions else None,
        "area_m2": _summary(areas),
        "rooms": _summary(rooms),
        "objects": _summary(objects),
        "L_m": _summary(L),
        "region_distance_m": _summary(region),
        "cross_region": cross / len(L) if L else None,
        "object_goal_instances": _summary(instances),
        "relational_distractors": _summary(distractors),
        "budget_ticks": sorted({m.budget_ticks for m in missions}),
    }


def latest(episodes: Sequence[Episode], seed: int, n: int, code_version: str) -> list[Episode]:
    """The stored episodes of a generated range (first-episode ``seed``, indices below
    ``n``) that ``code_version`` ran (other code may have generated other episodes or
    run them differently), the last stored one per method, episode and team size (a
    store keeps every budget and setting a bench ran under; the newest is reported)."""
    keep: dict[tuple[str, int, int], Episode] = {}
    for e in episodes:  # load_episodes gives them in the order they were stored
        if int(e["seed"]) == seed and int(e["index"]) < n and e["code_version"] == code_version:
            keep[(str(e["method"]), int(e["index"]), int(e["n_robots"]))] = e
    return list(keep.values())


def method_stats(episodes: Sequence[Episode]) -> dict[str, Any]:
    """Per method: episodes, SR, mean ticks used; and the SR spread between methods.

    A failed episode (``status != ok``) counts as a failure and is counted in
    ``failed``; its ticks are not in the mean (it did not run them).
    """
    by: dict[str, list[Episode]] = {}
    for e in episodes:
        by.setdefault(str(e["method"]), []).append(e)
    rows: dict[str, Any] = {}
    for m, eps in by.items():
        ok = [e for e in eps if e["status"] == "ok"]
        rows[m] = {
            "episodes": len(eps),
            "failed": len(eps) - len(ok),
            "sr": sum(bool(e["success"]) for e in ok) / len(eps),
            "ticks_mean": sum(int(e["ticks"]) for e in ok) / len(ok) if ok else None,
            "budget_ticks": sorted({int(e["budget_ticks"]) for e in eps}),
        }
    srs = [r["sr"] for r in rows.values()]
    return {"methods": rows, "sr_spread": (max(srs) - min(srs)) if len(srs) >= 2 else None}


def _f(x: float | None, digits: int = 1) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _range(s: dict[str, float] | None, digits: int = 1) -> str:
    if s is None:
        return "–"
    return f"{s['mean']:.{digits}f} [{s['min']:.{digits}f}, {s['max']:.{digits}f}]"


def to_markdown(suite: dict[str, Any], methods: dict[str, Any] | None) -> str:
    """The report as Markdown: mean [min, max] per figure."""
    lines = [
        f"**Difficulty — {suite['suite']}** ({suite['episodes']} generated episodes; mean [min, max])",
        "",
        "| House area (m²) | Rooms | Objects | L (m) | Region distance (m) | Cross-region | Object-goal instances | Distractors | Budget (ticks) |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| {_range(suite['area_m2'], 0)} | {_range(suite['rooms'])} | {_range(suite['objects'], 0)} | {_range(suite['L_m'])} | "
        f"{_range(suite['region_distance_m'])} | {_f(suite['cross_region'], 2)} | {_range(suite['object_goal_instances'])} | "
        f"{_range(suite['relational_distractors'])} | {', '.join(str(b) for b in suite['budget_ticks'])} |",
    ]
    if methods and methods["methods"]:
        lines += ["", f"Stored bench episodes of this suite (SR spread between methods: {_f(methods['sr_spread'], 3)})", "",
                  "| Method | Episodes | SR | Mean ticks used | Budget |", "|---|---|---|---|---|"]
        for m, r in methods["methods"].items():
            count = f"{r['episodes']} ({r['failed']} failed)" if r["failed"] else str(r["episodes"])
            lines.append(f"| {m} | {count} | {r['sr']:.3f} | {_f(r['ticks_mean'])} | {', '.join(str(b) for b in r['budget_ticks'])} |")
    elif methods is not None:
        lines += ["", "No stored bench episodes of these episodes run by this code (run `corelnav bench` with the same "
                  "--suite, --seed and --episodes for ticks used and the SR spread)."]
    return "\n".join(lines) + "\n"
