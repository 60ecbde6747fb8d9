"""Regenerate the golden logs in tests/golden (run after an intended behaviour change).

    .venv/bin/python tools/regen_golden.py [PRESET ...]     # every case, or those presets'

A golden log is a short recorded mission; CI replays each one strictly
(tests/core/test_golden_logs.py). A divergence there means the engine no longer makes
the decisions it made when the log was recorded: either a regression, or an intended
change — then rerun this script and commit the new logs with a message saying why.
"""

from __future__ import annotations

from pathlib import Path

from adapters.sim.episodes import generate_episode
from corelnav.backends import make_adapter
from corelnav.providers import build_gateway, models_info
from engine.policies.presets import make_policy, prepare_mission
from engine.runtime import run_mission

GOLDEN = Path(__file__).resolve().parents[1] / "tests" / "golden"
CASES = (("mixed", 2, "corelnav", 50), ("relational", 4, "no-crossnode", 40), ("objnav2", 0, "co-navgpt", 40),
         ("mixed", 2, "vln-game-dual", 60))


def main(only: list[str] | None = None) -> None:
    """Every case, or those whose preset is in ``only`` (``regen_golden.py vln-game-dual``)."""
    for suite, index, preset, ticks in CASES:
        if only and preset not in only:
            continue
        m = generate_episode(suite, index, 0)
        m = m.model_copy(update={"models": m.models.model_copy(update={"embedder": "hash"})})
        policy = make_policy(preset)
        m = prepare_mission(m, policy.config)
        out = GOLDEN / f"{suite}-{index}-{preset}.mcap"
        res = run_mission(m, make_adapter(m), policy, build_gateway(m.models), out=out, ticks=ticks, models_info=models_info(m.models))
        (GOLDEN / f"{out.stem}.digest").write_text(res.digest + "\n")
        print(out, res.digest, f"{out.stat().st_size / 1e6:.1f} MB")


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
