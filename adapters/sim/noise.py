"""Perception and pose noise for the simulator, all off by default.

Why: the simulator's oracle masks are perfect, but the engine's instance bookkeeping
and verification must survive the failure modes of a real detector + tracker (missed
detections, hallucinated blobs, id switches, merged masks) and of odometry (drift). Each
is one knob in ``mission.noise``:

=============  ===========================================================================
miss_rate      probability that an instance is dropped from a frame's mask (pixels -> 0)
spurious_rate  probability that a frame gains a fake blob (random category, fresh id >= 60000)
swap_rate      probability that two instance ids present in a frame swap pixels
merge_rate     probability that two touching instances merge under one id
pose_drift     metres of reported-position drift per metre travelled (pose_gt stays true)
=============  ===========================================================================

Randomness comes from a ``numpy`` Generator seeded by (mission seed, robot, tick, view)
through :func:`~adapters.sim.world.stable_seed`, so noisy runs are reproducible and a
frame's noise does not depend on what other robots did.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from adapters.sim.catalog import CATEGORIES
from adapters.sim.world import rng_for
from engine.events.base import Frozen, Pose

SPURIOUS_ID_BASE = 60000


class NoiseSpec(Frozen):
    miss_rate: float = Field(0.0, ge=0.0, le=1.0)
    spurious_rate: float = Field(0.0, ge=0.0, le=1.0)
    swap_rate: float = Field(0.0, ge=0.0, le=1.0)
    merge_rate: float = Field(0.0, ge=0.0, le=1.0)
    pose_drift: float = Field(0.0, ge=0.0, le=1.0)

    @property
    def masks_on(self) -> bool:
        return any(
            v > 0 for v in (self.miss_rate, self.spurious_rate, self.swap_rate, self.merge_rate)
        )


class PerceptionNoise:
    """Applies :class:`NoiseSpec` to frames and keeps each robot's odometry drift."""

    def __init__(self, spec: NoiseSpec | dict[str, object], seed: int):
        self.spec = spec if isinstance(spec, NoiseSpec) else NoiseSpec.model_validate(spec)
        self.seed = int(seed)
        self._drift: dict[str, tuple[float, float]] = {}
        self._next_fake = 0

    # -- masks
    def apply(
        self,
        instances: np.ndarray,
        categories: dict[int, str],
        robot: str,
        tick: int,
        view: int = -1,
    ) -> tuple[np.ndarray, dict[int, str]]:
        """Return noisy (instances, categories); the inputs are not modified."""
        sp = self.spec
        if not sp.masks_on:
            return instances, categories
        rng = rng_for("noise", self.seed, robot, tick, view)
        inst = np.array(instances, copy=True)
        cats = dict(categories)
        ids = sorted(cats)
        if sp.miss_rate > 0:
            for i in ids:
                if rng.random() < sp.miss_rate:
                    inst[inst == i] = 0
                    cats.pop(i, None)
        ids = sorted(cats)
        if sp.swap_rate > 0 and len(ids) >= 2 and rng.random() < sp.swap_rate:
            a, b = (int(v) for v in rng.choice(ids, 2, replace=False))
            ma, mb = inst == a, inst == b
            inst[ma], inst[mb] = b, a
        if sp.merge_rate > 0 and len(ids) >= 2 and rng.random() < sp.merge_rate:
            pairs = _touching_pairs(inst, ids)
            if pairs:
                a, b = pairs[int(rng.integers(len(pairs)))]
                inst[inst == b] = a
                cats.pop(b, None)
        if sp.spurious_rate > 0 and rng.random() < sp.spurious_rate:
            h, w = inst.shape
            bh, bw = (
                int(rng.integers(max(2, h // 12), max(3, h // 4))),
                int(rng.integers(max(2, w // 12), max(3, w // 4))),
            )
            r0, c0 = int(rng.integers(0, h - bh + 1)), int(rng.integers(0, w - bw + 1))
            fid = SPURIOUS_ID_BASE + (self._next_fake % (65536 - SPURIOUS_ID_BASE))
            self._next_fake += 1
            inst[r0 : r0 + bh, c0 : c0 + bw] = fid
            cats[fid] = CATEGORIES[int(rng.integers(len(CATEGORIES)))]
        present = {int(v) for v in np.unique(inst)} - {0}
        return inst, {i: c for i, c in cats.items() if i in present}

    # -- odometry
    def moved(self, robot: str, distance: float, tick: int) -> None:
        """Accumulate drift for ``distance`` metres travelled (direction wanders slowly)."""
        if self.spec.pose_drift <= 0 or distance <= 0:
            return
        base = rng_for("drift-dir", self.seed, robot).uniform(-math.pi, math.pi)
        ang = base + rng_for("drift", self.seed, robot, tick).normal(0.0, 0.3)
        dx, dy = self._drift.get(robot, (0.0, 0.0))
        m = self.spec.pose_drift * distance
        self._drift[robot] = (dx + m * math.cos(ang), dy + m * math.sin(ang))

    def reported(self, robot: str, gt: Pose) -> Pose:
        dx, dy = self._drift.get(robot, (0.0, 0.0))
        if dx == 0.0 and dy == 0.0:
            return gt
        return Pose(x=gt.x + dx, y=gt.y + dy, yaw=gt.yaw)


def _touching_pairs(inst: np.ndarray, ids: list[int]) -> list[tuple[int, int]]:
    """Id pairs whose masks share a horizontal or vertical pixel border."""
    pairs: set[tuple[int, int]] = set()
    for a, b in ((inst[:, :-1], inst[:, 1:]), (inst[:-1, :], inst[1:, :])):
        m = (a != b) & (a != 0) & (b != 0)
        u, v = a[m].astype(np.int64), b[m].astype(np.int64)
        for key in np.unique(np.minimum(u, v) * 65536 + np.maximum(u, v)).tolist():
            pairs.add((int(key) // 65536, int(key) % 65536))
    allowed = set(ids)
    return sorted(p for p in pairs if p[0] in allowed and p[1] in allowed)
