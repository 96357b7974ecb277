"""Wheel kinematics of the Dingo base: mecanum (Dingo-O) and differential (Dingo-D).

Mecanum follows Lynch & Park, *Modern Robotics* ch. 13, and the thesis's F matrix (eq. 2.17).
With half-wheelbase l, half-track w and wheel radius r, and the chassis twist ordered as in the
book, ``V_b = (omega_z, v_x, v_y)``, the wheels ordered front-left, front-right, rear-right,
rear-left::

    u = H V_b,   V_b = F u,   F = pinv(H)

The helpers ``twist_to_wheels`` / ``wheels_to_twist`` take and return the twist in comanip's input
order ``(v_x, v_y, omega_z)`` [m/s, m/s, rad/s], the order of the MPC's base input.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import InvalidInputError

BaseKind = Literal["omni", "differential"]

# Index maps between comanip's (vx, vy, wz) and the book's (wz, vx, vy).
_TO_BOOK = np.array([2, 0, 1])
_FROM_BOOK = np.array([1, 2, 0])


@dataclass(frozen=True)
class WheelBase:
    """Geometry and limits of a Dingo base.

    Attributes:
        kind: ``"omni"`` (4 mecanum wheels) or ``"differential"`` (2 driven sides).
        wheelbase_m: front-rear wheel axis distance [m].
        track_m: left-right wheel centre distance [m].
        wheel_radius_m: [m].
        max_wheel_speed_rad_s: wheel speed at which the motor saturates [rad/s].
        max_linear_m_s / max_yaw_rate_rad_s: controller twist limits [m/s], [rad/s].
        max_linear_accel_m_s2 / max_yaw_accel_rad_s2: controller acceleration limits.
    """

    kind: BaseKind = "omni"
    wheelbase_m: float = 0.570
    track_m: float = 0.4208
    wheel_radius_m: float = 0.050
    wheel_width_m: float = 0.050
    max_wheel_speed_rad_s: float = 40.0
    max_linear_m_s: float = 1.3
    max_yaw_rate_rad_s: float = 4.0
    max_linear_accel_m_s2: float = 1.0
    max_yaw_accel_rad_s2: float = 2.0

    @property
    def n_wheels(self) -> int:
        return 4 if self.kind == "omni" else 2

    @property
    def twist_dim(self) -> int:
        """Size of the base input: 3 (v_x, v_y, omega) for omni, 2 (v, omega) for differential."""
        return 3 if self.kind == "omni" else 2

    @cached_property
    def H(self) -> NDArray[np.float64]:
        """Wheel speeds from the chassis twist.

        Omni: (4, 3), acting on the book's ``(omega_z, v_x, v_y)``.
        Differential: (2, 2), acting on ``(v, omega_z)``, wheels ordered left, right.
        """
        r = self.wheel_radius_m
        if self.kind == "omni":
            lw = self.wheelbase_m / 2 + self.track_m / 2
            return (1.0 / r) * np.array(
                [[-lw, 1.0, -1.0], [lw, 1.0, 1.0], [lw, 1.0, -1.0], [-lw, 1.0, 1.0]]
            )
        w = self.track_m / 2
        return (1.0 / r) * np.array([[1.0, -w], [1.0, w]])

    @cached_property
    def F(self) -> NDArray[np.float64]:
        """Chassis twist from wheel speeds, ``pinv(H)``: (3, 4) for omni, (2, 2) for differential."""
        F: NDArray[np.float64] = np.asarray(np.linalg.pinv(self.H), dtype=np.float64)
        return F

    @cached_property
    def twist_limits(self) -> NDArray[np.float64]:
        """Per-component magnitude limits of the base input, in comanip's order."""
        if self.kind == "omni":
            return np.array([self.max_linear_m_s, self.max_linear_m_s, self.max_yaw_rate_rad_s])
        return np.array([self.max_linear_m_s, self.max_yaw_rate_rad_s])

    def _check_twist(self, twist: ArrayLike) -> NDArray[np.float64]:
        v = np.asarray(twist, dtype=float)
        if v.shape != (self.twist_dim,) or not np.all(np.isfinite(v)):
            names = "(v_x, v_y, omega_z)" if self.kind == "omni" else "(v, omega_z)"
            raise InvalidInputError(
                f"base twist {v.tolist()!r} is not valid: a {self.kind} base takes "
                f"{self.twist_dim} finite numbers {names}"
            )
        return v

    def twist_to_wheels(self, twist: ArrayLike) -> NDArray[np.float64]:
        """Wheel speeds [rad/s] for a twist in comanip's order (see module docstring)."""
        v = self._check_twist(twist)
        if self.kind == "omni":
            return self.H @ v[_TO_BOOK]
        return self.H @ v

    def wheels_to_twist(self, wheels: ArrayLike) -> NDArray[np.float64]:
        """Twist in comanip's order from wheel speeds [rad/s]."""
        u = np.asarray(wheels, dtype=float)
        if u.shape != (self.n_wheels,) or not np.all(np.isfinite(u)):
            raise InvalidInputError(
                f"wheel speeds {u.tolist()!r} are not valid: a {self.kind} base has "
                f"{self.n_wheels} finite wheel speeds [rad/s]"
            )
        v: NDArray[np.float64] = self.F @ u
        return v[_FROM_BOOK] if self.kind == "omni" else v

    def saturate(self, twist: ArrayLike) -> NDArray[np.float64]:
        """The twist the real base would produce for a command: the controller clips each
        component to its limit, then the wheel speeds saturate (scaled together, so the direction
        of travel is kept) and map back through F."""
        v = np.clip(self._check_twist(twist), -self.twist_limits, self.twist_limits)
        wheels = self.twist_to_wheels(v)
        peak = float(np.max(np.abs(wheels)))
        if peak > self.max_wheel_speed_rad_s:
            wheels = wheels * (self.max_wheel_speed_rad_s / peak)
        return self.wheels_to_twist(wheels)

    def base_rates(self, yaw: float, twist: ArrayLike) -> NDArray[np.float64]:
        """World-frame rates (x_dot, y_dot, yaw_dot) of the planar base joints (thesis eq. 3.5
        for the differential base)."""
        v = self._check_twist(twist)
        c, s = np.cos(yaw), np.sin(yaw)
        if self.kind == "omni":
            return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
        return np.array([c * v[0], s * v[0], v[1]])
