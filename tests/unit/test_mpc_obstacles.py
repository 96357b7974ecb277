"""Moving obstacles as time-indexed sphere sets: interpolation, combination, validation."""

from __future__ import annotations

import numpy as np
import pytest

from agents.mpc.obstacles import SphereObstacles
from common.errors import InvalidInputError


def test_obstacles_interpolate_and_hold() -> None:
    c = np.array([[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], [[2.0, 0.0, 0.0], [1.0, 1.0, 3.0]]])
    obs = SphereObstacles(np.array([1.0, 2.0]), c, np.array([0.1, 0.2]))
    at = obs.at(np.array([0.0, 1.5, 5.0]))
    np.testing.assert_allclose(at[0], c[0])
    np.testing.assert_allclose(at[1], [[1.0, 0.0, 0.0], [1.0, 1.0, 2.0]])
    np.testing.assert_allclose(at[2], c[1])
    assert SphereObstacles.empty().at(np.zeros(3)).shape == (3, 0, 3)
    static = SphereObstacles.static([[0.0, 1.0, 2.0]], [0.5])
    both = SphereObstacles.combine([obs, static, SphereObstacles.empty()])
    assert both.count == 3
    np.testing.assert_allclose(both.at(np.array([1.5]))[0, 2], [0.0, 1.0, 2.0])


def test_obstacle_validation() -> None:
    with pytest.raises(InvalidInputError, match=r"centres \(K, S, 3\)"):
        SphereObstacles(np.zeros(2), np.zeros((2, 3)), np.zeros(3))
    with pytest.raises(InvalidInputError, match=">= 0 m"):
        SphereObstacles.static([[0.0, 0.0, 0.0]], [-1.0])
