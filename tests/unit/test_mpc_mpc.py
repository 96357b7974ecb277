"""The receding-horizon loop: cold and warm steps, policy, goal detection, inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.mpc import Mpc, MpcSettings, Reference, SphereObstacles
from common.errors import InvalidInputError
from common.robot import home_configuration, load_robot

ROBOT = load_robot("dingo_gen3lite")


def _target(dx: float = 0.6) -> np.ndarray:
    T = ROBOT.fk(home_configuration(ROBOT))
    T[:3, 3] += [dx, 0.2, 0.0]
    return T


def test_cold_then_warm_step() -> None:
    settings = MpcSettings(horizon_s=1.0, nodes=20)
    mpc = Mpc(ROBOT, settings)
    q0 = home_configuration(ROBOT)
    ref = Reference(ee_target=_target())
    cold = mpc.step(0.0, q0, ref)
    assert cold.iterations > 1 and cold.converged
    assert cold.times.shape == (21,) and cold.states.shape == (21, 9)
    assert cold.inputs.shape == (20, 9)
    np.testing.assert_allclose(cold.states[0], q0)
    u_max = cold.policy.u_max
    np.testing.assert_allclose(cold.u0, np.clip(cold.inputs[0], -u_max, u_max))
    # The relaxed barrier lets the plan graze the input limits by a few percent at most.
    assert np.all(np.abs(cold.inputs) <= 1.05 * u_max)
    assert cold.u0[0] > 0.05, "the base should head for a target ahead"
    assert not cold.goal_reached
    warm = mpc.step(0.05, cold.states[1], ref)
    assert warm.iterations == settings.iterations_per_step == 1
    # Warm start: the plan barely changes when the plant followed the prediction.
    np.testing.assert_allclose(warm.states[:-2], cold.states[1:-1], atol=2e-2)
    assert warm.cost < cold.cost


def test_policy_feedback_and_limits() -> None:
    mpc = Mpc(ROBOT, MpcSettings(horizon_s=1.0, nodes=20))
    q0 = home_configuration(ROBOT)
    sol = mpc.step(0.0, q0, Reference(ee_target=_target(0.15)))
    pol = sol.policy
    assert np.all(np.abs(sol.inputs[2]) < pol.u_max), "the test needs an unsaturated node"
    np.testing.assert_allclose(pol.input(0.0, q0), sol.u0)
    np.testing.assert_allclose(
        pol.input(0.12, sol.states[2]), np.clip(sol.inputs[2], -pol.u_max, pol.u_max)
    )
    # A base that lags behind its plan gets a larger forward command.
    lagging = sol.states[2].copy()
    lagging[0] -= 0.05
    assert pol.input(0.12, lagging)[0] > pol.input(0.12, sol.states[2])[0]
    far = sol.states[2].copy()
    far[0] -= 100.0
    assert np.all(np.abs(pol.input(0.12, far)) <= pol.u_max + 1e-12)


def test_goal_reached_only_at_rest_on_target() -> None:
    mpc = Mpc(ROBOT, MpcSettings())
    q0 = home_configuration(ROBOT)
    T = ROBOT.fk(q0)
    at_goal = mpc.step(0.0, q0, Reference(ee_target=T))
    assert at_goal.goal_reached
    assert at_goal.ee_position_error_m == pytest.approx(0.0, abs=1e-9)
    mpc.reset()
    off = mpc.step(0.0, q0, Reference(ee_target=_target(0.05)))
    assert not off.goal_reached


def test_sensors_only_robot_with_a_base_reference() -> None:
    robot = load_robot("dingo_sensors")
    mpc = Mpc(robot)
    sol = mpc.step(0.0, np.zeros(3), Reference(base_target=(1.0, 0.0, 0.0)))
    assert mpc.nu == 3 and sol.u0.shape == (3,)
    assert sol.u0[0] > 0.1
    assert math.isnan(sol.ee_position_error_m)
    assert sol.base_position_error_m == pytest.approx(1.0)
    with pytest.raises(InvalidInputError, match="no arm"):
        mpc.step(0.1, np.zeros(3), Reference(ee_target=np.eye(4)))


def test_obstacle_ahead_changes_the_plan() -> None:
    mpc = Mpc(ROBOT, MpcSettings(horizon_s=1.0, nodes=20))
    q0 = home_configuration(ROBOT)
    ref = Reference(ee_target=_target(1.0))
    free = mpc.step(0.0, q0, ref)
    mpc.reset()
    blocked = mpc.step(0.0, q0, ref, SphereObstacles.static([[0.9, 0.1, 0.3]], [0.3]))
    assert np.all(np.isfinite(blocked.states))
    assert not np.allclose(free.states, blocked.states, atol=1e-3)


def test_step_rejects_bad_inputs() -> None:
    mpc = Mpc(ROBOT)
    with pytest.raises(InvalidInputError, match="q has shape"):
        mpc.step(0.0, np.zeros(4), Reference(ee_target=np.eye(4)))
    with pytest.raises(InvalidInputError, match="finite time"):
        mpc.step(float("nan"), np.zeros(9), Reference(ee_target=np.eye(4)))
    with pytest.raises(InvalidInputError, match="input"):
        mpc.rates(np.zeros(9), np.zeros(3))


def test_policy_feedback_is_continuous_across_pi() -> None:
    # A plan solved just below pi, the estimate just past it (reported as -pi + e): the
    # feedback sees the small turn, not a 2 pi error that would spin the base.
    mpc = Mpc(ROBOT, MpcSettings(horizon_s=1.0, nodes=20))
    q0 = home_configuration(ROBOT)
    q0[2] = math.pi - 0.002
    T = ROBOT.fk(q0)
    T[:3, 3] += [-0.15, 0.05, 0.0]
    sol = mpc.step(0.0, q0, Reference(ee_target=T))
    pol = sol.policy
    past = q0.copy()
    past[2] = math.pi + 0.003
    wrapped = past.copy()
    wrapped[2] = -math.pi + 0.003
    np.testing.assert_allclose(pol.input(0.01, wrapped), pol.input(0.01, past), atol=1e-9)
    assert abs(pol.input(0.01, wrapped)[2]) < 0.5 * pol.u_max[2]
