"""Inequality constraints ``h(x, u) >= 0`` as relaxed log barriers (OCS2's RelaxedBarrierPenalty).

The penalty of one constraint value ``h`` is::

    p(h) = -mu ln(h)                                          h >  delta
    p(h) = mu (0.5 ((h - 2 delta) / delta)^2 - 0.5 - ln delta)  h <= delta

It is C2 at ``h = delta`` and finite for every ``h``, so a bad initial guess (a configuration
inside an obstacle, a joint past its limit) never produces NaN; the quadratic branch pulls it
back. The Gauss-Newton Hessian is ``p''(h) grad h grad h'``.

Terms: joint position limits, input limits (base twist from robots.md, arm joint speed),
self-collision clearance between the arm's spheres and the base's boxes (and the arm's own base),
and clearance from moving obstacles given as time-indexed spheres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.mpc.costs import CostTerm, NodeContext, Quadratic, Variable
from agents.mpc.kinematics import HorizonKinematics
from common.errors import InvalidInputError

Array = NDArray[np.float64]

# Below this distance between two sphere centres the contact normal is taken along +z.
_MIN_NORM = 1e-9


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

    def _raw(self, h: Array) -> tuple[Array, Array, Array]:
        mu, d = self.mu, self.delta
        inner = h > d
        safe = np.where(inner, h, 1.0)
        z = (h - 2.0 * d) / d
        val = np.where(inner, -mu * np.log(safe), mu * (0.5 * z * z - 0.5 - math.log(d)))
        d1 = np.where(inner, -mu / safe, mu * z / d)
        d2 = np.where(inner, mu / (safe * safe), mu / (d * d))
        return val, d1, d2

    def value(self, h: Array) -> Array:
        return self.derivatives(h)[0]

    def derivatives(self, h: Array) -> tuple[Array, Array, Array]:
        """Value, first and second derivative with respect to h."""
        val, d1, d2 = self._raw(h)
        a = self.activation
        if math.isinf(a):
            return val, d1, d2
        mu = self.mu
        pa, da = -mu * math.log(a), -mu / a
        on = h < a
        val = np.where(on, val - pa - da * (h - a), 0.0)
        d1 = np.where(on, d1 - da, 0.0)
        d2 = np.where(on, d2, 0.0)
        return val, d1, d2


class BarrierTerm(CostTerm):
    """A vector of constraints ``h >= 0`` turned into a penalty by a :class:`RelaxedBarrier`."""

    def __init__(self, barrier: RelaxedBarrier) -> None:
        self.barrier = barrier

    def constraint(self, ctx: NodeContext, jacobian: bool) -> tuple[Array, Array | None]:
        """Constraint values (B, P) and, if asked, their gradients (B, P, n)."""
        raise NotImplementedError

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
        v = self._v(ctx)
        val_l, d1_l, d2_l = self.barrier.derivatives(v - self.lower)
        val_u, d1_u, d2_u = self.barrier.derivatives(self.upper - v)
        full = ctx.x if self.variable == "state" else ctx.u
        B, n = full.shape
        grad = np.zeros((B, n))
        grad[:, self.index] = d1_l - d1_u
        hess = np.zeros((B, n, n))
        hess[:, self.index, self.index] = d2_l + d2_u
        return Quadratic(np.sum(val_l + val_u, axis=1), grad, hess)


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


def box_sdf(p: Array, centre: Array, half: Array) -> tuple[Array, Array]:
    """Signed distance (..., ) from points p (..., 3) to axis-aligned boxes, and its gradient
    with respect to p (..., 3). Negative inside."""
    d = p - centre
    sgn = np.where(d >= 0.0, 1.0, -1.0)
    q = np.abs(d) - half
    qpos = np.maximum(q, 0.0)
    out_norm = np.sqrt(np.sum(qpos * qpos, axis=-1))
    qmax = np.max(q, axis=-1)
    outside = qmax > 0.0
    dist = np.where(outside, out_norm, qmax)
    grad_out = qpos / np.maximum(out_norm, _MIN_NORM)[..., None]
    onehot = (q == qmax[..., None]).astype(float)
    onehot /= np.sum(onehot, axis=-1, keepdims=True)
    grad = np.where(outside[..., None], grad_out, onehot) * sgn
    return dist, grad


def _unit(diff: Array) -> tuple[Array, Array]:
    """Norms (...,) of vectors (..., 3) and unit vectors (+z where the norm vanishes)."""
    dist = np.sqrt(np.sum(diff * diff, axis=-1))
    safe = dist > _MIN_NORM
    n = np.where(safe[..., None], diff / np.where(safe, dist, 1.0)[..., None], _Z)
    return dist, n


_Z = np.array([0.0, 0.0, 1.0])


def _scatter(
    B: int, n: int, nodes: NDArray[np.int64], g: Array, H: Array
) -> tuple[Array, Array]:
    """Sum per-entry gradients (M, n) and Hessians (M, n, n) into their nodes (B, ...)."""
    grad = np.zeros((B, n))
    hess = np.zeros((B, n, n))
    if nodes.size:
        np.add.at(grad, nodes, g)
        np.add.at(hess, nodes, H)
    return grad, hess


def _sphere_terms(
    d1: Array, d2: Array, n: Array, J: Array
) -> tuple[Array, Array]:
    """Gradient (M, m) and Gauss-Newton Hessian (M, m, m) of ``sum_o p(h_o)`` for M spheres
    whose constraints have gradients ``n_o' J``: with ``w = sum_o p' n`` and
    ``W = sum_o p'' n n'`` they are ``w' J`` and ``J' W J``.

    d1, d2: (M, O); n: (M, O, 3); J: (M, 3, m).
    """
    w = np.sum(d1[..., None] * n, axis=1)  # (M, 3)
    W = np.swapaxes(n * d2[..., None], 1, 2) @ n  # (M, 3, 3)
    g = (w[:, None, :] @ J)[:, 0]
    H = np.swapaxes(J, 1, 2) @ (W @ J)
    return g, H


class SelfCollision(BarrierTerm):
    """Clearance of the arm from the base, in ``base_link`` (where it depends on the arm only):

    * arm spheres (upper arm onwards) against the base's boxes (footprint with wheels, stand-off
      column, lidar with its mast): ``sdf - r - margin >= 0``;
    * upper-wrist and gripper spheres against the arm's base and shoulder spheres:
      ``|c_a - c_b| - r_a - r_b - margin >= 0``.

    Jacobians are computed only for the (node, sphere) entries within the barrier's activation
    distance; the others contribute nothing.
    """

    def __init__(self, kinematics: HorizonKinematics, margin_m: float, barrier: RelaxedBarrier) -> None:
        super().__init__(barrier)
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
            [i for i, n in enumerate(names) if n in ("arm_base_link", "shoulder_link")], dtype=np.int64
        )
        self.distal = np.flatnonzero(sph.n_joints >= 5)
        self.pair_radius = sph.radius_m[self.distal][:, None] + sph.radius_m[self.proximal][None, :]
        self.size = len(self.arm) * len(boxes.names) + self.pair_radius.size

    def _parts(self, ctx: NodeContext) -> tuple[Array, Array, Array, Array]:
        P = ctx.kin.sphere_p_base
        d_box, g_box = box_sdf(P[:, self.arm, None, :], self.box_centre, self.box_half)
        h_box = d_box - self.arm_radius[:, None] - self.margin  # (B, A, boxes)
        diff = P[:, self.distal, None, :] - P[:, None, self.proximal, :]
        dist, n_pair = _unit(diff)
        h_pair = dist - self.pair_radius - self.margin  # (B, D, Pr)
        return h_box, g_box, h_pair, n_pair

    def constraint(self, ctx: NodeContext, jacobian: bool) -> tuple[Array, Array | None]:
        """All constraint values (B, P) and, if asked, dense gradients (B, P, nq) (for checks;
        the solver uses :meth:`quadratic`)."""
        h_box, g_box, h_pair, n_pair = self._parts(ctx)
        B = h_box.shape[0]
        h = np.concatenate([h_box.reshape(B, -1), h_pair.reshape(B, -1)], axis=1)
        if not jacobian:
            return h, None
        kin = self.kinematics
        A, D, Pr = len(self.arm), len(self.distal), len(self.proximal)
        b = np.repeat(np.arange(B), A)
        Ja = kin.sphere_jacobian(ctx.kin, b, np.tile(self.arm, B), world=False).reshape(B, A, 3, -1)
        dh_box = np.einsum("bakj,bakn->bajn", g_box, Ja).reshape(B, -1, kin.nq)
        bd = np.repeat(np.arange(B), D)
        bp = np.repeat(np.arange(B), Pr)
        Jd = kin.sphere_jacobian(ctx.kin, bd, np.tile(self.distal, B), world=False).reshape(B, D, 3, -1)
        Jp = kin.sphere_jacobian(ctx.kin, bp, np.tile(self.proximal, B), world=False).reshape(B, Pr, 3, -1)
        dh_pair = np.einsum("bdpk,bdkn->bdpn", n_pair, Jd) - np.einsum("bdpk,bpkn->bdpn", n_pair, Jp)
        return h, np.concatenate([dh_box, dh_pair.reshape(B, -1, kin.nq)], axis=1)

    def value(self, ctx: NodeContext) -> Array:
        h_box, _, h_pair, _ = self._parts(ctx)
        return np.sum(self.barrier.value(h_box), axis=(1, 2)) + np.sum(
            self.barrier.value(h_pair), axis=(1, 2)
        )

    def quadratic(self, ctx: NodeContext) -> Quadratic:
        h_box, g_box, h_pair, n_pair = self._parts(ctx)
        kin = self.kinematics
        B, nx = ctx.x.shape
        vb, d1b, d2b = self.barrier.derivatives(h_box)
        vp, d1p, d2p = self.barrier.derivatives(h_pair)
        bi, ai = np.nonzero(np.any(d2b > 0.0, axis=2))
        J = kin.sphere_jacobian(ctx.kin, bi, self.arm[ai], world=False)
        g1, H1 = _sphere_terms(d1b[bi, ai], d2b[bi, ai], g_box[bi, ai], J)
        bj, dj, pj = np.nonzero(d2p > 0.0)
        Jd = kin.sphere_jacobian(ctx.kin, bj, self.distal[dj], world=False)
        Jd -= kin.sphere_jacobian(ctx.kin, bj, self.proximal[pj], world=False)
        G = (n_pair[bj, dj, pj][:, None, :] @ Jd)[:, 0]  # (M2, nq)
        g2 = d1p[bj, dj, pj][:, None] * G
        H2 = G[:, :, None] * (d2p[bj, dj, pj][:, None] * G)[:, None, :]
        grad, hess = _scatter(
            B, nx, np.concatenate([bi, bj]), np.concatenate([g1, g2]), np.concatenate([H1, H2])
        )
        return Quadratic(np.sum(vb, axis=(1, 2)) + np.sum(vp, axis=(1, 2)), grad, hess)

    def clearance(self, ctx: NodeContext) -> Array:
        """Smallest constraint value per node (B,) [m] (>= 0: every pair holds its margin)."""
        h, _ = self.constraint(ctx, jacobian=False)
        return np.min(h, axis=1)


class ObstacleClearance(BarrierTerm):
    """Clearance of every robot sphere from moving obstacle spheres sampled at the node times:
    ``|c_robot - c_obstacle(t_k)| - r_robot - r_obstacle - margin >= 0``."""

    def __init__(self, kinematics: HorizonKinematics, margin_m: float, barrier: RelaxedBarrier) -> None:
        super().__init__(barrier)
        self.kinematics = kinematics
        self.radius = kinematics.spheres.radius_m
        self.margin = margin_m

    def _parts(self, ctx: NodeContext) -> tuple[Array, Array]:
        diff = ctx.kin.sphere_p[:, :, None, :] - ctx.obstacle_c[:, None, :, :]  # (B, S, O, 3)
        dist, n = _unit(diff)
        h = dist - self.radius[:, None] - ctx.obstacle_r[None, :] - self.margin
        return h, n

    def constraint(self, ctx: NodeContext, jacobian: bool) -> tuple[Array, Array | None]:
        B, nx = ctx.x.shape
        if ctx.obstacle_r.shape[0] == 0:
            return np.zeros((B, 0)), (np.zeros((B, 0, nx)) if jacobian else None)
        h, n = self._parts(ctx)
        if not jacobian:
            return h.reshape(B, -1), None
        S = len(self.radius)
        b = np.repeat(np.arange(B), S)
        J = self.kinematics.sphere_jacobian(ctx.kin, b, np.tile(np.arange(S), B), world=True)
        dh = np.einsum("bsok,bskn->bson", n, J.reshape(B, S, 3, nx))
        return h.reshape(B, -1), dh.reshape(B, -1, nx)

    def value(self, ctx: NodeContext) -> Array:
        if ctx.obstacle_r.shape[0] == 0:
            return np.zeros(ctx.x.shape[0])
        h, _ = self._parts(ctx)
        return np.sum(self.barrier.value(h), axis=(1, 2))

    def quadratic(self, ctx: NodeContext) -> Quadratic:
        B, nx = ctx.x.shape
        if ctx.obstacle_r.shape[0] == 0:
            return Quadratic(np.zeros(B), np.zeros((B, nx)), np.zeros((B, nx, nx)))
        h, n = self._parts(ctx)
        val, d1, d2 = self.barrier.derivatives(h)
        bi, si = np.nonzero(np.any(d2 > 0.0, axis=2))
        J = self.kinematics.sphere_jacobian(ctx.kin, bi, si, world=True)
        g, H = _sphere_terms(d1[bi, si], d2[bi, si], n[bi, si], J)
        grad, hess = _scatter(B, nx, bi, g, H)
        return Quadratic(np.sum(val, axis=(1, 2)), grad, hess)
