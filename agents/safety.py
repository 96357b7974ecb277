"""Base safety filter: the footprints of two robots stay apart whatever the MPC commands (pure).

The MPC keeps peers' collision spheres at a distance through soft barrier terms, at its own
rate and with the latency of their Plans; on a loaded machine a cycle can come late, and two
bases crossing each other's paths can come within centimetres. This filter runs at the driver rate
on every base command. For each peer it takes the nearest points of the two rectangular
footprints (gap ``d``, unit normal ``n`` from the peer's point to this robot's) and keeps the
command in the half-plane of a control barrier function with shared responsibility::

    n . v_own(p_own)  >=  -(rate_per_s / 2) (d - clearance_m)

so that, with both robots filtering, ``d' >= -rate_per_s (d - clearance_m)``: the gap never
closes below ``clearance_m`` and opens again if it is below. ``v_own(p)`` is the world velocity
of the footprint point ``p`` under the commanded body twist. The command is the closest twist to
the MPC's (a weighted least-squares projection onto the half-planes, Hildreth's method) and is
unchanged when every peer is clear.

Units: m, rad, s. A pose is ``(x, y, yaw)`` in the world; a twist ``(v_x, v_y, omega)`` (omni) or
``(v, omega)`` (differential) in the base frame.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.driver import DriverCommand
from common.errors import InvalidInputError
from common.footprint import FOOTPRINT_HALF_M, footprint_corners, overlaps, vertex_edge_pairs

Array = NDArray[np.float64]
log = logging.getLogger("comanip.agent")
FilterKind = Literal["omni", "diff"]  # a base that moves sideways, or one that cannot

# The rotation rate counts as the motion of a point this far from the base centre [m] in the
# projection (a corner of the Dingo-O footprint is 0.43 m out).
ROTATION_LEVER_M = 0.43
_ITERATIONS = 30
# Vertex-edge pairs this much farther than the gap are constrained too [m].
PAIR_BAND_M = 0.10
# The filter's interventions are logged at most this often [s of driver time].
LOG_INTERVAL_S = 2.0


@dataclass(frozen=True)
class Neighbour:
    """A peer's footprint: its pose now (extrapolated to this robot's state stamp) and half
    extents [m]."""

    pose: tuple[float, float, float]
    half_m: tuple[float, float] = FOOTPRINT_HALF_M


@dataclass(frozen=True)
class FilterResult:
    twist: Array
    min_gap_m: float  # nearest footprint gap to any peer looked at [m] (inf: none near)
    active: bool  # the command was changed


def filter_base_twist(
    pose: ArrayLike,
    twist: ArrayLike,
    peers: list[Neighbour],
    clearance_m: float,
    rate_per_s: float,
    kind: FilterKind = "omni",
    half_m: tuple[float, float] = FOOTPRINT_HALF_M,
) -> FilterResult:
    """The body twist nearest ``twist`` that keeps every peer's footprint clear (see the module
    docstring). ``pose``: this robot's pose; ``kind``: ``omni`` or ``diff``."""
    if kind not in ("omni", "diff"):
        raise InvalidInputError(f"base kind {kind!r} is not valid: use omni or diff")
    if not (math.isfinite(clearance_m) and clearance_m >= 0):
        raise InvalidInputError(
            f"clearance_m = {clearance_m} is not valid: give a finite value >= 0"
        )
    if not (math.isfinite(rate_per_s) and rate_per_s > 0):
        raise InvalidInputError(f"rate_per_s = {rate_per_s} is not valid: give a finite value > 0")
    p = np.asarray(pose, dtype=float)[:3]
    u0 = np.asarray(twist, dtype=float).copy()
    nu = 3 if kind == "omni" else 2
    if u0.shape != (nu,) or not np.all(np.isfinite(u0)) or not np.all(np.isfinite(p)):
        raise InvalidInputError(
            f"pose {p.tolist()} / twist {u0.tolist()} are not valid for a {kind} base"
        )
    # The barrier can bind only where the allowed closing speed, (rate / 2) (gap - clearance),
    # is below the fastest a footprint point moves under this twist: a peer whose centre is
    # farther than that (plus both footprints' circumradii) is skipped without geometry.
    lin = math.hypot(float(u0[0]), float(u0[1])) if kind == "omni" else abs(float(u0[0]))
    point_speed = lin + abs(float(u0[-1])) * math.hypot(*half_m)
    reach = clearance_m + 2.0 * point_speed / rate_per_s + 1e-3
    peers = [
        nb
        for nb in peers
        if math.hypot(nb.pose[0] - p[0], nb.pose[1] - p[1])
        - math.hypot(*half_m)
        - math.hypot(*nb.half_m)
        < reach
    ]
    if not peers:
        return FilterResult(u0, math.inf, False)
    own = footprint_corners(p, half_m)
    c, si = math.cos(float(p[2])), math.sin(float(p[2]))
    rows: list[Array] = []
    bounds: list[Array] = []
    min_gap = math.inf
    for nb in peers:
        other = footprint_corners(nb.pose, nb.half_m)
        if overlaps(own, other):  # away from the peer's centre
            gap = 0.0
            d = np.zeros(1)
            pa = own.mean(axis=0)[None]
            normal = (p[:2] - np.asarray(nb.pose[:2], dtype=float))[None]
        else:
            d, pa, pb = vertex_edge_pairs(own, other)
            gap = float(d.min())
            keep = d <= gap + PAIR_BAND_M
            d, pa, normal = d[keep], pa[keep], (pa - pb)[keep]
        min_gap = min(min_gap, gap)
        if gap >= reach:
            continue
        norm = np.hypot(normal[:, 0], normal[:, 1])
        ok = norm > 1e-9
        if not np.any(ok):
            continue
        n = normal[ok] / norm[ok, None]
        r = pa[ok] - p[:2]
        spin = n[:, 1] * r[:, 0] - n[:, 0] * r[:, 1]  # n . (omega x r) per unit omega
        along_x = n[:, 0] * c + n[:, 1] * si  # n . (R e_x)
        if kind == "omni":
            rows.append(np.column_stack([along_x, -n[:, 0] * si + n[:, 1] * c, spin]))
        else:
            rows.append(np.column_stack([along_x, spin]))
        bounds.append(-0.5 * rate_per_s * (d[ok] - clearance_m))
    if not rows:
        return FilterResult(u0, min_gap, False)
    A, b = np.concatenate(rows), np.concatenate(bounds)
    if np.all(A @ u0 >= b - 1e-12):
        return FilterResult(u0, min_gap, False)
    return FilterResult(_project(u0, A, b), min_gap, True)


class SafetyFilter:
    """:func:`filter_base_twist` on every base command the agent sends (off with a clearance of
    0), its interventions counted and logged at most every ``LOG_INTERVAL_S``."""

    def __init__(self, clearance_m: float, rate_per_s: float, kind: FilterKind = "omni") -> None:
        self.clearance_m = clearance_m
        self.rate_per_s = rate_per_s
        self.kind = kind
        self.interventions = 0
        self._logged_at = -math.inf

    def apply(
        self, cmd: DriverCommand, pose: ArrayLike, peers: list[Neighbour], t: float
    ) -> DriverCommand:
        """``cmd`` with its base twist filtered against ``peers``, for this robot at ``pose`` at
        time ``t`` [s]."""
        if self.clearance_m <= 0.0 or not peers:
            return cmd
        res = filter_base_twist(
            pose, cmd.base_twist, peers, self.clearance_m, self.rate_per_s, self.kind
        )
        if not res.active:
            return cmd
        self.interventions += 1
        if t - self._logged_at >= LOG_INTERVAL_S:
            self._logged_at = t
            log.info(
                "safety filter: a peer's footprint %.3f m away (keeping %.2f m); base command "
                "%s -> %s (%d interventions)",
                res.min_gap_m,
                self.clearance_m,
                np.round(cmd.base_twist, 3).tolist(),
                np.round(res.twist, 3).tolist(),
                self.interventions,
            )
        return dataclasses.replace(cmd, base_twist=res.twist)


def _project(u0: Array, A: Array, b: Array) -> Array:
    """``argmin (u - u0)' W (u - u0)`` subject to ``A u >= b``, W weighting the rotation by
    ROTATION_LEVER_M: Hildreth's dual coordinate ascent on the few rows, in plain floats."""
    nu = u0.size
    w_inv = [1.0] * (nu - 1) + [1.0 / ROTATION_LEVER_M**2]
    rows = A.tolist()
    bs = b.tolist()
    u = u0.tolist()
    g = [sum(w * a * a for w, a in zip(w_inv, row, strict=True)) for row in rows]
    lam = [0.0] * len(rows)
    for _ in range(_ITERATIONS):
        moved = 0.0
        for i, row in enumerate(rows):
            if g[i] <= 1e-12:
                continue
            au = sum(a * x for a, x in zip(row, u, strict=True))
            new = max(0.0, lam[i] + (bs[i] - au) / g[i])
            dl = new - lam[i]
            if dl != 0.0:
                lam[i] = new
                for k in range(nu):
                    u[k] += w_inv[k] * row[k] * dl
                moved = max(moved, abs(dl))
        if moved < 1e-10:
            break
    return np.array(u)
