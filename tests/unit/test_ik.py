"""Whole-body IK: accuracy on random reachable targets, repeatability round a closed loop,
unreachable targets, bad input. Real Pinocchio model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.errors import InvalidInputError
from common.ik import (
    BaseNearPoint,
    JointCentering,
    Manipulability,
    WeightedSum,
    follow_path,
    solve_ik,
)
from common.robot import home_configuration, load_robot


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def random_targets(robot, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    lo = np.r_[-2.0, -2.0, -math.pi, 0.9 * robot.limits.lower[3:]]
    hi = np.r_[2.0, 2.0, math.pi, 0.9 * robot.limits.upper[3:]]
    return [robot.fk(rng.uniform(lo, hi)) for _ in range(n)]


@pytest.mark.parametrize("method", ["extended_jacobian", "dls"])
def test_reaches_random_reachable_targets(robot, method):
    q0 = home_configuration(robot)
    hits = 0
    for T in random_targets(robot, 100, seed=1):
        res = solve_ik(robot, T, q0, method)
        assert robot.within_limits(res.q, tol=1e-9)
        if res.position_error_m <= 1e-4 and res.rotation_error_rad <= 1e-3:
            hits += 1
            assert res.converged
    assert hits >= 97


def loop_targets(robot, q: np.ndarray, loops: int, points: int = 60) -> list[np.ndarray]:
    T0 = robot.fk(q)
    out = []
    for _ in range(loops):
        for k in range(points):
            a = 2 * math.pi * k / points
            T = T0.copy()
            T[:3, 3] += [0.25 * math.sin(a), 0.25 * (1 - math.cos(a)), 0.12 * math.sin(2 * a)]
            out.append(T)
    out.append(T0)
    return out


def test_extended_jacobian_is_repeatable_and_dls_drifts(robot):
    """The thesis's "consistently repeatable behaviours": five times round a closed loop."""
    q_home = home_configuration(robot)
    start = {
        m: solve_ik(robot, robot.fk(q_home), q_home, m).q for m in ("extended_jacobian", "dls")
    }
    points = 60
    targets = loop_targets(robot, q_home, loops=5, points=points)
    ext = follow_path(robot, start["extended_jacobian"], targets, "extended_jacobian")
    dls = follow_path(robot, start["dls"], targets, "dls")
    assert ext.shape == (len(targets), 9)
    for i in range(1, 6):
        # Every row is on its target.
        for path in (ext, dls):
            np.testing.assert_allclose(robot.fk(path[points * i]), robot.fk(q_home), atol=1e-4)
        assert np.max(np.abs(ext[points * i] - ext[0])) < 1e-3
    assert np.max(np.abs(dls[-1] - dls[0])) > 0.05


def test_unreachable_target_returns_residual(robot):
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 4.0]  # 4 m up: out of reach for any base pose
    for method in ("extended_jacobian", "dls"):
        res = solve_ik(robot, T, home_configuration(robot), method)
        assert not res.converged
        assert res.position_error_m > 2.5
        assert res.iterations <= 400


def test_pluggable_null_space_costs(robot):
    q0 = home_configuration(robot)
    T = robot.fk(q0)
    T[:3, 3] += [0.8, 0.3, -0.1]
    costs = {
        "centering": JointCentering(),
        "manipulability": WeightedSum(((Manipulability(), 1.0), (BaseNearPoint((0.0, 0.0)), 0.5))),
        "base_near": WeightedSum(
            ((BaseNearPoint((1.0, 0.0), yaw_weight=1.0), 1.0), (JointCentering(), 0.1))
        ),
    }
    for name, cost in costs.items():
        res = solve_ik(robot, T, q0, null_cost=cost)
        assert res.converged, name
    base_res = solve_ik(robot, T, q0, null_cost=costs["base_near"])
    cent_res = solve_ik(robot, T, q0, null_cost=JointCentering())
    # Pulling the base towards x = 1 m moves it further forward than joint centring alone.
    assert abs(base_res.q[0] - 1.0) < abs(cent_res.q[0] - 1.0) + 1e-6


def test_null_space_gradients_match_finite_differences(robot):
    rng = np.random.default_rng(5)
    q = home_configuration(robot) + rng.normal(0, 0.2, 9)
    for cost in (
        JointCentering(),
        BaseNearPoint((0.3, -0.2), yaw=0.4, yaw_weight=2.0),
        Manipulability(),
    ):
        g = cost.gradient(robot, q)
        num = np.zeros(9)
        for i in range(9):
            dq = np.zeros(9)
            dq[i] = 1e-5
            num[i] = (cost.value(robot, q + dq) - cost.value(robot, q - dq)) / 2e-5
        np.testing.assert_allclose(g, num, atol=1e-5)


def test_bad_input_is_named(robot):
    q0 = home_configuration(robot)
    with pytest.raises(InvalidInputError, match="9 values"):
        solve_ik(robot, np.eye(4), q0[:5])
    with pytest.raises(InvalidInputError, match="NaN"):
        solve_ik(robot, np.eye(4), np.r_[q0[:8], np.nan])
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InvalidInputError, match="SO\\(3\\)"):
        solve_ik(robot, bad, q0)
    with pytest.raises(InvalidInputError, match=r"\(4, 4\)"):
        solve_ik(robot, np.eye(3), q0)
    with pytest.raises(InvalidInputError, match="unknown IK method"):
        solve_ik(robot, np.eye(4), q0, method="ccd")
    with pytest.raises(InvalidInputError, match="at least one target"):
        follow_path(robot, q0, [])
