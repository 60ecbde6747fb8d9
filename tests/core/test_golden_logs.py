"""Golden logs (tests/golden/*.mcap) replay strictly with the current code.

They were recorded by ``tools/regen_golden.py``. A divergence means the engine no longer
makes the decisions it made then: a regression, or an intended change (then regenerate
them and say why in the commit).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from engine.events.log import log_digest, read_log
from engine.policies.presets import policy_from_log
from engine.replay import replay

GOLDEN = sorted((Path(__file__).parent.parent / "golden").glob("*.mcap"))


def test_there_are_golden_logs() -> None:
    assert GOLDEN, "tests/golden has no logs: run tools/regen_golden.py"


@pytest.mark.parametrize("path", GOLDEN, ids=[p.stem for p in GOLDEN])
def test_golden_log_replays_without_divergence(path: Path) -> None:
    events, report = read_log(path)
    assert not report.truncated
    assert log_digest(events) == path.with_suffix(".digest").read_text().strip()
    start = events[0]
    result = replay(events, policy_from_log(start.preset, start.policy))
    assert result.divergence is None, (
        f"{path.name} diverges at tick {result.divergence.tick} ({result.divergence.event}); "
        "if the change is intended, run tools/regen_golden.py"
    )
