"""The MPC's clearance from the site's static obstacles: the site map's signed distance field,
the barrier's derivatives, and a plan that stops short of a wall it is asked to drive into."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.mpc import Mpc, MpcSettings, Reference, StaticField
from agents.mpc.constraints import RelaxedBarrier, StaticClearance, footprint_points
from agents.mpc.costs import NodeContext
from agents.mpc.kinematics import HorizonKinematics
from common.footprint import FOOTPRINT_HALF_M
from common.robot import home_configuration, load_robot
from common.site_map import Cell, SiteMap

ROBOT = load_robot("dingo_gen3lite")
BASE_ONLY = load_robot("dingo_sensors")
KIN = HorizonKinematics(ROBOT)
RES = 0.02


def _site(pillar: bool = True) -> SiteMap:
    """A 6 x 4 m map (origin (-3, -2)): a wall filling y >= 1.0, and a 0.4 m square pillar
    centred at (1.0, -0.8)."""
    rows, cols = int(4.0 / RES), int(6.0 / RES)
    cells = np.full((rows, cols), Cell.FREE, dtype=np.int8)
    y = -2.0 + (np.arange(rows) + 0.5) * RES
    x = -3.0 + (np.arange(cols) + 0.5) * RES
    cells[y >= 1.0, :] = Cell.OCCUPIED
    if pillar:
        cells[np.ix_(np.abs(y + 0.8) < 0.2, np.abs(x - 1.0) < 0.2)] = Cell.OCCUPIED
    return SiteMap(cells, RES, (-3.0, -2.0, 0.0))


FIELD = StaticField.from_site_map(_site())
assert FIELD is not None


def _ctx(X: np.ndarray) -> NodeContext:
    B = X.shape[0]
    return NodeContext(
        times=np.arange(B) * 0.05,
        x=X,
        u=np.zeros((B, 9)),
        kin=KIN.compute(X),
        ee_p_ref=None,
        ee_rot_ref=None,
        base_ref=None,
        obstacle_c=np.zeros((B, 0, 3)),
        obstacle_r=np.zeros(0),
    )


def test_signed_distance_is_zero_on_the_surfaces_and_negative_inside() -> None:
    assert FIELD is not None
    xs = np.linspace(-2.5, 2.5, 41)
    # The wall's face (y = 1.0) lies on a cell edge: the field passes through zero there.
    np.testing.assert_allclose(
        FIELD.distance(np.column_stack([xs, np.full(41, 1.0)])), 0.0, atol=1e-9
    )
    # Below the wall, far from the pillar, the field is the distance to the face.
    ys = np.linspace(0.2, 0.95, 16)
    d = FIELD.distance(np.column_stack([np.full(16, -2.0), ys]))
    np.testing.assert_allclose(d, 1.0 - ys, atol=1e-9)
    inside = FIELD.distance(np.array([[-2.0, 1.2], [1.0, -0.8]]))
    assert inside[0] == pytest.approx(-0.2, abs=1e-9) and inside[1] < -0.15
    # Beside the pillar's face (x = 1.2), to within the field's error between cell centres.
    side = FIELD.distance(np.array([[1.35, -0.8]]))
    assert side[0] == pytest.approx(0.15, abs=0.01)
    g = FIELD.gradient(np.array([[-2.0, 0.5], [1.35, -0.8]]))
    np.testing.assert_allclose(g, [[0.0, -1.0], [1.0, 0.0]], atol=1e-6)
    # Off the map nothing is known to stand.
    assert np.isinf(FIELD.distance(np.array([[9.0, 0.0]]))[0])
    assert (
        StaticField.from_site_map(SiteMap(np.zeros((10, 10), dtype=np.int8), RES, (0.0, 0.0, 0.0)))
        is None
    )


def test_footprint_points_outline_the_rectangle() -> None:
    pts, r = footprint_points(FOOTPRINT_HALF_M, 0.08)
    hl, hw = FOOTPRINT_HALF_M
    on_edge = np.isclose(np.abs(pts[:, 0]), hl) | np.isclose(np.abs(pts[:, 1]), hw)
    assert on_edge.all() and len(pts) >= 2 * (2 * hl + 2 * hw) / 0.08
    # Every point of the outline lies within r of a sample.
    t = np.linspace(-1.0, 1.0, 401)
    outline = np.concatenate(
        [np.column_stack([t * hl, np.full_like(t, s * hw)]) for s in (-1, 1)]
        + [np.column_stack([np.full_like(t, s * hl), t * hw]) for s in (-1, 1)]
    )
    gap = np.min(np.linalg.norm(outline[:, None] - pts[None], axis=2), axis=1)
    assert gap.max() <= r + 1e-9 and r <= 0.04


def _field_poses(n: int, rng: np.random.Generator) -> np.ndarray:
    """Arm configurations at bases near the wall and the pillar, so that many points are within
    the barrier's reach."""
    X = home_configuration(ROBOT) + rng.normal(scale=0.5, size=(n, 9))
    X[: n // 2, 0] = rng.uniform(-2.0, 0.0, size=n // 2)
    X[: n // 2, 1] = rng.uniform(0.55, 0.72, size=n // 2)
    X[n // 2 :, 0] = rng.uniform(1.45, 1.6, size=n - n // 2)
    X[n // 2 :, 1] = rng.uniform(-1.0, -0.6, size=n - n // 2)
    X[:, 2] = rng.uniform(-math.pi, math.pi, size=n)
    return X


def test_static_clearance_derivatives_match_finite_differences() -> None:
    assert FIELD is not None
    term = StaticClearance(KIN, FIELD, 0.05, RelaxedBarrier(mu=1.0, delta=2e-3, activation=0.1))
    X = _field_poses(8, np.random.default_rng(3))
    ctx = _ctx(X)
    h = term.constraint_values(ctx)
    active = h < term.barrier.activation
    assert active.sum() >= 10, "points within the barrier's reach make the test mean something"
    q = term.quadratic(ctx)
    val, d1, d2 = term.barrier.derivatives(h)
    np.testing.assert_allclose(q.value, np.sum(val, axis=1), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(term.value(ctx), q.value, rtol=1e-9, atol=1e-12)
    # The field's gradient is interpolated between cell centres, so it matches the finite
    # differences of the bilinear distance to a fraction of a cell's change.
    eps = 1e-6
    dh = np.empty((*h.shape, 9))
    for i in range(9):
        d = np.zeros_like(X)
        d[:, i] = eps
        dh[:, :, i] = (
            term.constraint_values(_ctx(X + d)) - term.constraint_values(_ctx(X - d))
        ) / (2 * eps)
    d1 = np.where(active, d1, 0.0)
    expected = np.einsum("bp,bpi->bi", d1, dh)
    scale = np.abs(expected).max()
    assert scale > 1.0
    np.testing.assert_allclose(q.gradient, expected, atol=0.05 * scale)
    H = np.einsum("bpi,bp,bpj->bij", dh, np.where(active, d2, 0.0), dh)
    np.testing.assert_allclose(q.hessian, H, atol=0.1 * np.abs(H).max())
    # Far from everything the term is the shared zero model.
    far = home_configuration(ROBOT)[None].repeat(3, axis=0)
    far[:, 0] = -2.0
    far[:, 1] = -1.0
    assert np.all(term.quadratic(_ctx(far)).hessian == 0.0)
    assert np.all(term.value(_ctx(far)) == 0.0)


def _ctx_of(robot, X: np.ndarray) -> NodeContext:
    assert robot is ROBOT
    return _ctx(X)


def _base_clearance(term: StaticClearance, X: np.ndarray) -> np.ndarray:
    """The footprint points' constraint values per pose (a robot without an arm)."""
    assert FIELD is not None
    c, s = np.cos(X[:, 2:3]), np.sin(X[:, 2:3])
    pts = term.base_points
    px = X[:, :1] + c * pts[:, 0] - s * pts[:, 1]
    py = X[:, 1:2] + s * pts[:, 0] + c * pts[:, 1]
    d = FIELD.distance(np.stack([px, py], axis=-1).reshape(-1, 2)).reshape(len(X), -1)
    return np.min(d, axis=1) - term.base_point_radius - term.margin


def _drive(mpc: Mpc, q0: np.ndarray, ref: Reference, seconds: float) -> np.ndarray:
    """Closed loop on the MPC's own model: each step moves to the plan's next state."""
    q = q0.copy()
    path = [q.copy()]
    t = 0.0
    dt = mpc.settings.dt_s
    while t < seconds:
        sol = mpc.step(t, q, ref)
        q = sol.states[1].copy()
        path.append(q)
        t += dt
    return np.array(path)


def _outline_clearance(field: StaticField, bases: np.ndarray) -> float:
    """The closest any point of the footprint's outline (1 cm apart) comes to an obstacle."""
    pts, _ = footprint_points(FOOTPRINT_HALF_M, 0.01)
    c, s = np.cos(bases[:, 2:3]), np.sin(bases[:, 2:3])
    px = bases[:, :1] + c * pts[:, 0] - s * pts[:, 1]
    py = bases[:, 1:2] + s * pts[:, 0] + c * pts[:, 1]
    return float(field.distance(np.stack([px, py], axis=-1).reshape(-1, 2)).min())


@pytest.mark.parametrize("robot", [ROBOT, BASE_ONLY], ids=["arm", "base-only"])
def test_a_plan_into_a_wall_stops_short_of_it(robot) -> None:
    assert FIELD is not None
    settings = MpcSettings(horizon_s=1.0, nodes=20)
    q0 = home_configuration(robot)
    q0[:3] = [-1.5, 0.0, 0.3]
    # The base asked to stand with its centre 0.1 m from the wall's face: its outline 0.16 m
    # inside the wall.
    ref = Reference(base_target=[-1.5, 0.9, 0.3], ee_target=None)
    free = _drive(Mpc(robot, settings), q0, ref, 4.0)
    assert _outline_clearance(FIELD, free[:, :3]) < -0.1, "without the map the base drives in"
    mpc = Mpc(robot, settings, FIELD)
    kept = _drive(mpc, q0, ref, 4.0)
    assert _outline_clearance(FIELD, kept[:, :3]) > 0.0
    # Every point of the robot (the footprint's outline, the arm's spheres) keeps most of the
    # margin, and the last pose is as close as the barrier lets it come: it went as far as the
    # wall lets it.
    term = mpc.model.static_clearance
    assert term is not None
    h = term.clearance(_ctx_of(robot, kept)) if robot.has_arm else _base_clearance(term, kept)
    assert h.min() > -0.02, h.min()
    assert h[-1] < term.barrier.activation, h[-1]


def test_a_plan_past_a_pillar_goes_round_it() -> None:
    assert FIELD is not None
    settings = MpcSettings(horizon_s=1.5, nodes=30)
    q0 = home_configuration(ROBOT)
    # The straight line grazes the pillar: the footprint's side overlaps it by 1 cm.
    q0[:3] = [0.0, -0.35, 0.0]
    ref = Reference(base_target=[2.4, -0.35, 0.0], ee_target=None)
    free = _drive(Mpc(ROBOT, settings), q0, ref, 6.0)
    assert _outline_clearance(FIELD, free[:, :3]) < 0.0
    kept = _drive(Mpc(ROBOT, settings, FIELD), q0, ref, 6.0)
    assert _outline_clearance(FIELD, kept[:, :3]) > 0.03
    assert kept[-1, 0] > 2.2, kept[-1, :3]
