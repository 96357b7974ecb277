"""The tool's load from joint efforts: the static balance inverted, filtered over readings."""

from __future__ import annotations

import numpy as np
import pytest

from agents.tool_load import ToolLoad, ToolLoadSettings, tool_wrench
from common.errors import InvalidInputError
from common.robot import home_configuration, load_robot

ROBOT = load_robot("dingo_gen3lite")


def _efforts(q: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    J = ROBOT.jacobian(q)[:, 3:]
    return ROBOT.gravity_torques(q)[3:] + J.T @ wrench


@pytest.mark.parametrize("seed", range(5))
def test_the_wrench_the_efforts_balance_is_recovered(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = home_configuration(ROBOT) + np.r_[0.0, 0.0, 0.0, rng.uniform(-0.4, 0.4, 6)]
    w = np.r_[rng.uniform(-20, 20, 3), rng.uniform(-1, 1, 3)]
    # Exact up to the damping, which matters only near a singular posture.
    np.testing.assert_allclose(tool_wrench(ROBOT, q, _efforts(q, w)), w, rtol=1e-2, atol=0.03)
    # The arm's weight alone is no load.
    np.testing.assert_allclose(
        tool_wrench(ROBOT, q, ROBOT.gravity_torques(q)[3:]), np.zeros(6), atol=1e-9
    )


def test_a_held_weight_reads_as_an_upward_force() -> None:
    q = home_configuration(ROBOT)
    # Holding up 0.6 kg: the tool pushes up on it with its weight.
    w = np.r_[0.0, 0.0, 0.6 * 9.81, 0.0, 0.0, 0.0]
    assert tool_wrench(ROBOT, q, _efforts(q, w))[2] == pytest.approx(0.6 * 9.81, abs=1e-3)


def test_the_filter_averages_noisy_efforts_and_restarts_after_a_gap() -> None:
    q = home_configuration(ROBOT)
    w = np.r_[0.0, 15.0, 5.0, 0.0, 0.0, 0.0]
    tau = _efforts(q, w)
    rng = np.random.default_rng(3)
    load = ToolLoad(ROBOT, ToolLoadSettings(time_constant_s=0.2))
    assert load.wrench is None and not load.force_n.any()
    errs = []
    for k in range(400):
        f = load.update(0.01 * k, q, tau + rng.normal(0.0, 0.15, 6))
        if k > 100:
            errs.append(f[:3] - w[:3])
    raw = np.array(
        [tool_wrench(ROBOT, q, tau + rng.normal(0.0, 0.15, 6))[:3] - w[:3] for _ in range(300)]
    )
    assert np.abs(np.mean(errs, axis=0)).max() < 0.3
    assert np.std(errs, axis=0).max() < 0.4 * np.std(raw, axis=0).max()
    # A reading a second after the last restarts the filter on it.
    other = np.r_[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    f = load.update(0.01 * 399 + 1.0, q, _efforts(q, other))
    np.testing.assert_allclose(f, other, atol=1e-6)


def test_bad_efforts_are_refused_with_the_values() -> None:
    q = home_configuration(ROBOT)
    with pytest.raises(InvalidInputError, match="6 finite torques"):
        tool_wrench(ROBOT, q, [0.0] * 5)
    with pytest.raises(InvalidInputError, match="nan"):
        tool_wrench(ROBOT, q, [0.0, 0.0, float("nan"), 0.0, 0.0, 0.0])
    with pytest.raises(InvalidInputError, match="no arm"):
        tool_wrench(load_robot("dingo_sensors"), np.zeros(3), [])
