"""Whether a planned path is still clear of what stands where the site map has free space (a
robot parked in an aisle, an object the map does not have), and the map to plan round it. Pure:
no transport, no threads.

    >>> blocked = with_blockers(site_map, [Blocker("d3", (1.0, 2.0, 0.0), (0.345, 0.26))])
    >>> first_blocked(blocked, footprint, poses, margin_m=0.05)   # index into poses, or None
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.footprint import footprint_gap_m
from common.site_map import Cell, SiteMap
from coordinator.planning import Footprint, FootprintChecker

Array = NDArray[np.float64]

#: The footprint's check points on a path [m] (the planner's spacing).
SAMPLE_SPACING_M = 0.05


@dataclass(frozen=True)
class Blocker:
    """A rectangle of half extents ``half_m`` (along, across) [m] at site pose ``pose`` (x, y,
    yaw), named ``name`` (a robot id, an object's name)."""

    name: str
    pose: tuple[float, float, float]
    half_m: tuple[float, float]

    def quantized(self, step_m: float = 0.05) -> tuple[str, int, int, int]:
        """A key that changes only when the blocker moves by about ``step_m``: a parked robot's
        localization jitter does not rebuild the map every tick."""
        x, y, yaw = self.pose
        return (self.name, round(x / step_m), round(y / step_m), round(yaw / 0.1))


def with_blockers(site_map: SiteMap, blockers: Sequence[Blocker]) -> SiteMap:
    """The site map with every cell whose centre lies in a blocker's rectangle occupied."""
    if not blockers:
        return site_map
    cells = site_map.cells.copy()
    rows, cols = site_map.shape
    res = site_map.resolution_m
    ox, oy, oyaw = site_map.origin
    c0, s0 = math.cos(oyaw), math.sin(oyaw)
    for b in blockers:
        x, y, yaw = b.pose
        hl, hw = b.half_m
        # The blocker's centre in the map's axes, and the cells its bounding disc covers.
        lx, ly = c0 * (x - ox) + s0 * (y - oy), -s0 * (x - ox) + c0 * (y - oy)
        r = math.hypot(hl, hw)
        j0, j1 = max(0, math.floor((lx - r) / res)), min(cols, math.ceil((lx + r) / res) + 1)
        i0, i1 = max(0, math.floor((ly - r) / res)), min(rows, math.ceil((ly + r) / res) + 1)
        if j0 >= j1 or i0 >= i1:
            continue
        jj, ii = np.meshgrid(np.arange(j0, j1), np.arange(i0, i1))
        du, dv = (jj + 0.5) * res - lx, (ii + 0.5) * res - ly
        a = yaw - oyaw
        ca, sa = math.cos(a), math.sin(a)
        inside = (np.abs(ca * du + sa * dv) <= hl) & (np.abs(-sa * du + ca * dv) <= hw)
        block = cells[i0:i1, j0:j1]
        block[inside] = Cell.OCCUPIED
    names = ", ".join(b.name for b in blockers)
    return SiteMap(cells, res, site_map.origin, f"{site_map.source} with {names}")


def first_blocked(
    site_map: SiteMap, footprint: Footprint, poses: Array, margin_m: float
) -> int | None:
    """The index of the first of ``poses`` (K, 3) at which ``footprint`` keeps less than
    ``margin_m`` from the map's obstacles, or None when the whole path keeps it."""
    checker = FootprintChecker(site_map, footprint, SAMPLE_SPACING_M)
    for k, p in enumerate(np.asarray(poses, dtype=float)):
        if not checker.clear(p, margin_m):
            return k
    return None


def blockers_near_path(blockers: Sequence[Blocker], poses: Array, reach_m: float) -> list[Blocker]:
    """The blockers whose centre comes within ``reach_m`` (the footprint's radius, the
    blocker's, the margin) of a path pose's origin: the rest cannot block it."""
    if not blockers or len(poses) == 0:
        return []
    xy = np.asarray(poses, dtype=float)[:, :2]
    out = []
    for b in blockers:
        d = np.hypot(xy[:, 0] - b.pose[0], xy[:, 1] - b.pose[1]).min()
        if d <= reach_m + math.hypot(*b.half_m):
            out.append(b)
    return out


def gap_to_footprint(footprint: Footprint, pose: Sequence[float], blocker: Blocker) -> float:
    """The gap [m] between ``blocker`` and ``footprint`` placed at ``pose`` (0: they overlap)."""
    x, y, yaw = (float(v) for v in pose[:3])
    c, s = math.cos(yaw), math.sin(yaw)
    best = math.inf
    for r in footprint.rects:
        u, v, a = r.pose
        centre = (x + c * u - s * v, y + s * u + c * v, yaw + a)
        best = min(best, footprint_gap_m(centre, blocker.pose, r.half_m, blocker.half_m))
    return best
