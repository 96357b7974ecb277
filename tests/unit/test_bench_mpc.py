"""bench mpc: the deployed settings, the warm start, the cycle sample and the CasADi NLP."""

from __future__ import annotations

import numpy as np
import pytest

from agents.mpc import Mpc, MpcSettings
from agents.settings import AgentSettings
from bench.mpc import (
    BARRIER_TERMS,
    Cycle,
    deployed_settings,
    sample_cycles,
    scenario,
    shifted_inputs,
    solve_ours,
)
from common.robot import RobotModel, load_robot


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_robot("dingo_gen3lite")


def test_deployed_settings_are_the_agents(robot: RobotModel) -> None:
    agent = AgentSettings(robot_id="d1")
    s = deployed_settings(robot)
    assert s.iterations_per_step == agent.mpc_iterations
    assert s.nodes == agent.horizon_nodes and s.horizon_s == agent.horizon_s
    assert s.posture_weight == agent.mpc_posture_weight


def test_shifted_inputs_match_the_mpc_warm_start(robot: RobotModel) -> None:
    s = MpcSettings(horizon_s=1.0, nodes=10)
    q0, ref, obs = scenario(robot)
    mpc = Mpc(robot, s)
    sol = mpc.step(0.0, q0, ref, obs)
    for t in (0.02, 0.05, 0.13, 0.99):
        np.testing.assert_array_equal(shifted_inputs(sol, t, s.dt_s), mpc._warm_start(t))


def _cycle(binding: frozenset[str]) -> Cycle:
    z = np.zeros(1)
    return Cycle(0.0, z, z, 1.0, 1.0, 2, binding)


def test_sample_adds_a_cycle_for_each_binding_term() -> None:
    cycles = [_cycle(frozenset()) for _ in range(20)]
    cycles[7] = _cycle(frozenset({"self_collision"}))
    cycles[11] = _cycle(frozenset({"joint_limits", "obstacles"}))
    picked = sample_cycles(cycles, 3)
    for term in ("self_collision", "joint_limits", "obstacles"):
        assert any(term in c.binding for c in picked)
    assert set(BARRIER_TERMS) >= {t for c in picked for t in c.binding}


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_casadi_nlp_minimises_our_cost(robot: RobotModel, solver: str) -> None:
    from bench.mpc_casadi import CasadiOcp

    s = MpcSettings(horizon_s=0.8, nodes=4)
    q0, ref, obs = scenario(robot)
    mpc = Mpc(robot, s)
    problem = mpc.model.bind(0.0, q0, ref, obs)
    ours = solve_ours(problem, s, np.zeros((s.nodes, mpc.nu)))
    ocp = CasadiOcp(problem, solver, compiled=False)  # type: ignore[arg-type]
    X, U = problem.rollout(np.zeros((s.nodes, mpc.nu))), np.zeros((s.nodes, mpc.nu))
    w = ocp.pack(X, U)
    X2, U2 = ocp.unpack(w)
    np.testing.assert_array_equal(X2, X)
    np.testing.assert_array_equal(U2, U)
    # Another cycle's problem (moved start, moved obstacles) through the parameters.
    later = mpc.model.bind(0.3, q0 + 0.01, ref, obs)
    for p in (problem, later):
        r = ocp.solve(p, p.rollout(U), U)
        assert r.success
        mine = solve_ours(p, s, U)
        assert abs(r.cost - mine.cost) <= 1e-6 * abs(mine.cost)
        assert abs(p.cost(p.rollout(r.U), r.U) - r.cost) <= 1e-6 * abs(r.cost)
    assert ours.converged
