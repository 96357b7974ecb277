"""The force the tool exerts on what it touches, measured from the arm's joint efforts.

A Gen3 Lite reports each joint's effort. Held still, its joints balance the links' weight and
the contact: ``tau = g(q) + J_arm(q)^T w``, with ``w`` the wrench (force, moment at the tool
frame's origin, world axes) the tool exerts. So ``w`` follows from the efforts, the posture
and the model's gravity, by a damped least-squares solve (the arm's six joints give a square
``J_arm``; near a singular posture the damping keeps ``w`` bounded). The efforts are noisy
(about 0.15 N m per reading): a first-order low-pass over the readings' stamps smooths them.

This is the measurement the squeeze and the carried weight are judged by: the feed-forward
torque a press commands is what the arm tries, not what the box feels.

Pure: readings come with their stamps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import InvalidInputError
from common.robot import RobotModel

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ToolLoadSettings:
    """``time_constant_s``: the low-pass's time constant [s]; ``damping``: of the
    least-squares solve [m] (a wrench component the posture cannot resolve stays near zero);
    ``max_gap_s``: readings further apart than this restart the filter."""

    time_constant_s: float = 0.1
    damping: float = 1e-3
    max_gap_s: float = 0.5


def tool_wrench(robot: RobotModel, q: ArrayLike, effort: ArrayLike, damping: float = 1e-3) -> Array:
    """(6,) wrench [N, N m] the tool exerts (force, then moment about the tool frame's origin,
    in world axes) for arm joint efforts ``effort`` (6,) [N m] at configuration ``q``."""
    if not robot.has_arm:
        raise InvalidInputError(f"{robot.name} has no arm: it has no tool load")
    tau = np.asarray(effort, dtype=float)
    if tau.shape != (robot.nq - 3,) or not np.all(np.isfinite(tau)):
        raise InvalidInputError(
            f"arm efforts {tau.tolist()} are not valid: give {robot.nq - 3} finite torques [N m]"
        )
    J = robot.jacobian(q)[:, 3:]
    rhs = tau - robot.gravity_torques(q)[3:]
    A = J @ J.T + (damping**2) * np.eye(6)
    return np.asarray(np.linalg.solve(A, J @ rhs), dtype=float)


class ToolLoad:
    """The filtered tool wrench of one arm, updated at each reading."""

    def __init__(self, robot: RobotModel, settings: ToolLoadSettings | None = None) -> None:
        self.robot = robot
        self.s = settings or ToolLoadSettings()
        self._w: Array | None = None
        self._stamp = -math.inf

    def update(self, stamp: float, q: ArrayLike, effort: ArrayLike) -> Array:
        """Fold in one reading; the filtered wrench (6,)."""
        w = tool_wrench(self.robot, q, effort, self.s.damping)
        dt = stamp - self._stamp
        if self._w is None or not (0.0 <= dt <= self.s.max_gap_s):
            self._w = w
        else:
            a = 1.0 - math.exp(-dt / self.s.time_constant_s)
            self._w = self._w + a * (w - self._w)
        self._stamp = stamp
        return self._w.copy()

    @property
    def wrench(self) -> Array | None:
        return None if self._w is None else self._w.copy()

    @property
    def force_n(self) -> Array:
        """(3,) the force the tool exerts [N], world axes (zeros before the first reading)."""
        return np.zeros(3) if self._w is None else self._w[:3].copy()
