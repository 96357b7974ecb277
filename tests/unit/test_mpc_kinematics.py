"""Horizon kinematics against Pinocchio, sphere Jacobians against finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from agents.mpc.kinematics import HorizonKinematics, robot_spheres
from common.description import ROBOT_NAMES
from common.errors import InvalidInputError
from common.robot import RobotModel, home_configuration, load_robot
from tests.unit.mpc_oracles import arm_frames, sphere_jacobian


def _random_q(robot: RobotModel, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.limits.lower), robot.limits.lower, -3.0)
    hi = np.where(np.isfinite(robot.limits.upper), robot.limits.upper, 3.0)
    return rng.uniform(lo, hi, size=(n, robot.nq))


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_ee_pose_and_jacobian_match_pinocchio(name: str) -> None:
    robot = load_robot(name)
    kin = HorizonKinematics(robot)
    Q = _random_q(robot, 12)
    data = kin.compute(Q)
    assert data.ee_jac is not None
    for b in range(len(Q)):
        T = robot.fk(Q[b])
        np.testing.assert_allclose(data.ee_p[b], T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(data.ee_rot[b], T[:3, :3], atol=1e-12)
        np.testing.assert_allclose(data.ee_jac[b], robot.jacobian(Q[b]), atol=1e-12)


def test_arm_frames_match_pinocchio_link_frames() -> None:
    robot = load_robot("dingo_gen3lite", mount={"xyz": (0.1, 0.05, 0.3), "rpy": (0.0, 0.0, 0.4)})
    kin = HorizonKinematics(robot)
    Q = _random_q(robot, 4, seed=3)
    Q[:, :3] = 0.0  # base at the origin: base_link frames are world frames
    Rs, ps = arm_frames(kin, Q[:, 3:])
    links = [
        "arm_base_link",
        "shoulder_link",
        "arm_link",
        "forearm_link",
        "lower_wrist_link",
        "upper_wrist_link",
        "end_effector_link",
        "tool_frame",
    ]
    for b in range(len(Q)):
        for i, link in enumerate(links):
            T = robot.fk(Q[b], link)
            np.testing.assert_allclose(ps[b, i], T[:3, 3], atol=1e-12)
            np.testing.assert_allclose(Rs[b, i], T[:3, :3], atol=1e-12)
    # The compiled kinematics: joint axes and origins are the z axes and origins of the joints'
    # child frames; the end-effector frame is the tool frame.
    data = kin.compute(Q)
    assert data.joint_z is not None and data.joint_o is not None
    np.testing.assert_allclose(data.joint_z, Rs[:, 1:7, :, 2], atol=1e-12)
    np.testing.assert_allclose(data.joint_o, ps[:, 1:7], atol=1e-12)
    np.testing.assert_allclose(data.ee_p, ps[:, 7], atol=1e-12)
    np.testing.assert_allclose(data.ee_rot, Rs[:, 7], atol=1e-12)


@pytest.mark.parametrize("world", [True, False])
def test_sphere_jacobians_match_finite_differences(world: bool) -> None:
    robot = load_robot("dingo_gen3lite")
    kin = HorizonKinematics(robot)
    Q = _random_q(robot, 3, seed=1)
    data = kin.compute(Q, jacobians=False)
    S = kin.spheres.size
    nodes = np.repeat(np.arange(3), S)
    spheres = np.tile(np.arange(S), 3)
    J = sphere_jacobian(kin, data, nodes, spheres, world=world).reshape(3, S, 3, robot.nq)
    eps = 1e-7
    for i in range(robot.nq):
        dq = np.zeros(robot.nq)
        dq[i] = eps
        p1 = kin.compute(Q + dq, jacobians=False)
        p0 = kin.compute(Q - dq, jacobians=False)
        key = "sphere_p" if world else "sphere_p_base"
        fd = (getattr(p1, key) - getattr(p0, key)) / (2 * eps)
        np.testing.assert_allclose(J[..., i], fd, atol=1e-6)


def test_spheres_cover_every_arm_capsule() -> None:
    robot = load_robot("dingo_gen3lite")
    kin = HorizonKinematics(robot)
    q = home_configuration(robot)
    centres, radii = robot_spheres(robot, q)
    assert centres.shape == (kin.spheres.size, 3) and radii.shape == (kin.spheres.size,)
    # Points on the surface of each capsule lie inside the union of spheres.
    rng = np.random.default_rng(0)
    for link in robot.description.links:
        for shape in link.shapes:
            if shape.kind != "capsule":
                continue
            T_link = robot.fk(q, link.name)
            M = T_link @ shape.origin.matrix()
            r, length = shape.size
            for _ in range(30):
                z = rng.uniform(-length / 2, length / 2)
                a = rng.uniform(0, 2 * np.pi)
                p = M @ np.array([r * np.cos(a), r * np.sin(a), z, 1.0])
                d = np.linalg.norm(centres - p[:3], axis=1) - radii
                assert np.min(d) <= 1e-9, f"{link.name} surface point not covered"


def test_base_spheres_cover_the_footprint() -> None:
    robot = load_robot("dingo_sensors")
    centres, radii = robot_spheres(robot, np.array([1.0, 2.0, 0.7]))
    c, s = np.cos(0.7), np.sin(0.7)
    for x in (-0.345, 0.0, 0.345):
        for y in (-0.26, 0.26):
            p = np.array([1.0 + c * x - s * y, 2.0 + s * x + c * y, 0.06])
            assert np.min(np.linalg.norm(centres - p, axis=1) - radii) <= 1e-9


def test_compute_rejects_wrong_width() -> None:
    kin = HorizonKinematics(load_robot("dingo_gen3lite"))
    with pytest.raises(InvalidInputError, match="nq = 9"):
        kin.compute(np.zeros((2, 7)))
