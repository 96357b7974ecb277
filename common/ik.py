"""Whole-body inverse kinematics: Baillieul's extended Jacobian and damped least squares.

The base and the arm move together: q = (x, y, yaw, theta_1..theta_6) has n = 9 joints for an
m = 6 pose task, so the chain is redundant with a 3-dimensional null space.

``extended_jacobian`` (thesis eq. 2.9-2.14): the SVD ``J = U S V'`` gives the null-space basis
``eta_i`` (rows of V' whose singular values are zero). A null-space cost g(q) is minimised on the
self-motion manifold when ``Xi_i = dg/dq . eta_i = 0``. The extended system

    [ J        ] dq = [ e   ]
    [ dXi / dq ]      [ -Xi ]

is square (9 x 9) and solved with a damped inverse. Because the extra conditions pin the
redundancy, the solution is a function of the end-effector pose: following a closed end-effector
loop brings the joints back to where they started. ``dls`` only solves ``J dq = e``; the null-space
motion it picks depends on the path, so it drifts round a loop.

Neither method raises on an unreachable target or loops forever: they stop after ``max_iters`` or
when progress stalls and return ``converged=False`` with the residual.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import InvalidInputError
from common.robot import RobotModel
from common.se3 import check_se3, pose_error, wrap_angle

Array = NDArray[np.float64]
Method = Literal["extended_jacobian", "dls"]
METHODS: tuple[str, ...] = ("extended_jacobian", "dls")


class IkResult(NamedTuple):
    q: Array
    converged: bool
    position_error_m: float
    rotation_error_rad: float
    iterations: int


# --- null-space costs g(q) ---------------------------------------------------------------


class NullSpaceCost(Protocol):
    """A scalar cost of the configuration, minimised in the Jacobian's null space."""

    def value(self, robot: RobotModel, q: Array) -> float: ...

    def gradient(self, robot: RobotModel, q: Array) -> Array: ...


def _arm_mask(robot: RobotModel) -> NDArray[np.bool_]:
    lim = robot.limits
    return np.isfinite(lim.lower) & np.isfinite(lim.upper)


@dataclass(frozen=True)
class JointCentering:
    """``g = 1/2 sum_i ((q_i - mid_i) / half_range_i)^2`` over the joints with finite limits."""

    def value(self, robot: RobotModel, q: Array) -> float:
        mask = _arm_mask(robot)
        mid = (robot.limits.lower[mask] + robot.limits.upper[mask]) / 2
        half = (robot.limits.upper[mask] - robot.limits.lower[mask]) / 2
        return float(0.5 * np.sum(((q[mask] - mid) / half) ** 2))

    def gradient(self, robot: RobotModel, q: Array) -> Array:
        mask = _arm_mask(robot)
        g = np.zeros_like(q)
        mid = (robot.limits.lower[mask] + robot.limits.upper[mask]) / 2
        half = (robot.limits.upper[mask] - robot.limits.lower[mask]) / 2
        g[mask] = (q[mask] - mid) / half**2
        return g


@dataclass(frozen=True)
class BaseNearPoint:
    """``g = 1/2 ||(x, y) - point||^2 + 1/2 yaw_weight wrap(yaw - yaw_ref)^2``: keep the base
    near a point of the floor [m] and, if ``yaw_weight > 0``, near a heading [rad]. The
    heading's error is wrapped to (-pi, pi]: a base yaw a turn away from ``yaw_ref`` is at it
    (unwrapped, the solver would turn the base a whole turn, winding the arm with it)."""

    point_xy: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    yaw_weight: float = 0.0

    def value(self, robot: RobotModel, q: Array) -> float:
        d = q[:2] - np.asarray(self.point_xy)
        return float(0.5 * d @ d + 0.5 * self.yaw_weight * wrap_angle(q[2] - self.yaw) ** 2)

    def gradient(self, robot: RobotModel, q: Array) -> Array:
        g = np.zeros_like(q)
        g[:2] = q[:2] - np.asarray(self.point_xy)
        g[2] = self.yaw_weight * wrap_angle(q[2] - self.yaw)
        return g


@dataclass(frozen=True)
class Manipulability:
    """``g = -sqrt(det(J J'))`` of ``frame`` (Yoshikawa's measure, maximised). The gradient is by
    central differences."""

    frame: str | None = None
    step: float = 1e-6

    def value(self, robot: RobotModel, q: Array) -> float:
        J = robot.jacobian(q, self.frame)
        return -math.sqrt(max(float(np.linalg.det(J @ J.T)), 0.0))

    def gradient(self, robot: RobotModel, q: Array) -> Array:
        g = np.zeros_like(q)
        for i in range(q.size):
            dq = np.zeros_like(q)
            dq[i] = self.step
            g[i] = (self.value(robot, q + dq) - self.value(robot, q - dq)) / (2 * self.step)
        return g


@dataclass(frozen=True)
class WeightedSum:
    """A weighted sum of null-space costs."""

    terms: tuple[tuple[NullSpaceCost, float], ...]

    def value(self, robot: RobotModel, q: Array) -> float:
        return float(sum(w * c.value(robot, q) for c, w in self.terms))

    def gradient(self, robot: RobotModel, q: Array) -> Array:
        return np.sum([w * c.gradient(robot, q) for c, w in self.terms], axis=0)


BASE_WEIGHT = 3.0
BASE_YAW_WEIGHT = 1.0


def default_null_cost(q0: Array) -> NullSpaceCost:
    """Joint centring plus a pull of the base towards where it started (position and heading)."""
    base = BaseNearPoint((float(q0[0]), float(q0[1])), float(q0[2]), yaw_weight=BASE_YAW_WEIGHT)
    return WeightedSum(((JointCentering(), 1.0), (base, BASE_WEIGHT)))


# --- solver -------------------------------------------------------------------------------


@dataclass
class IkOptions:
    """Tolerances and step control. Units: m, rad.

    ``tol_m`` / ``tol_rad`` decide ``converged``; the iteration goes on to ``polish`` times
    tighter (and, for the extended Jacobian, to ``|Xi| <= tol_xi``) while it makes progress."""

    tol_m: float = 1e-4
    tol_rad: float = 1e-3
    polish: float = 1e-3
    tol_xi: float = 1e-9
    max_iters: int = 400
    max_step_rad: float = 0.4
    max_step_m: float = 0.5
    damping: float = 1e-4
    fd_step: float = 1e-6
    stall_iters: int = 25
    pose_weight: float = 100.0
    tol_projected_gradient: float = 1e-3
    restarts: int = 4
    seed: int = 0
    rotation_weight: float = 1.0


def _null_basis(J: Array, nq: int) -> Array:
    """(nq, nq - 6) orthonormal basis of ker J from the SVD (eq. 2.9)."""
    _, _, Vt = np.linalg.svd(J)
    return Vt[J.shape[0] :].T.copy() if Vt.shape[0] >= nq else Vt[6:].T.copy()


def _align(basis: Array, reference: Array) -> Array:
    """Rotate ``basis`` inside its span to best match ``reference`` (orthogonal Procrustes), so
    that finite differences of Xi see a smooth basis."""
    U, _, Vt = np.linalg.svd(basis.T @ reference)
    return basis @ (U @ Vt)


class _Problem:
    def __init__(
        self,
        robot: RobotModel,
        target: Array,
        frame: str | None,
        cost: NullSpaceCost,
        opts: IkOptions,
    ) -> None:
        self.robot, self.target, self.frame, self.cost, self.opts = robot, target, frame, cost, opts
        self.w = np.array([1.0, 1.0, 1.0] + [opts.rotation_weight] * 3)

    def error(self, q: Array) -> Array:
        return pose_error(self.robot.fk(q, self.frame), self.target)

    def xi(self, q: Array, reference: Array | None = None) -> tuple[Array, Array]:
        """Xi = eta' grad g and the basis used."""
        eta = _null_basis(self.robot.jacobian(q, self.frame), self.robot.nq)
        if reference is not None:
            eta = _align(eta, reference)
        return eta.T @ self.cost.gradient(self.robot, q), eta

    def xi_jacobian(self, q: Array, eta: Array, xi0: Array) -> Array:
        h = self.opts.fd_step
        D = np.empty((eta.shape[1], q.size))
        for i in range(q.size):
            dq = np.zeros_like(q)
            dq[i] = h
            D[:, i] = (self.xi(q + dq, eta)[0] - xi0) / h
        return D

    def merit(self, e: Array, xi: Array | None) -> float:
        m = float(np.sum((self.w * e) ** 2))
        return m if xi is None else self.opts.pose_weight * m + float(xi @ xi)


def _damped_solve(A: Array, b: Array, damping: float) -> Array:
    """``A' (A A' + lambda^2 I)^-1 b``."""
    AAt = A @ A.T
    return A.T @ np.linalg.solve(AAt + (damping**2) * np.eye(AAt.shape[0]), b)


def _active_set_step(
    robot: RobotModel,
    q: Array,
    A: Array,
    b: Array,
    damping: float,
    lower: tuple[Array, Array] | Array | None,
) -> Array:
    """Damped solve of ``A dq = b`` with the joints that sit on a limit and would be pushed past
    it taken out (their columns zeroed), re-solved until no such joint is left.

    ``lower`` is the second priority, solved in the null space of A: either a task
    ``(D, r)`` with ``D dq = r``, or a joint-space direction to project."""
    free = np.ones(q.size, dtype=bool)
    lo, hi = robot.limits.lower, robot.limits.upper
    dq = np.zeros_like(q)
    for _ in range(q.size):
        Af = A * free[None, :]
        dq = _damped_solve(Af, b, damping)
        if lower is not None:
            P = np.eye(q.size) - np.linalg.pinv(Af, rcond=1e-9) @ Af
            if isinstance(lower, tuple):
                D, r = lower
                DP = (D * free[None, :]) @ P
                dq = dq + P @ (np.linalg.pinv(DP, rcond=1e-9) @ (r - D @ (dq * free)))
            else:
                dq = dq + 0.5 * (P @ (lower * free))
        blocked = free & (((q <= lo + 1e-9) & (dq < 0)) | ((q >= hi - 1e-9) & (dq > 0)))
        if not np.any(blocked):
            break
        free &= ~blocked
    return dq * free


def _limit_step(robot: RobotModel, dq: Array, opts: IkOptions, factor: float = 1.0) -> Array:
    scale = 1.0
    lin = float(np.max(np.abs(dq[:2]))) if robot.nq >= 2 else 0.0
    ang = float(np.max(np.abs(dq[2:]))) if robot.nq > 2 else 0.0
    if lin > opts.max_step_m * factor:
        scale = min(scale, opts.max_step_m * factor / lin)
    if ang > opts.max_step_rad * factor:
        scale = min(scale, opts.max_step_rad * factor / ang)
    return dq * scale


def _pose_within(e: Array, opts: IkOptions) -> bool:
    return bool(np.linalg.norm(e[:3]) <= opts.tol_m and np.linalg.norm(e[3:]) <= opts.tol_rad)


def _descend(
    prob: _Problem, q: Array, *, extended_step: bool, secondary: bool, budget: int
) -> tuple[Array, Array, int]:
    """Damped Newton iterations with a backtracking line search, until the tolerances are met,
    progress stalls or ``budget`` iterations are spent. Returns (q, pose error, iterations).

    ``extended_step``: steps of the extended system, merit ``w |e|^2 + |Xi|^2``.
    ``secondary``: pose steps plus the null-space cost's projected gradient, merit
    ``w |e|^2 + g(q)``; it stops once the projected gradient ``|Xi|`` is small.
    Otherwise: pose steps, merit ``|e|^2``."""
    robot, opts = prob.robot, prob.opts

    def merit_of(q_: Array, e_: Array, xi_: Array | None) -> float:
        pose = float(np.sum((prob.w * e_) ** 2))
        if extended_step:
            assert xi_ is not None
            return opts.pose_weight * pose + float(xi_ @ xi_)
        if secondary:
            return opts.pose_weight * pose + prob.cost.value(robot, q_)
        return pose

    e = prob.error(q)
    xi, eta = prob.xi(q) if extended_step else (None, None)
    merit = merit_of(q, e, xi)
    history: list[float] = [merit]
    it = 0
    while it < budget:
        pose_ok = (
            np.linalg.norm(e[:3]) <= opts.tol_m * opts.polish
            and np.linalg.norm(e[3:]) <= opts.tol_rad * opts.polish
        )
        if pose_ok and not extended_step and not secondary:
            break
        if pose_ok and extended_step and xi is not None and np.linalg.norm(xi) <= opts.tol_xi:
            break
        if pose_ok and secondary and np.linalg.norm(prob.xi(q)[0]) <= opts.tol_projected_gradient:
            break
        it += 1
        J = prob.robot.jacobian(q, prob.frame)
        A, b = J * prob.w[:, None], prob.w * e
        if extended_step:
            assert xi is not None and eta is not None
            lower: tuple[Array, Array] | Array | None = (prob.xi_jacobian(q, eta, xi), -xi)
            damping = opts.damping
        else:
            lower = -prob.cost.gradient(robot, q) if secondary else None
            damping = max(opts.damping, 0.05 * min(1.0, float(np.linalg.norm(e))))
        dq = _active_set_step(robot, q, A, b, damping, lower)
        dq = _limit_step(robot, dq, opts, 0.25 if extended_step else 1.0)
        alpha, accepted = 1.0, False
        for _ in range(14):
            q_try = robot.clamp(q + alpha * dq)
            e_try = prob.error(q_try)
            xi_try, eta_try = prob.xi(q_try, eta) if extended_step else (None, None)
            m_try = merit_of(q_try, e_try, xi_try)
            if m_try < merit:
                q, e, xi, eta, merit, accepted = q_try, e_try, xi_try, eta_try, m_try, True
                break
            alpha *= 0.5
        if not accepted:
            break
        history.append(merit)
        # Stalled: under 1 % progress over the last stall_iters iterations (a crawl along a
        # joint limit, or a local minimum).
        if len(history) > opts.stall_iters and (
            history[-opts.stall_iters - 1] - merit < 0.01 * abs(history[-opts.stall_iters - 1])
        ):
            break
    return q, e, it


def solve_ik(
    robot: RobotModel,
    target: ArrayLike,
    q0: ArrayLike,
    method: Method | str = "extended_jacobian",
    *,
    frame: str | None = None,
    null_cost: NullSpaceCost | None = None,
    options: IkOptions | None = None,
) -> IkResult:
    """Whole-body IK of ``frame`` (default: the tool frame) to ``target`` (a (4, 4) pose).

    Args:
        method: ``"extended_jacobian"`` (default) or ``"dls"``.
        null_cost: g(q) for the extended Jacobian (default: joint centring plus a light pull of
            the base towards ``q0``).
    Returns:
        IkResult; ``converged`` is True when the pose is within ``options.tol_m`` and
        ``options.tol_rad``. Joint limits are respected by every iterate.
    """
    if method not in METHODS:
        raise InvalidInputError(f"unknown IK method {method!r}; use one of {list(METHODS)}")
    T = check_se3(target, "IK target")
    q = robot.clamp(robot.check_q(q0).copy())
    opts = options or IkOptions()
    extended = method == "extended_jacobian" and robot.nq > 6
    cost = null_cost or default_null_cost(q)
    prob = _Problem(robot, T, frame, cost, opts)

    # Stage 1: the pose, by damped least squares (for the extended Jacobian, with the cost's
    # gradient projected into ker J). Stage 2 (extended Jacobian): Newton on the square extended
    # system (eq. 2.13) from there, which slides along the self-motion manifold to Xi = 0.
    q_start = q
    q, e, it = _descend(prob, q, extended_step=False, secondary=extended, budget=opts.max_iters)
    # A joint limit can hold the pose stage in a local minimum. Restart from the same base pose
    # with other arm postures (a fixed, seeded sequence, so results are repeatable).
    rng = np.random.default_rng(opts.seed)
    for _ in range(opts.restarts):
        if _pose_within(e, opts) or it >= opts.max_iters:
            break
        q_r = q_start.copy()
        mask = _arm_mask(robot)
        q_r[mask] = rng.uniform(robot.limits.lower[mask], robot.limits.upper[mask]) * 0.7
        q_r2, e_r, it_r = _descend(
            prob, q_r, extended_step=False, secondary=extended, budget=opts.max_iters - it
        )
        it += it_r
        if np.linalg.norm(prob.w * e_r) < np.linalg.norm(prob.w * e):
            q, e = q_r2, e_r
    if extended:
        q2, e2, it2 = _descend(
            prob, q, extended_step=True, secondary=False, budget=opts.max_iters - it
        )
        it += it2
        if float(np.linalg.norm(prob.w * e2)) <= max(
            float(np.linalg.norm(prob.w * e)), opts.tol_m * opts.polish
        ):
            q, e = q2, e2
    pos_err = float(np.linalg.norm(e[:3]))
    rot_err = float(np.linalg.norm(e[3:]))
    converged = pos_err <= opts.tol_m and rot_err <= opts.tol_rad
    return IkResult(q, bool(converged), pos_err, rot_err, it)


def follow_path(
    robot: RobotModel,
    q0: ArrayLike,
    targets: Sequence[ArrayLike],
    method: Method | str = "extended_jacobian",
    *,
    frame: str | None = None,
    null_cost: NullSpaceCost | None = None,
    options: IkOptions | None = None,
) -> Array:
    """Resolved-rate IK along a sequence of poses: row i is the configuration for ``targets[i]``,
    each solved from the previous one. Shape ``(len(targets), nq)``."""
    if len(targets) == 0:
        raise InvalidInputError("follow_path needs at least one target pose")
    q = robot.check_q(q0).copy()
    cost = null_cost or default_null_cost(q)
    out = np.empty((len(targets), robot.nq))
    for i, T in enumerate(targets):
        res = solve_ik(robot, T, q, method, frame=frame, null_cost=cost, options=options)
        q = res.q
        out[i] = q
    return out
