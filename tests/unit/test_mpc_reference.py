"""References: sampling, interpolation and validation."""

from __future__ import annotations

import numpy as np
import pytest

from agents.mpc.reference import Reference, SampledPoses, batch_exp3
from common.errors import InvalidInputError
from common.se3 import exp3, log3, planar_pose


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


def _random_poses(rng: np.random.Generator, k: int) -> np.ndarray:
    P = np.repeat(np.eye(4)[None], k, 0)
    P[:, :3, :3] = batch_exp3(rng.normal(size=(k, 3)))
    P[:, :3, 3] = rng.normal(size=(k, 3))
    return P


def test_sampled_poses_check_every_sample_and_name_the_first_bad_one() -> None:
    rng = np.random.default_rng(1)
    times = np.arange(6.0)
    for k, bad in ((0, np.diag([1.0, 2.0, 1.0, 1.0])), (4, np.full((4, 4), np.nan))):
        P = _random_poses(rng, 6)
        P[k] = bad
        P[5, 3, 0] = 0.5  # a later bad sample: the first one is named
        with pytest.raises(InvalidInputError, match=f"pose sample {k} "):
            SampledPoses(times, P)
    P = _random_poses(rng, 6)
    P[2, 3] = (0.0, 0.0, 0.1, 1.0)
    with pytest.raises(InvalidInputError, match="pose sample 2 last row"):
        SampledPoses(times, P)


def test_sampled_poses_interpolate_as_the_pairwise_geodesic() -> None:
    rng = np.random.default_rng(2)
    P = _random_poses(rng, 5)
    # Neighbours turned by nothing, by nearly pi and by little: every branch of the logarithm.
    P[1, :3, :3] = P[0, :3, :3]
    P[2, :3, :3] = P[1, :3, :3] @ exp3([0.0, 0.0, np.pi - 1e-6])
    P[3, :3, :3] = P[2, :3, :3] @ exp3([1e-3, -2e-3, 0.0])
    ref = SampledPoses(np.arange(5.0), P)
    q = np.linspace(0.0, 4.0, 33)
    p, R = ref.sample(q)
    for j, t in enumerate(q):
        i = min(int(t), 3)
        a = t - i
        w = log3(P[i, :3, :3].T @ P[i + 1, :3, :3])
        np.testing.assert_allclose(R[j], P[i, :3, :3] @ exp3(a * w), atol=1e-9)
        np.testing.assert_allclose(p[j], (1 - a) * P[i, :3, 3] + a * P[i + 1, :3, 3], atol=1e-12)


def test_translated_samples_are_the_samples_of_the_moved_poses() -> None:
    rng = np.random.default_rng(3)
    P = _random_poses(rng, 7)
    times = np.cumsum(rng.uniform(0.1, 1.0, 7))
    d = 0.01 * P[:, :3, 2]
    moved = P.copy()
    moved[:, :3, 3] += d
    q = np.linspace(times[0] - 1.0, times[-1] + 1.0, 50)
    for got, want in zip(
        SampledPoses(times, P).translated(d).sample(q),
        SampledPoses(times, moved).sample(q),
        strict=True,
    ):
        np.testing.assert_allclose(got, want, atol=1e-12)
    with pytest.raises(InvalidInputError, match="offsets"):
        SampledPoses(times, P).translated(np.full((7, 3), np.inf))


def test_a_base_path_is_the_base_target_node_by_node() -> None:
    times = np.array([0.0, 1.0, 2.0])
    poses = np.array([[0.0, 0.0, 3.0], [1.0, 0.0, -3.0], [1.0, 1.0, -3.0]])
    ref = Reference(base_target=poses[0], base_path=(times, poses))
    b = ref.base_at(np.array([-1.0, 0.5, 1.5, 3.0]))
    assert b is not None
    # The yaw goes the short way across pi; the path is held at its ends.
    np.testing.assert_allclose(b[:, :2], [[0.0, 0.0], [0.5, 0.0], [1.0, 0.5], [1.0, 1.0]])
    assert b[1, 2] == pytest.approx(3.0 + 0.5 * (2 * np.pi - 6.0))
    with pytest.raises(InvalidInputError, match="base_path needs"):
        Reference(base_target=poses[0], base_path=(times[::-1], poses))
    with pytest.raises(InvalidInputError, match="needs the base_target"):
        Reference(ee_target=np.eye(4), base_path=(times, poses))
