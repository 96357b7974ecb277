"""Blockers on the site map: the cells they take, the first blocked pose of a path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.site_map import Cell, SiteMap
from coordinator.blockage import (
    Blocker,
    blockers_near_path,
    first_blocked,
    gap_to_footprint,
    with_blockers,
)
from coordinator.planning import robot_footprint


def _free(n: int = 200, res: float = 0.02) -> SiteMap:
    return SiteMap(np.full((n, n), Cell.FREE, dtype=np.int8), res, (-2.0, -2.0, 0.0), "free")


def test_a_blocker_takes_the_cells_of_its_rectangle() -> None:
    site = _free()
    b = Blocker("cart", (0.5, -0.3, math.pi / 6), (0.3, 0.2))
    m = with_blockers(site, [b])
    assert site.occupied_fraction() == 0.0, "the site map itself is left as it was"
    c = -2.0 + (np.arange(200) + 0.5) * 0.02
    X, Y = np.meshgrid(c, c)
    ca, sa = math.cos(b.pose[2]), math.sin(b.pose[2])
    u = ca * (X - 0.5) + sa * (Y + 0.3)
    v = -sa * (X - 0.5) + ca * (Y + 0.3)
    inside = (np.abs(u) <= 0.3) & (np.abs(v) <= 0.2)
    np.testing.assert_array_equal(m.cells == Cell.OCCUPIED, inside)
    assert "cart" in m.source


def test_the_first_blocked_pose_of_a_path() -> None:
    site = _free()
    m = with_blockers(site, [Blocker("d3", (1.0, 0.0, 0.0), (0.345, 0.26))])
    path = np.column_stack([np.linspace(-1.5, 1.5, 31), np.zeros(31), np.zeros(31)])
    k = first_blocked(m, robot_footprint(), path, 0.05)
    # The robot's front (0.345 m ahead) keeps 5 cm (and the check's slack) from the blocker's
    # back face at x = 0.655: blocked from about x = 0.2 or 0.3 on.
    assert k is not None and 0.1 < path[k, 0] < 0.35, path[k]
    assert first_blocked(site, robot_footprint(), path, 0.05) is None
    far = Blocker("d4", (-1.0, 1.8, 0.0), (0.345, 0.26))
    near = Blocker("d3", (1.0, 0.6, 0.0), (0.345, 0.26))
    assert blockers_near_path([far, near], path, 0.5) == [near]


def test_the_gap_between_a_blocker_and_a_placed_footprint() -> None:
    fp = robot_footprint()
    b = Blocker("cart", (1.0, 0.0, 0.0), (0.2, 0.2))
    # The robot's front at x = 0.345 + 0.1: 0.455 m short of the cart's back face at 0.8.
    assert gap_to_footprint(fp, (0.1, 0.0, 0.0), b) == pytest.approx(0.355)
    assert gap_to_footprint(fp, (0.9, 0.0, 0.3), b) == 0.0
