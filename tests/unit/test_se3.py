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
