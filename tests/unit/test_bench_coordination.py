"""bench.coordination's checks: the exact solver at scale, ground-truth arrivals and the
network re-time latency, on hand-made data."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np

from bench.coordination import (
    exact_bottleneck_s,
    fleet_instance,
    makespan_lower_bound_s,
    network_resync_ms,
    true_arrivals,
)
from coordinator.assignment import GraspTask, assign_makespan


def _brute_makespan(E: np.ndarray) -> float:
    """E: slots x robots."""
    S, R = E.shape
    return min(max(E[s, r] for s, r in enumerate(p)) for p in itertools.permutations(range(R), S))


def test_the_exact_bottleneck_matches_brute_force_and_assign_makespan():
    rng = np.random.default_rng(3)
    for _ in range(20):
        E = rng.uniform(1.0, 20.0, size=(5, 4))  # robots x slots
        E[rng.random(E.shape) < 0.15] = np.inf
        tasks = [GraspTask("a", (E[:, :2],)), GraspTask("b", (E[:, 2:],))]
        robots = [f"r{i}" for i in range(5)]
        best = exact_bottleneck_s(robots, tasks)
        assert best == _brute_makespan(E.T)
        if np.isfinite(best):
            assert assign_makespan(robots, tasks).makespan_s == best
            assert makespan_lower_bound_s(tasks) <= best


def test_the_exact_bottleneck_at_scale_agrees_with_assign_makespan():
    robots, tasks = fleet_instance(np.random.default_rng(0), 16, 32)
    assert exact_bottleneck_s(robots, tasks) == assign_makespan(robots, tasks).makespan_s


class _Line:
    """A model whose tool is its base position plus (q[3], 0, 0.5)."""

    def fk(self, q: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        T[:3, 3] = [q[0] + q[3], q[1], 0.5]
        return T


def test_true_arrivals_use_the_interpolated_true_base_and_the_arm_joints():
    target = np.array([1.0, 0.0, 0.5])
    truth = {"d1": [(0.0, np.array([0.0, 0.0, 0.0])), (1.0, np.array([1.0, 0.0, 0.0]))]}
    # Odometry in q[:3] says the base never moved: only the truth brings the tool there.
    joints = {"d1": [(t, np.array([0.0, 0.0, 0.0, 0.0])) for t in np.arange(0.0, 1.01, 0.1)]}
    got = true_arrivals({"d1": _Line()}, {"d1": target}, truth, joints, tol_m=0.015)
    assert abs(got["d1"] - 1.0) < 1e-9
    # The arm reaching 0.5 m out gets there at t = 0.5.
    joints = {"d1": [(t, np.array([0.0, 0.0, 0.0, 0.5])) for t in np.arange(0.0, 1.01, 0.1)]}
    got = true_arrivals({"d1": _Line()}, {"d1": target}, truth, joints, tol_m=0.015)
    assert abs(got["d1"] - 0.5) < 1e-9
    # Never within the tolerance: not arrived.
    far = {"d1": np.array([5.0, 0.0, 0.5])}
    assert true_arrivals({"d1": _Line()}, far, truth, joints) == {}


def test_network_resync_runs_from_the_first_slipping_plan_to_the_last_partner_goal():
    g = lambda a: SimpleNamespace(arrive_at=a)  # noqa: E731
    # Old arrival 5.0, slip threshold 0.5: a plan predicting 5.4 is on time, 5.6 slips.
    plan = lambda pred: SimpleNamespace(stamp=1.0, eta_s=pred - 1.0, goal_reached=False)  # noqa: E731
    plans = [
        (10.00, "d1", plan(5.4)),
        (10.01, "d2", plan(5.0)),
        (10.02, "d1", plan(5.6)),
        (10.04, "d1", plan(5.7)),
        (10.06, "d1", plan(5.8)),
    ]
    goals = [
        (9.0, "d2", g(5.0)),  # the schedule before
        (10.045, "d1", g(7.5)),
        (10.047, "d2", g(7.5)),
        (10.050, "d3", g(7.5)),
    ]
    replans = [(10.051, {"arrive_at": 7.5, "shift_s": 2.5, "resync_ms": 1.0})]
    first, last = network_resync_ms(replans, plans, goals, ["d1", "d2", "d3"], 0.5)
    assert len(first) == 1 and abs(first[0] - 30.0) < 1e-6  # 10.020 -> 10.050
    assert len(last) == 1 and abs(last[0] - 10.0) < 1e-6  # 10.040 -> 10.050
    # A partner whose re-timed goal never came: nothing measured.
    assert network_resync_ms(replans, plans, goals[:3], ["d1", "d2", "d3"], 0.5) == ([], [])
