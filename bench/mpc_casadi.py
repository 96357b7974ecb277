"""CasADi peer of ``comanip bench mpc``: the same OCP as a multiple-shooting NLP, solved by IPOPT.

The kinematics, costs and relaxed barriers of :mod:`agents.mpc` are written again here in CasADi
symbols from the same model constants (fixed joint transforms, spheres, boxes, weights), so that
IPOPT (exact Hessian by automatic differentiation) minimises the function our SLQ solver does.
Decision variables are all states and inputs; the dynamics are equality constraints.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from agents.mpc.constraints import (
    BoxLimits,
    LinearInputLimits,
    ObstacleClearance,
    RelaxedBarrier,
    SelfCollision,
)
from agents.mpc.costs import (
    BasePoseTracking,
    EeTracking,
    InputRegularization,
    PostureRegularization,
)
from agents.mpc.kinematics import HorizonKinematics
from agents.mpc.problem import HorizonProblem
from common.errors import InvalidInputError

Array = NDArray[np.float64]


def _barrier(h: ca.SX, b: RelaxedBarrier) -> ca.SX:
    """The relaxed log barrier with activation distance, as :class:`RelaxedBarrier`."""
    mu, d, a = b.mu, b.delta, b.activation
    z = (h - 2.0 * d) / d
    inner = -mu * ca.log(ca.fmax(h, d))
    outer = mu * (0.5 * z * z - 0.5 - math.log(d))
    raw = ca.if_else(h > d, inner, outer)
    if math.isinf(a):
        return raw
    pa, da = -mu * math.log(a), -mu / a
    return ca.if_else(h < a, raw - pa - da * (h - a), 0.0)


def _rz(yaw: ca.SX) -> ca.SX:
    c, s = ca.cos(yaw), ca.sin(yaw)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def _kinematics(kin: HorizonKinematics, q: ca.SX) -> tuple[ca.SX, ca.SX, list[ca.SX], list[ca.SX]]:
    """EE position and rotation (world), sphere centres in base_link and in the world."""
    Rb = _rz(q[2])
    pb = ca.vertcat(q[0], q[1], 0)
    frames_R: list[ca.SX] = [ca.SX.eye(3)]
    frames_p: list[ca.SX] = [ca.SX.zeros(3)]
    if kin.has_arm:
        ch = kin.chain
        R = ca.SX(ch.mount_rot)
        p = ca.SX(ch.mount_p)
        frames_R.append(R)
        frames_p.append(p)
        for i, (R_j, p_j) in enumerate(zip(ch.joint_rot, ch.joint_p, strict=True)):
            p = p + R @ ca.DM(p_j)
            c, s = ca.cos(q[3 + i]), ca.sin(q[3 + i])
            Rz = ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
            R = R @ ca.DM(R_j) @ Rz
            frames_R.append(R)
            frames_p.append(p)
        R_t, p_t = ch.tool_rot, ch.tool_p
        ee_pb = p + R @ ca.DM(p_t)
        ee_Rb = R @ ca.DM(R_t)
    else:
        ee_pb, ee_Rb = ca.SX.zeros(3), ca.SX.eye(3)
    sph = kin.spheres
    base_c = []
    world_c = []
    for s_i in range(sph.size):
        f = int(sph.frame[s_i])
        pc = frames_p[f] + frames_R[f] @ ca.DM(sph.centre_local[s_i])
        base_c.append(pc)
        world_c.append(pb + Rb @ pc)
    return pb + Rb @ ee_pb, Rb @ ee_Rb, base_c, world_c


def _box_sdf(p: ca.SX, centre: Array, half: Array) -> ca.SX:
    q = ca.fabs(p - ca.DM(centre)) - ca.DM(half)
    qmax = ca.fmax(ca.fmax(q[0], q[1]), q[2])
    qp = ca.fmax(q, 0.0)
    outside = ca.sqrt(ca.fmax(ca.sumsqr(qp), 1e-18))
    return ca.if_else(qmax > 0.0, outside, qmax)


@dataclass(frozen=True)
class CasadiResult:
    cost: float
    solve_ms: float
    iterations: int
    status: str
    X: Array
    U: Array


class CasadiOcp:
    """The bound horizon problem as a CasADi NLP (built once, solved many times)."""

    def __init__(self, problem: HorizonProblem, tolerance: float = 1e-8) -> None:
        start = time.perf_counter()
        m = problem.model
        self.problem = problem
        N, nx, nu, dt = m.N, m.nx, m.nu, m.dt
        kin = m.kinematics
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", nu)
        pref = ca.SX.sym("pref", 3)
        Rref = ca.SX.sym("Rref", 3, 3)
        bref = ca.SX.sym("bref", 3)
        n_obs = problem.obstacle_r.shape[0]
        oc = ca.SX.sym("oc", 3, max(n_obs, 1))
        ee_p, ee_rot, base_c, world_c = _kinematics(kin, x)
        state_terms: list[tuple[str, ca.SX]] = []
        input_terms: list[tuple[str, ca.SX]] = []
        for item in problem.costs:
            t = item.term
            if isinstance(t, EeTracking):
                ep = ee_p - pref
                E = ee_rot @ Rref.T
                a = ca.vertcat(E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1])
                s = ca.sqrt(ca.fmax(1.0 + ca.trace(E), 1e-12))
                eo = a / s
                w = t.w
                expr = 0.5 * (w[0] * ca.sumsqr(ep) + w[3] * ca.sumsqr(eo))
                state_terms.append((item.name, expr))
            elif isinstance(t, BasePoseTracking):
                r = x[:3] - bref
                yaw = ca.atan2(ca.sin(r[2]), ca.cos(r[2]))
                w = t.w
                expr = 0.5 * (w[0] * (r[0] ** 2 + r[1] ** 2) + w[2] * yaw**2)
                state_terms.append((item.name, expr))
            elif isinstance(t, PostureRegularization):
                r = x - ca.DM(t.nominal)
                state_terms.append((item.name, 0.5 * ca.dot(ca.DM(t.w), r * r)))
            elif isinstance(t, InputRegularization):
                input_terms.append((item.name, 0.5 * ca.dot(ca.DM(t.r), u * u)))
            elif isinstance(t, BoxLimits):
                v = x if t.variable == "state" else u
                expr = ca.SX(0)
                for j, col in enumerate(t.index.tolist()):
                    expr += _barrier(v[col] - t.lower[j], t.barrier)
                    expr += _barrier(t.upper[j] - v[col], t.barrier)
                (state_terms if t.variable == "state" else input_terms).append((item.name, expr))
            elif isinstance(t, LinearInputLimits):
                Au = ca.DM(t.A) @ u
                expr = ca.SX(0)
                for j in range(t.A.shape[0]):
                    expr += _barrier(t.b[j] - Au[j], t.barrier) + _barrier(
                        t.b[j] + Au[j], t.barrier
                    )
                input_terms.append((item.name, expr))
            elif isinstance(t, SelfCollision):
                expr = ca.SX(0)
                for ai, s_i in enumerate(t.arm):
                    for k in range(t.n_box):
                        h = _box_sdf(base_c[int(s_i)], t.box_centre[k], t.box_half[k])
                        expr += _barrier(h - t.arm_radius[ai] - t.margin, t.barrier)
                for di, sa in enumerate(t.distal):
                    for pi, sb in enumerate(t.proximal):
                        dist = ca.norm_2(base_c[int(sa)] - base_c[int(sb)])
                        expr += _barrier(dist - t.pair_radius[di, pi] - t.margin, t.barrier)
                state_terms.append((item.name, expr))
            elif isinstance(t, ObstacleClearance):
                expr = ca.SX(0)
                for si in range(kin.spheres.size):
                    for o in range(n_obs):
                        dist = ca.norm_2(world_c[si] - oc[:, o])
                        h = dist - float(t.radius[si]) - float(problem.obstacle_r[o]) - t.margin
                        expr += _barrier(h, t.barrier)
                state_terms.append((item.name, expr))
            else:  # pragma: no cover - a new term needs its CasADi twin
                raise InvalidInputError(f"no CasADi version of term {item.name!r}")
        self.state_names = [n for n, _ in state_terms]
        self.input_names = [n for n, _ in input_terms]
        f_state = ca.Function(
            "state_terms", [x, pref, Rref, bref, oc], [ca.vertcat(*[e for _, e in state_terms])]
        )
        f_input = ca.Function("input_terms", [u], [ca.vertcat(*[e for _, e in input_terms])])
        # Dynamics: the midpoint-yaw step of agents.mpc.dynamics.
        w_idx = m.dynamics.omega_index
        yaw_m = x[2] + 0.5 * dt * u[w_idx]
        c, s = ca.cos(yaw_m), ca.sin(yaw_m)
        if m.dynamics.kind == "omni":
            vx, vy = c * u[0] - s * u[1], s * u[0] + c * u[1]
        else:
            vx, vy = c * u[0], s * u[0]
        xn = ca.vertcat(
            x[0] + dt * vx, x[1] + dt * vy, x[2] + dt * u[w_idx], x[3:] + dt * u[m.dynamics.nb :]
        )
        f_dyn = ca.Function("f", [x, u], [xn])
        # The NLP.
        X = ca.SX.sym("X", nx, N + 1)
        U = ca.SX.sym("U", nu, N)
        weights = {c_.name: c_.node_weights for c_ in problem.costs}
        J = ca.SX(0)
        g = [X[:, 0] - ca.DM(problem.x0)]
        for k in range(N + 1):
            pk = problem.ee_p_ref[k] if problem.ee_p_ref is not None else np.zeros(3)
            Rk = problem.ee_rot_ref[k] if problem.ee_rot_ref is not None else np.eye(3)
            bk = problem.base_ref[k] if problem.base_ref is not None else np.zeros(3)
            ok = problem.obstacle_c[k].T if n_obs else np.zeros((3, 1))
            vals = f_state(X[:, k], ca.DM(pk), ca.DM(Rk), ca.DM(bk), ca.DM(ok))
            for i, name in enumerate(self.state_names):
                wk = float(weights[name][k])
                if wk != 0.0:
                    J += wk * vals[i]
            if k < N:
                ivals = f_input(U[:, k])
                for i, name in enumerate(self.input_names):
                    wk = float(weights[name][k])
                    if wk != 0.0:
                        J += wk * ivals[i]
                g.append(X[:, k + 1] - f_dyn(X[:, k], U[:, k]))
        self.nx, self.nu, self.N = nx, nu, N
        decision = ca.vertcat(ca.vec(X), ca.vec(U))
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "print_time": 0,
            "ipopt.tol": tolerance,
            "ipopt.max_iter": 1000,
            "ipopt.sb": "yes",
        }
        self.solver = ca.nlpsol("ocp", "ipopt", {"x": decision, "f": J, "g": ca.vertcat(*g)}, opts)
        self.n_g = int(sum(gi.shape[0] for gi in g))
        self.build_s = time.perf_counter() - start

    def solve(self, X_init: Array, U_init: Array) -> CasadiResult:
        """Solve from the initial guess (all states and inputs), i.e. warm-started."""
        w0 = np.concatenate([X_init.T.ravel(order="F"), U_init.T.ravel(order="F")])
        start = time.perf_counter()
        sol = self.solver(x0=w0, lbg=np.zeros(self.n_g), ubg=np.zeros(self.n_g))
        ms = (time.perf_counter() - start) * 1e3
        stats = self.solver.stats()
        w = np.asarray(sol["x"]).ravel()
        n_x = self.nx * (self.N + 1)
        X = w[:n_x].reshape(self.N + 1, self.nx)
        U = w[n_x:].reshape(self.N, self.nu)
        return CasadiResult(
            cost=float(sol["f"]),
            solve_ms=ms,
            iterations=int(stats.get("iter_count", -1)),
            status=str(stats.get("return_status", "")),
            X=X,
            U=U,
        )
