"""References: sampling, interpolation and validation."""

from __future__ import annotations

import numpy as np
import pytest

from agents.mpc.reference import Reference, SampledPoses, batch_exp3
from common.errors import InvalidInputError
from common.se3 import exp3, planar_pose


def test_constant_callable_and_sampled_references_agree() -> None:
    T0 = planar_pose(0.0, 0.0, 0.0, 0.5)
    T1 = planar_pose(1.0, 2.0, 1.0, 0.7)
    times = np.array([0.0, 0.5, 1.0, 2.0])
    sampled = Reference(ee_target=SampledPoses(np.array([0.0, 1.0]), np.stack([T0, T1])))
    p, R = sampled.ee_at(times)
    np.testing.assert_allclose(p[1], [0.5, 1.0, 0.6])
    np.testing.assert_allclose(R[1], exp3([0, 0, 0.5]), atol=1e-12)
    np.testing.assert_allclose(p[3], T1[:3, 3])  # holds the last sample

    def f(t: float) -> np.ndarray:
        return planar_pose(t, 2 * t, t, 0.5 + 0.2 * t)

    pc, Rc = Reference(ee_target=f).ee_at(times[:3])
    np.testing.assert_allclose(pc, p[:3], atol=1e-12)
    np.testing.assert_allclose(Rc, R[:3], atol=1e-12)
    pk, _ = Reference(ee_target=T1).ee_at(times)
    np.testing.assert_allclose(pk, np.repeat(T1[None, :3, 3], 4, 0))


def test_reference_validation() -> None:
    with pytest.raises(InvalidInputError, match=r"ee_target .* or a base_target"):
        Reference()
    with pytest.raises(InvalidInputError, match=r"rotation is not in SO"):
        Reference(ee_target=np.diag([1.0, 2.0, 1.0, 1.0]))
    with pytest.raises(InvalidInputError, match="base_target"):
        Reference(base_target=(1.0, 2.0))
    with pytest.raises(InvalidInputError, match="increasing"):
        SampledPoses(np.array([1.0, 0.0]), np.stack([np.eye(4), np.eye(4)]))
    assert Reference(base_target=(1, 2, 3)).ee_at(np.zeros(2)) is None


def test_batch_exp3_matches_exp3() -> None:
    w = np.random.default_rng(0).normal(size=(10, 3))
    w[0] = 0.0
    for k in range(10):
        np.testing.assert_allclose(batch_exp3(w)[k], exp3(w[k]), atol=1e-12)
