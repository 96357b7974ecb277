"""The OCP: named terms, node weights, and the LQ approximation against finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from agents.mpc import MpcSettings, Reference, SphereObstacles, TrackingWeights
from agents.mpc.costs import BasePoseTracking, EeTracking, InputRegularization
from agents.mpc.problem import OcpModel
from common.errors import InvalidInputError
from common.robot import home_configuration, load_robot
from common.se3 import exp3

ROBOT = load_robot("dingo_gen3lite")


def _problem(nodes: int = 8):
    model = OcpModel(ROBOT, MpcSettings(horizon_s=0.8, nodes=nodes))
    q0 = home_configuration(ROBOT)
    T = ROBOT.fk(q0)
    T[:3, 3] += [0.5, 0.2, 0.1]
    T[:3, :3] = exp3([0.1, 0.2, 0.3]) @ T[:3, :3]
    obs = SphereObstacles(
        np.array([0.0, 1.0]), np.array([[[0.6, 0.0, 0.4]], [[0.6, 0.3, 0.4]]]), np.array([0.1])
    )
    return model, model.bind(0.0, q0, Reference(ee_target=T, base_target=(0.3, 0.1, 0.2)), obs)


def test_terms_are_named_and_sum_to_the_cost() -> None:
    model, problem = _problem()
    names = list(model.costs.items)
    assert names[:3] == ["ee_tracking", "base_tracking", "input"]
    assert {"joint_limits", "input_limits", "self_collision", "obstacles"} <= set(names)
    rng = np.random.default_rng(0)
    U = rng.normal(scale=0.3, size=(8, model.nu))
    X = problem.rollout(U)
    parts = problem.term_costs(X, U)
    assert sum(parts.values()) == pytest.approx(problem.cost(X, U), rel=1e-12)
    assert problem.approximate(X, U).cost == pytest.approx(problem.cost(X, U), rel=1e-12)
    with pytest.raises(InvalidInputError, match="exists"):
        model.costs.add("input", InputRegularization(np.ones(model.nu)), 1.0)


def test_gradient_of_the_shooting_cost_matches_finite_differences() -> None:
    # dJ/dU through the rollout, from the LQ approximation by an adjoint pass.
    model, problem = _problem()
    rng = np.random.default_rng(1)
    U = rng.normal(scale=0.4, size=(8, model.nu))
    X = problem.rollout(U)
    lq = problem.approximate(X, U)
    lam = lq.lx[-1]
    grad = np.zeros_like(U)
    for k in range(model.N - 1, -1, -1):
        grad[k] = lq.lu[k] + lq.B[k].T @ lam
        lam = lq.lx[k] + lq.A[k].T @ lam
    eps = 1e-6
    fd = np.zeros_like(U)
    for k in range(model.N):
        for i in range(model.nu):
            d = np.zeros_like(U)
            d[k, i] = eps
            fd[k, i] = (
                problem.cost(problem.rollout(U + d), U + d)
                - problem.cost(problem.rollout(U - d), U - d)
            ) / (2 * eps)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-5)


def test_bind_rejects_ee_reference_without_arm() -> None:
    model = OcpModel(load_robot("dingo_sensors"), MpcSettings())
    with pytest.raises(InvalidInputError, match="no arm"):
        model.bind(0.0, np.zeros(3), Reference(ee_target=np.eye(4)))
    p = model.bind(0.0, np.zeros(3), Reference(base_target=(1.0, 0.0, 0.0)))
    assert p.model.nu == 3


def test_base_yaw_is_tracked_across_the_wrap_the_short_way() -> None:
    """A start at pi - 0.1 and a target at -pi + 0.1 are 0.2 rad apart, not 2 pi - 0.2: the
    problem puts the reference on the start's branch (the residual itself is not wrapped)."""
    model = OcpModel(ROBOT, MpcSettings(horizon_s=0.8, nodes=8))
    q0 = home_configuration(ROBOT)
    q0[:3] = [0.0, 0.0, np.pi - 0.1]
    p = model.bind(0.0, q0, Reference(base_target=(0.0, 0.0, -np.pi + 0.1)))
    assert p.base_ref is not None
    np.testing.assert_allclose(p.base_ref[:, 2], np.pi + 0.1)
    X = np.repeat(q0[None], model.N + 1, axis=0)
    ctx = p.context(X, np.zeros((model.N, model.nu)), jacobians=False)
    base = p.cost_term("base_tracking").term
    assert isinstance(base, BasePoseTracking)
    assert base.value(ctx)[0] == pytest.approx(0.5 * base.w[2] * 0.2**2)


def _model_state(model: OcpModel) -> list[tuple[object, ...]]:
    """Everything binding could change on a model: its items and every array of their terms."""
    state: list[tuple[object, ...]] = []
    for item in model.costs.items.values():
        arrays = {k: v.copy() for k, v in vars(item.term).items() if isinstance(v, np.ndarray)}
        state.append((item, id(item.term), arrays))
    return state


def test_one_model_binds_problems_that_do_not_share_weights_or_terms() -> None:
    model = OcpModel(ROBOT, MpcSettings(horizon_s=0.8, nodes=8))
    before = _model_state(model)
    q0 = home_configuration(ROBOT)
    T = ROBOT.fk(q0)
    T[:3, 3] += [0.5, 0.2, 0.1]
    obs = SphereObstacles.static([[0.6, 0.0, 0.4]], [0.1])
    heavy = TrackingWeights(ee_position=400.0, ee_orientation=50.0, terminal_factor=8.0)
    p1 = model.bind(0.0, q0, Reference(ee_target=T, weights=heavy), obs)
    rng = np.random.default_rng(3)
    U = rng.normal(scale=0.3, size=(8, model.nu))
    X = p1.rollout(U)
    cost1 = p1.cost(X, U)
    lq1 = p1.approximate(X, U)
    light = TrackingWeights(base_position=2.0, base_yaw=1.0, terminal_factor=0.5)
    p2 = model.bind(0.0, q0, Reference(base_target=(0.3, 0.1, 0.2), weights=light))
    # The second binding changes neither the first problem nor the model.
    assert p1.cost(X, U) == cost1
    np.testing.assert_array_equal(p1.approximate(X, U).lxx, lq1.lxx)
    after = _model_state(model)
    assert [(i, t) for i, t, _ in after] == [(i, t) for i, t, _ in before]
    for (_, _, a0), (_, _, a1) in zip(before, after, strict=True):
        assert a0.keys() == a1.keys()
        for k in a0:
            np.testing.assert_array_equal(a0[k], a1[k])
    # Each problem has its own terms, weights and terminal weights.
    names1 = [c.name for c in p1.costs]
    names2 = [c.name for c in p2.costs]
    assert "ee_tracking" in names1 and "base_tracking" not in names1 and "obstacles" in names1
    assert "base_tracking" in names2 and "ee_tracking" not in names2
    assert "obstacles" not in names2
    ee = p1.cost_term("ee_tracking")
    assert isinstance(ee.term, EeTracking)
    np.testing.assert_array_equal(ee.term.w, [400.0] * 3 + [50.0] * 3)
    assert ee.node_weights[-1] == 8.0 and ee.node_weights[0] == pytest.approx(0.1)
    base = p2.cost_term("base_tracking")
    assert isinstance(base.term, BasePoseTracking)
    np.testing.assert_array_equal(base.term.w, [2.0, 2.0, 1.0])
    assert base.node_weights[-1] == 0.5
    # Binding the first reference again gives the first problem's cost.
    p3 = model.bind(0.0, q0, Reference(ee_target=T, weights=heavy), obs)
    assert p3.cost(X, U) == cost1
    with pytest.raises(InvalidInputError, match="no term 'obstacles'"):
        p2.cost_term("obstacles")
