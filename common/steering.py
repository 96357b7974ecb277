"""Headings a differential base can drive (pure).

A base path (K, 3) of x, y, yaw, as a holonomic base would take it (a straight line to a stance
beside the start, a stance carried with the box), asks a differential base to move sideways.
The same positions with each heading along the direction of travel can be driven: the base
turns on the spot where its travel starts, drives forwards or backwards (whichever keeps its
headings nearer the path's own), and turns back to the path's heading where its travel ends.
The arm, which holds the tool where the path wants it, takes up the difference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

#: The base turns from its path's heading to its direction of travel over the first this much
#: of the travel, and back over the last [m].
HEADING_BLEND_M = 0.1
#: A path that travels less than this [m] keeps its headings: too short to steer along.
MIN_STEERED_TRAVEL_M = 0.05


def _wrap(a: Array) -> Array:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _min_jerk(s: Array) -> Array:
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


def heading_offsets(
    poses: ArrayLike, blend_m: float = HEADING_BLEND_M, turn_back: bool = True
) -> Array:
    """(K,) what to add to each yaw of ``poses`` (K, 3) for a differential base to follow it:
    zero where it starts, the turn to its direction of travel (blended in over the first
    ``blend_m`` of travel) where it moves, and, with ``turn_back``, blended out over the last
    ``blend_m`` to the path's final heading; without, it ends heading as it travelled."""
    p = np.asarray(poses, dtype=float)
    out = np.zeros(len(p))
    if len(p) < 2:
        return out
    xy, given = p[:, :2], p[:, 2]
    step = np.diff(xy, axis=0)
    seg = np.hypot(step[:, 0], step[:, 1])
    along = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(along[-1])
    if total < MIN_STEERED_TRAVEL_M:
        return out
    # Each sample's direction of travel: the mean of the moving segments either side of it (a
    # still segment takes the next moving one's direction).
    moving = np.flatnonzero(seg > 1e-9 * max(total, 1.0))
    nearest = moving[np.clip(np.searchsorted(moving, np.arange(len(seg))), 0, len(moving) - 1)]
    unit = step[nearest] / seg[nearest, None]
    d = np.vstack([unit[:1], unit[:-1] + unit[1:], unit[-1:]])
    travel = np.arctan2(d[:, 1], d[:, 0])
    weight = np.concatenate([[0.0], seg]) + np.concatenate([seg, [0.0]])
    forward = np.abs(_wrap(travel - given))
    if float(np.dot(forward, weight)) > float(np.dot(np.pi - forward, weight)):
        travel = travel + np.pi  # backwards turns the base less
    dev = np.unwrap(_wrap(travel - given))
    dev -= 2.0 * np.pi * np.round(float(np.median(dev)) / (2.0 * np.pi))
    blend = min(blend_m, total / 2.0)
    done = np.minimum(along, total - along) if turn_back else along
    return _min_jerk(done / blend) * dev


def differential_headings(poses: ArrayLike, blend_m: float = HEADING_BLEND_M) -> Array:
    """``poses`` (K, 3) with the headings a differential base drives them with
    (:func:`heading_offsets`)."""
    out = np.array(poses, dtype=float)
    out[:, 2] += heading_offsets(out, blend_m)
    return out


def _pivots(poses: Array, pivot: Array) -> Array:
    """The points at ``pivot`` (2,) in each pose's frame, as poses (K, 3)."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    out = poses.copy()
    out[:, 0] += c * pivot[0] - s * pivot[1]
    out[:, 1] += s * pivot[0] + c * pivot[1]
    return out


@dataclass(frozen=True)
class PathSteering:
    """A differential base's headings along a whole ``path`` it drives from rest to rest,
    worked out once (:meth:`along`), for the windows of it that go out one at a time
    (:meth:`steer`)."""

    pivot: Array  # (2,) in the base frame
    pivots: Array  # (N, 3): the pivot point on each pose of the path, with its yaw
    offsets: Array  # (N,): what each pose's yaw turns by

    @classmethod
    def along(
        cls,
        path: ArrayLike,
        blend_m: float = HEADING_BLEND_M,
        turn_back: bool = False,
        pivot_xy: ArrayLike = (0.0, 0.0),
    ) -> PathSteering:
        """A carrier does not turn back at the carry's end (``turn_back`` False): holding the
        box, a turn on the spot asks the arm to swing round against its squeeze, and where the
        box is set down its base may head any way.

        ``pivot_xy`` (in the base frame): the point that keeps to the path as the heading
        turns, the arm's first joint axis for a carrier, so the arm reaches its tool as it did
        (turning that joint back) instead of by as much further as the base's turn swings the
        mount."""
        full = np.asarray(path, dtype=float)
        pivot = np.asarray(pivot_xy, dtype=float)[:2]
        pivots = _pivots(full, pivot)
        offsets = heading_offsets(pivots, blend_m, turn_back) if len(full) >= 2 else np.zeros(0)
        return cls(pivot, pivots, offsets)

    def steer(self, poses: ArrayLike) -> Array:
        """``poses`` (K, 3), part of the path, with the headings it drives them with along the
        whole path: each pose takes the heading offset of the path's sample nearest it. A
        window of a carry is too short to tell where the travel starts and ends."""
        out = np.array(poses, dtype=float)
        if len(self.offsets) < 2 or len(out) == 0:
            return out
        out_p = _pivots(out, self.pivot)
        d = out_p[:, None, :2] - self.pivots[None, :, :2]
        j = np.argmin(np.einsum("knd,knd->kn", d, d), axis=1)
        out[:, 2] += self.offsets[j]
        back = _pivots(out, -self.pivot) - out  # minus the pivot's offset at the new heading
        out[:, :2] = out_p[:, :2] + back[:, :2]
        return out


def steer_along(
    path: ArrayLike,
    poses: ArrayLike,
    blend_m: float = HEADING_BLEND_M,
    turn_back: bool = False,
    pivot_xy: ArrayLike = (0.0, 0.0),
) -> Array:
    """``poses`` (K, 3), part of ``path`` (N, 3), steered along the whole path
    (:class:`PathSteering`)."""
    return PathSteering.along(path, blend_m, turn_back, pivot_xy).steer(poses)
