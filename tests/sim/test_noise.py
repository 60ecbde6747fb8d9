"""Perception noise: off by default, each knob does what it says, seeded per tick."""

from __future__ import annotations

import numpy as np

from adapters.sim.noise import SPURIOUS_ID_BASE, PerceptionNoise
from engine.events.base import Pose


def _frame() -> tuple[np.ndarray, dict[int, str]]:
    inst = np.zeros((40, 60), np.uint16)
    inst[5:20, 5:20] = 3
    inst[5:20, 20:35] = 7  # touches 3
    inst[25:35, 40:55] = 9
    return inst, {3: "chair", 7: "table", 9: "bed"}


def test_off_by_default_is_identity() -> None:
    inst, cats = _frame()
    n = PerceptionNoise({}, 1)
    out, c = n.apply(inst, cats, "r0", 4)
    assert out is inst and c == cats
    assert n.reported("r0", Pose(x=1, y=2)) == Pose(x=1, y=2)


def test_each_knob() -> None:
    inst, cats = _frame()
    miss, c = PerceptionNoise({"miss_rate": 1.0}, 1).apply(inst, cats, "r0", 1)
    assert not miss.any() and c == {}
    spur, c = PerceptionNoise({"spurious_rate": 1.0}, 1).apply(inst, cats, "r0", 1)
    fake = [i for i in c if i >= SPURIOUS_ID_BASE]
    assert len(fake) == 1 and (spur == fake[0]).any()
    sw, c = PerceptionNoise({"swap_rate": 1.0}, 1).apply(inst, cats, "r0", 1)
    diff = sw != inst
    assert (
        diff.any()
        and set(inst[diff].tolist()) == set(sw[diff].tolist())
        and len(set(inst[diff].tolist())) == 2
    )
    assert sorted(np.unique(sw).tolist()) == sorted(np.unique(inst).tolist())
    mg, c = PerceptionNoise({"merge_rate": 1.0}, 1).apply(inst, cats, "r0", 1)
    assert len(c) == 2 and 9 in c and ((mg == 3).sum() == 450 or (mg == 7).sum() == 450)
    assert inst[10, 10] == 3  # input untouched


def test_seeded_and_drift_grows_with_distance() -> None:
    inst, cats = _frame()
    a = PerceptionNoise({"miss_rate": 0.5}, 3).apply(inst, cats, "r0", 8)[0]
    b = PerceptionNoise({"miss_rate": 0.5}, 3).apply(inst, cats, "r0", 8)[0]
    assert a.tobytes() == b.tobytes()
    n = PerceptionNoise({"pose_drift": 0.1}, 3)
    for t in range(40):
        n.moved("r0", 0.25, t)
    p = n.reported("r0", Pose(x=0, y=0))
    assert 0.5 < np.hypot(p.x, p.y) <= 1.0 + 1e-9  # 10 m travelled, 0.1 m/m, direction wanders
