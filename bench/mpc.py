"""Whole-body SLQ-MPC in its deployed configuration against FATROP, IPOPT and Crocoddyl on the same OCP.

Scenario: the Dingo-O + Gen3 Lite at its home posture, an end-effector target 1.5 m away, every
constraint active (joint and input limits, wheel speeds, self-collision, and two moving obstacle
spheres that cross the path), while a 1 kHz kinematic plant follows the MPC's policy and the MPC
replans at 50 Hz.

* Deployed configuration: the MPC settings the agent's controller builds from the default agent
  settings (:func:`deployed_settings`: horizon, nodes, SLQ iterations per cycle, line search or
  full step, posture weight), warm-started from the shifted last solution. ``cycle_ms_*`` time
  those cycles; ``iter_ms_median`` is a cycle's time over its iterations.
* ``binding_terms``: for each barrier term, the fraction of the timed cycles in which its
  penalty on the cycle's predicted trajectory is non-zero (the constraint is within the
  barrier's activation distance somewhere on the horizon), so a reader sees which constraints
  the timed cycles actually had to handle.
* Peers, on ``--peer-cycles`` cycles sampled evenly from the timed ones (and the first cycle where
  a barrier binds if none of those has it): the very problem of that
  cycle (start state, references and obstacle positions at the node times) from the very warm
  start (the shifted last solution, rolled out), each solved to its tolerance; our SLQ solves
  it too, to its tolerance, with line search. Only the solver call is timed, never the building
  of models or NLPs. ``<peer>_iter_ms_median`` is the median of solve time over iterations,
  ``ratio_vs_<peer>`` our deployed ``iter_ms_median`` over it, ``solve_ratio_vs_<peer>`` our
  solve to tolerance over the peer's, and ``cost_rel_diff_vs_<peer>`` the median relative
  difference of the converged costs, both evaluated by our cost function on the rollout of the
  inputs. ``*_cpu`` keys are the same figures in process CPU time, which a loaded machine
  inflates less than wall time. See ``peers`` in the output for each peer's configuration.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.control import Controller
from agents.mpc import Mpc, MpcSettings, MpcSolution, Reference, SphereObstacles
from agents.mpc.problem import HorizonProblem
from agents.mpc.solver import SlqSolver
from agents.settings import AgentSettings
from common.robot import RobotModel, home_configuration, load_robot
from common.se3 import exp3

Array = NDArray[np.float64]

PLANT_DT_S = 1e-3
REPLAN_EVERY = 20
#: The barrier terms whose binding the bench reports.
BARRIER_TERMS: tuple[str, ...] = (
    "joint_limits",
    "input_limits",
    "wheel_speed_limits",
    "self_collision",
    "obstacles",
)
#: Iteration cap of every solve to tolerance (ours and the peers').
MAX_ITERATIONS = 500
#: KKT tolerance of FATROP and IPOPT.
NLP_TOLERANCE = 1e-8


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cycles", type=int, default=400, help="deployed MPC cycles to time")
    parser.add_argument("--cold-repeats", type=int, default=3, help="cold solves to time")
    parser.add_argument(
        "--peer-cycles", type=int, default=8, help="timed cycles every peer solves as well"
    )
    parser.add_argument("--no-peers", action="store_true", help="skip FATROP, IPOPT, Crocoddyl")
    parser.add_argument(
        "--interpreted",
        action="store_true",
        help="evaluate FATROP's and IPOPT's NLP as expanded SX in CasADi's virtual machine "
        "instead of calls of the compiled (C, gcc) stage and terminal functions",
    )
    parser.add_argument(
        "--no-compiled-crocoddyl",
        action="store_true",
        help="skip Crocoddyl's C++ peer (its first run builds .venv-croc with pin 4.0.0 and "
        "compiles the driver, about a minute)",
    )


def deployed_settings(robot: RobotModel) -> MpcSettings:
    """The MPC settings the agent runs: those its controller builds from the default agent
    settings (``agents.settings.AgentSettings``, ``agents.control.Controller``)."""
    return Controller(robot, AgentSettings(robot_id="d1")).mpc.settings


def scenario(robot: RobotModel) -> tuple[Array, Reference, SphereObstacles]:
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


def shifted_inputs(last: MpcSolution, t: float, dt: float) -> Array:
    """The warm start of a cycle at ``t`` [s]: the last solution's inputs shifted to the new
    start time, zero-order hold past its end (as :class:`agents.mpc.Mpc` does)."""
    N = last.inputs.shape[0]
    shift = (t - float(last.times[0])) / dt
    idx = np.minimum(np.floor(shift + np.arange(N) + 1e-9).astype(int), N - 1)
    return np.asarray(last.inputs[idx], dtype=np.float64).copy()


@dataclass(frozen=True)
class Cycle:
    """One timed deployed cycle: its problem's inputs, warm start, time and what bound."""

    t: float
    q: Array
    warm_inputs: Array
    wall_ms: float
    cpu_ms: float
    iterations: int
    binding: frozenset[str]


def run_cycles(robot: RobotModel, settings: MpcSettings, n: int) -> list[Cycle]:
    """``n`` deployed cycles while the plant follows the policy; the run restarts from the start
    when the goal is reached, so that every timed cycle is a moving, constrained one."""
    q0, ref, obs = scenario(robot)
    mpc = Mpc(robot, settings)
    q = q0.copy()
    sol = mpc.step(0.0, q, ref, obs)  # cold start, not timed
    cycles: list[Cycle] = []
    i = 0
    while len(cycles) < n:
        t = i * PLANT_DT_S
        if i > 0 and i % REPLAN_EVERY == 0:
            warm = shifted_inputs(sol, t, settings.dt_s)
            q_now = q.copy()
            start, cstart = time.perf_counter(), time.process_time()
            sol = mpc.step(t, q, ref, obs)
            wall = (time.perf_counter() - start) * 1e3
            cpu = (time.process_time() - cstart) * 1e3
            terms = mpc.model.bind(t, q_now, ref, obs).term_costs(sol.states, sol.inputs)
            binding = frozenset(k for k in BARRIER_TERMS if terms.get(k, 0.0) > 0.0)
            cycles.append(Cycle(t, q_now, warm, wall, cpu, sol.iterations, binding))
            if sol.goal_reached:
                q = q0.copy()
                mpc.reset()
                sol = mpc.step(0.0, q, ref, obs)
                i = 0
        q = q + PLANT_DT_S * mpc.rates(q, sol.policy.input(t, q))
        i += 1
    return cycles


def sample_cycles(cycles: list[Cycle], n: int) -> list[Cycle]:
    """``n`` cycles spread evenly over the run, plus, for each barrier term that binds in some
    cycle but in none of those, the first cycle where it binds: the peers see every kind of
    active constraint the timed cycles saw."""
    picks = set(np.linspace(0, len(cycles) - 1, n).astype(int).tolist())
    for term in BARRIER_TERMS:
        if not any(term in cycles[i].binding for i in picks):
            first = next((i for i, c in enumerate(cycles) if term in c.binding), None)
            if first is not None:
                picks.add(first)
    return [cycles[i] for i in sorted(picks)]


@dataclass(frozen=True)
class PeerSolve:
    """A solve to tolerance of one cycle's problem: wall time of the solver call [ms],
    iterations, whether it met its tolerance, and the cost by our function."""

    solve_ms: float
    iterations: int
    converged: bool
    cost: float
    cpu_ms: float = float("nan")

    @property
    def iter_ms(self) -> float:
        return self.solve_ms / max(self.iterations, 1)

    @property
    def iter_cpu_ms(self) -> float:
        return self.cpu_ms / max(self.iterations, 1)


def _our_cost(problem: HorizonProblem, U: Array) -> float:
    """Our cost of the rollout of ``U``: every solver's inputs judged by the same function."""
    return problem.cost(problem.rollout(U), U)


def solve_ours(problem: HorizonProblem, settings: MpcSettings, U_init: Array) -> PeerSolve:
    """Our SLQ (line search) to tolerance from ``U_init``, with a fresh regularisation."""
    solver = SlqSolver(settings)
    start, cstart = time.perf_counter(), time.process_time()
    res = solver.solve(problem, U_init, MAX_ITERATIONS, line_search=True)
    ms = (time.perf_counter() - start) * 1e3
    cpu = (time.process_time() - cstart) * 1e3
    return PeerSolve(ms, res.iterations, res.converged, _our_cost(problem, res.U), cpu)


def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else float("nan")


def _summary(
    name: str, ours: list[PeerSolve], peer: list[PeerSolve], iter_ms: float, iter_cpu_ms: float
) -> dict[str, Any]:
    rel = [abs(o.cost - p.cost) / abs(p.cost) for o, p in zip(ours, peer, strict=True)]
    peer_iter = _median([p.iter_ms for p in peer])
    peer_solve = _median([p.solve_ms for p in peer])
    return {
        f"{name}_iter_ms_median": round(peer_iter, 4),
        f"{name}_solve_ms_median": round(peer_solve, 3),
        f"{name}_iterations_median": _median([float(p.iterations) for p in peer]),
        f"{name}_converged_fraction": sum(p.converged for p in peer) / len(peer),
        f"{name}_iter_cpu_ms_median": round(_median([p.iter_cpu_ms for p in peer]), 4),
        f"ratio_vs_{name}": round(iter_ms / peer_iter, 4),
        f"ratio_vs_{name}_cpu": round(iter_cpu_ms / _median([p.iter_cpu_ms for p in peer]), 4),
        f"solve_ratio_vs_{name}": round(_median([o.solve_ms for o in ours]) / peer_solve, 4),
        f"cost_rel_diff_vs_{name}": _median(rel),
        f"cost_rel_diff_vs_{name}_max": max(rel),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    robot = load_robot("dingo_gen3lite")
    settings = deployed_settings(robot)
    q0, ref, obs = scenario(robot)
    mpc = Mpc(robot, settings)
    cold_ms: list[float] = []
    cold = mpc.step(0.0, q0, ref, obs)
    for _ in range(max(1, args.cold_repeats)):
        mpc.reset()
        cold = mpc.step(0.0, q0, ref, obs)
        cold_ms.append(cold.solve_ms)
    cycles = run_cycles(robot, settings, max(10, args.cycles))
    wall = [c.wall_ms for c in cycles]
    cpu = [c.cpu_ms for c in cycles]
    iter_ms = _median([c.wall_ms / max(c.iterations, 1) for c in cycles])
    out: dict[str, Any] = {
        "conditions": {
            "horizon_s": settings.horizon_s,
            "nodes": settings.nodes,
            "dt_s": settings.dt_s,
            "iterations_per_cycle": settings.iterations_per_step,
            "line_search_per_cycle": settings.rti_line_search,
            "replan_hz": 1.0 / (REPLAN_EVERY * PLANT_DT_S),
            "warm_start": "shifted last solution (zero-order hold), rolled out",
            "slq_tolerance": settings.tolerance,
            "nlp_tolerance": NLP_TOLERANCE,
            "moving_obstacles": int(obs.count),
            "constraints": "relaxed log barriers in the cost for every peer (no hard inequalities)",
            "timed": "the solver call only; building models and NLPs is excluded for every peer",
        },
        "cycles": len(cycles),
        "cycle_ms_median": round(_median(wall), 3),
        "cycle_ms_p99": round(float(np.percentile(wall, 99)), 3),
        "cycle_cpu_ms_median": round(_median(cpu), 3),
        "cycle_cpu_ms_p99": round(float(np.percentile(cpu, 99)), 3),
        "iter_ms_median": round(iter_ms, 4),
        "binding_terms": {
            k: round(sum(k in c.binding for c in cycles) / len(cycles), 4) for k in BARRIER_TERMS
        },
        "cold_solve_ms": round(_median(cold_ms), 2),
        "cold_iterations": int(cold.iterations),
        "cold_converged": bool(cold.converged),
    }
    if args.no_peers:
        return out
    iter_cpu_ms = _median([c.cpu_ms / max(c.iterations, 1) for c in cycles])
    out["iter_cpu_ms_median"] = round(iter_cpu_ms, 4)
    out.update(_peers(args, robot, settings, cycles, iter_ms, iter_cpu_ms))
    return out


def _peers(
    args: argparse.Namespace,
    robot: RobotModel,
    settings: MpcSettings,
    cycles: list[Cycle],
    iter_ms: float,
    iter_cpu_ms: float,
) -> dict[str, Any]:
    from bench.mpc_casadi import CasadiOcp
    from bench.mpc_crocoddyl import solve_fddp

    q0, ref, obs = scenario(robot)
    model = Mpc(robot, settings).model
    compiled = not args.interpreted
    template = model.bind(0.0, q0, ref, obs)
    nlps = {
        name: CasadiOcp(template, name, NLP_TOLERANCE, compiled=compiled)
        for name in ("fatrop", "ipopt")
    }
    sampled = sample_cycles(cycles, max(1, args.peer_cycles))
    ours: list[PeerSolve] = []
    peers: dict[str, list[PeerSolve]] = {"fatrop": [], "ipopt": [], "crocoddyl_python_models": []}
    with_cpp = not getattr(args, "no_compiled_crocoddyl", False)
    if with_cpp:
        peers = {"crocoddyl": [], **peers}
    # Per cycle, every solver in turn: load from other processes falls on all of them alike.
    for c in sampled:
        problem = model.bind(c.t, c.q, ref, obs)
        U0 = c.warm_inputs
        X0 = problem.rollout(U0)
        ours.append(solve_ours(problem, settings, U0))
        for name, nlp in nlps.items():
            cstart = time.process_time()
            r = nlp.solve(problem, X0, U0)
            cpu = (time.process_time() - cstart) * 1e3
            peers[name].append(
                PeerSolve(r.solve_ms, r.iterations, r.success, _our_cost(problem, r.U), cpu)
            )
        fr = solve_fddp(problem, U0, settings.tolerance, MAX_ITERATIONS)
        peers["crocoddyl_python_models"].append(
            PeerSolve(
                fr.solve_ms, fr.iterations, fr.converged, _our_cost(problem, fr.U), fr.solve_cpu_ms
            )
        )
    croc_check = None
    if with_cpp:
        from bench.mpc_crocoddyl_cpp import solve_compiled

        # One driver process solves the sampled problems back to back (only solve() timed);
        # it first checks its model's cost and derivatives against ours on each problem.
        problems = [(model.bind(c.t, c.q, ref, obs), c.warm_inputs) for c in sampled]
        results = solve_compiled(problems, settings.tolerance, MAX_ITERATIONS)
        for (problem, _), cr in zip(problems, results, strict=True):
            peers["crocoddyl"].append(
                PeerSolve(
                    cr.solve_ms,
                    cr.iterations,
                    cr.converged,
                    _our_cost(problem, cr.U),
                    cr.solve_cpu_ms,
                )
            )
        croc_check = max(cr.warm_cost_rel_diff for cr in results)
    out: dict[str, Any] = {
        "peer_cycles": len(sampled),
        "peer_cycles_binding": {
            k: round(sum(k in c.binding for c in sampled) / len(sampled), 4) for k in BARRIER_TERMS
        },
        "ours_solve_ms_median": round(_median([o.solve_ms for o in ours]), 3),
        "ours_solve_iterations_median": _median([float(o.iterations) for o in ours]),
        "ours_solve_iter_ms_median": round(_median([o.iter_ms for o in ours]), 4),
        "ours_converged_fraction": sum(o.converged for o in ours) / len(ours),
        "peers": {
            "fatrop": (
                "CasADi nlpsol('fatrop'): stage-wise structure detected ('auto'), exact Hessian, "
                + (
                    "NLP of calls of one stage and one terminal function (cost, dynamics and "
                    "their first and second derivatives) compiled to C by gcc -O2, "
                    if compiled
                    else "SX functions expanded, interpreted by CasADi's virtual machine, "
                )
                + f"tol {NLP_TOLERANCE:g}; multiple shooting, barriers as our cost terms"
            ),
            "ipopt": (
                "CasADi nlpsol('ipopt') on the same NLP (MUMPS, exact Hessian, "
                f"{'compiled stage functions' if compiled else 'interpreted SX'}), "
                f"tol {NLP_TOLERANCE:g}; the generic sparse NLP reference"
            ),
            "crocoddyl": (
                "Crocoddyl 3.2.1's C++ SolverFDDP (one thread) over a custom C++ action model "
                "of the same OCP (bench/crocoddyl_cpp: our midpoint-yaw base, arm chain, every "
                "cost and relaxed barrier, analytic Gauss-Newton derivatives), pin 4.0.0 in "
                f".venv-croc, g++ -O2; th_stop {settings.tolerance:g}, from our rollout of the "
                "same warm start; its cost and derivatives checked against ours on every "
                "problem; Crocoddyl at its best"
            ),
            "crocoddyl_python_models": (
                "Crocoddyl FDDP over Python action models calling our cost and dynamics code "
                f"(th_stop {settings.tolerance:g}): not Crocoddyl at its best (its time is "
                "mostly the Python callbacks); kept beside the C++ peer to show what they cost"
            ),
        },
        "crocoddyl_model_check_rel_diff_max": croc_check,
        "nlp_build_s": {name: round(n.build_s, 1) for name, n in nlps.items()},
        "fatrop_stages": int(nlps["fatrop"].solver.stats().get("N", -1)),
    }
    for name, solves in peers.items():
        out.update(_summary(name, ours, solves, iter_ms, iter_cpu_ms))
    return out
