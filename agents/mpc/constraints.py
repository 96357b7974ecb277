"""Inequality constraints ``h(x, u) >= 0`` as relaxed log barriers (OCS2's RelaxedBarrierPenalty).

The penalty of one constraint value ``h`` is::

    p(h) = -mu ln(h)                                          h >  delta
    p(h) = mu (0.5 ((h - 2 delta) / delta)^2 - 0.5 - ln delta)  h <= delta

It is C2 at ``h = delta`` and finite for every ``h``, so a bad initial guess (a configuration
inside an obstacle, a joint past its limit) never produces NaN; the quadratic branch pulls it
back. The Gauss-Newton Hessian is ``p''(h) grad h grad h'``.

Terms: joint position limits, input limits (base twist from robots.md, arm joint speed),
self-collision clearance between the arm's spheres and the base's boxes (and the arm's own base),
clearance from moving obstacles given as time-indexed spheres, and clearance from the site's
static obstacles on the site map's distance field.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.mpc import kernels
from agents.mpc.costs import CostTerm, NodeContext, Quadratic, Variable
from agents.mpc.kinematics import HorizonKinematics, KinematicsData
from agents.mpc.obstacles import StaticField
from common.errors import InvalidInputError
from common.footprint import FOOTPRINT_HALF_M
from common.mecanum import WheelBase

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RelaxedBarrier:
    """The relaxed log-barrier penalty. ``mu`` scales it; below ``delta`` it is quadratic.

    With a finite ``activation`` distance the penalty is shifted by its tangent at
    ``h = activation`` and is zero beyond it, ``p_a(h) = p(h) - p(a) - p'(a) (h - a)`` for
    ``h < a``: a constraint far from its bound then neither costs nor pushes (no steady-state bias
    on the tracking terms), and the penalty stays C1 and convex.
    """

    mu: float = 0.1
    delta: float = 1e-3
    activation: float = math.inf

    def __post_init__(self) -> None:
        if not (self.mu > 0 and self.delta > 0 and self.activation > self.delta):
            raise InvalidInputError(
                f"barrier mu = {self.mu}, delta = {self.delta}, activation = {self.activation} is "
                "not valid: need mu > 0, delta > 0 and activation > delta"
            )

    def value(self, h: Array) -> Array:
        return self.derivatives(h)[0]

    def derivatives_active(self, h: Array) -> tuple[Array, Array, Array]:
        """:meth:`derivatives` of values already known to lie below the activation distance."""
        return self.derivatives(h)

    def derivatives(self, h: Array) -> tuple[Array, Array, Array]:
        """Value, first and second derivative with respect to h (zero from the activation
        distance on)."""
        hc = np.ascontiguousarray(h, dtype=np.float64)
        flat = hc.reshape(-1)
        val, d1, d2 = np.empty_like(flat), np.empty_like(flat), np.empty_like(flat)
        kernels.barrier(flat, self.mu, self.delta, self.activation, val, d1, d2)
        return val.reshape(hc.shape), d1.reshape(hc.shape), d2.reshape(hc.shape)


class BarrierTerm(CostTerm):
    """A vector of constraints ``h >= 0`` turned into a penalty by a :class:`RelaxedBarrier`."""

    def __init__(self, barrier: RelaxedBarrier) -> None:
        self.barrier = barrier

    @abstractmethod
    def constraint(self, ctx: NodeContext, jacobian: bool) -> tuple[Array, Array | None]:
        """Constraint values (B, P) and, if asked, their gradients (B, P, n)."""

    def value(self, ctx: NodeContext) -> Array:
        h, _ = self.constraint(ctx, jacobian=False)
        if h.shape[1] == 0:
            return np.zeros(h.shape[0])
        return np.sum(self.barrier.value(h), axis=1)

    def quadratic(self, ctx: NodeContext) -> Quadratic:
        h, dh = self.constraint(ctx, jacobian=True)
        assert dh is not None
        val, d1, d2 = self.barrier.derivatives(h)
        grad = np.einsum("bp,bpi->bi", d1, dh)
        hess = np.swapaxes(dh, 1, 2) @ (dh * d2[:, :, None])
        return Quadratic(np.sum(val, axis=1), grad, hess)


class BoxLimits(BarrierTerm):
    """``lower + margin <= v_i <= upper - margin`` for selected components of the state or input;
    its Hessian is diagonal, so it is computed without the dense gradient."""

    def __init__(
        self,
        variable: Variable,
        index: NDArray[np.int64],
        lower: Array,
        upper: Array,
        margin: float,
        barrier: RelaxedBarrier,
    ) -> None:
        super().__init__(barrier)
        self.variable = variable
        self.index = np.asarray(index, dtype=np.int64)
        self.lower = np.asarray(lower, dtype=float) + margin
        self.upper = np.asarray(upper, dtype=float) - margin

    def _v(self, ctx: NodeContext) -> Array:
        return (ctx.x if self.variable == "state" else ctx.u)[:, self.index]

    def constraint(self, ctx: NodeContext, jacobian: bool) -> tuple[Array, Array | None]:
        v = self._v(ctx)
        h = np.concatenate([v - self.lower, self.upper - v], axis=1)
        if not jacobian:
            return h, None
        full = ctx.x if self.variable == "state" else ctx.u
        B, n = full.shape
        m = len(self.index)
        dh = np.zeros((B, 2 * m, n))
        dh[:, np.arange(m), self.index] = 1.0
        dh[:, m + np.arange(m), self.index] = -1.0
        return h, dh

    def quadratic(self, ctx: NodeContext) -> Quadratic:
        full = ctx.x if self.variable == "state" else ctx.u
        B, n = full.shape
        h, _ = self.constraint(ctx, jacobian=False)  # (B, 2m): lower bounds, then upper
        if float(h.min(initial=np.inf)) >= self.barrier.activation:
            return _zero_quadratic(B, n)
        m = len(self.index)
        val, d1, d2 = self.barrier.derivatives(h)
        grad = np.zeros((B, n))
        grad[:, self.index] = d1[:, :m] - d1[:, m:]
        hess = np.zeros((B, n * n))
        hess[:, self.index * (n + 1)] = d2[:, :m] + d2[:, m:]
        return Quadratic(np.sum(val, axis=1), grad, hess.reshape(B, n, n))


class LinearInputLimits(BarrierTerm):
    """``|A u| <= b`` row by row: the wheel-speed limits of the base, ``|H v_base| <= w_max``,
    which bind before the per-component twist limits when the base drives and turns at once."""

    variable: Variable = "input"

    def __init__(self, A: Array, b: Array, barrier: RelaxedBarrier) -> None:
        super().__init__(barrier)
        self.A = np.asarray(A, dtype=float)
        self.b = np.asarray(b, dtype=float)

    def constraint(self, ctx: NodeContext, jacobian: bool) -> tuple[Array, Array | None]:
        Au = ctx.u @ self.A.T
        h = np.concatenate([self.b - Au, self.b + Au], axis=1)
        if not jacobian:
            return h, None
        B = ctx.u.shape[0]
        dh = np.broadcast_to(
            np.concatenate([-self.A, self.A]), (B, *(2 * self.A.shape[0], self.A.shape[1]))
        )
        return h, np.array(dh)

    def quadratic(self, ctx: NodeContext) -> Quadratic:
        h, _ = self.constraint(ctx, jacobian=False)
        B, n = ctx.u.shape
        if float(h.min(initial=np.inf)) >= self.barrier.activation:
            return _zero_quadratic(B, n)
        val, d1, d2 = self.barrier.derivatives(h)
        G = np.concatenate([-self.A, self.A])  # (2m, n)
        grad = d1 @ G
        hess = (G.T[None] * d2[:, None, :]) @ G
        return Quadratic(np.sum(val, axis=1), grad, hess)


def wheel_speed_limits(
    robot_base: WheelBase, n_arm: int, barrier: RelaxedBarrier
) -> LinearInputLimits:
    """Wheel speeds [rad/s] of the base input within the motors' limit."""
    nb = robot_base.twist_dim
    H = np.column_stack([robot_base.twist_to_wheels(np.eye(nb)[j]) for j in range(nb)])
    A = np.hstack([H, np.zeros((H.shape[0], n_arm))])
    return LinearInputLimits(A, np.full(H.shape[0], robot_base.max_wheel_speed_rad_s), barrier)


_ZEROS: dict[tuple[int, int], Quadratic] = {}


def _zero_quadratic(B: int, n: int) -> Quadratic:
    """A shared all-zero quadratic model (read-only by convention)."""
    key = (B, n)
    if key not in _ZEROS:
        _ZEROS[key] = Quadratic(np.zeros(B), np.zeros((B, n)), np.zeros((B, n, n)))
    return _ZEROS[key]


def is_zero(q: Quadratic) -> bool:
    """Whether q is the shared zero model (an inactive barrier)."""
    return any(q is z for z in _ZEROS.values())


def joint_limits(
    lower: Array, upper: Array, margin_rad: float, barrier: RelaxedBarrier
) -> BoxLimits:
    """Joint position limits on the finite entries of the robot's limits."""
    finite = np.flatnonzero(np.isfinite(lower) & np.isfinite(upper))
    return BoxLimits("state", finite, lower[finite], upper[finite], margin_rad, barrier)


def input_limits(u_max: Array, barrier: RelaxedBarrier) -> BoxLimits:
    """``|u_i| <= u_max_i``: base twist limits and arm joint speed limits."""
    idx = np.arange(len(u_max))
    return BoxLimits("input", idx, -u_max, u_max, 0.0, barrier)


def _box_distance(px: Array, py: Array, pz: Array, centre: Array, half: Array) -> Array:
    """Signed distances (NB, M) from M points given by their coordinates (M,) each to NB
    axis-aligned boxes with centres (NB, 3) and half extents (NB, 3) [m]; negative inside."""
    qx = np.abs(px - centre[:, 0:1]) - half[:, 0:1]
    qy = np.abs(py - centre[:, 1:2]) - half[:, 1:2]
    qz = np.abs(pz - centre[:, 2:3]) - half[:, 2:3]
    qmax = np.maximum(np.maximum(qx, qy), qz)
    ox, oy, oz = np.maximum(qx, 0.0), np.maximum(qy, 0.0), np.maximum(qz, 0.0)
    outside = np.sqrt(ox * ox + oy * oy + oz * oz)
    return np.where(qmax > 0.0, outside, qmax)


_NO_ARM = np.empty((0, 6, 3))


def _arm_frames(kin: KinematicsData) -> tuple[Array, Array]:
    """The arm joints' axes and origins (B, 6, 3) as the compiled kernels take them: no rows for
    a robot without an arm."""
    z = _NO_ARM if kin.joint_z is None else kin.joint_z
    o = _NO_ARM if kin.joint_o is None else kin.joint_o
    return z, o


def _kernel_outputs(B: int, nx: int, quadratic: bool) -> Quadratic:
    """Output buffers of a compiled barrier kernel (gradient and Hessian empty without
    ``quadratic``)."""
    if quadratic:
        return Quadratic(np.empty(B), np.empty((B, nx)), np.empty((B, nx, nx)))
    return Quadratic(np.empty(B), np.empty((0, nx)), np.empty((0, nx, nx)))


class SelfCollision(CostTerm):
    """Clearance of the arm from the base, in ``base_link`` (where it depends on the arm only):

    * arm spheres (upper arm onwards) against the base's boxes (footprint with wheels, stand-off
      column, lidar with its mast): ``sdf - r - margin >= 0``;
    * upper-wrist and gripper spheres against the arm's base and shoulder spheres:
      ``|c_a - c_b| - r_a - r_b - margin >= 0``.

    The penalty (:meth:`value`, :meth:`quadratic`) is one compiled loop over every pair that
    keeps only the entries within the barrier's activation distance
    (:func:`agents.mpc.kernels.self_collision_quadratic`); :meth:`constraint_values` gives every
    constraint value, for checks.
    """

    def __init__(
        self, kinematics: HorizonKinematics, margin_m: float, barrier: RelaxedBarrier
    ) -> None:
        self.barrier = barrier
        self.kinematics = kinematics
        sph = kinematics.spheres
        boxes = kinematics.base_boxes
        self.margin = margin_m
        self.arm = np.flatnonzero(sph.n_joints >= 2)
        self.box_centre = boxes.centre
        self.box_half = boxes.half
        self.arm_radius = sph.radius_m[self.arm]
        names = sph.names
        self.proximal = np.array(
            [i for i, n in enumerate(names) if n in ("arm_base_link", "shoulder_link")],
            dtype=np.int64,
        )
        self.distal = np.flatnonzero(sph.n_joints >= 5)
        self.pair_radius = sph.radius_m[self.distal][:, None] + sph.radius_m[self.proximal][None, :]
        self.n_box = len(boxes.names)
        self.size = len(self.arm) * self.n_box + self.pair_radius.size

    def _values(self, ctx: NodeContext) -> tuple[Array, Array]:
        """Box constraints (B, A, boxes) and sphere-pair constraints (B, D, Pr)."""
        P = ctx.kin.sphere_p_base
        B = P.shape[0]
        A = len(self.arm)
        Pa = P[:, self.arm]  # (B, A, 3)
        d = _box_distance(
            Pa[..., 0].ravel(),
            Pa[..., 1].ravel(),
            Pa[..., 2].ravel(),
            self.box_centre,
            self.box_half,
        )  # (boxes, B * A)
        h_box = (
            d.reshape(self.n_box, B, A).transpose(1, 2, 0) - self.arm_radius[:, None] - self.margin
        )
        diff = P[:, self.distal, None, :] - P[:, None, self.proximal, :]
        dist = np.sqrt(np.sum(diff * diff, axis=-1))
        h_pair = dist - self.pair_radius - self.margin
        return h_box, h_pair

    def constraint_values(self, ctx: NodeContext) -> Array:
        """Every constraint value (B, P) [m]: the box constraints (arm sphere-major), then the
        sphere pairs (distal-major)."""
        h_box, h_pair = self._values(ctx)
        B = h_box.shape[0]
        return np.concatenate([h_box.reshape(B, -1), h_pair.reshape(B, -1)], axis=1)

    def _evaluate(self, ctx: NodeContext, quadratic: bool) -> Quadratic:
        """Per-node penalty and, with ``quadratic``, its gradient and Gauss-Newton Hessian, from
        the compiled loop over every pair (:func:`agents.mpc.kernels.self_collision_quadratic`)."""
        kin = ctx.kin
        B, nx = ctx.x.shape
        value, grad, hess = _kernel_outputs(B, nx, quadratic)
        assert kin.joint_z is not None and kin.joint_o is not None
        b = self.barrier
        kernels.self_collision_quadratic(
            kin.sphere_p_base,
            kin.joint_z,
            kin.joint_o,
            self.kinematics.spheres.n_joints,
            self.kinematics.spheres.radius_m,
            self.arm,
            self.box_centre,
            self.box_half,
            self.distal,
            self.proximal,
            float(self.margin),
            b.mu,
            b.delta,
            b.activation,
            quadratic,
            value,
            grad,
            hess,
        )
        return Quadratic(value, grad, hess)

    def value(self, ctx: NodeContext) -> Array:
        return self._evaluate(ctx, quadratic=False).value

    def quadratic(self, ctx: NodeContext) -> Quadratic:
        return self._evaluate(ctx, quadratic=True)

    def clearance(self, ctx: NodeContext) -> Array:
        """Smallest constraint value per node (B,) [m] (>= 0: every pair holds its margin)."""
        return np.min(self.constraint_values(ctx), axis=1)


class ObstacleClearance(CostTerm):
    """Clearance of every robot sphere from moving obstacle spheres sampled at the node times:
    ``|c_robot - c_obstacle(t_k)| - r_robot - r_obstacle - margin >= 0``.

    The penalty (:meth:`value`, :meth:`quadratic`) is one compiled loop over every (node, sphere,
    obstacle) that keeps only the entries within the activation distance
    (:func:`agents.mpc.kernels.sphere_clearance_quadratic`); :meth:`constraint_values` gives every
    constraint value, for checks.
    """

    def __init__(
        self, kinematics: HorizonKinematics, margin_m: float, barrier: RelaxedBarrier
    ) -> None:
        self.barrier = barrier
        self.kinematics = kinematics
        self.radius = kinematics.spheres.radius_m
        self.margin = margin_m

    def _values(self, ctx: NodeContext, C: Array, r: Array) -> Array:
        """Constraints (B, S, O) against obstacle centres C (B, O, 3) with radii r (O,)."""
        P = ctx.kin.sphere_p
        d = P[:, :, None, 0] - C[:, None, :, 0]
        sq = d * d
        for i in (1, 2):
            d = P[:, :, None, i] - C[:, None, :, i]
            sq += d * d
        dist = np.sqrt(sq)
        dist -= self.radius[:, None] + (r + self.margin)[None, :]
        return dist

    def constraint_values(self, ctx: NodeContext) -> Array:
        """Every constraint value (B, S * O) [m], sphere-major."""
        B = ctx.x.shape[0]
        if ctx.obstacle_r.shape[0] == 0:
            return np.zeros((B, 0))
        return self._values(ctx, ctx.obstacle_c, ctx.obstacle_r).reshape(B, -1)

    def _evaluate(self, ctx: NodeContext, quadratic: bool) -> Quadratic | None:
        """Per-node penalty and, with ``quadratic``, its gradient and Gauss-Newton Hessian, from
        the compiled loop over every (node, sphere, obstacle); None without obstacles."""
        if ctx.obstacle_r.shape[0] == 0:
            return None
        kin = ctx.kin
        B, nx = ctx.x.shape
        value, grad, hess = _kernel_outputs(B, nx, quadratic)
        b = self.barrier
        kernels.sphere_clearance_quadratic(
            np.ascontiguousarray(ctx.x),
            kin.sphere_p,
            kin.sphere_p_base,
            *_arm_frames(kin),
            self.kinematics.spheres.n_joints,
            self.radius,
            np.ascontiguousarray(ctx.obstacle_c, dtype=np.float64),
            np.ascontiguousarray(ctx.obstacle_r, dtype=np.float64),
            float(self.margin),
            b.mu,
            b.delta,
            b.activation,
            quadratic,
            value,
            grad,
            hess,
        )
        return Quadratic(value, grad, hess)

    def value(self, ctx: NodeContext) -> Array:
        q = self._evaluate(ctx, quadratic=False)
        return np.zeros(ctx.x.shape[0]) if q is None else q.value

    def quadratic(self, ctx: NodeContext) -> Quadratic:
        q = self._evaluate(ctx, quadratic=True)
        B, nx = ctx.x.shape
        return _zero_quadratic(B, nx) if q is None else q


def footprint_points(half_m: tuple[float, float], spacing_m: float) -> tuple[Array, float]:
    """Points (P, 2) [m] round a rectangle of half extents ``half_m`` (its corners and points
    at most ``spacing_m`` apart along each side), and the radius each must keep clear as well:
    half their spacing, so that (the distance field changing by at most the distance moved)
    every point of the outline keeps the margin when every point does."""
    hl, hw = half_m
    n_l = max(1, math.ceil(2 * hl / spacing_m))
    n_w = max(1, math.ceil(2 * hw / spacing_m))
    corners = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    counts = (n_l, n_w, n_l, n_w)
    pts = []
    gap = 0.0
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        n = counts[k]
        for i in range(n):
            pts.append(a + (b - a) * (i / n))
        gap = max(gap, float(np.linalg.norm(b - a)) / n)
    return np.asarray(pts, dtype=float), 0.5 * gap


class StaticClearance(CostTerm):
    """Clearance from the site's static obstacles (shelves, tables, pillars, walls) on the site
    map's signed distance field (:class:`agents.mpc.obstacles.StaticField`), with the barrier
    and margin of the moving obstacles:

    * the base's outline, as points round its footprint rectangle, each with half their
      spacing: ``d(p) - r - margin >= 0`` (the footprint itself, not the three spheres that
      cover it for peers, which reach 17 cm past its front and back);
    * every arm sphere, in the plane: ``d(c_xy) - r - margin >= 0`` (the map is a plan: a
      table is a column to it).

    The penalty is one compiled loop (:func:`agents.mpc.kernels.static_clearance_quadratic`)
    that skips the points too far from everything to be within the barrier's reach.
    """

    def __init__(
        self,
        kinematics: HorizonKinematics,
        field: StaticField,
        margin_m: float,
        barrier: RelaxedBarrier,
        point_spacing_m: float = 0.05,
    ) -> None:
        self.kinematics = kinematics
        self.field = field
        self.margin = float(margin_m)
        self.barrier = barrier
        sph = kinematics.spheres
        self.arm = np.flatnonzero(sph.frame >= 1).astype(np.int64)
        self.radius = sph.radius_m
        self.base_points, self.base_point_radius = footprint_points(
            FOOTPRINT_HALF_M, point_spacing_m
        )

    def _evaluate(self, ctx: NodeContext, quadratic: bool) -> tuple[Quadratic, int]:
        kin = ctx.kin
        B, nx = ctx.x.shape
        value, grad, hess = _kernel_outputs(B, nx, quadratic)
        b = self.barrier
        f = self.field
        active = kernels.static_clearance_quadratic(
            np.ascontiguousarray(ctx.x),
            kin.sphere_p,
            kin.sphere_p_base,
            *_arm_frames(kin),
            self.kinematics.spheres.n_joints,
            self.radius,
            self.arm if kin.joint_z is not None else np.zeros(0, dtype=np.int64),
            self.base_points,
            self.base_point_radius,
            f.grid,
            *f.frame,
            self.margin,
            b.mu,
            b.delta,
            b.activation,
            quadratic,
            value,
            grad,
            hess,
        )
        return Quadratic(value, grad, hess), int(active)

    def value(self, ctx: NodeContext) -> Array:
        return self._evaluate(ctx, quadratic=False)[0].value

    def quadratic(self, ctx: NodeContext) -> Quadratic:
        q, active = self._evaluate(ctx, quadratic=True)
        if active == 0:
            B, nx = ctx.x.shape
            return _zero_quadratic(B, nx)
        return q

    def constraint_values(self, ctx: NodeContext) -> Array:
        """Every constraint value (B, P + A) [m]: the footprint points, then the arm spheres
        (infinite off the map)."""
        x = ctx.x
        B = x.shape[0]
        c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
        lx, ly = self.base_points[:, 0], self.base_points[:, 1]
        px = x[:, :1] + c[:, None] * lx - s[:, None] * ly
        py = x[:, 1:2] + s[:, None] * lx + c[:, None] * ly
        d_base = self.field.distance(np.stack([px, py], axis=-1).reshape(-1, 2)).reshape(B, -1)
        h = [d_base - self.base_point_radius - self.margin]
        if ctx.kin.joint_z is not None and len(self.arm):
            P = ctx.kin.sphere_p[:, self.arm, :2]
            d_arm = self.field.distance(P.reshape(-1, 2)).reshape(B, -1)
            h.append(d_arm - self.radius[self.arm] - self.margin)
        return np.concatenate(h, axis=1)

    def clearance(self, ctx: NodeContext) -> Array:
        """Smallest constraint value per node (B,) [m]."""
        return np.min(self.constraint_values(ctx), axis=1)
