"""The compiled Crocoddyl peer's Python side: exchange file, problem export, sameness check.

Nothing here builds the peer's environment or driver (that is ``make bench-croc``, which checks
the compiled model against ours on every problem it solves).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agents.mpc import Mpc
from agents.mpc.costs import CostTerm, NodeContext, Quadratic
from agents.mpc.problem import BoundCost, HorizonProblem
from bench.mpc import deployed_settings, scenario
from bench.mpc_crocoddyl_cpp import (
    CompiledPeerError,
    check_sameness,
    check_trajectories,
    problem_arrays,
    read_arrays,
    robot_arrays,
    write_arrays,
)
from common.robot import load_robot


@pytest.fixture(scope="module")
def problem() -> HorizonProblem:
    robot = load_robot("dingo_gen3lite")
    settings = deployed_settings(robot)
    q0, ref, obs = scenario(robot)
    return Mpc(robot, settings).model.bind(0.3, q0, ref, obs)


def test_named_arrays_round_trip(tmp_path: Path) -> None:
    arrays: dict[str, Any] = {
        "a/scalar": 3.0,
        "b": np.arange(6.0).reshape(2, 3),
        "c": np.zeros((2, 0, 3)),
    }
    path = tmp_path / "x.bin"
    write_arrays(path, arrays)
    back = read_arrays(path)
    assert list(back) == list(arrays)
    for k, v in arrays.items():
        np.testing.assert_array_equal(back[k], np.asarray(v))


def test_read_rejects_a_foreign_file(tmp_path: Path) -> None:
    path = tmp_path / "x.bin"
    path.write_bytes(b"NOPE")
    with pytest.raises(CompiledPeerError, match="named-array"):
        read_arrays(path)


def test_every_term_of_the_bench_problem_is_exported(problem: HorizonProblem) -> None:
    N = problem.N
    U0 = np.zeros((N, problem.model.nu))
    checks = check_trajectories(problem, U0, 2)
    out = problem_arrays(problem, U0, "p0/", checks)
    assert out["p0/terms"] == len(problem.costs)
    assert out["p0/checks"] == 3
    kinds = {int(np.asarray(out[f"p0/t{j}/kind"])) for j in range(len(problem.costs))}
    assert kinds == set(range(1, 9)) - {2}  # no base target in the bench's scenario
    for j, c in enumerate(problem.costs):
        np.testing.assert_array_equal(out[f"p0/t{j}/node_weights"], c.node_weights)
    assert robot_arrays(problem)["robot/N"] == N


def test_a_term_the_compiled_model_lacks_is_refused(problem: HorizonProblem) -> None:
    class Unknown(CostTerm):
        def value(self, ctx: NodeContext) -> np.ndarray:
            return np.zeros(ctx.x.shape[0])

        def quadratic(self, ctx: NodeContext) -> Quadratic:
            raise NotImplementedError

    extra = BoundCost("mystery", Unknown(), np.ones(problem.N + 1))
    odd = dataclasses.replace(problem, costs=(*problem.costs, extra))
    U0 = np.zeros((problem.N, problem.model.nu))
    with pytest.raises(CompiledPeerError, match="mystery"):
        problem_arrays(odd, U0, "p0/", [])


def test_sameness_check_accepts_ours_and_refuses_a_difference(problem: HorizonProblem) -> None:
    U0 = np.zeros((problem.N, problem.model.nu))
    X0 = problem.rollout(U0)
    lq = problem.approximate(X0, U0)
    theirs = {k: np.array(getattr(lq, k)) for k in ("lx", "lxx", "lu", "luu", "A", "B")}
    theirs["cost"] = np.array([lq.cost])
    assert check_sameness(problem, X0, U0, theirs, "the warm start") == 0.0
    theirs["lx"] = theirs["lx"] * (1.0 + 1e-4)
    with pytest.raises(CompiledPeerError, match="lx"):
        check_sameness(problem, X0, U0, theirs, "the warm start")
