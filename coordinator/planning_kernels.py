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
