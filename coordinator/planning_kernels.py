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
def _lower_bound(
    pts: Array,
    tiles: Array,
    starts: NDArray[np.int64],
    grid: Array,
    c: float,
    s: float,
    tu: float,
    tv: float,
    above: float,
    enough: float,
    radius: float,
    diag: float,
) -> float:  # pragma: no cover - compiled
    """A lower bound [m] of ``min_field(pts, grid, c, s, tu, tv)``, at or below ``above`` only
    when that minimum is (then the first point there ends the loop and is returned).

    The points come in tiles: ``pts[starts[k]:starts[k + 1]]`` lie within ``tiles[k, 2]`` [m]
    of the tile's centre ``tiles[k, :2]`` [cells]. The field is a Euclidean distance between
    cell centres, so a point's value is at least its tile centre's less that radius and the
    cell's diagonal ``diag`` [m]; a tile whose bound so exceeds ``enough`` is not looked into,
    and neither is the body when its origin's value less its ``radius`` [m] and ``diag``
    does."""
    rows, cols = grid.shape
    col0, row0 = math.floor(tu), math.floor(tv)
    if 0 <= row0 < rows and 0 <= col0 < cols and grid[row0, col0] - radius - diag > enough:
        return grid[row0, col0] - radius - diag
    best = np.inf
    for k in range(tiles.shape[0]):
        u = c * tiles[k, 0] - s * tiles[k, 1] + tu
        v = s * tiles[k, 0] + c * tiles[k, 1] + tv
        col = math.floor(u)
        row = math.floor(v)
        if 0 <= row < rows and 0 <= col < cols:
            bound = grid[row, col] - tiles[k, 2] - diag
            if bound > enough:
                if bound < best:
                    best = bound
                continue
        for j in range(starts[k], starts[k + 1]):
            u = c * pts[j, 0] - s * pts[j, 1] + tu
            v = s * pts[j, 0] + c * pts[j, 1] + tv
            col = math.floor(u)
            row = math.floor(v)
            if 0 <= row < rows and 0 <= col < cols:
                d = grid[row, col]
                if d <= above:
                    return d
                if d < best:
                    best = d
    return best


@numba.njit(cache=True, nogil=True)
def _placed(
    frame: Array, x: float, y: float, yaw: float
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    """The body's rotation (cos, sin) and origin [cells] in the grid of ``frame`` (the grid's
    x, y, yaw in the site and its resolution [m, m, rad, m]) at the pose (x, y, yaw)."""
    ox, oy, oyaw, res = frame[0], frame[1], frame[2], frame[3]
    co, so = math.cos(oyaw), math.sin(oyaw)
    tu = (co * (x - ox) + so * (y - oy)) / res
    tv = (-so * (x - ox) + co * (y - oy)) / res
    return math.cos(yaw - oyaw), math.sin(yaw - oyaw), tu, tv


@numba.njit(cache=True, nogil=True)
def pose_clear(
    pts: Array,
    tiles: Array,
    starts: NDArray[np.int64],
    grid: Array,
    frame: Array,
    above: float,
    radius: float,
    x: float,
    y: float,
    yaw: float,
) -> bool:  # pragma: no cover - compiled
    """Whether ``min_field`` of the body points at the pose (x, y, yaw) [m, m, rad] exceeds
    ``above`` [m]: the same answer, with the shortcuts of :func:`_lower_bound` (``frame`` and
    ``radius`` as for :func:`motion_clear`)."""
    c, s, tu, tv = _placed(frame, x, y, yaw)
    diag = frame[3] * math.sqrt(2.0)
    return _lower_bound(pts, tiles, starts, grid, c, s, tu, tv, above, above, radius, diag) > above


@numba.njit(cache=True, nogil=True)
def motion_clear(
    pts: Array,
    tiles: Array,
    starts: NDArray[np.int64],
    grid: Array,
    frame: Array,
    above: float,
    radius: float,
    step: float,
    x0: float,
    y0: float,
    yaw0: float,
    x1: float,
    y1: float,
    yaw1: float,
) -> bool:  # pragma: no cover - compiled
    """Whether every checked pose of the motion from (x0, y0, yaw0) to (x1, y1, yaw1) [m, m,
    rad] (x, y linear, the yaw the short way round: OMPL's SE(2) interpolation) keeps
    ``min_field`` above ``above`` [m], both ends included.

    ``frame`` is the grid's pose in the site and its resolution (x, y, yaw, res [m, m, rad,
    m]); ``pts``, ``tiles`` and ``starts`` the body's points and their tiles in the body frame
    [cells] (:func:`_lower_bound`), ``radius`` [m] the farthest point from the origin. No point
    of the body travels farther than the translation plus ``radius`` times the turn, so from a
    pose whose bound exceeds ``above`` by ``free`` the motion moves on by ``max(free, step)``
    [m] of that travel: by ``free`` the value cannot fall to ``above`` in between (the field is
    a Euclidean distance), by ``step`` (close to an obstacle) it is the discrete check at that
    resolution."""
    diag = frame[3] * math.sqrt(2.0)
    dyaw = yaw1 - yaw0
    if dyaw > math.pi:
        dyaw -= 2.0 * math.pi
    elif dyaw < -math.pi:
        dyaw += 2.0 * math.pi
    dx, dy = x1 - x0, y1 - y0
    travel = math.hypot(dx, dy) + radius * abs(dyaw)  # the farthest point's, at most [m]
    # The end first: most motions a planner tries that fail, fail there.
    if not pose_clear(
        pts, tiles, starts, grid, frame, above, radius, x0 + dx, y0 + dy, yaw0 + dyaw
    ):
        return False
    t = 0.0
    while True:
        c, s, tu, tv = _placed(frame, x0 + t * dx, y0 + t * dy, yaw0 + t * dyaw)
        lb = _lower_bound(pts, tiles, starts, grid, c, s, tu, tv, above, above + step, radius, diag)
        if lb <= above:
            return False
        if t >= 1.0 or travel <= 0.0:
            return True
        t = min(1.0, t + max(lb - above, step) / travel)
