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
from typing import Any

import numpy as np

from agents.mpc import Mpc, MpcSettings, Reference, SphereObstacles
from agents.mpc.problem import HorizonProblem
from common.model_cli import home_configuration
from common.robot import RobotModel, load_robot
from common.se3 import exp3

PLANT_DT_S = 1e-3
REPLAN_EVERY = 20


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cycles", type=int, default=400, help="warm MPC cycles to time")
    parser.add_argument("--cold-repeats", type=int, default=5, help="cold solves to time")
    parser.add_argument("--peer-repeats", type=int, default=2, help="solves per peer")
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


def _cold(robot: RobotModel, settings: MpcSettings, repeats: int) -> tuple[list[float], Any, Mpc]:
    q0, ref, obs = scenario(robot)
    times = []
    sol = None
    mpc = Mpc(robot, settings)
    for _ in range(repeats):
        mpc.reset()
        start = time.perf_counter()
        sol = mpc.step(0.0, q0, ref, obs)
        times.append((time.perf_counter() - start) * 1e3)
    return times, sol, mpc


def bound_problem(mpc: Mpc, robot: RobotModel) -> HorizonProblem:
    q0, ref, obs = scenario(robot)
    return mpc.model.bind(0.0, q0, ref, obs)


def run(args: argparse.Namespace) -> dict[str, Any]:
    robot = load_robot("dingo_gen3lite")
    settings = MpcSettings(horizon_s=2.0, nodes=40)
    cold_ms, cold_sol, mpc = _cold(robot, settings, max(1, args.cold_repeats))
    cycle, cycle_cpu = _cycles(robot, settings, max(10, args.cycles))
    out: dict[str, Any] = {
        "nodes": settings.nodes,
        "horizon_s": settings.horizon_s,
        "moving_obstacles": 2,
        "cycle_ms_median": round(float(np.median(cycle)), 3),
        "cycle_ms_p99": round(float(np.percentile(cycle, 99)), 3),
        "cycle_cpu_ms_median": round(float(np.median(cycle_cpu)), 3),
        "cold_solve_ms": round(float(np.median(cold_ms)), 2),
        "cold_iterations": int(cold_sol.iterations),
        "cold_converged": bool(cold_sol.converged),
        "cold_cost": float(cold_sol.cost),
    }
    our_iter_ms = float(np.median(cold_ms)) / max(1, cold_sol.iterations)
    out["our_iter_ms"] = round(our_iter_ms, 3)
    if args.no_peers:
        return out
    from bench.mpc_casadi import CasadiOcp
    from bench.mpc_crocoddyl import solve_fddp

    problem = bound_problem(mpc, robot)
    U0 = np.zeros((settings.nodes, mpc.nu))
    croc = [
        solve_fddp(problem, U0, settings.tolerance, 500) for _ in range(max(1, args.peer_repeats))
    ]
    c_iter = float(np.median([c.iter_ms for c in croc]))
    out["crocoddyl_iter_ms_median"] = round(c_iter, 3)
    out["crocoddyl_iterations"] = croc[0].iterations
    out["crocoddyl_converged"] = croc[0].converged
    out["crocoddyl_cost"] = croc[0].cost
    out["ratio_vs_crocoddyl"] = round(our_iter_ms / c_iter, 4)
    out["cost_rel_diff_vs_crocoddyl"] = abs(cold_sol.cost - croc[0].cost) / abs(croc[0].cost)
    ocp = CasadiOcp(problem)
    X0 = problem.rollout(U0)
    cas = [ocp.solve(X0, U0) for _ in range(max(1, args.peer_repeats))]
    c_ms = float(np.median([c.solve_ms for c in cas]))
    out["casadi_solve_ms_median"] = round(c_ms, 2)
    out["casadi_iterations"] = cas[0].iterations
    out["casadi_status"] = cas[0].status
    out["casadi_cost"] = cas[0].cost
    out["cost_rel_diff_vs_casadi"] = abs(cold_sol.cost - cas[0].cost) / abs(cas[0].cost)
    out["ratio_vs_casadi"] = round(float(np.median(cold_ms)) / c_ms, 4)
    return out
