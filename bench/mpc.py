"""Whole-body SLQ-MPC cycle time, cold solve, and the same OCP in Crocoddyl (FDDP) and CasADi (IPOPT).

Scenario: the Dingo-O + Gen3 Lite at its home posture, an end-effector target 1.5 m away, every
constraint active (joint and input limits, self-collision, and two moving obstacle spheres that
cross the path), horizon 2 s with N = 40 nodes.

* ``cycle_ms_*``: warm-started real-time-iteration steps (one SLQ iteration each) while a 1 kHz
  kinematic plant follows the MPC's policy, replanning at 50 Hz.
* ``cold_*``: the first solve from zero inputs to the solver's tolerance.
* Crocoddyl: the identical OCP (same dynamics, costs, barriers, dt, horizon, start and target) as
  Python action models, solved with FDDP from the same initial guess; the ratio is our time per
  iteration over theirs, and the cost difference compares the converged costs.
* CasADi: the same OCP as a multiple-shooting NLP solved by IPOPT (exact Hessian) from the same
  initial guess; the ratio is our cold solve time over IPOPT's median.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.mpc import Mpc, MpcSettings, Reference, SphereObstacles
from agents.mpc.problem import HorizonProblem
from common.robot import RobotModel, home_configuration, load_robot
from common.se3 import exp3

PLANT_DT_S = 1e-3
REPLAN_EVERY = 20


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cycles", type=int, default=400, help="warm MPC cycles to time")
    parser.add_argument("--cold-repeats", type=int, default=5, help="cold solves to time")
    parser.add_argument(
        "--peer-repeats", type=int, default=3, help="solves per peer, interleaved with ours"
    )
    parser.add_argument("--no-peers", action="store_true", help="skip Crocoddyl and CasADi")


def scenario(robot: RobotModel) -> tuple[np.ndarray, Reference, SphereObstacles]:
    """Start, target 1.5 m away, and two spheres crossing the path at 0.4 and 0.5 m/s."""
    q0 = home_configuration(robot)
    T0 = robot.fk(q0)
    T = T0.copy()
    T[:3, 3] += [1.2, 0.9, 0.05]
    T[:3, :3] = exp3([0.0, 0.0, 0.6]) @ T0[:3, :3]
    times = np.array([0.0, 10.0])
    centres = np.array(
        [
            [[0.6, -1.2, 0.4], [1.4, 2.0, 0.3]],
            [[0.6, 2.8, 0.4], [1.4, -3.0, 0.3]],
        ]
    )
    return q0, Reference(ee_target=T), SphereObstacles(times, centres, np.array([0.2, 0.25]))


def _cycles(robot: RobotModel, settings: MpcSettings, n: int) -> tuple[list[float], list[float]]:
    """Wall and CPU (process) time [ms] of n warm cycles."""
    q0, ref, obs = scenario(robot)
    mpc = Mpc(robot, settings)
    q = q0.copy()
    ms: list[float] = []
    cpu: list[float] = []
    sol = mpc.step(0.0, q, ref, obs)  # cold start, not timed
    i = 0
    while len(ms) < n:
        t = i * PLANT_DT_S
        if i > 0 and i % REPLAN_EVERY == 0:
            start, cstart = time.perf_counter(), time.process_time()
            sol = mpc.step(t, q, ref, obs)
            ms.append((time.perf_counter() - start) * 1e3)
            cpu.append((time.process_time() - cstart) * 1e3)
            if sol.goal_reached:
                # Restart the run so that every timed cycle is a moving, constrained one.
                q = q0.copy()
                mpc.reset()
                sol = mpc.step(0.0, q, ref, obs)
                i = 0
        q = q + PLANT_DT_S * mpc.rates(q, sol.policy.input(t, q))
        i += 1
    return ms, cpu


@dataclass
class _Timed:
    wall_ms: list[float] = field(default_factory=list)
    cpu_ms: list[float] = field(default_factory=list)

    def add(self, wall_s: float, cpu_s: float, per: int = 1) -> None:
        self.wall_ms.append(wall_s * 1e3 / max(per, 1))
        self.cpu_ms.append(cpu_s * 1e3 / max(per, 1))

    @property
    def wall(self) -> float:
        return float(np.median(self.wall_ms))

    @property
    def cpu(self) -> float:
        return float(np.median(self.cpu_ms))


def _timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    start, cstart = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - start, time.process_time() - cstart


def bound_problem(mpc: Mpc, robot: RobotModel) -> HorizonProblem:
    q0, ref, obs = scenario(robot)
    return mpc.model.bind(0.0, q0, ref, obs)


def run(args: argparse.Namespace) -> dict[str, Any]:
    robot = load_robot("dingo_gen3lite")
    settings = MpcSettings(horizon_s=2.0, nodes=40)
    q0, ref, obs = scenario(robot)
    mpc = Mpc(robot, settings)
    problem = bound_problem(mpc, robot)
    U0 = np.zeros((settings.nodes, mpc.nu))
    peers = not args.no_peers
    if peers:
        from bench.mpc_casadi import CasadiOcp
        from bench.mpc_crocoddyl import solve_fddp

        ocp = CasadiOcp(problem)
        X0 = problem.rollout(U0)
    ours, ours_iter, cas, croc = _Timed(), _Timed(), _Timed(), _Timed()
    cold_sol = cas_res = croc_res = None
    # Interleave our cold solve with the peers' so that load from other processes on the
    # machine hits all of them alike; wall and CPU (process) time are both kept.
    repeats = max(1, args.cold_repeats)
    for r in range(repeats):
        mpc.reset()
        cold_sol, w, c = _timed(lambda: mpc.step(0.0, q0, ref, obs))
        ours.add(w, c)
        ours_iter.add(w, c, cold_sol.iterations)
        if peers and r < max(1, args.peer_repeats):
            cas_res, w, c = _timed(lambda: ocp.solve(X0, U0))
            cas.add(w, c)
            croc_res, w, c = _timed(lambda: solve_fddp(problem, U0, settings.tolerance, 500))
            croc.add(w, c, croc_res.iterations)
    assert cold_sol is not None
    cycle, cycle_cpu = _cycles(robot, settings, max(10, args.cycles))
    out: dict[str, Any] = {
        "nodes": settings.nodes,
        "horizon_s": settings.horizon_s,
        "moving_obstacles": 2,
        "cycle_ms_median": round(float(np.median(cycle)), 3),
        "cycle_ms_p99": round(float(np.percentile(cycle, 99)), 3),
        "cycle_cpu_ms_median": round(float(np.median(cycle_cpu)), 3),
        "cycle_cpu_ms_p99": round(float(np.percentile(cycle_cpu, 99)), 3),
        "cold_solve_ms": round(ours.wall, 2),
        "cold_solve_cpu_ms": round(ours.cpu, 2),
        "cold_iterations": int(cold_sol.iterations),
        "cold_converged": bool(cold_sol.converged),
        "cold_cost": float(cold_sol.cost),
        "our_iter_ms": round(ours_iter.wall, 3),
    }
    if not peers or cas_res is None or croc_res is None:
        return out
    out["crocoddyl_iter_ms_median"] = round(croc.wall, 3)
    out["crocoddyl_iter_cpu_ms_median"] = round(croc.cpu, 3)
    out["crocoddyl_iterations"] = croc_res.iterations
    out["crocoddyl_converged"] = croc_res.converged
    out["crocoddyl_cost"] = croc_res.cost
    out["ratio_vs_crocoddyl"] = round(ours_iter.wall / croc.wall, 4)
    out["ratio_vs_crocoddyl_cpu"] = round(ours_iter.cpu / croc.cpu, 4)
    out["cost_rel_diff_vs_crocoddyl"] = abs(cold_sol.cost - croc_res.cost) / abs(croc_res.cost)
    out["casadi_build_s"] = round(ocp.build_s, 1)
    out["casadi_solve_ms_median"] = round(cas.wall, 2)
    out["casadi_solve_cpu_ms_median"] = round(cas.cpu, 2)
    out["casadi_iterations"] = cas_res.iterations
    out["casadi_status"] = cas_res.status
    out["casadi_cost"] = cas_res.cost
    out["cost_rel_diff_vs_casadi"] = abs(cold_sol.cost - cas_res.cost) / abs(cas_res.cost)
    out["ratio_vs_casadi"] = round(ours.wall / cas.wall, 4)
    out["ratio_vs_casadi_cpu"] = round(ours.cpu / cas.cpu, 4)
    return out
