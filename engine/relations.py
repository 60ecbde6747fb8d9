"""Geometric spatial-relation predicates over axis-aligned 3-D boxes.

One definition serves two users: the simulator's ground truth (true object boxes) and
the offline geometric verifier (boxes of observed point caches). Keeping them in one
place means the oracle and the verifier can only disagree through *perception*
(what was observed), never through differing definitions.

Thresholds (metres) are documented constants so that papers can cite them:

=========  ==============================================================================
near       horizontal footprint gap <= ``NEAR_GAP`` (1.0)
next_to    gap <= ``NEXT_TO_GAP`` (0.5) and vertical extents overlap
on         target bottom within ``ON_Z_TOL`` (0.10) of support top, target footprint
           centre inside the support footprint
under      support bottom >= target top - ``VERTICAL_TOL`` (0.05) and footprints overlap
           after growing the target by ``VERTICAL_MARGIN`` (0.30); gap above <= 1.5
above      target bottom >= support top - ``VERTICAL_TOL`` and footprints overlap after
           growing the support by ``VERTICAL_MARGIN``; gap <= 1.5
between    target centre projects onto the open segment between the two supports'
           centres at parameter u in (``BETWEEN_U_MIN``, 1 - ``BETWEEN_U_MIN``), lies
           within ``BETWEEN_LATERAL`` (0.6) + half the target's smaller side of that
           segment, and each support is within ``BETWEEN_MAX_GAP`` (2.0) of the target
=========  ==============================================================================

``slack`` (metres, default 0) widens the vertical tolerances of ``on``, ``under`` and
``above`` for boxes that are known only to a resolution: a box of voxels
``resolution_m`` on a side stands a surface anywhere within a voxel of where it reads,
so two surfaces that touch read a gap of 0 or -1 voxel (either bound can land in the
next voxel). With 5 cm voxels that is exactly ``-VERTICAL_TOL``, where rounding decides;
``slack = resolution_m / 2`` passes it, while a gap of -2 voxels (a lamp on a nightstand
10 cm below the top of the bed beside it) still fails. The ground truth, from exact
boxes, uses none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

NEAR_GAP = 1.0
NEXT_TO_GAP = 0.5
ON_Z_TOL = 0.10
VERTICAL_TOL = 0.05
VERTICAL_MARGIN = 0.30
VERTICAL_MAX_GAP = 1.5
BETWEEN_U_MIN = 0.1
BETWEEN_LATERAL = 0.6
BETWEEN_MAX_GAP = 2.0


@dataclass(frozen=True)
class Box:
    """Axis-aligned box in the map frame (metres)."""

    xmin: float
    ymin: float
    zmin: float
    xmax: float
    ymax: float
    zmax: float

    @property
    def center_xy(self) -> tuple[float, float]:
        return ((self.xmin + self.xmax) / 2.0, (self.ymin + self.ymax) / 2.0)

    @property
    def min_side(self) -> float:
        return min(self.xmax - self.xmin, self.ymax - self.ymin)

    def grown(self, m: float) -> Box:
        return Box(self.xmin - m, self.ymin - m, self.zmin, self.xmax + m, self.ymax + m, self.zmax)


def footprint_gap(a: Box, b: Box) -> float:
    """Horizontal distance between two footprints (0 when they touch or overlap)."""
    dx = max(0.0, max(a.xmin, b.xmin) - min(a.xmax, b.xmax))
    dy = max(0.0, max(a.ymin, b.ymin) - min(a.ymax, b.ymax))
    return math.hypot(dx, dy)


def footprints_overlap(a: Box, b: Box) -> bool:
    return a.xmin < b.xmax and b.xmin < a.xmax and a.ymin < b.ymax and b.ymin < a.ymax


def near(t: Box, s: Box) -> bool:
    return footprint_gap(t, s) <= NEAR_GAP


def next_to(t: Box, s: Box) -> bool:
    z_overlap = min(t.zmax, s.zmax) - max(t.zmin, s.zmin) > 0.0
    return footprint_gap(t, s) <= NEXT_TO_GAP and z_overlap


def on(t: Box, s: Box, slack: float = 0.0) -> bool:
    cx, cy = t.center_xy
    inside = s.xmin <= cx <= s.xmax and s.ymin <= cy <= s.ymax
    return abs(t.zmin - s.zmax) <= ON_Z_TOL + slack and inside


def under(t: Box, s: Box, slack: float = 0.0) -> bool:
    gap = s.zmin - t.zmax
    return gap >= -(VERTICAL_TOL + slack) and gap <= VERTICAL_MAX_GAP and footprints_overlap(t.grown(VERTICAL_MARGIN), s)


def above(t: Box, s: Box, slack: float = 0.0) -> bool:
    gap = t.zmin - s.zmax
    return gap >= -(VERTICAL_TOL + slack) and gap <= VERTICAL_MAX_GAP and footprints_overlap(s.grown(VERTICAL_MARGIN), t)


def between(t: Box, s1: Box, s2: Box) -> bool:
    ax, ay = s1.center_xy
    bx, by = s2.center_xy
    cx, cy = t.center_xy
    vx, vy = bx - ax, by - ay
    seg2 = vx * vx + vy * vy
    if seg2 < 1e-9:
        return False
    u = ((cx - ax) * vx + (cy - ay) * vy) / seg2
    if not (BETWEEN_U_MIN < u < 1.0 - BETWEEN_U_MIN):
        return False
    lateral = abs((cx - ax) * vy - (cy - ay) * vx) / math.sqrt(seg2)
    if lateral > BETWEEN_LATERAL + 0.5 * t.min_side:
        return False
    return footprint_gap(t, s1) <= BETWEEN_MAX_GAP and footprint_gap(t, s2) <= BETWEEN_MAX_GAP


def holds(predicate: str, target: Box, supports: tuple[Box, ...], slack: float = 0.0) -> bool:
    """Evaluate ``predicate(target, supports)``; arity is checked by the caller.

    ``slack`` widens the vertical tolerances (``on``, ``under``, ``above``) for boxes known
    to a resolution (see the module's docstring); the horizontal predicates ignore it.
    """
    if predicate == "between":
        if len(supports) != 2:
            raise ValueError("between takes exactly two supports")
        return between(target, supports[0], supports[1])
    if len(supports) != 1:
        raise ValueError(f"{predicate} takes exactly one support")
    vertical = _VERTICAL.get(predicate)
    if vertical is not None:
        return vertical(target, supports[0], slack)
    fn = _HORIZONTAL.get(predicate)
    if fn is None:
        raise ValueError(f"unknown predicate {predicate!r}")
    return fn(target, supports[0])


_VERTICAL = {"on": on, "under": under, "above": above}
_HORIZONTAL = {"near": near, "next_to": next_to}
