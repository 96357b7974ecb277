"""DH chain (thesis eq. 2.2-2.4) against the same chain written as a URDF in Pinocchio."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from common.dh import DHChain, DHRow, dh_matrix, elbow_manipulator
from common.errors import InvalidInputError


def pinocchio_fk(chain: DHChain, theta: np.ndarray) -> np.ndarray:
    model = pin.buildModelFromXML(chain.to_urdf())
    data = model.createData()
    pin.framesForwardKinematics(model, data, theta)
    return data.oMf[model.getFrameId("end")].homogeneous


def test_elbow_table():
    chain = elbow_manipulator(l=1.0, k=0.8, m=0.3)
    assert [r.a for r in chain.rows] == [0.0, 1.0, 0.8, 0.3, 0.0, 0.0]
    np.testing.assert_allclose(np.degrees([r.alpha for r in chain.rows]), [90, 0, 0, -90, 90, 0])


def test_elbow_matches_pinocchio():
    chain = elbow_manipulator()
    rng = np.random.default_rng(0)
    for _ in range(50):
        theta = rng.uniform(-np.pi, np.pi, 6)
        np.testing.assert_allclose(chain.fk(theta), pinocchio_fk(chain, theta), atol=1e-10)


def test_general_chain_with_offsets_matches_pinocchio():
    chain = DHChain(
        (DHRow(0.1, 0.3, 0.2, 0.1), DHRow(0.4, -1.2, 0.05, -0.4), DHRow(0.0, 0.7, 0.3, 0.9))
    )
    rng = np.random.default_rng(1)
    for _ in range(20):
        theta = rng.uniform(-3, 3, 3)
        np.testing.assert_allclose(chain.fk(theta), pinocchio_fk(chain, theta), atol=1e-10)


def test_dh_matrix_is_eq_2_3():
    a, alpha, d, theta = 0.3, 0.7, 0.2, -1.1
    c, s = np.cos, np.sin
    tz = np.eye(4)
    tz[2, 3] = d
    rz = np.array(
        [[c(theta), -s(theta), 0, 0], [s(theta), c(theta), 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    )
    tx = np.eye(4)
    tx[0, 3] = a
    rx = np.array(
        [[1, 0, 0, 0], [0, c(alpha), -s(alpha), 0], [0, s(alpha), c(alpha), 0], [0, 0, 0, 1]]
    )
    np.testing.assert_allclose(dh_matrix(a, alpha, d, theta), tz @ rz @ tx @ rx, atol=1e-14)


def test_bad_input():
    with pytest.raises(InvalidInputError, match="needs 6 finite angles"):
        elbow_manipulator().fk(np.zeros(5))
    with pytest.raises(InvalidInputError, match="link length k"):
        elbow_manipulator(k=-1.0)
