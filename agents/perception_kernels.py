"""Compiled inner loops of box detection (:mod:`agents.perception`).

A detection runs on every lidar sweep of every robot, in the agent's perception thread, beside
its control loop and MPC. In numpy the sweep's clustering and each cluster's rectangle search
were hundreds of small array operations, 8-30 ms a sweep, holding the interpreter between them.
These loops compute the same numbers without the interpreter (``nogil``), so the agent's other
threads run meanwhile.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

_compiled = False


@numba.njit(cache=True, nogil=True)
def rectangles_at(
    points: NDArray[np.float64], angles: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Enclosing rectangles of ``points`` (N, 2) at each of ``angles`` (A,): centres (A, 2),
    extents (A, 2), areas (A,) and the mean distance of the points to the nearest side (A,)."""
    A, N = angles.shape[0], points.shape[0]
    centre = np.empty((A, 2))
    ext = np.empty((A, 2))
    area = np.empty(A)
    mean_d = np.empty(A)
    for a in range(A):
        c, s = math.cos(angles[a]), math.sin(angles[a])
        lo_x = lo_y = math.inf
        hi_x = hi_y = -math.inf
        for i in range(N):
            lx = c * points[i, 0] + s * points[i, 1]
            ly = -s * points[i, 0] + c * points[i, 1]
            lo_x, hi_x = min(lo_x, lx), max(hi_x, lx)
            lo_y, hi_y = min(lo_y, ly), max(hi_y, ly)
        total = 0.0
        for i in range(N):
            lx = c * points[i, 0] + s * points[i, 1]
            ly = -s * points[i, 0] + c * points[i, 1]
            total += min(min(lx - lo_x, hi_x - lx), min(ly - lo_y, hi_y - ly))
        mean_d[a] = total / N if N else 0.0
        ext[a, 0], ext[a, 1] = hi_x - lo_x, hi_y - lo_y
        area[a] = ext[a, 0] * ext[a, 1]
        mx, my = 0.5 * (lo_x + hi_x), 0.5 * (lo_y + hi_y)
        centre[a, 0], centre[a, 1] = c * mx - s * my, s * mx + c * my
    return centre, ext, area, mean_d


@numba.njit(cache=True, nogil=True)
def l_shape_variance(
    points: NDArray[np.float64], angles: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The variance criterion of L-shape fitting (Zhang et al., "Efficient L-shape fitting for
    vehicle detection using laser scanners", IV 2017) of ``points`` (N, 2) at each of
    ``angles`` (A,): per axis, the side of the enclosing rectangle the points lie nearer to as
    a whole is the visible face; each point belongs to the face it is nearer; the score is the
    sum of the two faces' variances of distance (lower is better). Noise across a face adds to
    every angle alike; a turned rectangle spreads the points over its side."""
    A, N = angles.shape[0], points.shape[0]
    out = np.empty(A)
    lx = np.empty(N)
    ly = np.empty(N)
    for a in range(A):
        c, s = math.cos(angles[a]), math.sin(angles[a])
        lo_x = lo_y = math.inf
        hi_x = hi_y = -math.inf
        for i in range(N):
            lx[i] = c * points[i, 0] + s * points[i, 1]
            ly[i] = -s * points[i, 0] + c * points[i, 1]
            lo_x, hi_x = min(lo_x, lx[i]), max(hi_x, lx[i])
            lo_y, hi_y = min(lo_y, ly[i]), max(hi_y, ly[i])
        sx_lo = sx_hi = sy_lo = sy_hi = 0.0
        for i in range(N):
            sx_lo += (lx[i] - lo_x) ** 2
            sx_hi += (hi_x - lx[i]) ** 2
            sy_lo += (ly[i] - lo_y) ** 2
            sy_hi += (hi_y - ly[i]) ** 2
        bx = lo_x if sx_lo < sx_hi else hi_x
        by = lo_y if sy_lo < sy_hi else hi_y
        n1 = n2 = 0
        m1 = m2 = q1 = q2 = 0.0
        for i in range(N):
            d1, d2 = abs(lx[i] - bx), abs(ly[i] - by)
            if d1 < d2:
                n1 += 1
                m1 += d1
                q1 += d1 * d1
            else:
                n2 += 1
                m2 += d2
                q2 += d2 * d2
        v = 0.0
        if n1:
            v += q1 / n1 - (m1 / n1) ** 2
        if n2:
            v += q2 / n2 - (m2 / n2) ** 2
        out[a] = v
    return out


@numba.njit(cache=True, nogil=True)
def grid_components(
    points_xy: NDArray[np.float64], cell: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Connected components of the occupied cells of a grid of ``cell`` [m] (8-neighbourhood).
    Returns (order, bounds): the point indices grouped by component, components in the
    row-major order of their first cell and points in index order within each, and the (C+1,)
    offsets of the groups in ``order``."""
    n = points_xy.shape[0]
    ci = np.empty(n, np.int64)
    cj = np.empty(n, np.int64)
    for k in range(n):
        ci[k] = math.floor(points_xy[k, 0] / cell)
        cj[k] = math.floor(points_xy[k, 1] / cell)
    i0, j0 = ci.min(), cj.min()
    H, W = ci.max() - i0 + 1, cj.max() - j0 + 1
    point_cell = (ci - i0) * W + (cj - j0)
    occupied = np.zeros(H * W, np.bool_)
    for k in range(n):
        occupied[point_cell[k]] = True
    comp = np.full(H * W, -1, np.int64)
    stack = np.empty(H * W, np.int64)
    count = 0
    for start in range(H * W):  # row-major: components numbered in order of their first cell
        if not occupied[start] or comp[start] >= 0:
            continue
        comp[start] = count
        top = 0
        stack[0] = start
        while top >= 0:
            cur = stack[top]
            top -= 1
            i, j = cur // W, cur % W
            for di in range(-1, 2):
                for dj in range(-1, 2):
                    a, b = i + di, j + dj
                    if 0 <= a < H and 0 <= b < W:
                        nb = a * W + b
                        if occupied[nb] and comp[nb] < 0:
                            comp[nb] = count
                            top += 1
                            stack[top] = nb
        count += 1
    bounds = np.zeros(count + 1, np.int64)
    for k in range(n):
        bounds[comp[point_cell[k]] + 1] += 1
    for c in range(count):
        bounds[c + 1] += bounds[c]
    fill = bounds[:-1].copy()
    order = np.empty(n, np.int64)
    for k in range(n):  # in index order: each group's points stay sorted
        c = comp[point_cell[k]]
        order[fill[c]] = k
        fill[c] += 1
    return order, bounds


@numba.njit(cache=True, nogil=True)
def monotone_chain(pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Convex hull (H, 2), counter-clockwise, of distinct points (N >= 3, N, 2) sorted by x then
    y (Andrew's monotone chain; collinear points dropped)."""
    n = pts.shape[0]
    hull = np.empty((2 * n, 2))
    k = 0
    for sweep in range(2):  # the lower hull left to right, then the upper one back
        floor = k + 1 if sweep else 2
        for m in range(n):
            i = m if sweep == 0 else n - 2 - m
            if i < 0:
                break
            while (
                k >= floor
                and (
                    (hull[k - 1, 0] - hull[k - 2, 0]) * (pts[i, 1] - hull[k - 2, 1])
                    - (hull[k - 1, 1] - hull[k - 2, 1]) * (pts[i, 0] - hull[k - 2, 0])
                )
                <= 0.0
            ):
                k -= 1
            hull[k, 0], hull[k, 1] = pts[i, 0], pts[i, 1]
            k += 1
    return hull[: k - 1].copy()


def compile_kernels() -> None:
    """Compile the kernels (or load them from numba's cache) once per process."""
    global _compiled
    if _compiled:
        return
    _compiled = True
    pts = np.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.2], [0.0, 0.2]])
    rectangles_at(pts, np.array([0.0, 0.5]))
    l_shape_variance(pts, np.array([0.0, 0.5]))
    grid_components(pts, 0.1)
    monotone_chain(pts[np.lexsort((pts[:, 1], pts[:, 0]))])
