"""The simulator passes the shared adapter conformance suite, bare and through the
perception model at every profile (and with a legacy ``noise`` section)."""

import numpy as np
import pytest

from adapters.conformance import check_adapter
from adapters.perception import PerceivedAdapter, PerceptionSpec, spec_for_mission
from adapters.sim import SimAdapter, generate_episode
from engine.adapter import Adapter
from engine.events.types import CommandIssued, Detection, FrameObserved
from engine.mission import Mission


@pytest.fixture(scope="module")
def mission() -> Mission:
    return generate_episode("mixed", 0, 7)


def test_sim_adapter_conforms(mission: Mission) -> None:
    check_adapter(SimAdapter, mission, ticks=15)


@pytest.mark.parametrize("profile", ["oracle", "realistic", "harsh"])
def test_the_perceived_sim_adapter_conforms_at_every_profile(mission: Mission, profile: str) -> None:
    spec = PerceptionSpec.model_validate({"profile": profile})
    check_adapter(lambda: PerceivedAdapter(SimAdapter(), spec), mission, ticks=15)


def test_the_perceived_sim_adapter_conforms_with_a_legacy_noise_section(mission: Mission) -> None:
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
    spec = spec_for_mission(noisy)
    check_adapter(lambda: PerceivedAdapter(SimAdapter(), spec), noisy, ticks=10)


class _Unseeded(PerceivedAdapter):
    """A broken wrapper: its perturbations are not a function of the seed alone."""

    runs = 0

    def __init__(self) -> None:
        type(self).runs += 1
        super().__init__(SimAdapter(), PerceptionSpec(profile="realistic"), seed=type(self).runs)


def test_checker_catches_unseeded_perturbations(mission: Mission) -> None:
    with pytest.raises(AssertionError, match="not deterministic"):
        check_adapter(_Unseeded, mission, ticks=3)


def _frames_rewritten(update):  # type: ignore[no-untyped-def]
    class Broken(SimAdapter):
        def start(self, mission):  # type: ignore[no-untyped-def]
            return [e.model_copy(update=update(e)) if isinstance(e, FrameObserved) else e for e in super().start(mission)]

    return Broken


@pytest.mark.parametrize(
    ("update", "message"),
    [
        (lambda e: {"detections": e.detections[1:]}, "have no detection"),
        (lambda e: {"detections": (*e.detections, Detection(id=65000, category="sofa"))}, "not in the mask"),
        (lambda e: {"detections": (*e.detections, e.detections[0])}, "more than once"),
        (lambda e: {"detections": (e.detections[0].model_copy(update={"category": "throne"}), *e.detections[1:])},
         "not in engine.vocabulary"),
        (lambda e: {"detections": (e.detections[0].model_copy(update={"score": 1.5}), *e.detections[1:])}, "score"),
        (lambda e: {"mask": np.asarray(e.mask)[:-1]}, "mask must be uint16 of the depth's shape"),
    ],
)
def test_checker_catches_a_broken_detection_contract(mission: Mission, update, message: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(AssertionError, match=message):
        check_adapter(_frames_rewritten(update), mission, ticks=1)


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


class _ForgetsPaths(SimAdapter):
    """A broken snapshot: it keeps the poses but not the paths being followed."""

    def snapshot(self) -> dict:  # type: ignore[type-arg]
        snap = super().snapshot()
        for r in snap["robots"]:
            r["path"] = []
        return snap


class _ForgetsTracks(PerceivedAdapter):
    """A broken snapshot of the perception model: the tracker's memory is lost."""

    def __init__(self) -> None:
        super().__init__(SimAdapter(), PerceptionSpec(profile="realistic"))

    def snapshot(self) -> dict:  # type: ignore[type-arg]
        snap = super().snapshot()
        for r in snap["robots"].values():
            r["tracks"] = []
        return snap


@pytest.mark.parametrize("broken", [_ForgetsPaths, _ForgetsTracks], ids=["sim-paths", "perception-tracks"])
def test_checker_catches_a_snapshot_that_forgets_state(mission: Mission, broken: type) -> None:
    with pytest.raises(AssertionError, match="restored from the snapshot at tick"):
        check_adapter(broken, mission, ticks=12)


def test_a_restore_refuses_another_versions_record(mission: Mission) -> None:
    a = PerceivedAdapter(SimAdapter(), PerceptionSpec(profile="realistic"))
    a.start(mission)
    snap = a.snapshot()
    with pytest.raises(ValueError, match="version"):
        PerceivedAdapter(SimAdapter(), PerceptionSpec(profile="realistic")).restore(mission, {**snap, "format": 99})
    with pytest.raises(ValueError, match="another perception spec"):
        PerceivedAdapter(SimAdapter(), PerceptionSpec(profile="harsh")).restore(mission, snap)
    with pytest.raises(ValueError, match="simulator version"):
        SimAdapter().restore(mission, {**snap["inner"], "format": 99})
