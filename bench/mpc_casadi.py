"""CasADi peers of ``comanip bench mpc``: the same OCP as a multiple-shooting NLP, solved by
FATROP (structure-exploiting, stage-wise Riccati) and by IPOPT (the generic sparse NLP reference).

The kinematics, costs and relaxed barriers of :mod:`agents.mpc` are written again here in CasADi
symbols from the same model constants (fixed joint transforms, spheres, boxes, weights), so that
both solvers (exact Hessian by automatic differentiation) minimise the function our SLQ solver
does. Decision variables are all states and inputs; the dynamics are equality constraints.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Literal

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
    """One solve: the NLP's cost, wall time of the solver call [ms], iterations, the solver's
    return status, and the trajectory."""

    cost: float
    solve_ms: float
    iterations: int
    status: str
    success: bool
    X: Array
    U: Array


CasadiSolver = Literal["ipopt", "fatrop"]


def _node_terms(
    problem: HorizonProblem, x: ca.SX, u: ca.SX, pref: ca.SX, Rref: ca.SX, bref: ca.SX, oc: ca.SX
) -> tuple[list[tuple[str, ca.SX]], list[tuple[str, ca.SX]]]:
    """The problem's state terms of x and input terms of u, named, unweighted."""
    m = problem.model
    kin = m.kinematics
    n_obs = problem.obstacle_r.shape[0]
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
                expr += _barrier(t.b[j] - Au[j], t.barrier) + _barrier(t.b[j] + Au[j], t.barrier)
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
    return state_terms, input_terms


def _step(problem: HorizonProblem, x: ca.SX, u: ca.SX) -> ca.SX:
    """The midpoint-yaw step of :mod:`agents.mpc.dynamics`."""
    m = problem.model
    dt = m.dt
    w_idx = m.dynamics.omega_index
    yaw_m = x[2] + 0.5 * dt * u[w_idx]
    c, s = ca.cos(yaw_m), ca.sin(yaw_m)
    if m.dynamics.kind == "omni":
        vx, vy = c * u[0] - s * u[1], s * u[0] + c * u[1]
    else:
        vx, vy = c * u[0], s * u[0]
    return ca.vertcat(
        x[0] + dt * vx, x[1] + dt * vy, x[2] + dt * u[w_idx], x[3:] + dt * u[m.dynamics.nb :]
    )


class CasadiOcp:
    """The horizon OCP as a parametric multiple-shooting NLP, built once, solved per cycle.

    The decision vector is stage-wise, ``(x_0, u_0, x_1, u_1, ..., x_N)``, and the constraints
    are ``x_0 = x0`` and the gap-closing dynamics ``x_{k+1} = f(x_k, u_k)`` in node order, which
    is the layout FATROP's structure detection needs; IPOPT solves the same NLP. The initial
    state, the references and the obstacle centres at the node times are parameters, so one
    build serves every cycle whose problem has the template's terms and node weights. The
    barriers are the relaxed log barriers of our cost (no hard inequalities), so both solvers
    minimise the function our SLQ solver does. ``jit`` compiles the NLP's functions with gcc.
    """

    def __init__(
        self,
        problem: HorizonProblem,
        solver: CasadiSolver = "ipopt",
        tolerance: float = 1e-8,
        jit: bool = False,
    ) -> None:
        start = time.perf_counter()
        m = problem.model
        self.template = problem
        self.solver_name = solver
        N, nx, nu = m.N, m.nx, m.nu
        self.n_obs = int(problem.obstacle_r.shape[0])
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", nu)
        pref = ca.SX.sym("pref", 3)
        Rref = ca.SX.sym("Rref", 3, 3)
        bref = ca.SX.sym("bref", 3)
        oc = ca.SX.sym("oc", 3, max(self.n_obs, 1))
        state_terms, input_terms = _node_terms(problem, x, u, pref, Rref, bref, oc)
        self.state_names = [n for n, _ in state_terms]
        self.input_names = [n for n, _ in input_terms]
        f_state = ca.Function(
            "state_terms", [x, pref, Rref, bref, oc], [ca.vertcat(*[e for _, e in state_terms])]
        )
        f_input = ca.Function("input_terms", [u], [ca.vertcat(*[e for _, e in input_terms])])
        f_dyn = ca.Function("f", [x, u], [_step(problem, x, u)])
        self.weights = {c.name: np.asarray(c.node_weights).copy() for c in problem.costs}
        # Parameters: x0, then per node the EE position and rotation, base pose, obstacles.
        self.n_node_p = 3 + 9 + 3 + 3 * max(self.n_obs, 1)
        P = ca.SX.sym("p", nx + (N + 1) * self.n_node_p)
        Xs = [ca.SX.sym(f"x{k}", nx) for k in range(N + 1)]
        Us = [ca.SX.sym(f"u{k}", nu) for k in range(N)]
        J = ca.SX(0)
        g = [Xs[0] - P[:nx]]
        w: list[ca.SX] = []
        for k in range(N + 1):
            o = nx + k * self.n_node_p
            pk = P[o : o + 3]
            Rk = ca.reshape(P[o + 3 : o + 12], 3, 3)
            bk = P[o + 12 : o + 15]
            ok = ca.reshape(P[o + 15 : o + self.n_node_p], 3, max(self.n_obs, 1))
            vals = f_state(Xs[k], pk, Rk, bk, ok)
            for i, name in enumerate(self.state_names):
                wk = float(self.weights[name][k])
                if wk != 0.0:
                    J += wk * vals[i]
            w.append(Xs[k])
            if k < N:
                ivals = f_input(Us[k])
                for i, name in enumerate(self.input_names):
                    wk = float(self.weights[name][k])
                    if wk != 0.0:
                        J += wk * ivals[i]
                w.append(Us[k])
                g.append(Xs[k + 1] - f_dyn(Xs[k], Us[k]))
        self.nx, self.nu, self.N = nx, nu, N
        G = ca.vertcat(*g)
        self.n_g = int(G.shape[0])
        nlp = {"x": ca.vertcat(*w), "f": J, "g": G, "p": P}
        opts: dict[str, Any] = {"print_time": 0}
        if jit:
            opts.update(
                jit=True,
                compiler="shell",
                jit_options={"compiler": "gcc", "flags": ["-O1"], "verbose": False},
            )
        if solver == "ipopt":
            opts.update(
                {
                    "ipopt.print_level": 0,
                    "ipopt.tol": tolerance,
                    "ipopt.max_iter": 1000,
                    "ipopt.sb": "yes",
                }
            )
        elif solver == "fatrop":
            opts.update(
                structure_detection="auto",
                equality=[True] * self.n_g,
                expand=True,
                fatrop={"print_level": 0, "tol": tolerance, "max_iter": 1000},
            )
        else:
            raise InvalidInputError(f"solver {solver!r} is not valid; use 'ipopt' or 'fatrop'")
        self.tolerance = tolerance
        self.solver = ca.nlpsol(f"ocp_{solver}", solver, nlp, opts)
        self.build_s = time.perf_counter() - start

    def parameters(self, problem: HorizonProblem) -> Array:
        """The parameter vector of a bound problem (x0, references, obstacle centres)."""
        names = [c.name for c in problem.costs]
        if names != list(self.weights) or any(
            not np.array_equal(c.node_weights, self.weights[c.name]) for c in problem.costs
        ):
            raise InvalidInputError(
                f"problem terms {names} or their node weights differ from the template's "
                f"{list(self.weights)}: build a CasadiOcp for this problem"
            )
        if problem.obstacle_r.shape[0] != self.n_obs:
            raise InvalidInputError(
                f"problem has {problem.obstacle_r.shape[0]} obstacles, the NLP {self.n_obs}"
            )
        N = self.N
        node = np.zeros((N + 1, self.n_node_p))
        if problem.ee_p_ref is not None:
            node[:, 0:3] = problem.ee_p_ref
        rot = np.broadcast_to(np.eye(3), (N + 1, 3, 3))
        if problem.ee_rot_ref is not None:
            rot = problem.ee_rot_ref
        node[:, 3:12] = np.transpose(rot, (0, 2, 1)).reshape(N + 1, 9)  # column-major
        if problem.base_ref is not None:
            node[:, 12:15] = problem.base_ref
        if self.n_obs:
            node[:, 15:] = problem.obstacle_c.reshape(N + 1, -1)  # (3, O) column-major
        return np.concatenate([problem.x0, node.ravel()])

    def pack(self, X: Array, U: Array) -> Array:
        """The stage-wise decision vector of states (N + 1, nx) and inputs (N, nu)."""
        parts = [np.concatenate([X[k], U[k]]) for k in range(self.N)]
        return np.concatenate([*parts, X[self.N]])

    def unpack(self, w: Array) -> tuple[Array, Array]:
        stride = self.nx + self.nu
        body = w[: self.N * stride].reshape(self.N, stride)
        X = np.vstack([body[:, : self.nx], w[self.N * stride :][None]])
        return X, body[:, self.nx :].copy()

    def solve(self, problem: HorizonProblem, X_init: Array, U_init: Array) -> CasadiResult:
        """Solve ``problem`` from the initial guess (all states and inputs); only the solver
        call is timed."""
        p = self.parameters(problem)
        w0 = self.pack(X_init, U_init)
        start = time.perf_counter()
        sol = self.solver(x0=w0, p=p, lbg=0.0, ubg=0.0)
        ms = (time.perf_counter() - start) * 1e3
        stats = self.solver.stats()
        X, U = self.unpack(np.asarray(sol["x"]).ravel())
        return CasadiResult(
            cost=float(sol["f"]),
            solve_ms=ms,
            iterations=int(stats.get("iter_count", -1)),
            status=str(stats.get("return_status", "")),
            success=bool(stats.get("success", False)),
            X=X,
            U=U,
        )
