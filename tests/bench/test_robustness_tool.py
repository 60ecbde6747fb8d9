"""tools/robustness.py: episodes per profile, so the claim's profile can have more."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
from robustness import episodes_for  # noqa: E402

PROFILES = ["oracle", "realistic", "harsh"]


def test_one_count_for_every_profile_or_one_per_profile() -> None:
    assert episodes_for("10", PROFILES) == {"oracle": 10, "realistic": 10, "harsh": 10}
    assert episodes_for("12,realistic=30", PROFILES) == {"oracle": 12, "realistic": 30, "harsh": 12}


def test_a_profile_without_a_count_or_an_unknown_one_is_refused() -> None:
    with pytest.raises(SystemExit, match="no count for 'oracle'"):
        episodes_for("realistic=30", PROFILES)
    with pytest.raises(SystemExit, match="'noisy' is not one of"):
        episodes_for("12,noisy=3", PROFILES)
