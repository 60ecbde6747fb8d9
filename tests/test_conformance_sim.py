"""The simulator passes the shared adapter conformance suite (with and without noise)."""

import pytest

from adapters.conformance import check_adapter
from adapters.sim import SimAdapter, generate_episode
from engine.adapter import Adapter
from engine.events.types import CommandIssued
from engine.mission import Mission


@pytest.fixture(scope="module")
def mission() -> Mission:
    return generate_episode("mixed", 0, 7)


def test_sim_adapter_conforms(mission: Mission) -> None:
    check_adapter(SimAdapter, mission, ticks=15)


def test_sim_adapter_conforms_with_noise(mission: Mission) -> None:
    noisy = mission.model_copy(
        update={
            "noise": {
                "miss_rate": 0.2,
                "spurious_rate": 0.3,
                "swap_rate": 0.3,
                "merge_rate": 0.3,
                "pose_drift": 0.05,
            }
        }
    )
    check_adapter(SimAdapter, noisy, ticks=10)


class _Teleporting(SimAdapter):
    """A broken adapter: every forward jumps a metre."""

    def execute(self, commands, tick):  # type: ignore[no-untyped-def]
        for rb in self.robots.values():
            rb.collider.radius = 0.0
        out = super().execute(commands, tick)
        return [
            e.model_copy(update={"distance": 1.0}) if getattr(e, "action", None) == "forward" else e
            for e in out
        ]


class _Nondeterministic(SimAdapter):
    calls = 0

    def start(self, mission):  # type: ignore[no-untyped-def]
        type(self).calls += 1
        return super().start(
            mission.model_copy(update={"seed": mission.seed + type(self).calls, "world": None})
        )


def test_checker_catches_bad_distance(mission: Mission) -> None:
    with pytest.raises(AssertionError, match="distance"):
        check_adapter(_Teleporting, mission, ticks=5)


def test_checker_catches_nondeterminism(mission: Mission) -> None:
    with pytest.raises(AssertionError, match="not deterministic"):
        check_adapter(_Nondeterministic, mission, ticks=2)


def test_protocols(mission: Mission) -> None:
    a = SimAdapter()
    assert isinstance(a, Adapter)
    a.start(mission)
    out = a.execute([CommandIssued(robot="r0", kind="stop")], 1)
    assert [type(e).__name__ for e in out] == [
        "ActionExecuted",
        "FrameObserved",
        "ActionExecuted",
        "FrameObserved",
    ]
    a.close()
    a.close()
