"""Whole-body model: FK against an independent product of robots.md's joint table, Jacobian
against finite differences, URDF/MJCF agreement, wheel kinematics, bad input."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from common.errors import InvalidInputError, UnknownNameError
from common.robot import load_robot

# robots.md, typed in again: joint, xyz, rpy (URDF fixed-axis), every joint about local z.
TABLE = [
    ((0, 0, 0.12825), (0, 0, 0)),
    ((0, -0.03, 0.115), (1.5708, 0, 0)),
    ((0, 0.28, 0), (-3.1416, 0, 0)),
    ((0, -0.14, 0.02), (1.5708, 0, 0)),
    ((0.0285, 0, 0.105), (0, 1.5708, 0)),
    ((-0.105, 0, 0.0285), (0, -1.5708, 0)),
]
TOOL = ((0, 0, 0.130), (0, 0, 1.5708))
MOUNT = (0.16, 0.0, 0.20)


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def hom(R: np.ndarray, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def independent_fk(q: np.ndarray, mount=MOUNT) -> np.ndarray:
    T = hom(rot_z(q[2]), (q[0], q[1], 0.0)) @ hom(np.eye(3), mount)
    for (xyz, (r, p, y)), theta in zip(TABLE, q[3:], strict=True):
        T = T @ hom(rot_z(y) @ rot_y(p) @ rot_x(r), xyz) @ hom(rot_z(theta), (0, 0, 0))
    (xyz, (r, p, y)) = TOOL
    return T @ hom(rot_z(y) @ rot_y(p) @ rot_x(r), xyz)


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def random_q(rng: np.random.Generator, robot) -> np.ndarray:
    lo = np.r_[-3.0, -3.0, -math.pi, robot.limits.lower[3:]]
    hi = np.r_[3.0, 3.0, math.pi, robot.limits.upper[3:]]
    return rng.uniform(lo, hi)


def test_shape_and_names(robot):
    assert robot.nq == 9
    assert robot.joint_names == ["base_x", "base_y", "base_yaw"] + [
        f"joint_{i}" for i in range(1, 7)
    ]
    assert np.all(np.isinf(robot.limits.lower[:3]))
    np.testing.assert_allclose(robot.limits.upper[3:], [2.68, 2.61, 2.61, 2.60, 2.53, 2.60])
    np.testing.assert_allclose(robot.limits.velocity, [1.3, 1.3, 4.0] + [0.5] * 6)


def test_fk_matches_independent_product(robot):
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = random_q(rng, robot)
        np.testing.assert_allclose(robot.fk(q), independent_fk(q), atol=1e-9)


def test_frame_poses_are_the_full_pass_poses(robot):
    """The frames asked for, placed one by one, are where a pass over every frame puts them."""
    rng = np.random.default_rng(3)
    lo, hi = robot.limits.lower.copy(), robot.limits.upper.copy()
    lo[:3], hi[:3] = -2.0, 2.0
    frames = [*[f for f in robot.frames if f != "universe"][::3], robot.ee_frame]
    for _ in range(5):
        q = rng.uniform(np.maximum(lo, -3.0), np.minimum(hi, 3.0))
        poses = robot.frame_poses(q, frames)
        full = robot.fk_and_jacobian(q, frames)
        for name, T, (T_full, _) in zip(frames, poses, full, strict=True):
            np.testing.assert_allclose(T, T_full, atol=1e-12, err_msg=name)


def test_arm_points_up_at_zero(robot):
    T = robot.fk(np.zeros(9))
    assert T[2, 3] > 1.1  # mount 0.2 + about 1.0 of arm
    np.testing.assert_allclose(T[:3, 2], [0, 0, 1], atol=1e-4)


def test_mount_is_configurable():
    r = load_robot(mount={"xyz": (0.0, 0.1, 0.3), "rpy": (0, 0, 0)})
    q = np.zeros(9)
    q[3:] = [0.3, 0.5, 1.0, -0.4, 0.8, 0.2]
    np.testing.assert_allclose(r.fk(q), independent_fk(q, mount=(0.0, 0.1, 0.3)), atol=1e-9)
    with pytest.raises(InvalidInputError, match="mount"):
        load_robot(mount={"xyz": (0.0, 0.0, 0.01)})


def test_jacobian_matches_finite_differences(robot):
    rng = np.random.default_rng(3)
    h = 1e-7
    for _ in range(20):
        q = random_q(rng, robot)
        J = robot.jacobian(q)
        T0 = robot.fk(q)
        Jn = np.zeros((6, 9))
        for i in range(9):
            dq = np.zeros(9)
            dq[i] = h
            T1 = robot.fk(q + dq)
            Jn[:3, i] = (T1[:3, 3] - T0[:3, 3]) / h
            dR = T1[:3, :3] @ T0[:3, :3].T
            Jn[3:, i] = np.array(
                [dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]
            ) / (2 * h)
        np.testing.assert_allclose(J, Jn, atol=2e-6)


def test_mjcf_and_urdf_agree(robot):
    m = mujoco.MjModel.from_xml_string(robot.mjcf())
    d = mujoco.MjData(m)
    site = m.site("tool_frame").id
    rng = np.random.default_rng(11)
    for _ in range(20):
        q = random_q(rng, robot)
        for i, name in enumerate(robot.joint_names):
            d.qpos[m.joint(name).qposadr[0]] = q[i]
        mujoco.mj_kinematics(m, d)
        T = robot.fk(q)
        np.testing.assert_allclose(d.site_xpos[site], T[:3, 3], atol=1e-9)
        np.testing.assert_allclose(d.site_xmat[site].reshape(3, 3), T[:3, :3], atol=1e-9)


def test_every_variant_loads_in_both_engines():
    for name in ("dingo_gen3lite", "dingo_gen3lite_diff", "dingo_sensors", "dingo_sensors_diff"):
        r = load_robot(name)
        m = mujoco.MjModel.from_xml_string(r.mjcf())
        assert m.njnt >= r.nq
        if r.has_arm:
            assert r.nq == 9 and r.ee_frame == "tool_frame"
        else:
            assert r.nq == 3 and r.ee_frame == "base_link"
            with pytest.raises(UnknownNameError, match="tool_frame"):
                r.fk(np.zeros(3), "tool_frame")


def test_mecanum_matrices(robot):
    H, F = robot.H, robot.F
    l, w, r = 0.285, 0.2104, 0.05
    np.testing.assert_allclose(H[0], np.array([-l - w, 1, -1]) / r)
    np.testing.assert_allclose(F @ H, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(
        F,
        (r / 4)
        * np.array(
            [[-1 / (l + w), 1 / (l + w), 1 / (l + w), -1 / (l + w)], [1, 1, 1, 1], [-1, 1, -1, 1]]
        ),
        atol=1e-12,
    )
    twist = np.array([0.4, -0.2, 0.7])
    wheels = robot.twist_to_wheels(twist)
    np.testing.assert_allclose(wheels, H @ twist[[2, 0, 1]])
    np.testing.assert_allclose(robot.wheels_to_twist(wheels), twist, atol=1e-12)
    # Pure forward motion turns all four wheels the same way at v / r.
    np.testing.assert_allclose(robot.twist_to_wheels([1.0, 0, 0]), [20.0] * 4)


def test_saturation_keeps_direction_and_limits(robot):
    base = robot.base
    v = base.saturate([1.3, 1.3, 0.0])  # 52 rad/s on two wheels: over the 40 rad/s limit
    assert np.max(np.abs(base.twist_to_wheels(v))) <= base.max_wheel_speed_rad_s + 1e-9
    np.testing.assert_allclose(v[0], v[1])
    np.testing.assert_allclose(base.saturate([0.2, 0.1, 0.3]), [0.2, 0.1, 0.3])


def test_differential_base():
    r = load_robot("dingo_gen3lite_diff")
    assert r.base.twist_dim == 2
    wheels = r.twist_to_wheels([0.5, 1.0])
    np.testing.assert_allclose(r.wheels_to_twist(wheels), [0.5, 1.0])
    np.testing.assert_allclose(
        r.base.base_rates(math.pi / 2, [0.5, 1.0]), [0.0, 0.5, 1.0], atol=1e-12
    )


@pytest.mark.parametrize(
    ("q", "match"),
    [
        (np.zeros(8), r"shape \(8,\).*9 values"),
        (np.r_[np.zeros(8), np.nan], r"NaN or inf at \['joint_6'\]"),
    ],
)
def test_bad_q_is_named(robot, q, match):
    with pytest.raises(InvalidInputError, match=match):
        robot.fk(q)


def test_unknown_frame_lists_known(robot):
    with pytest.raises(UnknownNameError, match=r"unknown frame 'gripper'.*tool_frame"):
        robot.jacobian(np.zeros(9), "gripper")


def test_unknown_robot():
    with pytest.raises(UnknownNameError, match="known robots"):
        load_robot("ur5")
