"""Relaxed barriers and collision constraints: derivatives against finite differences."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from agents.mpc.constraints import (
    ObstacleClearance,
    RelaxedBarrier,
    SelfCollision,
    input_limits,
    joint_limits,
    wheel_speed_limits,
)
from agents.mpc.costs import NodeContext
from agents.mpc.kinematics import HorizonKinematics
from common.errors import InvalidInputError
from common.robot import home_configuration, load_robot
from tests.unit.mpc_oracles import box_sdf, obstacle_constraint, self_collision_constraint

ROBOT = load_robot("dingo_gen3lite")
KIN = HorizonKinematics(ROBOT)


def _ctx(
    X: np.ndarray,
    obstacles: np.ndarray | None = None,
    radii: np.ndarray | None = None,
    U: np.ndarray | None = None,
) -> NodeContext:
    B = X.shape[0]
    oc = np.zeros((B, 0, 3)) if obstacles is None else obstacles
    orad = np.zeros(0) if radii is None else radii
    return NodeContext(
        times=np.arange(B) * 0.05,
        x=X,
        u=np.zeros((B, 9)) if U is None else U,
        kin=KIN.compute(X),
        ee_p_ref=None,
        ee_rot_ref=None,
        base_ref=None,
        obstacle_c=oc,
        obstacle_r=orad,
    )


@pytest.mark.parametrize("activation", [np.inf, 0.3])
def test_barrier_derivatives_match_finite_differences(activation: float) -> None:
    b = RelaxedBarrier(mu=0.5, delta=0.01, activation=activation)
    h = np.concatenate([np.linspace(-0.2, 0.6, 161), [0.01 - 1e-5, 0.01 + 1e-5]])
    v, d1, d2 = b.derivatives(h)
    eps = 1e-7
    vp, d1p, _ = b.derivatives(h + eps)
    vm, d1m, _ = b.derivatives(h - eps)
    np.testing.assert_allclose(d1, (vp - vm) / (2 * eps), rtol=1e-5, atol=1e-5)
    smooth = np.abs(h - activation) > 1e-6  # the curvature jumps at the activation distance
    np.testing.assert_allclose(d2[smooth], ((d1p - d1m) / (2 * eps))[smooth], rtol=1e-4, atol=1e-3)
    assert np.all(np.isfinite(v)) and np.all(d2 >= 0.0)
    # C1 at the relaxation point and, with an activation distance, zero beyond it.
    lo, _, _ = b.derivatives(np.array([0.01 - 1e-9]))
    hi, _, _ = b.derivatives(np.array([0.01 + 1e-9]))
    assert lo[0] == pytest.approx(hi[0], abs=1e-6)
    if np.isfinite(activation):
        assert np.all(v[h >= activation] == 0.0) and np.all(d1[h >= activation] == 0.0)


def test_barrier_rejects_bad_parameters() -> None:
    with pytest.raises(InvalidInputError, match="activation"):
        RelaxedBarrier(mu=0.1, delta=0.2, activation=0.1)


def test_box_sdf_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(0)
    p = rng.uniform(-1.0, 1.0, size=(200, 3))
    c, half = np.array([0.1, -0.2, 0.05]), np.array([0.3, 0.2, 0.1])
    _, g = box_sdf(p, c, half)
    eps = 1e-7
    for i in range(3):
        dp = np.zeros(3)
        dp[i] = eps
        fd = (box_sdf(p + dp, c, half)[0] - box_sdf(p - dp, c, half)[0]) / (2 * eps)
        np.testing.assert_allclose(g[:, i], fd, atol=1e-5)
    assert box_sdf(c[None], c, half)[0][0] == pytest.approx(-0.1)


Constraint = Callable[[NodeContext, bool], tuple[np.ndarray, np.ndarray | None]]


def _check_term(
    term: SelfCollision | ObstacleClearance,
    constraint: Constraint,
    ctx_of: Callable[[np.ndarray], NodeContext],
    X: np.ndarray,
) -> None:
    """The oracle's dense constraint Jacobian vs finite differences, and the compiled penalty,
    gradient and Gauss-Newton Hessian vs the oracle's dense ones."""
    ctx = ctx_of(X)
    h, dh = constraint(ctx, True)
    assert dh is not None
    eps = 1e-7
    for i in range(X.shape[1]):
        d = np.zeros_like(X)
        d[:, i] = eps
        hp, _ = constraint(ctx_of(X + d), False)
        hm, _ = constraint(ctx_of(X - d), False)
        np.testing.assert_allclose(dh[:, :, i], (hp - hm) / (2 * eps), atol=2e-5)
    q = term.quadratic(ctx)
    val, d1, d2 = term.barrier.derivatives(h)
    np.testing.assert_allclose(q.value, np.sum(val, axis=1), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(q.value, term.value(ctx), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(q.gradient, np.einsum("bp,bpi->bi", d1, dh), rtol=1e-9, atol=1e-9)
    H = np.einsum("bpi,bp,bpj->bij", dh, d2, dh)
    np.testing.assert_allclose(q.hessian, H, rtol=1e-8, atol=1e-8)


def test_self_collision_derivatives() -> None:
    term = SelfCollision(KIN, 0.02, RelaxedBarrier(mu=0.5, delta=2e-3, activation=0.15))
    rng = np.random.default_rng(5)
    X = home_configuration(ROBOT) + rng.normal(scale=0.8, size=(6, 9))
    X[:, 4] = rng.uniform(1.0, 2.0, size=6)  # shoulder down: arm close to the base
    h = term.constraint_values(_ctx(X))
    assert np.any(h < 0.15), "some pairs must be active for the test to mean anything"

    def constraint(ctx: NodeContext, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        return self_collision_constraint(term, ctx, jacobian)

    _check_term(term, constraint, _ctx, X)


def test_obstacle_derivatives() -> None:
    term = ObstacleClearance(KIN, 0.03, RelaxedBarrier(mu=0.5, delta=2e-3, activation=0.3))
    rng = np.random.default_rng(6)
    X = home_configuration(ROBOT) + rng.normal(scale=0.3, size=(5, 9))
    base = X[:, :3] * [1, 1, 0]
    # Two obstacles at the robot, one 8 m away (beyond every activation distance).
    offsets = np.array([[0.4, 0.1, 0.5], [-0.2, 0.5, 0.2], [8.0, 0.0, 0.0]])
    centres = base[:, None, :] + offsets[None, :, :]
    radii = np.array([0.15, 0.1, 0.5])

    def ctx_of(Xq: np.ndarray) -> NodeContext:
        return _ctx(Xq, centres, radii)

    h = term.constraint_values(ctx_of(X))
    assert np.any(h < 0.0) and np.any(h > 0.3)

    def constraint(ctx: NodeContext, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        return obstacle_constraint(term, ctx, jacobian)

    _check_term(term, constraint, ctx_of, X)
    far = ctx_of(X)
    far.obstacle_c = far.obstacle_c[:, 2:]
    far.obstacle_r = far.obstacle_r[2:]
    assert np.all(term.quadratic(far).hessian == 0.0) and np.all(term.value(far) == 0.0)


def test_penalties_stay_finite_inside_obstacles_and_past_limits() -> None:
    X = home_configuration(ROBOT)[None].repeat(2, axis=0)
    X[1, 3] = 4.0  # joint 1 far past its limit
    centres = np.repeat(X[:, None, :3] * [1, 1, 0], 1, axis=1)  # obstacle at the base centre
    ctx = _ctx(X, centres, np.array([0.5]))
    for term in (
        ObstacleClearance(KIN, 0.03, RelaxedBarrier(0.5, 2e-3, 0.1)),
        joint_limits(ROBOT.limits.lower, ROBOT.limits.upper, 0.02, RelaxedBarrier(0.02, 0.01, 0.2)),
    ):
        q = term.quadratic(ctx)
        assert np.all(np.isfinite(q.value)) and np.all(np.isfinite(q.gradient))
        assert np.all(np.isfinite(q.hessian))
        assert np.max(q.value) > 0.0


def test_wheel_speed_limits_follow_the_mecanum_kinematics() -> None:
    term = wheel_speed_limits(ROBOT.base, 6, RelaxedBarrier(0.1, 0.05, 4.0))
    rng = np.random.default_rng(8)
    U = np.zeros((6, 9))
    U[:, :3] = rng.uniform(-1.0, 1.0, size=(6, 3)) * [1.3, 1.3, 4.0]
    X = np.zeros((6, 9))
    h, dh = term.constraint(_ctx(X, U=U), jacobian=True)
    wheels = np.array([ROBOT.base.twist_to_wheels(u[:3]) for u in U])
    np.testing.assert_allclose(h[:, :4], 40.0 - wheels)
    np.testing.assert_allclose(h[:, 4:], 40.0 + wheels)
    # Full speed ahead while turning at full rate saturates the wheels: the barrier is active.
    U[0, :3] = [1.3, 1.3, 4.0]
    q = term.quadratic(_ctx(X, U=U))
    _, d1, d2 = term.barrier.derivatives(term.constraint(_ctx(X, U=U), jacobian=False)[0])
    np.testing.assert_allclose(q.gradient, np.einsum("bp,bpi->bi", d1, dh), atol=1e-9)
    np.testing.assert_allclose(q.hessian, np.einsum("bpi,bp,bpj->bij", dh, d2, dh), atol=1e-9)
    assert q.value[0] > 0.0


def test_box_limits_derivatives() -> None:
    u_max = np.r_[1.3, 1.3, 4.0, np.full(6, 0.5)]
    term = input_limits(u_max, RelaxedBarrier(0.02, 0.01, 0.2))
    rng = np.random.default_rng(7)
    U = rng.uniform(-1.2, 1.2, size=(8, 9)) * u_max
    X = np.zeros((8, 9))

    def value(Uq: np.ndarray) -> np.ndarray:
        return term.value(_ctx(X, U=Uq))

    q = term.quadratic(_ctx(X, U=U))
    eps = 1e-7
    for i in range(9):
        d = np.zeros_like(U)
        d[:, i] = eps
        np.testing.assert_allclose(
            q.gradient[:, i], (value(U + d) - value(U - d)) / (2 * eps), rtol=1e-5, atol=1e-5
        )
    h, dh = term.constraint(_ctx(X, U=U), jacobian=True)
    _, _, d2 = term.barrier.derivatives(h)
    np.testing.assert_allclose(q.hessian, np.einsum("bpi,bp,bpj->bij", dh, d2, dh), atol=1e-9)
