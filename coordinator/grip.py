"""The grip on a held box, judged by what the carriers' arms measure (``RobotState.ee_load_n``,
the force each tool exerts, from its joint efforts).

Held off the floor, a box between flat pads hangs on friction: the carriers together push it up
with its weight, and the pads can give at most ``friction * total squeeze`` of it. Their ratio,
the friction in use, says how close the grip is to sliding: a box that slides in the pads is
held by kinetic friction alone, the ratio at the pads' friction coefficient, while the weight
is carried with a margin below it. So the squeeze follows the weight (the grip-load coupling a
hand has), and a ratio at the friction, or a weight that falls away while the box should hang
in the pads, is a slip.

Pure: the observations come in.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.errors import InvalidInputError

Array = NDArray[np.float64]


@dataclass(frozen=True)
class GripSettings:
    """``pad_friction``: the least pad-on-box friction coefficient the squeeze is planned with
    (the simulator's pads have 1.5; rubber on cardboard is 0.8 or more); ``friction_use``: the
    share of that friction the held weight may take (the rest is the margin for the carry's
    accelerations and a pad that presses less than asked); ``slip_use``: beyond this share
    the pads are sliding; ``slip_s``: for this long [s] before it counts (one reading is
    noise); ``held_min_n``: the least weight [N] of a box that is off the floor (the lightest a
    carry takes is 0.6 kg); ``weight_lost``: the share of the weight held at the lift that may
    go before the box counts as resting on something; ``max_squeeze_n``: the most the squeeze
    is raised to [N]."""

    pad_friction: float = 0.8
    friction_use: float = 0.5
    slip_use: float = 0.9
    slip_s: float = 0.3
    held_min_n: float = 3.0
    weight_lost: float = 0.5
    max_squeeze_n: float = 30.0

    def __post_init__(self) -> None:
        if not self.pad_friction > 0.0:
            raise InvalidInputError(f"pad_friction {self.pad_friction} is not valid: give > 0")
        if not 0.0 < self.friction_use < self.slip_use:
            raise InvalidInputError(
                f"friction_use {self.friction_use} and slip_use {self.slip_use} are not valid: "
                "give 0 < friction_use < slip_use"
            )


@dataclass(frozen=True)
class GripReading:
    """``weight_n``: what the carriers push up together [N]; ``squeeze_n``: each one's push
    along its tool's axis into its face [N]; ``friction_use``: the weight over the friction the
    squeezes can give."""

    weight_n: float
    squeeze_n: Mapping[str, float]
    friction_use: float


def grip_reading(
    loads_n: Mapping[str, Array | None],
    ee_poses: Mapping[str, Array],
    settings: GripSettings | None = None,
) -> GripReading | None:
    """The grip from each carrier's measured tool force (3,) [N] and end-effector pose (4, 4);
    None when a carrier does not measure its load."""
    s = settings or GripSettings()
    if not loads_n or any(loads_n.get(r) is None for r in ee_poses):
        return None
    weight = 0.0
    squeeze: dict[str, float] = {}
    for rid, T in ee_poses.items():
        f = np.asarray(loads_n[rid], dtype=float)
        weight += float(f[2])
        squeeze[rid] = float(f @ np.asarray(T, dtype=float)[:3, 2])
    total = sum(max(v, 0.0) for v in squeeze.values())
    use = weight / (s.pad_friction * total) if total > 1e-6 else float("inf")
    return GripReading(weight, squeeze, max(use, 0.0))


def squeeze_for(weight_n: float, n_robots: int, settings: GripSettings | None = None) -> float:
    """Each carrier's squeeze [N] that holds ``weight_n`` with ``friction_use`` of the pads'
    friction."""
    s = settings or GripSettings()
    if n_robots < 1:
        raise InvalidInputError(f"n_robots {n_robots} is not valid: give 1 or more")
    return max(weight_n, 0.0) / (s.pad_friction * s.friction_use * n_robots)
