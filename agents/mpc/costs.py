"""Named cost terms of the whole-body OCP (thesis eq. 3.7-3.9), vectorised over the horizon.

Every term sees a :class:`NodeContext` (the node times, states, inputs, the shared kinematics and
the references sampled at the node times) and returns, per node, its value and the Gauss-Newton
quadratic model (gradient and Hessian, eq. 3.9: ``2 J'J`` for a squared residual). Terms are
unweighted by time: the problem multiplies each node by ``dt`` (running) or 1 (terminal) and by the
weight given when the term was added, as in Crocoddyl's ``costs.add(name, term, weight)``.

The orientation error is the vector part of the error quaternion (scaled by 2 so that it equals
the rotation vector to first order), computed without branches from ``E = R R_ref'``::

    e_ore = vee(E - E') / sqrt(1 + tr E)       (= 2 sin(theta/2) * axis)

It is smooth for every error below pi, which is why CasADi and IPOPT can use the same cost.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from agents.mpc.kinematics import KinematicsData
from common.se3 import wrap_angle

Array = NDArray[np.float64]

# Keeps sqrt(1 + tr E) away from zero for a 180 degree error (where the error is not unique).
_MIN_QUAT_W = 1e-6


@dataclass
class NodeContext:
    """What every term of a horizon sees. Node arrays have B = N + 1 rows for states and N rows
    for inputs (the last node has no input)."""

    times: Array  # (N + 1,) [s]
    x: Array  # (N + 1, nx)
    u: Array  # (N, nu)
    kin: KinematicsData
    ee_p_ref: Array | None  # (N + 1, 3) [m]
    ee_rot_ref: Array | None  # (N + 1, 3, 3)
    base_ref: Array | None  # (N + 1, 3) x, y [m], yaw [rad]
    obstacle_c: Array  # (N + 1, O, 3) obstacle centres at the node times [m]
    obstacle_r: Array  # (O,) [m]


class Quadratic(NamedTuple):
    """Per-node value (B,), gradient (B, n) and Gauss-Newton Hessian (B, n, n)."""

    value: Array
    gradient: Array
    hessian: Array


Variable = Literal["state", "input"]


class CostTerm(ABC):
    """A cost term of the state (on all N + 1 nodes) or of the input (on the N running nodes)."""

    variable: Variable = "state"

    @abstractmethod
    def value(self, ctx: NodeContext) -> Array:
        """Per-node cost (B,)."""

    @abstractmethod
    def quadratic(self, ctx: NodeContext) -> Quadratic:
        """Per-node value, gradient and Gauss-Newton Hessian."""


def _vee_skew_part(E: Array) -> Array:
    """vee(E - E') for (B, 3, 3)."""
    return np.stack(
        [E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], axis=-1
    )


def orientation_error(R: Array, R_ref: Array) -> tuple[Array, Array, Array]:
    """Quaternion orientation error (B, 3) of R against R_ref, with ``E = R R_ref'`` and
    ``s = sqrt(1 + tr E)`` returned for the Jacobian."""
    E = R @ np.swapaxes(R_ref, 1, 2)
    a = _vee_skew_part(E)
    s = np.sqrt(np.maximum(1.0 + np.trace(E, axis1=1, axis2=2), _MIN_QUAT_W**2))
    return a / s[:, None], E, s


def orientation_error_jacobian(E: Array, e: Array, s: Array) -> Array:
    """d e_ore / d delta (B, 3, 3) for a world-frame rotation increment ``R <- exp(delta) R``:
    ``(tr(E) I - E) / s + a a' / (2 s^3)`` with ``a = s e``."""
    tr = np.trace(E, axis1=1, axis2=2)
    G = -E.copy()
    G[:, 0, 0] += tr
    G[:, 1, 1] += tr
    G[:, 2, 2] += tr
    G /= s[:, None, None]
    a = e * s[:, None]
    G += a[:, :, None] * a[:, None, :] / (2.0 * s**3)[:, None, None]
    return G


def _weighted_residual(r: Array, Jr: Array, w: Array) -> Quadratic:
    """0.5 sum w r^2, its gradient Jr' W r and Gauss-Newton Hessian Jr' W Jr."""
    wr = r * w
    value = 0.5 * np.einsum("bi,bi->b", r, wr)
    grad = np.einsum("bij,bi->bj", Jr, wr)
    WJ = Jr * w[None, :, None]
    hess = np.swapaxes(Jr, 1, 2) @ WJ
    return Quadratic(value, grad, hess)


class EeTracking(CostTerm):
    """End-effector tracking (eq. 3.8): ``0.5 (w_p |p - p_ref|^2 + w_o |e_ore|^2)``.

    Args:
        position_weight: per axis weight on the position error [1/m^2].
        orientation_weight: weight on the orientation error [1/rad^2].
    """

    def __init__(self, position_weight: float = 1.0, orientation_weight: float = 1.0) -> None:
        self.w = np.array([position_weight] * 3 + [orientation_weight] * 3, dtype=float)

    def residual(self, ctx: NodeContext) -> tuple[Array, Array, Array]:
        assert ctx.ee_p_ref is not None and ctx.ee_rot_ref is not None
        kin = ctx.kin
        ep = kin.ee_p - ctx.ee_p_ref
        eo, E, s = orientation_error(kin.ee_rot, ctx.ee_rot_ref)
        return np.concatenate([ep, eo], axis=1), E, s

    def value(self, ctx: NodeContext) -> Array:
        r, _, _ = self.residual(ctx)
        return 0.5 * (r * r) @ self.w

    def quadratic(self, ctx: NodeContext) -> Quadratic:
        r, E, s = self.residual(ctx)
        J = ctx.kin.ee_jac
        assert J is not None
        Jr = np.empty_like(J)
        Jr[:, :3] = J[:, :3]
        G = orientation_error_jacobian(E, r[:, 3:], s)
        Jr[:, 3:] = G @ J[:, 3:]
        return _weighted_residual(r, Jr, self.w)


def wrap(a: Array) -> Array:
    """Angles wrapped to [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def yaw_reference_near(yaw_ref: Array, yaw0: float) -> Array:
    """The yaw references of a horizon made continuous from node to node and put on the branch
    (a multiple of 2 pi away) nearest the start yaw ``yaw0`` [rad]: the turn the cost asks for is
    the shorter one, and smooth."""
    y = np.unwrap(np.asarray(yaw_ref, dtype=float))
    return y + (yaw0 + wrap_angle(float(y[0] - yaw0)) - y[0])


class BasePoseTracking(CostTerm):
    """Base pose tracking ``0.5 (w_xy |xy - xy_ref|^2 + w_yaw (yaw - yaw_ref)^2)``.

    The yaw residual is not wrapped: a wrapped one is not smooth at pi, and an SLQ warm-started
    across that point can settle on a plan that turns the long way round and, shifted cycle
    after cycle, never begins to turn. The problem puts the yaw reference on the branch nearest
    the start state instead (:func:`yaw_reference_near`)."""

    def __init__(self, position_weight: float = 1.0, yaw_weight: float = 1.0) -> None:
        self.w = np.array([position_weight, position_weight, yaw_weight], dtype=float)

    def _residual(self, ctx: NodeContext) -> Array:
        assert ctx.base_ref is not None
        return ctx.x[:, :3] - ctx.base_ref

    def value(self, ctx: NodeContext) -> Array:
        r = self._residual(ctx)
        return 0.5 * (r * r) @ self.w

    def quadratic(self, ctx: NodeContext) -> Quadratic:
        r = self._residual(ctx)
        B, nx = ctx.x.shape
        grad = np.zeros((B, nx))
        grad[:, :3] = r * self.w
        hess = np.zeros((B, nx, nx))
        hess[:, [0, 1, 2], [0, 1, 2]] = self.w
        return Quadratic(0.5 * (r * r) @ self.w, grad, hess)


class PostureRegularization(CostTerm):
    """Arm posture regularisation ``0.5 sum w_i (theta_i - theta_nominal_i)^2``: it resolves the
    redundancy of the 9-DOF robot for a 6-D task so that the optimum is unique."""

    def __init__(self, nominal: Array, weight: Array) -> None:
        self.nominal = np.asarray(nominal, dtype=float)
        self.w = np.asarray(weight, dtype=float)

    def value(self, ctx: NodeContext) -> Array:
        r = ctx.x - self.nominal
        return 0.5 * (r * r) @ self.w

    def quadratic(self, ctx: NodeContext) -> Quadratic:
        r = ctx.x - self.nominal
        B, nx = ctx.x.shape
        hess = np.zeros((B, nx, nx))
        idx = np.arange(nx)
        hess[:, idx, idx] = self.w
        return Quadratic(0.5 * (r * r) @ self.w, r * self.w, hess)


class InputRegularization(CostTerm):
    """Control effort ``0.5 u' R u`` with diagonal R (eq. 3.7; the thesis uses R = I)."""

    variable: Variable = "input"

    def __init__(self, r_diag: Array) -> None:
        self.r = np.asarray(r_diag, dtype=float)

    def value(self, ctx: NodeContext) -> Array:
        return 0.5 * (ctx.u * ctx.u) @ self.r

    def quadratic(self, ctx: NodeContext) -> Quadratic:
        B, nu = ctx.u.shape
        hess = np.zeros((B, nu, nu))
        idx = np.arange(nu)
        hess[:, idx, idx] = self.r
        return Quadratic(0.5 * (ctx.u * ctx.u) @ self.r, ctx.u * self.r, hess)
