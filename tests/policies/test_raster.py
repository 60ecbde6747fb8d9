"""The policies' raster operations return exactly what scipy.ndimage returns (labels,
their order and every bit of the distances), so replacing ndimage moved no decision."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from engine.policies.raster import dilate8, distance_to_zero, label

EIGHT = np.ones((3, 3), dtype=bool)


@st.composite
def grids(draw: st.DrawFn, max_side: int = 64) -> np.ndarray:
    h = draw(st.integers(1, max_side))
    w = draw(st.integers(1, max_side))
    p = draw(st.floats(0.0, 1.0))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    g: np.ndarray = rng.random((h, w)) < p
    if draw(st.booleans()):  # blobs and corridors rather than salt and pepper
        g = ndimage.binary_opening(g)
    return g


@settings(max_examples=300, deadline=None)
@given(grids())
def test_label_matches_scipy_in_both_connectivities(g: np.ndarray) -> None:
    for conn, structure in ((4, None), (8, EIGHT)):
        want, n = ndimage.label(g, structure=structure)
        got, k = label(g, conn)
        assert k == n
        np.testing.assert_array_equal(got, want)


def test_label_numbers_components_in_raster_order_of_their_first_cell() -> None:
    # Component A's first cell (1, 0) is scanned after B's (0, 3); a 2x2-block labelling
    # (OpenCV's default) meets A's block first and would number it 1.
    g = np.zeros((3, 5), dtype=bool)
    g[1, 0] = g[2, 0] = True  # A
    g[0, 3] = True  # B
    got, n = label(g, 8)
    assert n == 2 and got[0, 3] == 1 and got[1, 0] == 2
    np.testing.assert_array_equal(got, ndimage.label(g, structure=EIGHT)[0])


def test_label_on_large_grids_matches_scipy() -> None:
    # large enough that OpenCV labels in parallel stripes
    rng = np.random.default_rng(7)
    for shape in ((700, 650), (1200, 300)):
        g = ndimage.binary_opening(rng.random(shape) < 0.6)
        for conn, structure in ((4, None), (8, EIGHT)):
            want, n = ndimage.label(g, structure=structure)
            got, k = label(g, conn)
            assert k == n
            np.testing.assert_array_equal(got, want)


def test_label_rejects_other_connectivities() -> None:
    with pytest.raises(ValueError, match="connectivity"):
        label(np.ones((2, 2), dtype=bool), 6)


@settings(max_examples=300, deadline=None)
@given(grids())
def test_dilate8_matches_scipy(g: np.ndarray) -> None:
    np.testing.assert_array_equal(dilate8(g), ndimage.binary_dilation(g, structure=EIGHT))


@settings(max_examples=300, deadline=None)
@given(grids())
def test_distance_to_zero_matches_scipy_bit_for_bit(g: np.ndarray) -> None:
    want = ndimage.distance_transform_edt(g)
    got = distance_to_zero(g)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, want)


def test_distance_to_zero_far_from_few_zeros() -> None:
    # distances of hundreds of cells: the squared distance is recovered exactly from float32
    rng = np.random.default_rng(3)
    for shape in ((900, 1100), (1500, 40)):
        g = np.ones(shape, dtype=bool)
        g[rng.integers(0, shape[0], 2), rng.integers(0, shape[1], 2)] = False
        np.testing.assert_array_equal(distance_to_zero(g), ndimage.distance_transform_edt(g))


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (6, 1), (5, 9)])
def test_distance_to_zero_without_any_zero_is_scipys_answer(shape: tuple[int, int]) -> None:
    g = np.ones(shape, dtype=bool)
    np.testing.assert_array_equal(distance_to_zero(g), ndimage.distance_transform_edt(g))
