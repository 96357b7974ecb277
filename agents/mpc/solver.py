"""SLQ / iLQR: Gauss-Newton quadratic model, Riccati backward pass, line-searched forward rollout.

The backward pass is the Riccati recursion on the Gauss-Newton model, node by node::

    Q = l + F' V F   (F the dynamics Jacobians [A B]),   [K | k] = -Quu^-1 [Qux | Qu],
    Vxx = Qxx + Qux' K,   vx = Qx + Qux' k,   dV = sum Qu' k  (the expected full-step decrease)

It and the forward rollout are the two sequential loops of an iteration; they are compiled
(:mod:`agents.mpc.kernels`), everything else is vectorised over the horizon.

The policy is ``u = u_bar + alpha k + K (x - x_bar)``; the forward pass rolls it out on the
nonlinear model and backtracks ``alpha`` (Armijo on the expected decrease
``dV(alpha) = d (alpha - alpha^2 / 2)``). Quu is regularised (Levenberg-Marquardt) when it is not
positive definite or a step fails.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.mpc.kernels import riccati, rollout_policy
from agents.mpc.problem import HorizonProblem, LqApproximation
from agents.mpc.settings import MpcSettings

Array = NDArray[np.float64]


@dataclass
class SlqResult:
    """Trajectory, policy and convergence of one solve.

    ``gains[k] = [K_k | k_k]`` (nu, nx + 1): feedback and the full-step feedforward of the last
    backward pass; the policy around the returned trajectory is ``u = U[k] + K_k (x - X[k])``.
    """

    X: Array  # (N + 1, nx)
    U: Array  # (N, nu)
    K: Array  # (N, nu, nx)
    cost: float
    iterations: int
    converged: bool
    expected_decrease: float
    regularization: float
    cost_predicted: bool = False


class SlqSolver:
    """Sequential linear-quadratic solver of a :class:`~agents.mpc.problem.HorizonProblem`."""

    def __init__(self, settings: MpcSettings) -> None:
        self.settings = settings
        self.regularization = settings.regularization_init
        alphas = []
        a = 1.0
        while a >= settings.line_search_min_step - 1e-12:
            alphas.append(a)
            a *= 0.5
        self.alphas = tuple(alphas)

    # --- backward pass -------------------------------------------------------------------
    def backward(self, lq: LqApproximation, reg: float) -> tuple[Array, float] | None:
        """Gains (N, nu, nx + 1) ``[K | k]`` and the expected full-step decrease (<= 0), or None
        if a Quu was not positive definite (see :func:`agents.mpc.kernels.riccati`)."""
        N, nx, nu = lq.B.shape
        gains = np.empty((N, nu, nx + 1))
        ok, expected = riccati(lq.A, lq.B, lq.lx, lq.lxx, lq.lu, lq.luu, float(reg), gains)
        if not ok:
            return None
        if expected > 1e-12 * max(1.0, abs(expected)) + 1e-14:
            return None  # the model does not decrease
        return gains, float(expected)

    # --- forward pass --------------------------------------------------------------------
    def forward(
        self, problem: HorizonProblem, X: Array, U: Array, gains: Array, alpha: float
    ) -> tuple[Array, Array]:
        """Roll the policy ``u = U + alpha k + K (x - X)`` out on the nonlinear model."""
        m = problem.model
        dyn = m.dynamics
        Xn = np.empty_like(X)
        Un = np.empty_like(U)
        rollout_policy(
            problem.x0, X, U, gains, float(alpha), float(m.dt), dyn.kind == "omni", dyn.nb, Xn, Un
        )
        return Xn, Un

    # --- iterations ----------------------------------------------------------------------
    def solve(
        self,
        problem: HorizonProblem,
        U_init: Array,
        max_iterations: int,
        X_init: Array | None = None,
        line_search: bool = True,
    ) -> SlqResult:
        """Iterate from ``U_init`` (rolled out from the problem's x0) up to ``max_iterations``
        times, stopping early when the expected decrease falls below the tolerance.

        Without ``line_search`` (the real-time iteration of a warm start) each iteration takes
        the full step; the cost after the last step is then the quadratic model's prediction
        (``cost_predicted``), which saves one cost evaluation per cycle.
        """
        s = self.settings
        U = np.array(U_init, dtype=float)
        X = problem.rollout(U) if X_init is None else np.array(X_init, dtype=float)
        reg = self.regularization
        converged = False
        iterations = 0
        expected = -np.inf
        gains: Array | None = None
        lq = problem.approximate(X, U)
        cost = lq.cost
        predicted = False
        last_alpha = 1.0
        while iterations < max_iterations:
            iterations += 1
            back = self.backward(lq, reg)
            while back is None and reg < s.regularization_max:
                reg = max(reg * 10.0, 1e-6)
                back = self.backward(lq, reg)
            if back is None:
                break
            gains, expected = back
            if -expected < s.tolerance:
                converged = True
                break
            if not line_search:
                Xn, Un = self.forward(problem, X, U, gains, 1.0)
                if np.all(np.isfinite(Xn)) and np.all(np.isfinite(Un)):
                    X, U = Xn, Un
                    cost = cost + 0.5 * expected
                    predicted = True
                    if iterations < max_iterations:
                        lq = problem.approximate(X, U)
                        cost = lq.cost
                        predicted = False
                    continue
            accepted = False
            # Start the backtracking one step above the last accepted step: far from the optimum
            # the Gauss-Newton model is optimistic for many iterations in a row.
            for alpha in self.alphas:
                if alpha > 2.0 * last_alpha:
                    continue
                Xn, Un = self.forward(problem, X, U, gains, alpha)
                cn = problem.cost(Xn, Un)
                model_decrease = expected * (alpha - 0.5 * alpha * alpha)
                if np.isfinite(cn) and cn - cost <= s.armijo * model_decrease:
                    accepted = True
                    break
            if not accepted:
                last_alpha = 1.0
                reg = max(reg * 10.0, 1e-6)
                if reg >= s.regularization_max:
                    break
                continue
            X, U, cost = Xn, Un, cn
            last_alpha = alpha
            predicted = False
            reg = max(s.regularization_init, reg / 10.0) if alpha == 1.0 else reg
            if iterations < max_iterations:
                lq = problem.approximate(X, U)
                cost = lq.cost
        self.regularization = reg
        N, nu = U.shape
        nx = X.shape[1]
        K = np.zeros((N, nu, nx)) if gains is None else gains[:, :, :nx].copy()
        return SlqResult(
            X, U, K, float(cost), iterations, converged, float(expected), reg, predicted
        )
