"""The compiled perception loops against plain numpy references of the same definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.perception import cluster_grid
from agents.perception_kernels import rectangles_at


def _reference_rectangles(points: np.ndarray, angles: np.ndarray):
    c, s = np.cos(angles), np.sin(angles)
    R = np.empty((angles.shape[0], 2, 2))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = c, s, -s, c
    local = points[None] @ np.swapaxes(R, 1, 2)
    lo, hi = local.min(axis=1), local.max(axis=1)
    near = np.minimum(local - lo[:, None], hi[:, None] - local)
    ext = hi - lo
    centre = (((lo + hi) / 2)[:, None, :] @ R)[:, 0]
    return (
        centre,
        ext,
        np.prod(ext, axis=1),
        np.mean(np.minimum(near[..., 0], near[..., 1]), axis=1),
    )


def _reference_components(points_xy: np.ndarray, cell: float) -> list[list[int]]:
    """Breadth-first search cell by cell, components in row-major order of their first cell."""
    ij = [tuple(v) for v in np.floor(points_xy / cell).astype(int)]
    cells = sorted(set(ij))
    comp: dict[tuple[int, int], int] = {}
    for start in cells:
        if start in comp:
            continue
        comp[start] = n = len(set(comp.values()))
        todo = [start]
        while todo:
            i, j = todo.pop()
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    nb = (i + di, j + dj)
                    if nb in set(cells) and nb not in comp:
                        comp[nb] = n
                        todo.append(nb)
    groups: dict[int, list[int]] = {}
    for k, c in enumerate(ij):
        groups.setdefault(comp[c], []).append(k)
    return [groups[c] for c in sorted(groups)]


def test_rectangles_match_the_reference_on_random_clouds():
    rng = np.random.default_rng(3)
    for _ in range(100):
        n = int(rng.integers(1, 400))
        pts = rng.normal(size=(n, 2)) * rng.uniform(0.05, 2.0, 2) + rng.uniform(-3, 3, 2)
        angles = rng.uniform(-math.pi, math.pi, int(rng.integers(1, 70)))
        for got, want in zip(
            rectangles_at(pts, angles), _reference_rectangles(pts, angles), strict=True
        ):
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_an_axis_aligned_rectangle():
    pts = np.array([[1.0, 2.0], [1.4, 2.0], [1.4, 2.3], [1.0, 2.3], [1.2, 2.0]])
    centre, ext, area, d = rectangles_at(pts, np.array([0.0, math.pi / 2]))
    np.testing.assert_allclose(centre, [[1.2, 2.15], [1.2, 2.15]], atol=1e-12)
    np.testing.assert_allclose(ext, [[0.4, 0.3], [0.3, 0.4]], atol=1e-12)
    np.testing.assert_allclose(area, [0.12, 0.12], atol=1e-12)
    np.testing.assert_allclose(d, [0.0, 0.0], atol=1e-12)  # every point on a side


@pytest.mark.parametrize("seed", range(40))
def test_components_match_a_cell_by_cell_search(seed):
    rng = np.random.default_rng(seed)
    blobs = [
        rng.normal(size=(int(rng.integers(1, 60)), 2)) * rng.uniform(0.02, 0.4)
        + rng.uniform(-3, 3, 2)
        for _ in range(int(rng.integers(1, 8)))
    ]
    pts = np.concatenate(blobs)[rng.permutation(sum(len(b) for b in blobs))]
    got = [g.tolist() for g in cluster_grid(pts, 0.1)]
    assert got == _reference_components(pts, 0.1)
    assert sorted(k for g in got for k in g) == list(range(len(pts)))


def test_components_of_an_l_shaped_wall_and_a_separate_point():
    wall = [(0.05 + 0.1 * k, 0.05) for k in range(10)] + [(0.05, 0.15 + 0.1 * k) for k in range(5)]
    pts = np.array([*wall, (2.0, 2.0)])
    groups = cluster_grid(pts, 0.1)
    assert [len(g) for g in groups] == [15, 1] and groups[1].tolist() == [15]
    assert cluster_grid(np.zeros((0, 2)), 0.1) == []


def _reference_hull(points: np.ndarray) -> np.ndarray:
    pts = np.unique(points, axis=0)
    if len(pts) < 3:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def test_hull_matches_the_reference_on_random_clouds():
    from agents.perception import convex_hull

    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(1, 300))
        pts = np.round(
            rng.normal(size=(n, 2)) * rng.uniform(0.05, 1.0, 2), int(rng.integers(1, 4))
        )  # duplicates, collinear runs
        np.testing.assert_array_equal(convex_hull(pts), _reference_hull(pts))
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [0.5, 0.0]], dtype=float)
    np.testing.assert_array_equal(convex_hull(square), [[0, 0], [1, 0], [1, 1], [0, 1]])
