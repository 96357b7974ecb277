"""Obstacles of the MPC: moving ones as time-indexed sphere sets (a peer robot's published plan
becomes exactly one), and the site's static ones as the site map's signed distance field.

>>> obs = SphereObstacles(times=t, centres=c, radii=r)    # (K,), (K, S, 3), (S,)
>>> obs.at(node_times)                                     # (B, S, 3), linear in time
>>> field = StaticField.from_site_map(site_map)            # None on a map with no obstacle
>>> field.distance(xy)                                     # (N,) [m], bilinear between cells
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.mpc import kernels
from common.errors import InvalidInputError
from common.site_map import SiteMap

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SphereObstacles:
    """S spheres whose centres are sampled at K increasing times.

    Attributes:
        times: (K,) [s], increasing; K >= 1 (one sample is a static set).
        centres: (K, S, 3) [m].
        radii: (S,) [m], non-negative.

    Between samples the centres are linear in time; before the first and after the last sample
    they hold the end positions.
    """

    times: Array
    centres: Array
    radii: Array

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=float).reshape(-1)
        c = np.asarray(self.centres, dtype=float)
        r = np.asarray(self.radii, dtype=float).reshape(-1)
        if c.ndim != 3 or c.shape[0] != t.size or c.shape[2] != 3 or c.shape[1] != r.size:
            raise InvalidInputError(
                f"sphere obstacles need times (K,), centres (K, S, 3) and radii (S,); got "
                f"{t.shape}, {c.shape} and {r.shape}"
            )
        if t.size == 0 and r.size > 0:
            raise InvalidInputError("sphere obstacles with spheres need at least one sample time")
        if np.any(np.diff(t) <= 0.0):
            raise InvalidInputError(f"obstacle sample times {t.tolist()} must be increasing")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(c)) and np.all(np.isfinite(r))):
            raise InvalidInputError("sphere obstacles contain NaN or inf")
        if np.any(r < 0.0):
            raise InvalidInputError(f"obstacle radii {r.tolist()} must be >= 0 m")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "radii", r)

    @classmethod
    def empty(cls) -> SphereObstacles:
        return cls(np.zeros(0), np.zeros((0, 0, 3)), np.zeros(0))

    @classmethod
    def static(cls, centres: ArrayLike, radii: ArrayLike) -> SphereObstacles:
        c = np.asarray(centres, dtype=float).reshape(1, -1, 3)
        return cls(np.zeros(1), c, np.asarray(radii, dtype=float))

    @classmethod
    def combine(cls, sets: list[SphereObstacles]) -> SphereObstacles:
        """One set holding the spheres of several (e.g. several peers), sampled at the union of
        their times."""
        sets = [s for s in sets if s.count > 0]
        if not sets:
            return cls.empty()
        times = np.unique(np.concatenate([s.times for s in sets]))
        centres = np.concatenate([s.at(times) for s in sets], axis=1)
        return cls(times, centres, np.concatenate([s.radii for s in sets]))

    @property
    def count(self) -> int:
        return int(self.radii.size)

    def at(self, times: ArrayLike) -> Array:
        """Centres (B, S, 3) at ``times`` (B,)."""
        tq = np.asarray(times, dtype=float).reshape(-1)
        S = self.count
        if S == 0:
            return np.zeros((tq.size, 0, 3))
        t, c = self.times, self.centres
        if t.size == 1:
            return np.broadcast_to(c[0], (tq.size, S, 3)).copy()
        i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
        s = np.clip((tq - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
        return c[i] + s[:, None, None] * (c[i + 1] - c[i])


@dataclass(frozen=True)
class StaticField:
    """The site's static obstacles as a signed distance field in the plane
    (:attr:`common.site_map.SiteMap.signed_distance_m`: positive in free space, zero on the
    surfaces of the occupied cells), with its gradient.

    Attributes:
        grid: (rows, cols, 3) at each cell centre the signed distance [m] and its derivatives
            along the map's y and x axes [m/m], side by side for the compiled lookup; row ``i``
            is ``i + 0.5`` cells above the map's origin, column ``j`` ``j + 0.5`` cells right of
            it.
        origin: the site pose ``(x, y, yaw)`` of the map's lower-left corner [m, m, rad].
        resolution_m: the cell size [m].

    Between cell centres the distance and the gradient are bilinear; off the map the field is
    infinite (nothing is known to stand there), as the site map's own distance is.
    """

    grid: Array
    origin: tuple[float, float, float]
    resolution_m: float

    @classmethod
    def from_site_map(cls, site_map: SiteMap) -> StaticField | None:
        """The field of a site map; None when the map has no occupied cell (nothing to avoid)."""
        sdf = site_map.signed_distance_m
        if not np.all(np.isfinite(sdf)):
            return None
        g_row, g_col = np.gradient(sdf, site_map.resolution_m)
        ox, oy, yaw = (float(v) for v in site_map.origin)
        return cls(
            np.ascontiguousarray(np.stack([sdf, g_row, g_col], axis=-1)),
            (ox, oy, yaw),
            float(site_map.resolution_m),
        )

    @property
    def frame(self) -> tuple[float, float, float, float, float]:
        """``(x0, y0, cos yaw, sin yaw, 1 / resolution)``: the map frame as the compiled
        barrier takes it."""
        ox, oy, yaw = self.origin
        return ox, oy, math.cos(yaw), math.sin(yaw), 1.0 / self.resolution_m

    def lookup(self, xy: ArrayLike) -> tuple[Array, Array]:
        """The signed distance (N,) [m] (infinite off the map) and its gradient (N, 2) in the
        site frame at site points ``xy`` (N, 2)."""
        p = np.ascontiguousarray(np.asarray(xy, dtype=np.float64).reshape(-1, 2))
        out = np.empty(len(p))
        grad = np.empty((len(p), 2))
        kernels.field_lookup(p, self.grid, *self.frame, out, grad)
        return out, grad

    def distance(self, xy: ArrayLike) -> Array:
        """The signed distance [m] at site points ``xy`` (N, 2) (infinite off the map)."""
        return self.lookup(xy)[0]

    def gradient(self, xy: ArrayLike) -> Array:
        """The field's gradient (N, 2) in the site frame at site points ``xy`` (N, 2)."""
        return self.lookup(xy)[1]
