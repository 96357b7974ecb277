"""Crocoddyl peer of ``comanip bench mpc`` (``crocoddyl_python_models``): the identical OCP as
Python action models, solved by FDDP.

Each node of a bound :class:`~agents.mpc.problem.HorizonProblem` becomes one
``crocoddyl.ActionModelAbstract`` subclass written in Python. A node evaluates the very same
dynamics, cost and barrier terms as our solver, on that node alone, with the same node weights,
references and obstacle positions, so both solvers minimise the same function.

This is not Crocoddyl at its best: most of its time is these Python callbacks. Its compiled C++
models do not express this OCP (a kinematic mobile base with the midpoint-yaw step plus arm
joint rates as inputs, and relaxed log barriers with an activation distance); that needs a
custom C++ action model built against Crocoddyl (with pin 4.0.0: crocoddyl 3.2.1's C++
Pinocchio-based models misbehave beside pin 4.1.0). :func:`solve_fddp` times the solve alone,
not the building of the models.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import crocoddyl
import numpy as np
from numpy.typing import NDArray

from agents.mpc.costs import NodeContext
from agents.mpc.problem import HorizonProblem

Array = NDArray[np.float64]


@dataclass(frozen=True)
class _NodeRefs:
    """The references and obstacles of one node."""

    times: Array
    ee_p_ref: Array | None
    ee_rot_ref: Array | None
    base_ref: Array | None
    obstacle_c: Array
    obstacle_r: Array


class NodeActionModel(crocoddyl.ActionModelAbstract):
    """Node k of the horizon (running if k < N, terminal if k == N)."""

    def __init__(self, problem: HorizonProblem, k: int) -> None:
        m = problem.model
        crocoddyl.ActionModelAbstract.__init__(self, crocoddyl.StateVector(m.nx), m.nu, 0)
        self.problem = problem
        self.k = k
        self.terminal = k == m.N
        items = problem.costs
        self.state_items = [
            (c.term, float(c.node_weights[k])) for c in items if c.term.variable == "state"
        ]
        self.input_items = (
            []
            if self.terminal
            else [(c.term, float(c.node_weights[k])) for c in items if c.term.variable == "input"]
        )
        self.state_items = [(t, w) for t, w in self.state_items if w != 0.0]
        self.input_items = [(t, w) for t, w in self.input_items if w != 0.0]
        p = problem
        sl = slice(k, k + 1)
        self._refs = _NodeRefs(
            times=p.times[sl],
            ee_p_ref=None if p.ee_p_ref is None else p.ee_p_ref[sl],
            ee_rot_ref=None if p.ee_rot_ref is None else p.ee_rot_ref[sl],
            base_ref=None if p.base_ref is None else p.base_ref[sl],
            obstacle_c=p.obstacle_c[sl],
            obstacle_r=p.obstacle_r,
        )

    def _ctx(self, x: Array, u: Array | None, jacobians: bool) -> NodeContext:
        X = np.asarray(x, dtype=float)[None]
        U = np.zeros((1, self.problem.model.nu)) if u is None else np.asarray(u, dtype=float)[None]
        kin = self.problem.model.kinematics.compute(X, jacobians=jacobians)
        r = self._refs
        return NodeContext(
            times=r.times,
            x=X,
            u=U,
            kin=kin,
            ee_p_ref=r.ee_p_ref,
            ee_rot_ref=r.ee_rot_ref,
            base_ref=r.base_ref,
            obstacle_c=r.obstacle_c,
            obstacle_r=r.obstacle_r,
        )

    def calc(self, data: Any, x: Array, u: Array | None = None) -> None:
        m = self.problem.model
        terminal = self.terminal or u is None
        ctx = self._ctx(x, u, jacobians=False)
        cost = sum(w * float(t.value(ctx)[0]) for t, w in self.state_items)
        if not terminal:
            cost += sum(w * float(t.value(ctx)[0]) for t, w in self.input_items)
            data.xnext = m.dynamics.step(
                np.asarray(x, dtype=float), np.asarray(u, dtype=float), m.dt
            )
        else:
            data.xnext = np.asarray(x, dtype=float).copy()
        data.cost = cost

    def calcDiff(self, data: Any, x: Array, u: Array | None = None) -> None:
        m = self.problem.model
        terminal = self.terminal or u is None
        ctx = self._ctx(x, u, jacobians=True)
        Lx = np.zeros(m.nx)
        Lxx = np.zeros((m.nx, m.nx))
        for t, w in self.state_items:
            q = t.quadratic(ctx)
            Lx += w * q.gradient[0]
            Lxx += w * q.hessian[0]
        data.Lx = Lx
        data.Lxx = Lxx
        if terminal:
            return
        Lu = np.zeros(m.nu)
        Luu = np.zeros((m.nu, m.nu))
        for t, w in self.input_items:
            q = t.quadratic(ctx)
            Lu += w * q.gradient[0]
            Luu += w * q.hessian[0]
        data.Lu = Lu
        data.Luu = Luu
        data.Lxu = np.zeros((m.nx, m.nu))
        A, B = m.dynamics.linearize(ctx.x, ctx.u, m.dt)
        data.Fx = A[0]
        data.Fu = B[0]


@dataclass(frozen=True)
class CrocoddylResult:
    cost: float
    iterations: int
    solve_ms: float
    iter_ms: float
    converged: bool
    solve_cpu_ms: float
    X: Array
    U: Array


def solve_fddp(
    problem: HorizonProblem, U_init: Array, tolerance: float, max_iterations: int
) -> CrocoddylResult:
    """Solve the bound problem with Crocoddyl's FDDP from the rollout of ``U_init``."""
    m = problem.model
    running = [NodeActionModel(problem, k) for k in range(m.N)]
    terminal = NodeActionModel(problem, m.N)
    shooting = crocoddyl.ShootingProblem(problem.x0.copy(), running, terminal)
    solver = crocoddyl.SolverFDDP(shooting)
    solver.th_stop = tolerance
    X_init = problem.rollout(U_init)
    xs = [x.copy() for x in X_init]
    us = [u.copy() for u in U_init]
    start, cstart = time.perf_counter(), time.process_time()
    converged = bool(solver.solve(xs, us, max_iterations, True))
    ms = (time.perf_counter() - start) * 1e3
    cpu_ms = (time.process_time() - cstart) * 1e3
    iterations = max(int(solver.iter), 1)
    return CrocoddylResult(
        cost=float(solver.cost),
        iterations=int(solver.iter),
        solve_ms=ms,
        iter_ms=ms / iterations,
        converged=converged,
        solve_cpu_ms=cpu_ms,
        X=np.array(solver.xs),
        U=np.array(solver.us),
    )
