"""Robot footprints in the plane: rectangles, their gap and nearest points (pure).

A pose is ``(x, y, yaw)`` in the world [m, rad]; a footprint the rectangle of half extents
``half_m`` (along, across the base) centred on it. Used by the agents' safety filter
(:mod:`agents.safety`) and the coordinator's check that a carry's goal is clear.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.description import FOOTPRINT_M

Array = NDArray[np.float64]

FOOTPRINT_HALF_M = (FOOTPRINT_M[0] / 2, FOOTPRINT_M[1] / 2)


def footprint_corners(pose: ArrayLike, half_m: tuple[float, float] = FOOTPRINT_HALF_M) -> Array:
    """(4, 2) corners of a footprint, counter-clockwise."""
    x, y, yaw = (float(v) for v in np.asarray(pose, dtype=float)[:3])
    hl, hw = half_m
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    c, s = math.cos(yaw), math.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + (x, y)


def polygon_contains(poly: Array, p: Array) -> bool:
    """Whether ``p`` lies in the convex counter-clockwise polygon ``poly``."""
    return _inside(np.asarray(p, dtype=float), poly)


def _inside(p: Array, poly: Array) -> bool:
    """Whether ``p`` lies in the convex counter-clockwise polygon ``poly``."""
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        if (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) < 0.0:
            return False
    return True


def _vertices_to_edges(p: Array, poly: Array) -> tuple[Array, Array]:
    """Distances (V, E) from each vertex of ``p`` to each edge of ``poly`` and the nearest
    points (V, E, 2) on the edges."""
    a = poly
    ab = np.roll(poly, -1, axis=0) - a  # (E, 2)
    rel = p[:, None, :] - a[None, :, :]  # (V, E, 2)
    t = np.clip((rel * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    q = a[None] + t[..., None] * ab[None]
    return np.hypot(*np.moveaxis(p[:, None, :] - q, -1, 0)), q


def overlaps(a: Array, b: Array) -> bool:
    """Whether two convex counter-clockwise polygons overlap."""
    return any(_inside(p, b) for p in a) or any(_inside(p, a) for p in b)


def vertex_edge_pairs(a: Array, b: Array) -> tuple[Array, Array, Array]:
    """From every vertex of each polygon to its nearest point on every edge of the other: the
    distances (P,), the points on ``a`` (P, 2) and the points on ``b`` (P, 2)."""
    d_ab, q_ab = _vertices_to_edges(a, b)
    d_ba, q_ba = _vertices_to_edges(b, a)
    d = np.concatenate([d_ab.ravel(), d_ba.ravel()])
    pa = np.concatenate([np.repeat(a, len(b), axis=0), q_ba.reshape(-1, 2)])
    pb = np.concatenate([q_ab.reshape(-1, 2), np.repeat(b, len(a), axis=0)])
    return d, pa, pb


def nearest_points(a: Array, b: Array) -> tuple[float, Array, Array]:
    """Gap [m] between two convex counter-clockwise polygons (0 when they overlap) and the
    nearest points on each (for overlapping ones: their centroids)."""
    if overlaps(a, b):
        return 0.0, a.mean(axis=0), b.mean(axis=0)
    d, pa, pb = vertex_edge_pairs(a, b)
    i = int(np.argmin(d))
    return float(d[i]), pa[i], pb[i]


def footprint_gap_m(
    a: ArrayLike,
    b: ArrayLike,
    half_a_m: tuple[float, float] = FOOTPRINT_HALF_M,
    half_b_m: tuple[float, float] = FOOTPRINT_HALF_M,
) -> float:
    """Gap [m] between the rectangles at poses ``a`` and ``b`` (0: they overlap), of half
    extents ``half_a_m`` and ``half_b_m`` (a robot's footprint by default)."""
    return nearest_points(footprint_corners(a, half_a_m), footprint_corners(b, half_b_m))[0]
