"""The kinematic whole-body model the MPC plans with (thesis eq. 3.5).

State ``q = (x, y, yaw, theta_1..theta_n)``; input ``u = (base twist, arm joint velocities)``,
the base twist in the base frame: ``(v_x, v_y, omega)`` [m/s, m/s, rad/s] for the omni Dingo-O,
``(v, omega)`` for a differential base. The continuous model is ``q_dot = G(yaw) u``.

The discrete step over ``dt`` holds ``u`` constant and rotates the planar velocity by the yaw at
the middle of the step (a second-order exact integration of the unicycle / planar-omni model)::

    yaw_m = yaw + dt * omega / 2
    q+ = q + dt * G(yaw_m) u

:class:`KinematicDynamics` evaluates the step and its Jacobians ``A = dq+/dq`` and
``B = dq+/du`` for all nodes of the horizon at once; the step itself is the compiled rollout of
:mod:`agents.mpc.kernels`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.mpc import kernels
from common.errors import InvalidInputError
from common.robot import RobotModel

Array = NDArray[np.float64]


class KinematicDynamics:
    """Discrete kinematic model of one robot. ``nx = robot.nq``; ``nu = twist_dim + n_arm``."""

    def __init__(self, robot: RobotModel) -> None:
        self.nx = robot.nq
        self.kind = robot.base.kind
        self.nb = robot.base.twist_dim
        self.n_arm = robot.nq - 3
        self.nu = self.nb + self.n_arm
        self.omega_index = self.nb - 1
        lim = robot.limits.velocity
        self.u_max = np.concatenate([robot.base.twist_limits, lim[3:]])
        names = ["v_x", "v_y", "omega"] if self.kind == "omni" else ["v", "omega"]
        self.input_names: list[str] = names + [f"{n}_rate" for n in robot.joint_names[3:]]

    def check_u(self, u: ArrayLike) -> Array:
        arr = np.asarray(u, dtype=float)
        if arr.shape != (self.nu,) or not np.all(np.isfinite(arr)):
            raise InvalidInputError(
                f"input {np.asarray(u).tolist()!r} is not valid: give {self.nu} finite numbers "
                f"ordered {self.input_names}"
            )
        return arr

    def rates(self, q: ArrayLike, u: ArrayLike) -> Array:
        """Continuous joint rates ``q_dot = G(yaw) u`` [m/s, rad/s] (what a 1 kHz plant integrates)."""
        qa = np.asarray(q, dtype=float)
        ua = np.asarray(u, dtype=float)
        out = np.empty(self.nx)
        c, s = math.cos(qa[2]), math.sin(qa[2])
        if self.kind == "omni":
            out[0] = c * ua[0] - s * ua[1]
            out[1] = s * ua[0] + c * ua[1]
        else:
            out[0] = c * ua[0]
            out[1] = s * ua[0]
        out[2] = ua[self.omega_index]
        out[3:] = ua[self.nb :]
        return out

    def step(self, q: Array, u: Array, dt: float) -> Array:
        """One discrete step of a single state q (nx,) under input u (nu,) over ``dt`` [s]."""
        return self.rollout(q, np.asarray(u, dtype=float)[None], dt)[1]

    def rollout(self, q0: Array, U: Array, dt: float) -> Array:
        """States (N + 1, nx) from q0 under inputs U (N, nu), each held for ``dt`` [s]: the
        compiled policy rollout (:func:`agents.mpc.kernels.rollout_policy`) with zero gains."""
        N = U.shape[0]
        U = np.ascontiguousarray(U, dtype=np.float64)
        X = np.empty((N + 1, self.nx))
        Un = np.empty_like(U)
        kernels.rollout_policy(
            np.ascontiguousarray(q0, dtype=np.float64),
            np.zeros((N + 1, self.nx)),
            U,
            np.zeros((N, self.nu, self.nx + 1)),
            0.0,
            float(dt),
            self.kind == "omni",
            self.nb,
            X,
            Un,
        )
        return X

    def linearize(self, Q: Array, U: Array, dt: float) -> tuple[Array, Array]:
        """Jacobians ``A`` (B, nx, nx) and ``B`` (B, nx, nu) of the discrete step."""
        n = Q.shape[0]
        w = self.omega_index
        yaw_m = Q[:, 2] + 0.5 * dt * U[:, w]
        c, s = np.cos(yaw_m), np.sin(yaw_m)
        A = np.broadcast_to(np.eye(self.nx), (n, self.nx, self.nx)).copy()
        Bm = np.zeros((n, self.nx, self.nu))
        if self.kind == "omni":
            # d(planar velocity)/d(yaw_m)
            dvx = -s * U[:, 0] - c * U[:, 1]
            dvy = c * U[:, 0] - s * U[:, 1]
            Bm[:, 0, 0] = dt * c
            Bm[:, 0, 1] = -dt * s
            Bm[:, 1, 0] = dt * s
            Bm[:, 1, 1] = dt * c
        else:
            dvx = -s * U[:, 0]
            dvy = c * U[:, 0]
            Bm[:, 0, 0] = dt * c
            Bm[:, 1, 0] = dt * s
        A[:, 0, 2] += dt * dvx
        A[:, 1, 2] += dt * dvy
        Bm[:, 0, w] += dt * dvx * 0.5 * dt
        Bm[:, 1, w] += dt * dvy * 0.5 * dt
        Bm[:, 2, w] = dt
        idx = np.arange(self.n_arm)
        Bm[:, 3 + idx, self.nb + idx] = dt
        return A, Bm
