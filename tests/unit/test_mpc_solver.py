"""SLQ solver: the Riccati pass against a dense solve of the same LQ problem; descent."""

from __future__ import annotations

import itertools

import numpy as np

from agents.mpc import MpcSettings, Reference
from agents.mpc.problem import OcpModel
from agents.mpc.solver import SlqSolver
from common.robot import home_configuration, load_robot

ROBOT = load_robot("dingo_gen3lite")


def _setup(nodes: int = 6):
    settings = MpcSettings(horizon_s=0.6, nodes=nodes)
    model = OcpModel(ROBOT, settings)
    q0 = home_configuration(ROBOT)
    T = ROBOT.fk(q0)
    T[:3, 3] += [0.4, -0.3, 0.1]
    problem = model.bind(0.0, q0, Reference(ee_target=T))
    return settings, model, problem


def test_riccati_pass_solves_the_lq_subproblem() -> None:
    settings, model, problem = _setup()
    N, nx, nu = model.N, model.nx, model.nu
    rng = np.random.default_rng(0)
    U = rng.normal(scale=0.2, size=(N, nu))
    X = problem.rollout(U)
    lq = problem.approximate(X, U)
    gains, expected = SlqSolver(settings).backward(lq, reg=0.0)
    # Dense: dx = S du (dx_0 = 0), minimise sum 0.5 dx'lxx dx + lx'dx + 0.5 du'luu du + lu'du.
    S = np.zeros(((N + 1) * nx, N * nu))
    for k in range(N):
        blk = np.zeros((nx, N * nu))
        if k > 0:
            blk = lq.A[k] @ S[k * nx : (k + 1) * nx]
        blk[:, k * nu : (k + 1) * nu] += lq.B[k]
        S[(k + 1) * nx : (k + 2) * nx] = blk
    Hx = np.zeros(((N + 1) * nx,) * 2)
    for k in range(N + 1):
        Hx[k * nx : (k + 1) * nx, k * nx : (k + 1) * nx] = lq.lxx[k]
    Hu = np.zeros((N * nu,) * 2)
    for k in range(N):
        Hu[k * nu : (k + 1) * nu, k * nu : (k + 1) * nu] = lq.luu[k]
    H = Hu + S.T @ Hx @ S
    g = lq.lu.ravel() + S.T @ lq.lx.ravel()
    du = -np.linalg.solve(H, g)
    # Roll the Riccati policy out on the linear model.
    dx = np.zeros(nx)
    du_r = np.zeros((N, nu))
    for k in range(N):
        du_r[k] = gains[k, :, nx] + gains[k, :, :nx] @ dx
        dx = lq.A[k] @ dx + lq.B[k] @ du_r[k]
    np.testing.assert_allclose(du_r.ravel(), du, rtol=1e-7, atol=1e-9)
    # The full-step expected decrease of the solver is d = g'du (the LQ model's optimal change
    # is d / 2 = g'du + 0.5 du'H du).
    np.testing.assert_allclose(expected, g @ du, rtol=1e-6)


def test_iterations_decrease_the_cost_and_converge() -> None:
    settings, model, problem = _setup(nodes=10)
    solver = SlqSolver(settings)
    U = np.zeros((model.N, model.nu))
    costs = [problem.cost(problem.rollout(U), U)]
    for _ in range(15):
        res = solver.solve(problem, U, max_iterations=1)
        U = res.U
        costs.append(res.cost)
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(costs))
    assert costs[-1] < 0.5 * costs[0]
    res = solver.solve(problem, np.zeros((model.N, model.nu)), max_iterations=100)
    assert res.converged
    assert res.cost <= costs[-1] + 1e-9
    assert -res.expected_decrease < settings.tolerance


def test_forward_pass_follows_the_nonlinear_model() -> None:
    settings, model, problem = _setup(nodes=12)
    rng = np.random.default_rng(3)
    U = rng.normal(scale=0.3, size=(model.N, model.nu))
    X = problem.rollout(U)
    gains = rng.normal(scale=0.1, size=(model.N, model.nu, model.nx + 1))
    Xn, Un = SlqSolver(settings).forward(problem, X, U, gains, alpha=0.5)
    # The states are the rollout of the inputs the policy produced...
    np.testing.assert_allclose(Xn, problem.rollout(Un), atol=1e-12)
    # ...and each input is u_bar + alpha k + K (x - x_bar).
    for k in range(model.N):
        expected = U[k] + 0.5 * gains[k, :, -1] + gains[k, :, :-1] @ (Xn[k] - X[k])
        np.testing.assert_allclose(Un[k], expected, atol=1e-12)
