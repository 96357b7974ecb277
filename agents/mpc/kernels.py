"""Compiled loops of the MPC: the two recursions over the horizon, and the per-node kernels
that numpy would split into dozens of small-array calls.

Most of an SLQ iteration (costs, box and input limits, self-collision, dynamics Jacobians) is
evaluated for all nodes at once with numpy. What is left here is written as plain loops and
compiled with numba (cached on disk after the first compilation):

* :func:`riccati`, the backward pass of :mod:`agents.mpc.solver` on the quadratic model
  ``(A, B, lx, lxx, lu, luu)``, sequential over the nodes::

      Qxx = lxx + A' Vxx A    Qux = B' Vxx A    Quu = luu + B' Vxx B + reg I
      Qx  = lx + A' vx        Qu  = lu + B' vx
      [K | k] = -Quu^-1 [Qux | Qu]        (Cholesky: Quu must be positive definite)
      Vxx <- Qxx + Qux' K    vx <- Qx + Qux' k    dV <- dV + Qu' k

* :func:`rollout_policy`, ``u = U + alpha k + K (x - X)`` rolled out on the kinematic model of
  :mod:`agents.mpc.dynamics` (planar velocity rotated by the mid-step yaw), sequential too;
* :func:`arm_kinematics`, the chain of :class:`agents.mpc.kinematics.HorizonKinematics` (six
  revolute joints about their local z) at every node: frames, sphere centres, EE pose and
  Jacobian;
* :func:`barrier`, the relaxed log barrier of :mod:`agents.mpc.constraints` element-wise;
* :func:`sphere_clearance_quadratic`, the moving-obstacle clearance: every (node, robot sphere,
  obstacle) triple, the barrier of the active ones, its gradient ``n' J_sphere`` and
  Gauss-Newton Hessian accumulated per node;
* :func:`self_collision_quadratic`, the self-collision clearance likewise (arm spheres against
  the base's boxes, wrist and gripper against the arm's base);
* :func:`static_clearance_quadratic`, the clearance from the site's static obstacles on the
  site map's distance field (:func:`field_lookup`: bilinear distance and gradient), for the
  base's footprint points and the arm's spheres.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@numba.njit(cache=True, nogil=True)
def riccati(
    A: Array,
    B: Array,
    lx: Array,
    lxx: Array,
    lu: Array,
    luu: Array,
    reg: float,
    gains: Array,
) -> tuple[bool, float]:
    """Fill ``gains`` (N, nu, nx + 1) with ``[K | k]`` of every node; return whether every Quu
    was positive definite and every value finite, and the expected full-step decrease
    ``sum Qu' k`` (<= 0)."""
    N, nx, nu = B.shape
    Vxx = lxx[N].copy()
    vx = lx[N].copy()
    dV = 0.0
    Qxx = np.empty((nx, nx))
    Qux = np.empty((nu, nx))
    Quu = np.empty((nu, nu))
    Qx = np.empty(nx)
    Qu = np.empty(nu)
    Lc = np.empty((nu, nu))  # Cholesky factor of Quu (lower)
    Y = np.empty((nu, nx + 1))  # Lc^-1 [Qux | Qu]
    AV = np.empty((nx, nx))  # A' Vxx
    BV = np.empty((nu, nx))  # B' Vxx
    for k in range(N - 1, -1, -1):
        Ak = A[k]
        Bk = B[k]
        # The Jacobians are sparse (identity plus the base's yaw coupling, dt on the arm
        # integrators): every product skips their zero entries.
        AV[:] = 0.0
        BV[:] = 0.0
        Qx[:] = lx[k]
        Qu[:] = lu[k]
        for m in range(nx):
            for i in range(nx):
                a = Ak[m, i]
                if a != 0.0:
                    Qx[i] += a * vx[m]
                    for j in range(nx):
                        AV[i, j] += a * Vxx[m, j]
            for i in range(nu):
                b = Bk[m, i]
                if b != 0.0:
                    Qu[i] += b * vx[m]
                    for j in range(nx):
                        BV[i, j] += b * Vxx[m, j]
        Qxx[:] = lxx[k]
        Qux[:] = 0.0
        Quu[:] = luu[k]
        for m in range(nx):
            for j in range(nx):
                a = Ak[m, j]
                if a != 0.0:
                    for i in range(nx):
                        Qxx[i, j] += AV[i, m] * a
                    for i in range(nu):
                        Qux[i, j] += BV[i, m] * a
            for j in range(nu):
                b = Bk[m, j]
                if b != 0.0:
                    for i in range(nu):
                        Quu[i, j] += BV[i, m] * b
        for i in range(nu):
            Quu[i, i] += reg
        # Cholesky Quu = Lc Lc'.
        for j in range(nu):
            s = Quu[j, j]
            for m in range(j):
                s -= Lc[j, m] * Lc[j, m]
            if not (s > 0.0):  # also catches NaN
                return False, 0.0
            d = math.sqrt(s)
            Lc[j, j] = d
            for i in range(j + 1, nu):
                s = Quu[i, j]
                for m in range(j):
                    s -= Lc[i, m] * Lc[j, m]
                Lc[i, j] = s / d
        # Y = Lc^-1 [Qux | Qu] (forward substitution), so that [Qux | Qu]' Quu^-1 [Qux | Qu] = Y'Y.
        for c in range(nx + 1):
            for i in range(nu):
                s = Qux[i, c] if c < nx else Qu[i]
                for m in range(i):
                    s -= Lc[i, m] * Y[m, c]
                Y[i, c] = s / Lc[i, i]
        # V <- Q_zz - Y'Y (symmetric by construction).
        for i in range(nx):
            for j in range(i, nx):
                acc = Qxx[i, j]
                for m in range(nu):
                    acc -= Y[m, i] * Y[m, j]
                Vxx[i, j] = acc
                Vxx[j, i] = acc
            acc = Qx[i]
            for m in range(nu):
                acc -= Y[m, i] * Y[m, nx]
            vx[i] = acc
        for m in range(nu):
            dV -= Y[m, nx] * Y[m, nx]
        # [K | k] = -Lc'^-1 Y (backward substitution).
        for c in range(nx + 1):
            for i in range(nu - 1, -1, -1):
                s = Y[i, c]
                for m in range(i + 1, nu):
                    s -= Lc[m, i] * gains[k, m, c]
                gains[k, i, c] = s / Lc[i, i]
        for i in range(nu):
            for c in range(nx + 1):
                gains[k, i, c] = -gains[k, i, c]
    for i in range(nx):
        if not math.isfinite(vx[i]):
            return False, 0.0
    return math.isfinite(dV), dV


@numba.njit(cache=True, nogil=True)
def rollout_policy(
    x0: Array,
    X: Array,
    U: Array,
    gains: Array,
    alpha: float,
    dt: float,
    omni: bool,
    nb: int,
    Xn: Array,
    Un: Array,
) -> None:
    """Fill ``Xn`` (N + 1, nx) and ``Un`` (N, nu) with the rollout of
    ``u = U + alpha k + K (x - X)`` from ``x0``."""
    N, nu = U.shape
    nx = X.shape[1]
    wi = nb - 1
    half = 0.5 * dt
    dx = np.empty(nx)
    for i in range(nx):
        Xn[0, i] = x0[i]
    for k in range(N):
        for i in range(nx):
            dx[i] = Xn[k, i] - X[k, i]
        for m in range(nu):
            acc = U[k, m] + alpha * gains[k, m, nx]
            for i in range(nx):
                acc += gains[k, m, i] * dx[i]
            Un[k, m] = acc
        ym = Xn[k, 2] + half * Un[k, wi]
        c = math.cos(ym)
        s = math.sin(ym)
        if omni:
            Xn[k + 1, 0] = Xn[k, 0] + dt * (c * Un[k, 0] - s * Un[k, 1])
            Xn[k + 1, 1] = Xn[k, 1] + dt * (s * Un[k, 0] + c * Un[k, 1])
        else:
            Xn[k + 1, 0] = Xn[k, 0] + dt * c * Un[k, 0]
            Xn[k + 1, 1] = Xn[k, 1] + dt * s * Un[k, 0]
        Xn[k + 1, 2] = Xn[k, 2] + dt * Un[k, wi]
        for i in range(3, nx):
            Xn[k + 1, i] = Xn[k, i] + dt * Un[k, nb + i - 3]


@numba.njit(cache=True, nogil=True)
def arm_kinematics(
    Q: Array,
    R_mount: Array,
    p_mount: Array,
    R_joint: Array,
    p_joint: Array,
    R_tool: Array,
    p_tool: Array,
    sphere_frame: NDArray[np.int64],
    sphere_centre: Array,
    jacobians: bool,
    ee_p: Array,
    ee_rot: Array,
    ee_jac: Array,
    sphere_p: Array,
    sphere_p_base: Array,
    joint_z: Array,
    joint_o: Array,
) -> None:
    """Kinematics of B configurations ``Q`` (B, 9), written into the output arrays (shapes as in
    :class:`agents.mpc.kinematics.KinematicsData`; ``ee_jac`` only with ``jacobians``).

    Frames (as the sphere frame indices): 0 base_link, 1 arm base (the mount), 1 + i the child
    of arm joint i (i = 1..6, about its local z after the fixed ``R_joint, p_joint``), 8 tool.
    """
    B = Q.shape[0]
    S = sphere_frame.shape[0]
    Rf = np.empty((9, 3, 3))
    pf = np.empty((9, 3))
    Rf[0] = 0.0
    for i in range(3):
        Rf[0, i, i] = 1.0
        pf[0, i] = 0.0
    T = np.empty((3, 3))
    for b in range(B):
        R = Rf[1]
        R[:] = R_mount
        pf[1] = p_mount
        for i in range(6):
            ct = math.cos(Q[b, 3 + i])
            st = math.sin(Q[b, 3 + i])
            Rp = Rf[1 + i]
            pp = pf[1 + i]
            Rn = Rf[2 + i]
            pn = pf[2 + i]
            for r in range(3):
                acc = pp[r]
                for m in range(3):
                    acc += Rp[r, m] * p_joint[i, m]
                pn[r] = acc
                for c in range(3):
                    acc = 0.0
                    for m in range(3):
                        acc += Rp[r, m] * R_joint[i, m, c]
                    T[r, c] = acc
                # (R R_j) Rz(theta): columns x' = c x + s y, y' = -s x + c y, z' = z.
                Rn[r, 0] = ct * T[r, 0] + st * T[r, 1]
                Rn[r, 1] = -st * T[r, 0] + ct * T[r, 1]
                Rn[r, 2] = T[r, 2]
            for r in range(3):
                joint_z[b, i, r] = Rn[r, 2]
                joint_o[b, i, r] = pn[r]
        R7 = Rf[7]
        for r in range(3):
            acc = pf[7, r]
            for m in range(3):
                acc += R7[r, m] * p_tool[m]
            pf[8, r] = acc
            for c in range(3):
                acc = 0.0
                for m in range(3):
                    acc += R7[r, m] * R_tool[m, c]
                Rf[8, r, c] = acc
        cy = math.cos(Q[b, 2])
        sy = math.sin(Q[b, 2])
        for k in range(S):
            f = sphere_frame[k]
            for r in range(3):
                acc = pf[f, r]
                for m in range(3):
                    acc += Rf[f, r, m] * sphere_centre[k, m]
                sphere_p_base[b, k, r] = acc
            px = sphere_p_base[b, k, 0]
            py = sphere_p_base[b, k, 1]
            sphere_p[b, k, 0] = cy * px - sy * py + Q[b, 0]
            sphere_p[b, k, 1] = sy * px + cy * py + Q[b, 1]
            sphere_p[b, k, 2] = sphere_p_base[b, k, 2]
        for c in range(3):
            ee_rot[b, 0, c] = cy * Rf[8, 0, c] - sy * Rf[8, 1, c]
            ee_rot[b, 1, c] = sy * Rf[8, 0, c] + cy * Rf[8, 1, c]
            ee_rot[b, 2, c] = Rf[8, 2, c]
        rx = cy * pf[8, 0] - sy * pf[8, 1]
        ry = sy * pf[8, 0] + cy * pf[8, 1]
        ee_p[b, 0] = rx + Q[b, 0]
        ee_p[b, 1] = ry + Q[b, 1]
        ee_p[b, 2] = pf[8, 2]
        if not jacobians:
            continue
        J = ee_jac[b]
        J[:] = 0.0
        J[0, 0] = 1.0
        J[1, 1] = 1.0
        J[0, 2] = -ry
        J[1, 2] = rx
        J[5, 2] = 1.0
        for i in range(6):
            zx, zy, zz = joint_z[b, i, 0], joint_z[b, i, 1], joint_z[b, i, 2]
            dx = pf[8, 0] - joint_o[b, i, 0]
            dy = pf[8, 1] - joint_o[b, i, 1]
            dz = pf[8, 2] - joint_o[b, i, 2]
            lx = zy * dz - zz * dy
            ly = zz * dx - zx * dz
            lz = zx * dy - zy * dx
            J[0, 3 + i] = cy * lx - sy * ly
            J[1, 3 + i] = sy * lx + cy * ly
            J[2, 3 + i] = lz
            J[3, 3 + i] = cy * zx - sy * zy
            J[4, 3 + i] = sy * zx + cy * zy
            J[5, 3 + i] = zz


@numba.njit(cache=True, nogil=True, inline="always")
def _barrier1(h: float, mu: float, delta: float, activation: float) -> tuple[float, float, float]:
    """Relaxed log barrier of one value (see :class:`agents.mpc.constraints.RelaxedBarrier`)."""
    if h >= activation:
        return 0.0, 0.0, 0.0
    if h > delta:
        val = -mu * math.log(h)
        d1 = -mu / h
        d2 = mu / (h * h)
    else:
        z = (h - 2.0 * delta) / delta
        val = mu * (0.5 * z * z - 0.5 - math.log(delta))
        d1 = mu * z / delta
        d2 = mu / (delta * delta)
    if activation < math.inf:
        da = -mu / activation
        val -= -mu * math.log(activation) + da * (h - activation)
        d1 -= da
    return val, d1, d2


@numba.njit(cache=True, nogil=True)
def barrier(
    h: Array, mu: float, delta: float, activation: float, val: Array, d1: Array, d2: Array
) -> None:
    """Value and first and second derivatives of the barrier at every entry of ``h`` (1-D; the
    outputs have its length)."""
    for i in range(h.shape[0]):
        val[i], d1[i], d2[i] = _barrier1(h[i], mu, delta, activation)


@numba.njit(cache=True, nogil=True, inline="always")
def _arm_row(
    joint_z: Array,
    joint_o: Array,
    b: int,
    p: Array,
    n: Array,
    n_joints: int,
    sign: float,
    g: Array,
) -> None:
    """``g[3 + j] += sign * n . (z_j x (p - o_j))`` for the arm joints that move a point ``p``
    (base_link axes) at node ``b``."""
    for j in range(n_joints):
        zx, zy, zz = joint_z[b, j, 0], joint_z[b, j, 1], joint_z[b, j, 2]
        ex = p[0] - joint_o[b, j, 0]
        ey = p[1] - joint_o[b, j, 1]
        ez = p[2] - joint_o[b, j, 2]
        g[3 + j] += sign * (
            n[0] * (zy * ez - zz * ey) + n[1] * (zz * ex - zx * ez) + n[2] * (zx * ey - zy * ex)
        )


@numba.njit(cache=True, nogil=True, inline="always")
def _accumulate(
    b: int,
    v: float,
    p1: float,
    p2: float,
    g: Array,
    quadratic: bool,
    value: Array,
    grad: Array,
    hess: Array,
) -> None:
    value[b] += v
    if not quadratic:
        return
    nq = g.shape[0]
    for i in range(nq):
        gi = g[i]
        if gi == 0.0:
            continue
        grad[b, i] += p1 * gi
        w = p2 * gi
        for j in range(nq):
            hess[b, i, j] += w * g[j]


@numba.njit(cache=True, nogil=True)
def sphere_clearance_quadratic(
    q: Array,
    sphere_p: Array,
    sphere_p_base: Array,
    joint_z: Array,
    joint_o: Array,
    n_joints: NDArray[np.int64],
    radius: Array,
    centres: Array,
    obstacle_radius: Array,
    margin: float,
    mu: float,
    delta: float,
    activation: float,
    quadratic: bool,
    value: Array,
    grad: Array,
    hess: Array,
) -> None:
    """Barrier of ``|p_s - c_o| - r_s - r_o - margin >= 0`` over every node b, robot sphere s
    (world centres ``sphere_p`` (B, S, 3)) and obstacle o (centres ``centres`` (B, O, 3)), summed
    per node into ``value`` (B,), and with ``quadratic`` its gradient (B, nq) and Gauss-Newton
    Hessian (B, nq, nq) with respect to q (zeroed here). ``joint_z``/``joint_o`` (B, 6, 3) may
    have no rows (a robot without an arm)."""
    B, S, _ = sphere_p.shape
    O = centres.shape[1]
    nq = q.shape[1]
    arm = joint_z.shape[0] > 0
    g = np.zeros(nq)
    nb = np.empty(3)
    value[:] = 0.0
    if quadratic:
        grad[:] = 0.0
        hess[:] = 0.0
    for b in range(B):
        cy = math.cos(q[b, 2])
        sy = math.sin(q[b, 2])
        for s in range(S):
            for o in range(O):
                dx = sphere_p[b, s, 0] - centres[b, o, 0]
                dy = sphere_p[b, s, 1] - centres[b, o, 1]
                dz = sphere_p[b, s, 2] - centres[b, o, 2]
                dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                h = dist - radius[s] - obstacle_radius[o] - margin
                if h >= activation:
                    continue
                v, p1, p2 = _barrier1(h, mu, delta, activation)
                if quadratic:
                    if dist > 1e-9:
                        nx_, ny_, nz_ = dx / dist, dy / dist, dz / dist
                    else:
                        nx_, ny_, nz_ = 0.0, 0.0, 1.0
                    g[:] = 0.0
                    g[0] = nx_
                    g[1] = ny_
                    rx = sphere_p[b, s, 0] - q[b, 0]
                    ry = sphere_p[b, s, 1] - q[b, 1]
                    g[2] = -nx_ * ry + ny_ * rx
                    if arm:
                        # n in base_link axes, then n . (z_j x (p - o_j)) for the joints that
                        # move s.
                        nb[0] = cy * nx_ + sy * ny_
                        nb[1] = -sy * nx_ + cy * ny_
                        nb[2] = nz_
                        _arm_row(joint_z, joint_o, b, sphere_p_base[b, s], nb, n_joints[s], 1.0, g)
                _accumulate(b, v, p1, p2, g, quadratic, value, grad, hess)


@numba.njit(cache=True, nogil=True, inline="always")
def _field_at(
    grid: Array,
    x: float,
    y: float,
    ox: float,
    oy: float,
    c0: float,
    s0: float,
    inv_res: float,
) -> tuple[float, float, float]:
    """The static field (:class:`agents.mpc.obstacles.StaticField`, ``grid`` (rows, cols, 3):
    distance, its derivatives along the map's y and x) at site point (x, y): its distance and
    gradient (site axes), bilinear between cell centres; infinite distance and a zero gradient
    off the map (or within half a cell of its edge)."""
    dx = x - ox
    dy = y - oy
    u = (c0 * dx + s0 * dy) * inv_res - 0.5
    v = (-s0 * dx + c0 * dy) * inv_res - 0.5
    rows = grid.shape[0]
    cols = grid.shape[1]
    if not (0.0 <= u < cols - 1 and 0.0 <= v < rows - 1):
        return math.inf, 0.0, 0.0
    j = int(u)
    i = int(v)
    fu = u - j
    fv = v - i
    w00 = (1.0 - fu) * (1.0 - fv)
    w01 = fu * (1.0 - fv)
    w10 = (1.0 - fu) * fv
    w11 = fu * fv
    d = w00 * grid[i, j, 0] + w01 * grid[i, j + 1, 0] + w10 * grid[i + 1, j, 0]
    d += w11 * grid[i + 1, j + 1, 0]
    gv = w00 * grid[i, j, 1] + w01 * grid[i, j + 1, 1] + w10 * grid[i + 1, j, 1]
    gv += w11 * grid[i + 1, j + 1, 1]
    gu = w00 * grid[i, j, 2] + w01 * grid[i, j + 1, 2] + w10 * grid[i + 1, j, 2]
    gu += w11 * grid[i + 1, j + 1, 2]
    return d, c0 * gu - s0 * gv, s0 * gu + c0 * gv


@numba.njit(cache=True, nogil=True)
def field_lookup(
    xy: Array,
    grid: Array,
    ox: float,
    oy: float,
    c0: float,
    s0: float,
    inv_res: float,
    out: Array,
    grad: Array,
) -> None:
    """:func:`_field_at` at every site point of ``xy`` (N, 2): distances into ``out`` (N,) and
    gradients into ``grad`` (N, 2)."""
    for k in range(xy.shape[0]):
        d, gx, gy = _field_at(grid, xy[k, 0], xy[k, 1], ox, oy, c0, s0, inv_res)
        out[k] = d
        grad[k, 0] = gx
        grad[k, 1] = gy


@numba.njit(cache=True, nogil=True)
def static_clearance_quadratic(
    q: Array,
    sphere_p: Array,
    sphere_p_base: Array,
    joint_z: Array,
    joint_o: Array,
    n_joints: NDArray[np.int64],
    radius: Array,
    arm: NDArray[np.int64],
    base_points: Array,
    base_point_radius: float,
    grid: Array,
    ox: float,
    oy: float,
    c0: float,
    s0: float,
    inv_res: float,
    margin: float,
    mu: float,
    delta: float,
    activation: float,
    quadratic: bool,
    value: Array,
    grad: Array,
    hess: Array,
) -> int:
    """Barrier of the static clearance ``d(p) - r - margin >= 0`` on the site's distance field
    ``d`` (:func:`_field_at`) over every node b: for the base's footprint points
    ``base_points`` (P, 2) in base_link, each with ``base_point_radius``, and for the arm
    spheres ``arm`` (world centres ``sphere_p`` (B, S, 3), in the plane), summed per node into
    ``value`` (B,), and with ``quadratic`` its gradient (B, nq) and Gauss-Newton Hessian
    (B, nq, nq) with respect to q (zeroed here). The field changes by at most the distance
    moved, so a point farther from the base centre's value than the activation distance needs
    no lookup (the same answer, most points skipped away from obstacles). Returns how many
    entries were active."""
    B = q.shape[0]
    nq = q.shape[1]
    has_arm = joint_z.shape[0] > 0
    g = np.zeros(nq)
    nb = np.empty(3)
    value[:] = 0.0
    if quadratic:
        grad[:] = 0.0
        hess[:] = 0.0
    reach = 0.0
    for k in range(base_points.shape[0]):
        reach = max(reach, math.hypot(base_points[k, 0], base_points[k, 1]))
    skip_base = reach + base_point_radius + margin + activation
    active = 0
    for b in range(B):
        bx = q[b, 0]
        by = q[b, 1]
        cy = math.cos(q[b, 2])
        sy = math.sin(q[b, 2])
        d0, _, _ = _field_at(grid, bx, by, ox, oy, c0, s0, inv_res)
        if d0 <= skip_base:
            for k in range(base_points.shape[0]):
                lx = base_points[k, 0]
                ly = base_points[k, 1]
                rx = cy * lx - sy * ly
                ry = sy * lx + cy * ly
                d, gx, gy = _field_at(grid, bx + rx, by + ry, ox, oy, c0, s0, inv_res)
                h = d - base_point_radius - margin
                if h >= activation:
                    continue
                active += 1
                v, p1, p2 = _barrier1(h, mu, delta, activation)
                if quadratic:
                    g[:] = 0.0
                    g[0] = gx
                    g[1] = gy
                    g[2] = -gx * ry + gy * rx
                _accumulate(b, v, p1, p2, g, quadratic, value, grad, hess)
        if not has_arm:
            continue
        for ai in range(arm.shape[0]):
            s = arm[ai]
            px = sphere_p[b, s, 0]
            py = sphere_p[b, s, 1]
            if d0 - math.hypot(px - bx, py - by) - radius[s] - margin >= activation:
                continue
            d, gx, gy = _field_at(grid, px, py, ox, oy, c0, s0, inv_res)
            h = d - radius[s] - margin
            if h >= activation:
                continue
            active += 1
            v, p1, p2 = _barrier1(h, mu, delta, activation)
            if quadratic:
                g[:] = 0.0
                g[0] = gx
                g[1] = gy
                g[2] = -gx * (py - by) + gy * (px - bx)
                nb[0] = cy * gx + sy * gy
                nb[1] = -sy * gx + cy * gy
                nb[2] = 0.0
                _arm_row(joint_z, joint_o, b, sphere_p_base[b, s], nb, n_joints[s], 1.0, g)
            _accumulate(b, v, p1, p2, g, quadratic, value, grad, hess)
    return active


@numba.njit(cache=True, nogil=True)
def self_collision_quadratic(
    sphere_p_base: Array,
    joint_z: Array,
    joint_o: Array,
    n_joints: NDArray[np.int64],
    radius: Array,
    arm: NDArray[np.int64],
    box_centre: Array,
    box_half: Array,
    distal: NDArray[np.int64],
    proximal: NDArray[np.int64],
    margin: float,
    mu: float,
    delta: float,
    activation: float,
    quadratic: bool,
    value: Array,
    grad: Array,
    hess: Array,
) -> None:
    """The self-collision barrier of :class:`agents.mpc.constraints.SelfCollision` summed per
    node: arm spheres against the base's boxes (``sdf - r - margin``) and distal against
    proximal spheres (``|c_a - c_b| - r_a - r_b - margin``), with ``quadratic`` its gradient and
    Gauss-Newton Hessian (zeroed here) with respect to q; everything in base_link, where only
    the arm joints move the spheres."""
    B = sphere_p_base.shape[0]
    nq = grad.shape[1] if quadratic else 9
    g = np.zeros(nq)
    n = np.empty(3)
    p = np.empty(3)
    value[:] = 0.0
    if quadratic:
        grad[:] = 0.0
        hess[:] = 0.0
    for b in range(B):
        for ai in range(arm.shape[0]):
            s = arm[ai]
            for r in range(3):
                p[r] = sphere_p_base[b, s, r]
            for k in range(box_centre.shape[0]):
                qmax = -np.inf
                out2 = 0.0
                for r in range(3):
                    qr = abs(p[r] - box_centre[k, r]) - box_half[k, r]
                    qmax = max(qmax, qr)
                    if qr > 0.0:
                        out2 += qr * qr
                outside = qmax > 0.0
                norm = math.sqrt(out2)
                h = (norm if outside else qmax) - radius[s] - margin
                if h >= activation:
                    continue
                v, p1, p2 = _barrier1(h, mu, delta, activation)
                if quadratic:
                    # The gradient of the box's signed distance: along the nearest point
                    # outside, the nearest face's normal inside (split evenly on ties).
                    ties = 0.0
                    for r in range(3):
                        if abs(p[r] - box_centre[k, r]) - box_half[k, r] == qmax:
                            ties += 1.0
                    inv = 1.0 / max(norm, 1e-9)
                    for r in range(3):
                        d = p[r] - box_centre[k, r]
                        qr = abs(d) - box_half[k, r]
                        gr = max(qr, 0.0) * inv if outside else (1.0 if qr == qmax else 0.0) / ties
                        n[r] = gr if d >= 0.0 else -gr
                    g[:] = 0.0
                    _arm_row(joint_z, joint_o, b, p, n, n_joints[s], 1.0, g)
                _accumulate(b, v, p1, p2, g, quadratic, value, grad, hess)
        for di in range(distal.shape[0]):
            sa = distal[di]
            for pi in range(proximal.shape[0]):
                sb = proximal[pi]
                dx = sphere_p_base[b, sa, 0] - sphere_p_base[b, sb, 0]
                dy = sphere_p_base[b, sa, 1] - sphere_p_base[b, sb, 1]
                dz = sphere_p_base[b, sa, 2] - sphere_p_base[b, sb, 2]
                dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                h = dist - radius[sa] - radius[sb] - margin
                if h >= activation:
                    continue
                v, p1, p2 = _barrier1(h, mu, delta, activation)
                if quadratic:
                    if dist > 1e-9:
                        n[0], n[1], n[2] = dx / dist, dy / dist, dz / dist
                    else:
                        n[0], n[1], n[2] = 0.0, 0.0, 1.0
                    g[:] = 0.0
                    for r in range(3):
                        p[r] = sphere_p_base[b, sa, r]
                    _arm_row(joint_z, joint_o, b, p, n, n_joints[sa], 1.0, g)
                    for r in range(3):
                        p[r] = sphere_p_base[b, sb, r]
                    _arm_row(joint_z, joint_o, b, p, n, n_joints[sb], -1.0, g)
                _accumulate(b, v, p1, p2, g, quadratic, value, grad, hess)


_compiled = False


def compile_kernels() -> None:
    """Compile every kernel (or load it from numba's on-disk cache) now, on tiny inputs of the
    types the MPC passes, once per process: the horizon kinematics call this when they are
    built, before any control thread runs, so that no cycle waits for the compiler (which holds
    the interpreter for seconds)."""
    global _compiled
    if _compiled:
        return
    _compiled = True
    f, i = np.float64, np.int64
    N, nx, nu = 1, 9, 9
    A = np.zeros((N, nx, nx))
    B = np.zeros((N, nx, nu))
    eye = np.eye(nu)[None]
    riccati(
        A,
        B,
        np.zeros((N + 1, nx)),
        np.zeros((N + 1, nx, nx)),
        np.zeros((N, nu)),
        eye,
        0.0,
        np.zeros((N, nu, nx + 1)),
    )
    rollout_policy(
        np.zeros(nx),
        np.zeros((N + 1, nx)),
        np.zeros((N, nu)),
        np.zeros((N, nu, nx + 1)),
        1.0,
        0.1,
        True,
        3,
        np.zeros((N + 1, nx)),
        np.zeros((N, nu)),
    )
    S = 1
    arm_kinematics(
        np.zeros((1, 9)),
        np.eye(3),
        np.zeros(3),
        np.zeros((6, 3, 3)),
        np.zeros((6, 3)),
        np.eye(3),
        np.zeros(3),
        np.zeros(S, dtype=i),
        np.zeros((S, 3)),
        True,
        np.zeros((1, 3)),
        np.zeros((1, 3, 3)),
        np.zeros((1, 6, 9)),
        np.zeros((1, S, 3)),
        np.zeros((1, S, 3)),
        np.zeros((1, 6, 3)),
        np.zeros((1, 6, 3)),
    )
    h = np.ones(1, dtype=f)
    barrier(h, 0.1, 1e-3, 1.0, np.empty(1), np.empty(1), np.empty(1))
    sphere_clearance_quadratic(
        np.zeros((1, nx)),
        np.zeros((1, S, 3)),
        np.zeros((1, S, 3)),
        np.zeros((1, 6, 3)),
        np.zeros((1, 6, 3)),
        np.zeros(S, dtype=i),
        np.zeros(S),
        np.ones((1, 1, 3)),
        np.zeros(1),
        0.0,
        0.1,
        1e-3,
        1.0,
        True,
        np.empty(1),
        np.empty((1, nx)),
        np.empty((1, nx, nx)),
    )
    grid = np.ones((2, 2, 3))
    field_lookup(np.zeros((1, 2)), grid, 0.0, 0.0, 1.0, 0.0, 1.0, np.empty(1), np.empty((1, 2)))
    static_clearance_quadratic(
        np.zeros((1, nx)),
        np.zeros((1, S, 3)),
        np.zeros((1, S, 3)),
        np.zeros((1, 6, 3)),
        np.zeros((1, 6, 3)),
        np.zeros(S, dtype=i),
        np.zeros(S),
        np.zeros(S, dtype=i),
        np.zeros((1, 2)),
        0.0,
        grid,
        0.0,
        0.0,
        1.0,
        0.0,
        1.0,
        0.0,
        0.1,
        1e-3,
        1.0,
        True,
        np.empty(1),
        np.empty((1, nx)),
        np.empty((1, nx, nx)),
    )
    one = np.zeros(1, dtype=i)
    self_collision_quadratic(
        np.zeros((1, S, 3)),
        np.zeros((1, 6, 3)),
        np.zeros((1, 6, 3)),
        np.zeros(S, dtype=i),
        np.zeros(S),
        one,
        np.zeros((1, 3)),
        np.ones((1, 3)),
        one,
        one,
        0.0,
        0.1,
        1e-3,
        1.0,
        True,
        np.empty(1),
        np.empty((1, nx)),
        np.empty((1, nx, nx)),
    )
