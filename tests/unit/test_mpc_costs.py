"""Cost terms: gradients against finite differences, Gauss-Newton Hessians (thesis eq. 3.9)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.mpc.costs import (
    BasePoseTracking,
    CostTerm,
    EeTracking,
    InputRegularization,
    NodeContext,
    PostureRegularization,
    orientation_error,
    orientation_error_jacobian,
    wrap,
    yaw_reference_near,
)
from agents.mpc.kinematics import HorizonKinematics
from common.robot import home_configuration, load_robot
from common.se3 import exp3, log3

ROBOT = load_robot("dingo_gen3lite")
KIN = HorizonKinematics(ROBOT)


def _ctx(X: np.ndarray, U: np.ndarray, seed: int = 0) -> NodeContext:
    rng = np.random.default_rng(seed)
    B = X.shape[0]
    R_ref = np.array([exp3(rng.normal(size=3)) for _ in range(B)])
    return NodeContext(
        times=np.arange(B) * 0.05,
        x=X,
        u=U,
        kin=KIN.compute(X),
        ee_p_ref=rng.normal(size=(B, 3)),
        ee_rot_ref=R_ref,
        base_ref=rng.normal(size=(B, 3)),
        obstacle_c=np.zeros((B, 0, 3)),
        obstacle_r=np.zeros(0),
    )


def _states(B: int = 5, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return home_configuration(ROBOT) + rng.normal(scale=0.5, size=(B, ROBOT.nq))


def _fd_gradient(
    term, X: np.ndarray, U: np.ndarray, variable: str, eps: float = 1e-6
) -> np.ndarray:
    base = X if variable == "state" else U
    grad = np.zeros_like(base)
    for i in range(base.shape[1]):
        d = np.zeros_like(base)
        d[:, i] = eps
        if variable == "state":
            vp, vm = term.value(_ctx(X + d, U)), term.value(_ctx(X - d, U))
        else:
            vp, vm = term.value(_ctx(X, U + d)), term.value(_ctx(X, U - d))
        grad[:, i] = (vp - vm) / (2 * eps)
    return grad


@pytest.mark.parametrize(
    "term",
    [
        EeTracking(100.0, 20.0),
        BasePoseTracking(20.0, 5.0),
        PostureRegularization(home_configuration(ROBOT), np.r_[0, 0, 0, np.full(6, 0.3)]),
        InputRegularization(np.linspace(0.5, 2.0, 9)),
    ],
    ids=["ee", "base", "posture", "input"],
)
def test_gradient_matches_finite_differences(term: CostTerm) -> None:
    X = _states()
    U = np.random.default_rng(1).normal(size=(5, 9))
    q = term.quadratic(_ctx(X, U))
    np.testing.assert_allclose(q.value, term.value(_ctx(X, U)), rtol=1e-12)
    fd = _fd_gradient(term, X, U, term.variable)
    np.testing.assert_allclose(q.gradient, fd, rtol=1e-6, atol=1e-6)
    # The Gauss-Newton Hessian is symmetric positive semi-definite.
    np.testing.assert_allclose(q.hessian, np.swapaxes(q.hessian, 1, 2), atol=1e-9)
    assert np.min(np.linalg.eigvalsh(q.hessian)) >= -1e-9


def test_ee_hessian_is_gauss_newton_of_the_residual() -> None:
    term = EeTracking(100.0, 20.0)
    X = _states(3, seed=4)
    U = np.zeros((3, 9))
    ctx = _ctx(X, U)
    eps = 1e-6
    Jr = np.zeros((3, 6, 9))
    for i in range(9):
        d = np.zeros_like(X)
        d[:, i] = eps
        rp, _, _ = term.residual(_ctx(X + d, U))
        rm, _, _ = term.residual(_ctx(X - d, U))
        Jr[:, :, i] = (rp - rm) / (2 * eps)
    H = np.swapaxes(Jr, 1, 2) @ (Jr * term.w[None, :, None])
    np.testing.assert_allclose(term.quadratic(ctx).hessian, H, rtol=1e-5, atol=1e-5)


def test_orientation_error_is_the_quaternion_vector_part() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        w = rng.normal(size=3)
        w *= rng.uniform(0.0, 3.0) / np.linalg.norm(w)
        R_ref = exp3(rng.normal(size=3))
        R = exp3(w) @ R_ref
        e, E, s = orientation_error(R[None], R_ref[None])
        angle = np.linalg.norm(w)
        # 2 sin(theta / 2) along the rotation axis; equal to the log for small errors.
        np.testing.assert_allclose(e[0], 2 * np.sin(angle / 2) * w / angle, atol=1e-10)
        np.testing.assert_allclose(log3(E[0]), w, atol=1e-8)
        G = orientation_error_jacobian(E, e, s)[0]
        eps = 1e-7
        for i in range(3):
            d = np.zeros(3)
            d[i] = eps
            ep, _, _ = orientation_error((exp3(d) @ R)[None], R_ref[None])
            em, _, _ = orientation_error((exp3(-d) @ R)[None], R_ref[None])
            np.testing.assert_allclose(G[:, i], (ep[0] - em[0]) / (2 * eps), atol=1e-6)


def test_base_yaw_reference_is_put_on_the_branch_nearest_the_start() -> None:
    assert wrap(np.array([3 * np.pi / 2]))[0] == pytest.approx(-np.pi / 2)
    # 0.2 rad apart across the wrap, not 2 pi - 0.2; and continuous along the horizon.
    ref = yaw_reference_near(np.array([-np.pi + 0.1, -np.pi + 0.05, np.pi - 0.05]), np.pi - 0.1)
    np.testing.assert_allclose(ref, [np.pi + 0.1, np.pi + 0.05, np.pi - 0.05])
    # A start three turns round keeps its turns: the reference follows it.
    ref = yaw_reference_near(np.array([0.0]), -7.1)
    assert ref[0] == pytest.approx(-2 * np.pi)


def test_base_tracking_yaw_is_smooth_through_pi() -> None:
    """No jump in the cost or its gradient where the yaw error passes pi (a wrapped residual
    has one, and an SLQ warm-started across it turned the long way round, or not at all)."""
    term = BasePoseTracking(1.0, 1.0)
    X = np.zeros((2, 9))
    X[:, 2] = [np.pi - 1e-3, np.pi + 1e-3]
    ctx = _ctx(X, np.zeros((2, 9)))
    ctx.base_ref = np.zeros((2, 3))
    q = term.quadratic(ctx)
    assert q.value[1] - q.value[0] == pytest.approx(np.pi * 2e-3, rel=1e-3)
    assert q.gradient[:, 2] == pytest.approx(X[:, 2])
