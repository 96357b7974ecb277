"""The discrete kinematic model (thesis eq. 3.5): rates, step and Jacobians."""

from __future__ import annotations

import numpy as np
import pytest

from agents.mpc.dynamics import KinematicDynamics
from common.errors import InvalidInputError
from common.robot import load_robot
from tests.unit import mpc_oracles as oracle


@pytest.mark.parametrize("name", ["dingo_gen3lite", "dingo_gen3lite_diff", "dingo_sensors"])
def test_rates_match_the_wheel_base(name: str) -> None:
    robot = load_robot(name)
    dyn = KinematicDynamics(robot)
    rng = np.random.default_rng(0)
    q = rng.normal(size=robot.nq)
    u = rng.normal(size=dyn.nu)
    rates = dyn.rates(q, u)
    np.testing.assert_allclose(rates[:3], robot.base.base_rates(q[2], u[: dyn.nb]))
    np.testing.assert_allclose(rates[3:], u[dyn.nb :])
    np.testing.assert_allclose(dyn.u_max[: dyn.nb], robot.base.twist_limits)


@pytest.mark.parametrize("name", ["dingo_gen3lite", "dingo_gen3lite_diff"])
def test_linearization_matches_finite_differences(name: str) -> None:
    robot = load_robot(name)
    dyn = KinematicDynamics(robot)
    rng = np.random.default_rng(1)
    Q = rng.normal(size=(4, robot.nq))
    U = rng.normal(size=(4, dyn.nu))
    dt = 0.05
    A, B = dyn.linearize(Q, U, dt)

    def step(Qs: np.ndarray, Us: np.ndarray) -> np.ndarray:
        return oracle.step_batch(dyn, Qs, Us, dt)

    eps = 1e-7
    for i in range(robot.nq):
        d = np.zeros_like(Q)
        d[:, i] = eps
        fd = (step(Q + d, U) - step(Q - d, U)) / (2 * eps)
        np.testing.assert_allclose(A[:, :, i], fd, atol=1e-8)
    for i in range(dyn.nu):
        d = np.zeros_like(U)
        d[:, i] = eps
        fd = (step(Q, U + d) - step(Q, U - d)) / (2 * eps)
        np.testing.assert_allclose(B[:, :, i], fd, atol=1e-8)
    # The compiled step is the oracle's.
    for k in range(4):
        np.testing.assert_allclose(dyn.step(Q[k], U[k], dt), step(Q, U)[k])


def test_midpoint_step_is_exact_for_a_constant_turn() -> None:
    # Under constant (v, omega) a differential base drives a circle; the midpoint-yaw step is
    # that arc's chord, so many small steps and one step agree to second order.
    dyn = KinematicDynamics(load_robot("dingo_sensors_diff"))
    u = np.array([1.0, 2.0])
    q_fine = np.zeros(3)
    for _ in range(1000):
        q_fine = dyn.step(q_fine, u, 1e-4)
    q_one = dyn.step(np.zeros(3), u, 0.1)
    np.testing.assert_allclose(q_one, q_fine, atol=5e-4)
    # Exact circle: radius v / omega.
    assert np.hypot(q_fine[0], q_fine[1] - 0.5) == pytest.approx(0.5, abs=1e-9)


def test_check_u_names_the_inputs() -> None:
    dyn = KinematicDynamics(load_robot("dingo_gen3lite_diff"))
    with pytest.raises(InvalidInputError, match="'v', 'omega'"):
        dyn.check_u(np.zeros(9))


@pytest.mark.parametrize("name", ["dingo_gen3lite", "dingo_gen3lite_diff", "dingo_sensors"])
def test_compiled_rollout_matches_stepping(name: str) -> None:
    robot = load_robot(name)
    dyn = KinematicDynamics(robot)
    rng = np.random.default_rng(2)
    U = rng.normal(size=(25, dyn.nu))
    q = rng.normal(size=robot.nq)
    X = dyn.rollout(q, U, 0.05)
    for k in range(25):
        q = oracle.step(dyn, q, U[k], 0.05)
        np.testing.assert_allclose(X[k + 1], q, atol=1e-12)
