"""Exact makespan assignment: optimal against brute force, never greedy, infeasible bids out."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from common.errors import InvalidInputError
from common.messages import BidReply
from coordinator.assignment import (
    CROSSING_PENALTY_S,
    GraspTask,
    InfeasibleAssignmentError,
    TeamAssignment,
    assign_brute_force,
    assign_makespan,
    eta_from_bids,
    grasp_task_from_eta,
    min_cost_assignment,
    min_makespan_assignment,
    uncrossed,
)

INF = np.inf


def _random_instance(rng: np.random.Generator, i: int) -> tuple[list[str], list[GraspTask]]:
    n_tasks = 1 if i % 3 == 0 else int(rng.integers(2, 4))
    n_robots = int(rng.integers(2, 7))
    tasks = []
    for t in range(n_tasks):
        cands = []
        for _c in range(int(rng.integers(1, 3))):
            k = 2 if n_tasks > 1 or i % 5 else int(rng.integers(2, 4))
            if i % 2:  # integer ETAs: many ties, so the tie-break matters
                E = rng.integers(1, 6, size=(n_robots, k)).astype(float)
            else:
                E = rng.uniform(1.0, 30.0, size=(n_robots, k))
            E[rng.random(E.shape) < 0.2] = INF
            if i % 7 == 0:
                E[rng.random(E.shape) < 0.05] = -1.0  # an infeasible bid as the wire sends it
            cands.append(E)
        tasks.append(GraspTask(f"box{t}", tuple(cands)))
    return [f"d{r}" for r in range(n_robots)], tasks


def _solve(fn, robots, tasks):  # type: ignore[no-untyped-def]
    try:
        return fn(robots, tasks)
    except InfeasibleAssignmentError:
        return None


def test_optimal_against_brute_force_on_200_random_instances() -> None:
    rng = np.random.default_rng(2026)
    n_multi = n_feasible = 0
    for i in range(200):
        robots, tasks = _random_instance(rng, i)
        exact = _solve(assign_makespan, robots, tasks)
        brute = _solve(assign_brute_force, robots, tasks)
        assert (exact is None) == (brute is None), f"instance {i}"
        if exact is None or brute is None:
            continue
        n_feasible += 1
        n_multi += len(tasks) > 1
        assert exact.makespan_s == pytest.approx(brute.makespan_s, abs=1e-9), f"instance {i}"
        assert exact.total_s == pytest.approx(brute.total_s, abs=1e-9), f"instance {i}"
        # The reported teams are consistent: distinct robots, ETAs read from the matrices.
        used = [r for t in exact.teams for r in t.robots]
        assert len(used) == len(set(used))
        for task, team in zip(tasks, exact.teams, strict=True):
            E = task.candidate_eta_s[team.candidate]
            for g, rid in enumerate(team.robots):
                assert E[robots.index(rid), g] == team.eta_s[g] and np.isfinite(team.eta_s[g])
                assert team.eta_s[g] >= 0
    assert n_feasible > 100 and n_multi > 40, (n_feasible, n_multi)


def test_hungarian_matches_brute_force_minimum_sum() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        n, m = int(rng.integers(1, 5)), int(rng.integers(4, 7))
        C = rng.integers(0, 9, size=(n, m)).astype(float)
        cols = min_cost_assignment(C)
        assert len(set(cols.tolist())) == n
        best = min(sum(C[i, p[i]] for i in range(n)) for p in itertools.permutations(range(m), n))
        assert C[np.arange(n), cols].sum() == best


def test_not_greedy() -> None:
    # Greedy (each grasp takes its fastest free robot) gives d1 to grasp 0 and then 9 s for
    # grasp 1; the optimum gives d2 to grasp 0 and d1 to grasp 1: makespan 4.
    eta = np.array([[1.0, 3.0], [4.0, 9.0]])
    a = assign_makespan(["d1", "d2"], GraspTask("box", (eta,)))
    assert a.teams[0].robots == ("d2", "d1") and a.makespan_s == 4.0 and a.total_s == 7.0


def test_ties_on_makespan_are_broken_by_total_time() -> None:
    eta = np.array([[5.0, 5.0], [1.0, 5.0], [5.0, 1.0]])
    a = assign_makespan(["d1", "d2", "d3"], GraspTask("box", (eta,)))
    assert a.makespan_s == 1.0 and a.teams[0].robots == ("d2", "d3")
    eta = np.array([[5.0, 2.0], [5.0, 5.0], [3.0, 5.0]])  # makespan 5 either way; total 7 vs 10
    a = assign_makespan(["d1", "d2", "d3"], GraspTask("box", (eta,)))
    assert (a.makespan_s, a.total_s) == (3.0, 5.0)


def test_picks_the_best_candidate_and_partitions_teams_across_boxes() -> None:
    near_x = np.array([[2.0, 2.0], [2.0, 2.0], [9.0, 9.0], [9.0, 9.0]])
    near_y = np.array([[9.0, 9.0], [9.0, 9.0], [3.0, 3.0], [3.0, 3.0]])
    box_a = GraspTask("a", (np.full((4, 2), 20.0), near_x))
    box_b = GraspTask("b", (near_y,))
    a = assign_makespan(["d1", "d2", "d3", "d4"], [box_a, box_b])
    assert a.team("a").candidate == 1 and set(a.team("a").robots) == {"d1", "d2"}
    assert set(a.team("b").robots) == {"d3", "d4"} and a.makespan_s == 3.0
    with pytest.raises(InvalidInputError, match="not in this assignment"):
        a.team("c")


def test_infeasible_bids_are_never_used_and_reasons_are_clear() -> None:
    eta = np.array([[1.0, INF], [INF, 2.0], [0.5, -1.0]])
    a = assign_makespan(["d1", "d2", "d3"], GraspTask("box", (eta,)))
    assert a.teams[0].robots == ("d3", "d2")
    with pytest.raises(InfeasibleAssignmentError, match="at least 4 robots"):
        assign_makespan(["d1", "d2", "d3"], [GraspTask("a", (eta,)), GraspTask("b", (eta,))])
    blocked = np.array([[1.0, INF], [2.0, INF]])
    with pytest.raises(InfeasibleAssignmentError, match="no robot can reach"):
        assign_makespan(["d1", "d2"], GraspTask("box", (blocked,)))
    one_robot = np.array([[1.0, 1.0], [INF, INF]])
    with pytest.raises(InfeasibleAssignmentError, match="distinct robots"):
        assign_makespan(["d1", "d2"], GraspTask("box", (one_robot,)))
    assert min_makespan_assignment(one_robot) is None


def test_invalid_problems_are_rejected() -> None:
    with pytest.raises(InvalidInputError, match="expected \\(2, k >= 1\\)"):
        assign_makespan(["d1", "d2"], GraspTask("box", (np.ones((3, 2)),)))
    with pytest.raises(InvalidInputError, match="repeat"):
        assign_makespan(["d1", "d1"], GraspTask("box", (np.ones((2, 2)),)))
    rng = np.random.default_rng(5)
    many = [
        GraspTask(f"b{i}", (rng.uniform(1, 9, (30, 2)), rng.uniform(1, 9, (30, 2))))
        for i in range(13)
    ]
    with pytest.raises(InvalidInputError, match="max_nodes"):
        assign_makespan([f"r{i}" for i in range(30)], many, max_nodes=5)


def test_branch_and_bound_chooses_candidates_exactly_at_fleet_scale() -> None:
    """8 boxes with 2 candidates each (256 combinations) and 20 robots: the same optimum as
    solving every combination."""
    rng = np.random.default_rng(11)
    robots = [f"r{i}" for i in range(20)]
    tasks = [
        GraspTask(f"b{i}", tuple(rng.uniform(5, 40, (20, 2)) for _ in range(2))) for i in range(8)
    ]
    a = assign_makespan(robots, tasks)
    best = None
    for combo in itertools.product(range(2), repeat=8):
        E = np.hstack([t.candidate_eta_s[c] for t, c in zip(tasks, combo, strict=True)]).T
        solved = min_makespan_assignment(E)
        assert solved is not None
        value = (solved[1], solved[2])
        if best is None or value < best:
            best = value
    assert best is not None
    assert a.makespan_s == pytest.approx(best[0]) and a.total_s == pytest.approx(best[1])


def test_eta_from_bids_and_split_by_candidate() -> None:
    rep = BidReply(
        request_id="q1",
        robot_id="d1",
        feasible=np.array([True, False, True, True]),
        eta_s=np.array([3.0, -1.0, 4.0, 5.0]),
        q=np.zeros((4, 9)),
    )
    short = BidReply(
        request_id="q1",
        robot_id="d2",
        feasible=np.array([True]),
        eta_s=np.array([1.0]),
        q=np.zeros((1, 9)),
    )
    E = eta_from_bids(["d1", "d2", "d3"], {"d1": rep, "d2": short}, 4)
    np.testing.assert_array_equal(E[0], [3.0, INF, 4.0, 5.0])
    assert np.all(np.isinf(E[1:]))
    task = grasp_task_from_eta("box", E, [(0, 0), (0, 1), (1, 1), (1, 0)])
    np.testing.assert_array_equal(task.candidate_eta_s[0][0], [3.0, INF])
    np.testing.assert_array_equal(task.candidate_eta_s[1][0], [5.0, 4.0])


def test_a_pair_whose_ways_cross_swaps_its_grasps_when_that_is_quicker() -> None:
    """The lab's start: d1 south-west, d2 north-west of the box; the makespan's pick sent d1
    round to the north face and d2 to the south one, across each other's way (they blocked
    each other until the approach timed out). Passing costs CROSSING_PENALTY_S the ETAs do
    not know: the swap, each to its own side, is quicker."""
    starts = {"d1": (-3.0, -1.0), "d2": (-3.0, 0.6)}
    stances = {
        ("d1", 0): (-1.24, 1.07),
        ("d2", 0): (-1.24, 1.07),
        ("d1", 1): (-1.22, -0.47),
        ("d2", 1): (-1.22, -0.47),
    }
    team = TeamAssignment("t", 1, ("d1", "d2"), (10.6, 9.5))
    eta = {("d1", 0): 10.6, ("d2", 1): 9.5, ("d1", 1): 9.0, ("d2", 0): 11.0}
    out = uncrossed(team, eta, starts, stances)
    assert out.robots == ("d2", "d1") and out.eta_s == (11.0, 9.0)
    assert out.task_id == "t" and out.candidate == 1
    # Unless the swap is slower still, penalty and all, or infeasible.
    slow = {**eta, ("d2", 0): 10.6 + CROSSING_PENALTY_S + 0.1}
    assert uncrossed(team, slow, starts, stances) is team
    assert uncrossed(team, {**eta, ("d1", 1): math.inf}, starts, stances) is team
    # Ways that do not cross are left as the makespan chose them.
    kept = TeamAssignment("t", 1, ("d2", "d1"), (11.0, 9.0))
    assert uncrossed(kept, eta, starts, stances) is kept
    assert uncrossed(TeamAssignment("t", 0, ("d1",), (3.0,)), eta, starts, stances).robots == (
        "d1",
    )
