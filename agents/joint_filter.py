"""The arm's joint positions as the controller uses them: a Kalman filter over each joint's
position and rate (filterpy's ``KalmanFilter``, a constant-velocity model), fed by the
encoders and the drives' rates at every driver state.

Why: a Gen3 Lite encoder reads to about 2 mrad, and the arm's servos are stiff: a servo target
placed on a raw reading along the pressing direction adds or takes newtons of squeeze per
milliradian of noise (see :meth:`agents.control.Controller.press`). The filter carries the
position on with the measured rate and corrects it by the encoders, so the noise averages over
many readings while a real motion is followed at once.

Pure: stamps come with the readings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class JointFilterSettings:
    """Measurement noise (1 sigma) of the encoders [rad] and of the drives' rates [rad/s], and
    the unmodelled acceleration [rad/s^2] the rate may change with between readings."""

    encoder_sigma_rad: float = 0.002
    rate_sigma_rad_s: float = 0.005
    accel_sigma_rad_s2: float = 2.0
    # A reading this far from the prediction [sigmas] restarts the filter there (a restarted
    # driver, a joint moved by hand while the agent was away).
    reset_sigmas: float = 20.0


class JointFilter:
    """Filters ``n`` joints' positions and rates."""

    def __init__(self, n: int, settings: JointFilterSettings) -> None:
        self.n, self.s = n, settings
        self._kf = KalmanFilter(dim_x=2 * n, dim_z=2 * n)
        self._kf.H = np.eye(2 * n)
        self._kf.R = np.diag(
            [settings.encoder_sigma_rad**2] * n + [settings.rate_sigma_rad_s**2] * n
        )
        self._stamp: float | None = None

    def _reset(self, stamp: float, q: Array, dq: Array) -> None:
        self._kf.x = np.concatenate([q, dq]).reshape(-1, 1)
        self._kf.P = np.array(self._kf.R, dtype=np.float64)
        self._stamp = stamp

    def update(self, stamp: float, q: Array, dq: Array) -> tuple[Array, Array]:
        """The filtered positions and rates after the reading ``q``, ``dq`` at ``stamp``."""
        n = self.n
        if self._stamp is None or stamp < self._stamp - 1.0:
            self._reset(stamp, q, dq)
        dt = max(0.0, stamp - self._stamp) if self._stamp is not None else 0.0
        if dt > 0.0:
            F = np.eye(2 * n)
            F[:n, n:] = np.eye(n) * dt
            a2 = self.s.accel_sigma_rad_s2**2
            # White acceleration: its covariance over one step (per joint, position and rate).
            q11, q12, q22 = a2 * dt**4 / 4, a2 * dt**3 / 2, a2 * dt**2
            Q = np.zeros((2 * n, 2 * n))
            idx = np.arange(n)
            Q[idx, idx], Q[idx, idx + n], Q[idx + n, idx], Q[idx + n, idx + n] = q11, q12, q12, q22
            self._kf.predict(F=F, Q=Q)
            self._stamp = stamp
        pred = np.asarray(self._kf.x, dtype=np.float64).ravel()[:n]
        sigma = np.sqrt(np.diag(self._kf.P)[:n] + self.s.encoder_sigma_rad**2)
        if np.any(np.abs(q - pred) > self.s.reset_sigmas * sigma):
            self._reset(stamp, q, dq)
        else:
            self._kf.update(np.concatenate([q, dq]).reshape(-1, 1))
        x = np.asarray(self._kf.x, dtype=np.float64).ravel()
        return x[:n].copy(), x[n:].copy()

    @property
    def sigma_rad(self) -> Array:
        """The positions' standard deviations now [rad]."""
        return np.sqrt(np.diag(self._kf.P)[: self.n])
