"""Batched pose construction against the single-pose one."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import InvalidInputError


def test_poses_from_xyzquat_is_the_row_by_row_pose():
    from common.se3 import pose_from_xyzquat, poses_from_xyzquat

    rng = np.random.default_rng(2)
    rows = np.concatenate(
        [rng.uniform(-3, 3, (50, 3)), rng.normal(size=(50, 4)) * rng.uniform(0.5, 2.0, (50, 1))],
        axis=1,
    )
    T = poses_from_xyzquat(rows)
    assert T.shape == (50, 4, 4)
    for k in range(50):
        np.testing.assert_allclose(T[k], pose_from_xyzquat(rows[k]), atol=1e-12)
    rows[7, 3:] = 0.0
    with pytest.raises(InvalidInputError, match="row 7"):
        poses_from_xyzquat(rows)
    with pytest.raises(InvalidInputError, match=r"\(K, 7\)"):
        poses_from_xyzquat(np.zeros((3, 6)))


def test_batched_quaternions_are_the_quaternions_of_each_rotation() -> None:
    from common.se3 import batch_matrix_to_quat, exp3, matrix_to_quat, poses_to_xyzquat

    rng = np.random.default_rng(4)
    w = rng.normal(size=(200, 3))
    # Near identity and near pi about each axis, the branches where the trace is small.
    w[:4] = 0.0
    w[1:4][np.arange(3), np.arange(3)] = np.pi - 1e-9
    w[4:7] = np.pi * np.eye(3)
    R = np.stack([exp3(x) for x in w])
    q = batch_matrix_to_quat(R)
    for k in range(len(R)):
        want = matrix_to_quat(R[k])
        # At pi, q and -q with w = 0 are the same rotation.
        assert np.allclose(q[k], want, atol=1e-9) or np.allclose(q[k], -want, atol=1e-9)
    assert np.all(q[:, 0] >= 0.0)
    T = np.repeat(np.eye(4)[None], len(R), 0)
    T[:, :3, :3], T[:, :3, 3] = R, rng.normal(size=(len(R), 3))
    np.testing.assert_allclose(poses_to_xyzquat(T)[:, :3], T[:, :3, 3])
