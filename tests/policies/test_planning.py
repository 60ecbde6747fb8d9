"""Planning primitives: traversability, distance fields, A*, waypoints, action count."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.policies.planning import (
    action_count,
    astar,
    cells_to_waypoints,
    distance_field,
    extract_path,
    snap_to_traversable,
    traversable,
)
from engine.reducers.state import FREE, OCCUPIED, UNKNOWN, OccupancyMap, frozen_array

RES = 0.075


def occ_from(grid: np.ndarray) -> OccupancyMap:
    return OccupancyMap(0.0, 0.0, RES, frozen_array(grid.astype(np.int8)), frozen_array(np.zeros(grid.shape, np.uint8)))


def test_traversable_respects_clearance_and_unknown() -> None:
    g = np.full((20, 20), FREE, dtype=np.int8)
    g[:, 10] = OCCUPIED
    g[:, 15:] = UNKNOWN
    tr = traversable(occ_from(g), 0.2)  # 0.2 m = 2.67 cells: cells 3+ away are ok
    assert not tr[5, 10] and not tr[5, 8] and not tr[5, 12]
    assert tr[5, 7] and tr[5, 13]
    assert not tr[5, 15:].any()  # unknown is never traversable
    assert tr[5, 14]  # unknown next door does not shrink clearance


def test_distance_field_matches_astar_on_a_wall_with_door() -> None:
    g = np.full((60, 60), FREE, dtype=np.int8)
    g[30, :] = OCCUPIED
    g[30, 40:50] = FREE
    tr = traversable(occ_from(g), 0.1)
    dist, pred = distance_field(tr, (10, 10), RES)
    res = astar(tr, (10, 10), (50, 10), RES)
    assert res is not None
    cells, length = res
    assert math.isclose(length, float(dist[50, 10]), rel_tol=1e-9)
    path = extract_path(pred, (10, 10), (50, 10))
    assert path[0] == (10, 10) and path[-1] == (50, 10)
    assert len(path) == len(cells)
    assert all(tr[r, c] for r, c in path)
    assert length > 40 * RES  # detour through the door, longer than straight


def test_unreachable_goal() -> None:
    g = np.full((30, 30), FREE, dtype=np.int8)
    g[15, :] = OCCUPIED
    tr = traversable(occ_from(g), 0.0)
    dist, pred = distance_field(tr, (5, 5), RES)
    assert math.isinf(dist[25, 5])
    assert extract_path(pred, (5, 5), (25, 5)) == []
    assert astar(tr, (5, 5), (25, 5), RES) is None


def test_start_snaps_to_nearest_traversable() -> None:
    g = np.full((30, 30), FREE, dtype=np.int8)
    g[:, 0] = OCCUPIED
    tr = traversable(occ_from(g), 0.2)
    assert not tr[10, 1]
    assert snap_to_traversable(tr, (10, 1), RES) == (10, 3)
    dist, pred = distance_field(tr, (10, 1), RES)
    assert dist[10, 3] == 0.0
    assert extract_path(pred, (10, 1), (10, 6))[:2] == [(10, 1), (10, 3)]
    g2 = np.full((30, 30), OCCUPIED, dtype=np.int8)
    d2, _ = distance_field(traversable(occ_from(g2), 0.2), (10, 10), RES)
    assert np.isinf(d2).all()


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_astar_agrees_with_distance_field(seed: int) -> None:
    rng = np.random.default_rng(seed)
    g = np.where(rng.random((25, 25)) < 0.25, OCCUPIED, FREE).astype(np.int8)
    tr = traversable(occ_from(g), 0.0)
    cells = np.argwhere(tr)
    if len(cells) < 2:
        return
    s, t = (tuple(int(v) for v in cells[i]) for i in rng.choice(len(cells), 2, replace=False))
    dist, _ = distance_field(tr, s, RES)  # type: ignore[arg-type]
    res = astar(tr, s, t, RES)  # type: ignore[arg-type]
    if math.isinf(dist[t]):
        assert res is None
    else:
        assert res is not None and math.isclose(res[1], float(dist[t]), rel_tol=1e-9, abs_tol=1e-12)


def test_waypoints_end_at_goal_and_are_spaced() -> None:
    occ = occ_from(np.zeros((40, 40), dtype=np.int8))
    cells = [(5, c) for c in range(5, 30)]
    wps = cells_to_waypoints(occ, cells, spacing_m=0.5)
    assert wps[-1] == occ.to_xy(5, 29)
    gaps = [math.dist(a, b) for a, b in zip(wps[:-1], wps[1:], strict=True)]
    assert all(0.4 <= g <= 0.6 for g in gaps[:-1])
    assert cells_to_waypoints(occ, [(3, 3)]) == (occ.to_xy(3, 3),)
    assert cells_to_waypoints(occ, []) == ()


def test_action_count_straight_and_turning() -> None:
    assert action_count([(0.0, 0.0), (1.0, 0.0)], 0.0) == 4
    assert action_count([(0.0, 0.0), (1.0, 0.0)], math.pi / 2) == 3 + 4
    # L-shape: 1 m east, then 1 m north (a 90 degree turn = 3 primitives)
    assert action_count([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)], 0.0) == 4 + 3 + 4
    assert action_count([(0.0, 0.0)], 0.0) == 0
    assert action_count([(0.0, 0.0), (0.6, 0.0)], 0.0) == 3  # ceil(0.6 / 0.25)


def test_distance_field_goes_around_a_wall_on_a_270_grid() -> None:
    # (its speed is the planning benchmark's to report, not a timed test)
    g = np.zeros((270, 270), dtype=np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = OCCUPIED
    g[135, :200] = OCCUPIED
    tr = traversable(occ_from(g), 0.2)
    dist, _ = distance_field(tr, (20, 20), RES)
    assert np.isfinite(dist[250, 20])
    # the way round the wall's free end is longer than the straight line through it
    assert dist[250, 20] > (250 - 20) * RES + 1.0
