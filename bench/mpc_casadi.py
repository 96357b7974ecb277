"""CasADi peers of ``comanip bench mpc``: the same OCP as a multiple-shooting NLP, solved by
FATROP (structure-exploiting, stage-wise Riccati) and by IPOPT (the generic sparse NLP reference).

The kinematics, costs and relaxed barriers of :mod:`agents.mpc` are written again here in CasADi
symbols from the same model constants (fixed joint transforms, spheres, boxes, weights), so that
both solvers (exact Hessian by automatic differentiation) minimise the function our SLQ solver
does. Decision variables are all states and inputs; the dynamics are equality constraints.

By default the NLP is built from calls of one stage function and one terminal function whose
C (with their derivatives) gcc compiles once into a library cached under :data:`CACHE_DIR`;
the generated code of a whole-horizon NLP would be hundreds of MB that gcc cannot compile in
useful time, and even one stage's derivatives as a single SX function take gcc minutes, so a
stage is a graph of small SX functions (kinematics, each term, one barrier pair mapped over all
pairs).
"""

from __future__ import annotations

import hashlib
import math
import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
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
from common.errors import ComanipError, InvalidInputError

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


def _box_sdf(p: ca.SX, centre: ca.SX, half: ca.SX) -> ca.SX:
    q = ca.fabs(p - centre) - half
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


Sym = Any  # ca.SX or ca.MX: the node wiring below works on either


def _sx_function(name: str, shapes: list[tuple[int, int]], body: Any) -> ca.Function:
    """An SX Function of fresh symbols of ``shapes`` whose output is ``body(*symbols)``."""
    args = [ca.SX.sym(f"a{i}", *shape) for i, shape in enumerate(shapes)]
    return ca.Function(name, args, [body(*args)])


def _kinematics_function(kin: HorizonKinematics, nx: int) -> ca.Function:
    """x -> EE position and rotation (world), sphere centres (3, S) in base_link and world."""
    q = ca.SX.sym("q", nx)
    ee_p, ee_rot, base_c, world_c = _kinematics(kin, q)
    return ca.Function("kinematics", [q], [ee_p, ee_rot, ca.horzcat(*base_c), ca.horzcat(*world_c)])


def _pairs(n_a: int, n_b: int) -> tuple[list[int], list[int]]:
    """Index lists of every (a, b) pair, a major."""
    return [a for a in range(n_a) for _ in range(n_b)], [b for _ in range(n_a) for b in range(n_b)]


def _mapped_sum(f: ca.Function, *columns: Sym) -> Sym:
    """The sum of ``f`` over the columns of its arguments (one call per column), 0 for none."""
    n = int(columns[-1].shape[1])
    return ca.sum2(f.map(n)(*columns)) if n else 0.0


def _node_terms(
    problem: HorizonProblem, x: Sym, u: Sym, pref: Sym, Rref: Sym, bref: Sym, oc: Sym
) -> tuple[list[tuple[str, Sym]], list[tuple[str, Sym]]]:
    """The problem's state terms of x and input terms of u, named, unweighted.

    Every nonlinear piece is a small SX Function (the kinematics, one term, one barrier pair
    mapped over all pairs), so the same wiring gives inlined SX expressions for SX arguments
    and, for MX arguments, a graph of calls whose generated C (and its derivatives') is a set
    of small functions instead of one straight-line function per stage.
    """
    m = problem.model
    kin = m.kinematics
    nx, nu = m.nx, m.nu
    n_obs = problem.obstacle_r.shape[0]
    ee_p, ee_rot, base_c, world_c = _kinematics_function(kin, nx)(x)
    state_terms: list[tuple[str, Sym]] = []
    input_terms: list[tuple[str, Sym]] = []
    for item in problem.costs:
        t = item.term
        if isinstance(t, EeTracking):
            w = t.w

            def ee(p: ca.SX, R: ca.SX, p_ref: ca.SX, R_ref: ca.SX, w: Array = w) -> ca.SX:
                E = R @ R_ref.T
                a = ca.vertcat(E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1])
                eo = a / ca.sqrt(ca.fmax(1.0 + ca.trace(E), 1e-12))
                return 0.5 * (w[0] * ca.sumsqr(p - p_ref) + w[3] * ca.sumsqr(eo))

            f = _sx_function(item.name, [(3, 1), (3, 3), (3, 1), (3, 3)], ee)
            state_terms.append((item.name, f(ee_p, ee_rot, pref, Rref)))
        elif isinstance(t, BasePoseTracking):
            w = t.w

            def base(q: ca.SX, ref: ca.SX, w: Array = w) -> ca.SX:
                r = q[:3] - ref
                yaw = ca.atan2(ca.sin(r[2]), ca.cos(r[2]))
                return 0.5 * (w[0] * (r[0] ** 2 + r[1] ** 2) + w[2] * yaw**2)

            f = _sx_function(item.name, [(nx, 1), (3, 1)], base)
            state_terms.append((item.name, f(x, bref)))
        elif isinstance(t, PostureRegularization):
            nominal, wp = ca.DM(t.nominal), ca.DM(t.w)
            f = _sx_function(
                item.name, [(nx, 1)], lambda q, n=nominal, wp=wp: 0.5 * ca.dot(wp, (q - n) ** 2)
            )
            state_terms.append((item.name, f(x)))
        elif isinstance(t, InputRegularization):
            r_u = ca.DM(t.r)
            f = _sx_function(item.name, [(nu, 1)], lambda v, r=r_u: 0.5 * ca.dot(r, v * v))
            input_terms.append((item.name, f(u)))
        elif isinstance(t, BoxLimits):
            n_v = nx if t.variable == "state" else nu

            def box(v: ca.SX, t: BoxLimits = t) -> ca.SX:
                expr = ca.SX(0)
                for j, col in enumerate(t.index.tolist()):
                    expr += _barrier(v[col] - t.lower[j], t.barrier)
                    expr += _barrier(t.upper[j] - v[col], t.barrier)
                return expr

            f = _sx_function(item.name, [(n_v, 1)], box)
            if t.variable == "state":
                state_terms.append((item.name, f(x)))
            else:
                input_terms.append((item.name, f(u)))
        elif isinstance(t, LinearInputLimits):

            def linear(v: ca.SX, t: LinearInputLimits = t) -> ca.SX:
                Av = ca.DM(t.A) @ v
                expr = ca.SX(0)
                for j in range(t.A.shape[0]):
                    expr += _barrier(t.b[j] - Av[j], t.barrier) + _barrier(
                        t.b[j] + Av[j], t.barrier
                    )
                return expr

            f = _sx_function(item.name, [(nu, 1)], linear)
            input_terms.append((item.name, f(u)))
        elif isinstance(t, SelfCollision):
            b = t.barrier
            box_pair = _sx_function(
                f"{item.name}_box",
                [(3, 1), (3, 1), (3, 1), (1, 1)],
                lambda c, centre, half, r, b=b: _barrier(_box_sdf(c, centre, half) - r, b),
            )
            ia, ik = _pairs(len(t.arm), t.n_box)
            arm = [int(t.arm[i]) for i in ia]
            boxes = _mapped_sum(
                box_pair,
                base_c[:, arm],
                ca.DM(t.box_centre[ik].T),
                ca.DM(t.box_half[ik].T),
                ca.DM((t.arm_radius[ia] + t.margin)[None, :]),
            )
            sphere_pair = _sx_function(
                f"{item.name}_pair",
                [(3, 1), (3, 1), (1, 1)],
                lambda a, c, r, b=b: _barrier(ca.norm_2(a - c) - r, b),
            )
            di, pi = _pairs(len(t.distal), len(t.proximal))
            spheres = _mapped_sum(
                sphere_pair,
                base_c[:, [int(t.distal[i]) for i in di]],
                base_c[:, [int(t.proximal[i]) for i in pi]],
                ca.DM((t.pair_radius[di, pi] + t.margin)[None, :]),
            )
            state_terms.append((item.name, boxes + spheres))
        elif isinstance(t, ObstacleClearance):
            b = t.barrier
            clearance = _sx_function(
                item.name,
                [(3, 1), (3, 1), (1, 1)],
                lambda c, o, r, b=b: _barrier(ca.norm_2(c - o) - r, b),
            )
            si, oi = _pairs(kin.spheres.size, n_obs)
            radius = np.asarray(t.radius)[si] + problem.obstacle_r[oi] + t.margin
            expr = _mapped_sum(clearance, world_c[:, si], oc[:, oi], ca.DM(radius[None, :]))
            state_terms.append((item.name, expr))
        else:  # pragma: no cover - a new term needs its CasADi twin
            raise InvalidInputError(f"no CasADi version of term {item.name!r}")
    return state_terms, input_terms


def _step(problem: HorizonProblem, x: Sym, u: Sym) -> Sym:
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


def _stage_functions(
    problem: HorizonProblem, sym: Any, n_obs: int
) -> tuple[ca.Function, ca.Function, list[str], list[str]]:
    """The node functions ``stage(x, u, p, w) -> (l, x_next)`` and ``terminal(x, p, w) -> l``.

    ``p`` is the node's parameters (EE position, EE rotation column-major, base pose, obstacle
    centres (3, O) column-major), ``w`` the node's weights of the state terms then the input
    terms (the terminal: the state terms'). Only x and u are differentiable: the NLP needs no
    derivative in parameters or weights. Also returns the state and input term names.
    """
    m = problem.model
    x, u = sym.sym("x", m.nx), sym.sym("u", m.nu)
    p = sym.sym("p", 15 + 3 * n_obs)
    state_terms, input_terms = _node_terms(
        problem, x, u, p[0:3], ca.reshape(p[3:12], 3, 3), p[12:15], ca.reshape(p[15:], 3, n_obs)
    )
    ns, ni = len(state_terms), len(input_terms)
    state = ca.vertcat(*[e for _, e in state_terms])
    inputs = ca.vertcat(*[e for _, e in input_terms])
    w, w_terminal = sym.sym("w", ns + ni), sym.sym("w", ns)
    l_stage = ca.dot(w[:ns], state) + ca.dot(w[ns:], inputs)
    stage = ca.Function(
        "stage",
        [x, u, p, w],
        [l_stage, _step(problem, x, u)],
        ["x", "u", "p", "w"],
        ["l", "x_next"],
        {"is_diff_in": [True, True, False, False]},
    )
    terminal = ca.Function(
        "terminal",
        [x, p, w_terminal],
        [ca.dot(w_terminal, state)],
        ["x", "p", "w"],
        ["l"],
        {"is_diff_in": [True, False, False]},
    )
    return stage, terminal, [n for n, _ in state_terms], [n for n, _ in input_terms]


#: Where compiled node functions are kept, by the hash of their C source.
CACHE_DIR = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "comanip" / "casadi"
#: The C compiler's flags for the node functions.
CC_FLAGS: tuple[str, ...] = ("-O2", "-shared", "-fPIC")


@dataclass(frozen=True)
class CompiledFunctions:
    """Node functions loaded from a shared library: the functions, the library, the seconds
    spent generating C and compiling it (0 when the library was cached), and its C size."""

    functions: list[ca.Function]
    library: Path
    generate_s: float
    compile_s: float
    source_bytes: int


def compile_functions(
    functions: list[ca.Function], cache_dir: Path = CACHE_DIR
) -> CompiledFunctions:
    """Each function with the derivatives the NLP's functions call, as C compiled by gcc
    once, cached under ``cache_dir`` by the hash of the source, loaded with
    ``casadi.external`` (which finds a derivative by its name, ``jac_<f>``, ``adj1_<f>``):
    the Jacobian (constraint Jacobian, cost gradient), the reverse derivative (the gradient of
    the Lagrangian) and its Jacobian (the Lagrangian's Hessian block of a stage)."""
    start = time.perf_counter()
    cg = ca.CodeGenerator("comanip_ocp", {"with_header": False})
    for f in functions:
        adj = f.reverse(1)
        for d in (f, f.jacobian(), adj, adj.jacobian()):
            cg.add(d)
    source = cg.dump()
    generate_s = time.perf_counter() - start
    key = hashlib.sha256((source + " ".join(CC_FLAGS)).encode()).hexdigest()[:16]
    library = cache_dir / f"comanip_ocp_{key}.so"
    compile_s = 0.0
    if not library.exists():
        start = time.perf_counter()
        cache_dir.mkdir(parents=True, exist_ok=True)
        c_file = cache_dir / f"comanip_ocp_{key}.c"
        c_file.write_text(source)
        partial = library.with_suffix(f".{os.getpid()}.tmp")
        done = subprocess.run(
            ["gcc", *CC_FLAGS, str(c_file), "-o", str(partial)], capture_output=True, text=True
        )
        if done.returncode != 0:
            raise ComanipError(f"gcc failed on {c_file}: {done.stderr[-2000:]}")
        os.replace(partial, library)
        compile_s = time.perf_counter() - start
    loaded = [
        ca.external(f.name(), str(library), {"is_diff_in": f.is_diff_in()}) for f in functions
    ]
    return CompiledFunctions(loaded, library, generate_s, compile_s, len(source))


class CasadiOcp:
    """The horizon OCP as a parametric multiple-shooting NLP, built once, solved per cycle.

    The decision vector is stage-wise, ``(x_0, u_0, x_1, u_1, ..., x_N)``, and the constraints
    are ``x_0 = x0`` and the gap-closing dynamics ``x_{k+1} = f(x_k, u_k)`` in node order, which
    is the layout FATROP's structure detection needs; IPOPT solves the same NLP. The initial
    state, the references and the obstacle centres at the node times are parameters, so one
    build serves every cycle whose problem has the template's terms and node weights. The
    barriers are the relaxed log barriers of our cost (no hard inequalities), so both solvers
    minimise the function our SLQ solver does.

    The NLP is N calls of one stage function (cost and dynamics of a node, given its
    parameters and weights) and one of the terminal function. ``compiled`` makes those two
    functions, with their first and second derivatives, C compiled by gcc
    (:func:`compile_functions`) and the NLP an MX graph of their calls; otherwise the NLP is
    the expanded SX expression, evaluated by CasADi's virtual machine.
    """

    def __init__(
        self,
        problem: HorizonProblem,
        solver: CasadiSolver = "ipopt",
        tolerance: float = 1e-8,
        compiled: bool = True,
        cache_dir: Path = CACHE_DIR,
    ) -> None:
        start = time.perf_counter()
        m = problem.model
        self.template = problem
        self.solver_name = solver
        N, nx, nu = m.N, m.nx, m.nu
        self.n_obs = int(problem.obstacle_r.shape[0])
        n_o = max(self.n_obs, 1)
        sym: Any = ca.MX if compiled else ca.SX  # the symbol type: SX or MX
        stage, terminal, self.state_names, self.input_names = _stage_functions(problem, sym, n_o)
        self.compiled: CompiledFunctions | None = None
        if compiled:
            self.compiled = compile_functions([stage, terminal], cache_dir)
            stage, terminal = self.compiled.functions
        self.weights = {c.name: np.asarray(c.node_weights).copy() for c in problem.costs}
        # Parameters: x0, then per node the EE position and rotation, base pose, obstacles.
        self.n_node_p = 3 + 9 + 3 + 3 * n_o
        P = sym.sym("p", nx + (N + 1) * self.n_node_p)
        Xs = [sym.sym(f"x{k}", nx) for k in range(N + 1)]
        Us = [sym.sym(f"u{k}", nu) for k in range(N)]
        J: Any = 0.0
        g = [Xs[0] - P[:nx]]
        w: list[Any] = []
        for k in range(N + 1):
            pk = P[nx + k * self.n_node_p : nx + (k + 1) * self.n_node_p]
            w.append(Xs[k])
            if k < N:
                wk = [self.weights[n][k] for n in self.state_names + self.input_names]
                l_k, x_next = stage(Xs[k], Us[k], pk, ca.DM(wk))
                J += l_k
                w.append(Us[k])
                g.append(Xs[k + 1] - x_next)
            else:
                J += terminal(Xs[k], pk, ca.DM([self.weights[n][k] for n in self.state_names]))
        self.nx, self.nu, self.N = nx, nu, N
        G = ca.vertcat(*g)
        self.n_g = int(G.shape[0])
        nlp = {"x": ca.vertcat(*w), "f": J, "g": G, "p": P}
        opts: dict[str, Any] = {"print_time": 0}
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
                fatrop={"print_level": 0, "tol": tolerance, "max_iter": 1000},
            )
        else:
            raise InvalidInputError(f"solver {solver!r} is not valid; use 'ipopt' or 'fatrop'")
        opts["expand"] = not compiled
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
