"""The robustness study (issue 16): the same episodes under each detector model.

    .venv/bin/python tools/robustness.py [--episodes 10] [--seed 100] [--methods corelnav,embedding,no-crossnode,vln-game-dual]
                                         [--profiles oracle,realistic,harsh] [--workers 2]

``--episodes`` is one count for every profile, or per profile (``12,realistic=30``: 30
at ``realistic``, 12 elsewhere), so the profile a claim rests on can have the episodes a
confidence interval needs. The table says how many episodes each row has.

For each profile it runs ``corelnav bench --noise PROFILE`` into a store of its own
(``runs/robustness-PROFILE.db``, so a profile's rows never mix with another's) and
writes ``runs/robustness-PROFILE.json``; then it prints one Markdown table: per profile
and method, episode SR, relational SR, verification precision and false-positive rate,
association precision and recall, each method's difference to the first method with a
paired bootstrap 95% CI (the bench's own ``tables``). The README's table is its output.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "corelnav.cli"]


def _fmt(v: float | None) -> str:
    return "–" if v is None else f"{v:.3f}"


def _ci(d: dict[str, float] | None) -> str:
    if not d:
        return ""
    return f" (Δ {d['diff']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}])"


def episodes_for(spec: str, profiles: list[str]) -> dict[str, int]:
    """``"12,realistic=30"`` -> {profile: episodes}; a bare number is every other profile's."""
    default: int | None = None
    out: dict[str, int] = {}
    for part in (p.strip() for p in spec.split(",") if p.strip()):
        name, eq, n = part.partition("=")
        if not eq:
            default = int(name)
        elif name in profiles:
            out[name] = int(n)
        else:
            raise SystemExit(f"--episodes: {name!r} is not one of the profiles {profiles}")
    for p in profiles:
        if p not in out:
            if default is None:
                raise SystemExit(f"--episodes: no count for {p!r}")
            out[p] = default
    return out


def run(profile: str, episodes: int, args: argparse.Namespace) -> dict[str, Any]:
    out = ROOT / "runs" / f"robustness-{profile}.json"
    db = ROOT / "runs" / f"robustness-{profile}.db"
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [*CLI, "bench", "--suite", args.suite, "--methods", args.methods, "--episodes", str(episodes), "--seed", str(args.seed),
           "--workers", str(args.workers), "--noise", profile, "--db", f"sqlite:///{db}", "--json", str(out),
           "--logs", str(ROOT / "runs" / f"robustness-{profile}")]
    if args.ticks:
        cmd += ["--ticks", str(args.ticks)]
    if args.embedder:
        cmd += ["--embedder", args.embedder]
    print("$", " ".join(cmd[2:]), file=sys.stderr, flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())["tables"]  # type: ignore[no-any-return]


def table(results: dict[str, tuple[int, dict[str, Any]]]) -> str:
    lines = [
        "| profile (episodes) | method | SR | relational SR | verify precision | verify FPR | assoc precision | assoc recall |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for profile, (n, t) in results.items():
        for m in t["methods"]:
            t2, q = t["table2"][m], t["quality"][m]
            v2, vq = t2.get("vs_ref") or {}, q.get("vs_ref") or {}
            lines.append(
                f"| {profile} ({n}) | {m} | {_fmt(t2['sr'])}{_ci(v2.get('sr'))} | {_fmt(t2['relational_sr'])}{_ci(v2.get('relational_sr'))} "
                f"| {_fmt(q['verify_precision'])}{_ci(vq.get('verify_precision'))} | {_fmt(q['verify_fpr'])} "
                f"| {_fmt(q['assoc_precision'])} | {_fmt(q['assoc_recall'])} |"
            )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="mixed")
    ap.add_argument("--methods", default="corelnav,embedding,no-crossnode,vln-game-dual")
    ap.add_argument("--profiles", default="oracle,realistic,harsh")
    ap.add_argument("--episodes", default="10", help="N, or per profile: 12,realistic=30")
    ap.add_argument("--seed", type=int, default=100, help="not the README's bench seed (0)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ticks", type=int, default=None)
    ap.add_argument("--embedder", default=None)
    args = ap.parse_args()
    profiles = args.profiles.split(",")
    counts = episodes_for(args.episodes, profiles)
    results = {p: (counts[p], run(p, counts[p], args)) for p in profiles}
    print(table(results))


if __name__ == "__main__":
    main()
