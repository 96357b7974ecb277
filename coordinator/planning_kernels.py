"""The planner's collision check, compiled with numba (cached on disk after the first
compilation); imported only by a coordinator that plans (:mod:`coordinator.planning`)."""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@numba.njit(cache=True, nogil=True)
def min_field(
    pts: Array, grid: Array, c: float, s: float, tu: float, tv: float
) -> float:  # pragma: no cover - compiled
    """The smallest of ``grid`` [row, col] over the body points ``pts`` (N, 2) [cells]
    rotated by (c, s) and moved by (tu, tv) [cells]; points off the grid are skipped
    (infinite when every point is)."""
    rows, cols = grid.shape
    best = np.inf
    for k in range(pts.shape[0]):
        u = c * pts[k, 0] - s * pts[k, 1] + tu
        v = s * pts[k, 0] + c * pts[k, 1] + tv
        col = math.floor(u)
        row = math.floor(v)
        if 0 <= row < rows and 0 <= col < cols:
            d = grid[row, col]
            if d < best:
                best = d
    return best


@numba.njit(cache=True, nogil=True)
def clear_of(
    pts: Array, grid: Array, c: float, s: float, tu: float, tv: float, above: float, sure: float
) -> bool:  # pragma: no cover - compiled
    """Whether ``min_field(pts, grid, c, s, tu, tv) > above``, with two shortcuts that give the
    same answer: the first point at or below ``above`` ends the loop, and a body origin whose
    own value exceeds ``sure`` (``above`` plus the body's radius and a cell's diagonal: the
    field is a Euclidean distance, it changes by at most the distance moved) needs no point
    checked."""
    rows, cols = grid.shape
    col0, row0 = math.floor(tu), math.floor(tv)
    if 0 <= row0 < rows and 0 <= col0 < cols and grid[row0, col0] > sure:
        return True
    for k in range(pts.shape[0]):
        u = c * pts[k, 0] - s * pts[k, 1] + tu
        v = s * pts[k, 0] + c * pts[k, 1] + tv
        col = math.floor(u)
        row = math.floor(v)
        if 0 <= row < rows and 0 <= col < cols and grid[row, col] <= above:
            return False
    return True
