"""Exact raster operations on boolean grids: connected components, a 3x3 dilation and the
Euclidean distance transform.

Why not ``scipy.ndimage``: importing it costs about a third of a second (it pulls in
``scipy.special`` and, through scipy's array-API layer, numpy's lazily loaded submodules),
which every ``corelnav`` command that decides paid before its first decision, and
OpenCV (already imported to decode the logs' images) computes the same results two to
ten times faster (issue 12). Each function here returns exactly what its
``scipy.ndimage`` counterpart returns, labels and bits included, so no decision moves;
``tests/policies/test_raster.py`` checks that against scipy on random grids.
"""

from __future__ import annotations

import cv2
import numpy as np

_KERNEL_3X3 = np.ones((3, 3), dtype=np.uint8)


def _u8(mask: np.ndarray) -> np.ndarray:
    m = np.ascontiguousarray(mask, dtype=bool)
    return m.view(np.uint8)


def label(mask: np.ndarray, connectivity: int = 4) -> tuple[np.ndarray, int]:
    """Connected components of ``mask``: ``(labels, n)`` as ``scipy.ndimage.label`` gives them
    (``connectivity`` 4: its default structure; 8: a 3x3 structure of ones).

    Labels are 1..n in the raster order of each component's first cell, 0 off the mask.
    OpenCV's Wu (SAUF) labelling numbers components in that order; its default algorithm
    (block-based) does not, so it is named explicitly.
    """
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, not {connectivity}")
    if mask.size == 0:
        return np.zeros(mask.shape, dtype=np.int32), 0
    k, labels = cv2.connectedComponentsWithAlgorithm(
        _u8(mask), connectivity, cv2.CV_32S, cv2.CCL_WU
    )
    return labels, int(k) - 1


def dilate8(mask: np.ndarray) -> np.ndarray:
    """``mask`` grown by one cell in all eight directions (``scipy.ndimage.binary_dilation``
    with a 3x3 structure of ones; outside the grid counts as False)."""
    if mask.size == 0:
        return np.zeros(mask.shape, dtype=bool)
    out: np.ndarray = cv2.dilate(_u8(mask), _KERNEL_3X3).view(bool)
    return out


def distance_to_zero(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance (cells, float64) from each True cell of ``mask`` to the nearest
    False cell, 0 on False cells: ``scipy.ndimage.distance_transform_edt(mask)``.

    OpenCV's precise L2 transform (Felzenszwalb's exact algorithm) returns float32; the
    squared distance is an integer, recovered exactly by rounding, and its float64 square
    root is what scipy computes. A grid with no False cell at all gets scipy's answer for
    that case too: the distance to the cell just above the top-left corner, (-1, 0).
    """
    if mask.size == 0:
        return np.zeros(mask.shape, dtype=np.float64)
    m = _u8(mask)
    if m.all():
        rr, cc = np.indices(mask.shape, dtype=np.float64)
        out: np.ndarray = np.sqrt((rr + 1.0) ** 2 + cc**2)
        return out
    d = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.sqrt(np.rint(np.square(d, dtype=np.float64)))
