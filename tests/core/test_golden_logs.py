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
#: logs recorded before a policy setting existed; they replay with the value they ran under
#: (``engine.policies.config.ABSENT_IN_OLD_LOGS``), never with today's default
BEFORE_SETTINGS = sorted((Path(__file__).parent.parent / "golden" / "legacy").glob("pre-*.mcap"))


def test_there_are_golden_logs() -> None:
    assert GOLDEN, "tests/golden has no logs: run tools/regen_golden.py"


@pytest.mark.parametrize("path", GOLDEN + BEFORE_SETTINGS, ids=[p.stem for p in GOLDEN + BEFORE_SETTINGS])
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


def test_a_log_from_before_surface_rows_replays_with_centres_rows() -> None:
    """The log predates ``verify.surface_rows``: its config lacks the key, and it is rebuilt false."""
    from engine.policies.config import PolicyConfig

    path = next(p for p in BEFORE_SETTINGS if "surface-rows" in p.name)
    events, _ = read_log(path)
    assert "surface_rows" not in events[0].policy["verify"]
    assert policy_from_log(events[0].preset, events[0].policy).config.verify.surface_rows is False
    assert PolicyConfig().verify.surface_rows is True


def test_every_setting_newer_than_a_log_rebuilds_at_the_value_the_log_ran_under() -> None:
    """A logged config lacking a setting gets ``ABSENT_IN_OLD_LOGS``'s value, not today's default."""
    from engine.policies.config import ABSENT_IN_OLD_LOGS, PolicyConfig, logged_config

    today = PolicyConfig().model_dump(mode="json")
    for (section, key), old in ABSENT_IN_OLD_LOGS.items():
        assert today[section][key] != old, f"{section}.{key}: the entry is only needed when the default changed"
        config = {s: dict(v) if isinstance(v, dict) else v for s, v in today.items()}
        del config[section][key]
        assert getattr(getattr(logged_config(config), section), key) == old
        assert getattr(getattr(logged_config(today), section), key) == today[section][key]  # a logged value stands
