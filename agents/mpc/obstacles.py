"""Moving obstacles as time-indexed sphere sets: a peer robot's published plan becomes exactly one.

>>> obs = SphereObstacles(times=t, centres=c, radii=r)    # (K,), (K, S, 3), (S,)
>>> obs.at(node_times)                                     # (B, S, 3), linear in time
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import InvalidInputError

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
