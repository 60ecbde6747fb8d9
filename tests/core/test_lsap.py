"""The final assignment's solver returns exactly scipy's assignment, ties included, so
leaving scipy.optimize moved no decision."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment as scipy_lsap

from engine.lsap import linear_sum_assignment
from engine.policies.targets import UNREACHABLE


@st.composite
def matrices(draw: st.DrawFn) -> np.ndarray:
    nr = draw(st.integers(1, 9))
    nc = draw(st.integers(1, 9))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["real", "small-int", "tenths", "constant", "unreachable"]))
    if kind == "real":
        m = rng.uniform(0.0, 30.0, (nr, nc)).round(draw(st.integers(0, 4)))
    elif kind == "small-int":  # many ties
        m = rng.integers(0, 3, (nr, nc)).astype(np.float64)
    elif kind == "tenths":  # ties that only hold in exact arithmetic: the order of operations decides
        m = rng.integers(-4, 5, (nr, nc)) * 0.1
    elif kind == "constant":
        m = np.full((nr, nc), float(draw(st.integers(0, 5))))
    else:  # the policy's matrices: path lengths, unreachable pairs at a large finite cost
        m = rng.uniform(0.5, 25.0, (nr, nc)).round(4)
        m[rng.random((nr, nc)) < 0.4] = UNREACHABLE
    return m


def _scipy(m: np.ndarray) -> tuple[list[int], list[int]]:
    r, c = scipy_lsap(m)
    return [int(i) for i in r], [int(j) for j in c]


@settings(max_examples=500, deadline=None)
@given(matrices())
def test_same_assignment_as_scipy(m: np.ndarray) -> None:
    assert linear_sum_assignment(m) == _scipy(m)


@pytest.mark.parametrize("shape", [(3, 3), (2, 5), (5, 2)])
def test_a_constant_matrix_gives_the_identity_as_scipy_does(shape: tuple[int, int]) -> None:
    m = np.ones(shape)
    rows, cols = linear_sum_assignment(m)
    assert (rows, cols) == _scipy(m)
    k = min(shape)
    assert rows == list(range(k)) and cols == list(range(k))


def test_the_matrix_is_solved_as_given_not_shifted_to_non_negative() -> None:
    # shifting every entry by the minimum (as older scipy did) rounds 0.3 - 0.1 and
    # breaks this tie the other way
    m = np.array([[0.3, 0.1, 0.2], [0.4, 0.2, 0.3]])
    assert linear_sum_assignment(m) == _scipy(m) == ([0, 1], [1, 2])


def test_minimum_is_found_where_greedy_fails() -> None:
    m = np.array([[1.0, 2.0], [1.0, 10.0]])  # greedy row 0 -> col 0 costs 11; optimum 3
    assert linear_sum_assignment(m) == ([0, 1], [1, 0])


def test_bad_matrices_are_refused() -> None:
    assert linear_sum_assignment(np.zeros((0, 3))) == ([], [])
    with pytest.raises(ValueError, match="finite"):
        linear_sum_assignment(np.array([[1.0, np.inf]]))
    with pytest.raises(ValueError, match="2-D"):
        linear_sum_assignment(np.zeros(3))
