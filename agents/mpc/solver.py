"""SLQ / iLQR: Gauss-Newton quadratic model, Riccati backward pass, line-searched forward rollout.

The backward pass runs on the augmented state ``z = (dx, 1)`` so that one (nx+1)-square value
matrix carries the value Hessian, gradient and expected decrease together, and each node costs a
handful of small matrix products and one (nu x nu) solve::

    Q = F' V F + L,   F = [[A, 0, B], [0, 1, 0]],   L = [[lxx, lx, 0], [lx', 0, lu'], [0, lu, luu]]
    [K | k] = -Quu^-1 [Qux | Qu],   V = Q_zz + [Qux | Qu]' [K | k]

The policy is ``u = u_bar + alpha k + K (x - x_bar)``; the forward pass rolls it out on the
nonlinear model and backtracks ``alpha`` (Armijo on the expected decrease
``dV(alpha) = d (alpha - alpha^2 / 2)``). Quu is regularised (Levenberg-Marquardt) when it is not
positive definite or a step fails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.mpc.problem import HorizonProblem, LqApproximation
from agents.mpc.settings import MpcSettings

Array = NDArray[np.float64]

try:  # The gufunc behind np.linalg.solve, without its Python-side checks (3x faster at 9x9).
    from numpy.linalg import _umath_linalg

    def _solve(a: Array, b: Array) -> Array:
        out: Array = _umath_linalg.solve(a, b, signature="dd->d")
        return out

    _solve(np.eye(2), np.ones((2, 1)))
except (ImportError, AttributeError, TypeError):  # pragma: no cover - other numpy builds

    def _solve(a: Array, b: Array) -> Array:
        return np.asarray(np.linalg.solve(a, b), dtype=np.float64)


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
    @staticmethod
    def _augmented(lq: LqApproximation, reg: float) -> tuple[Array, Array]:
        """Stacked F (N, nx+1, nx+1+nu) and L (N, nx+1+nu, nx+1+nu) of every node."""
        N, nx, nu = lq.B.shape
        n1 = nx + 1
        F = np.zeros((N, n1, n1 + nu))
        F[:, :nx, :nx] = lq.A
        F[:, :nx, n1:] = lq.B
        F[:, nx, nx] = 1.0
        L = np.zeros((N, n1 + nu, n1 + nu))
        L[:, :nx, :nx] = lq.lxx[:N]
        L[:, :nx, nx] = lq.lx[:N]
        L[:, nx, :nx] = lq.lx[:N]
        L[:, nx, n1:] = lq.lu
        L[:, n1:, nx] = lq.lu
        L[:, n1:, n1:] = lq.luu
        if reg > 0.0:
            idx = n1 + np.arange(nu)
            L[:, idx, idx] += reg
        return F, L

    def backward(self, lq: LqApproximation, reg: float) -> tuple[Array, float] | None:
        """Gains (N, nu, nx + 1) ``[K | k]`` and the expected full-step decrease (<= 0), or None
        if a Quu was not positive definite."""
        N, nx, nu = lq.B.shape
        n1 = nx + 1
        F, L = self._augmented(lq, reg)
        Ft = np.ascontiguousarray(np.swapaxes(F, 1, 2))
        gains = np.empty((N, nu, n1))
        V = np.zeros((n1, n1))
        V[:nx, :nx] = lq.lxx[N]
        V[:nx, nx] = lq.lx[N]
        V[nx, :nx] = lq.lx[N]
        solve = _solve
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            for k in range(N - 1, -1, -1):
                Q = Ft[k] @ (V @ F[k])
                Q += L[k]
                Quu = Q[n1:, n1:]
                W = Q[n1:, :n1]
                G = solve(Quu, W)
                V = Q[:n1, :n1] - W.T @ G
                gains[k] = G
        if not np.all(np.isfinite(gains)) or not np.isfinite(V[nx, nx]):
            return None
        gains *= -1.0
        expected = float(V[nx, nx])  # = sum k' Qu = -sum Qu' Quu^-1 Qu
        if expected > 1e-12 * max(1.0, abs(expected)) + 1e-14:
            return None  # Quu indefinite somewhere: the model does not decrease
        return gains, expected

    # --- forward pass --------------------------------------------------------------------
    def forward(
        self, problem: HorizonProblem, X: Array, U: Array, gains: Array, alpha: float
    ) -> tuple[Array, Array]:
        """Roll the policy ``u = U + alpha k + K (x - X)`` out on the nonlinear model."""
        m = problem.model
        dyn, dt, N, nx = m.dynamics, m.dt, m.N, m.nx
        Xn = np.empty_like(X)
        Un = np.empty_like(U)
        x = problem.x0.copy()
        Xn[0] = x
        d = np.empty(nx + 1)
        d[nx] = alpha
        dx = d[:nx]
        wi, nb, half = dyn.omega_index, dyn.nb, 0.5 * dt
        omni = dyn.kind == "omni"
        cos, sin = math.cos, math.sin
        for k in range(N):
            np.subtract(x, X[k], out=dx)
            u = U[k] + gains[k] @ d
            Un[k] = u
            ul = u[:nb].tolist()
            ym = float(x[2]) + half * ul[wi]
            c, s = cos(ym), sin(ym)
            xn = Xn[k + 1]
            if omni:
                np.multiply(u, dt, out=xn)
                xn[0] = dt * (c * ul[0] - s * ul[1])
                xn[1] = dt * (s * ul[0] + c * ul[1])
            else:
                xn[2:] = dt * u[1:]
                xn[0] = dt * c * ul[0]
                xn[1] = dt * s * ul[0]
            xn += x
            x = xn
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
