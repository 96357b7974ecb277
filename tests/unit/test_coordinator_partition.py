"""Task partitioning's pure rules: urgency, preemption, and the joint assignment by priority
class, against the brute-force assignment on random instances."""

from __future__ import annotations

import numpy as np
import pytest

from coordinator.assignment import GraspTask, InfeasibleAssignmentError, assign_brute_force
from coordinator.partition import (
    Bids,
    ClaimStage,
    TaskClaim,
    assign_jointly,
    by_urgency,
    preemptions,
)


def test_urgency_is_priority_then_deadline_then_submission() -> None:
    claims = [
        TaskClaim("late", priority=1, submitted_at=5.0),
        TaskClaim("low", priority=0, submitted_at=0.0),
        TaskClaim("soon", priority=1, submitted_at=9.0, deadline_at=30.0),
        TaskClaim("early", priority=1, submitted_at=1.0),
        TaskClaim("top", priority=7, submitted_at=10.0),
    ]
    assert [c.task_id for c in by_urgency(claims)] == ["top", "soon", "early", "late", "low"]


def _claim(tid: str, prio: int, stage: ClaimStage, robots: tuple[str, ...], t: float = 0.0):
    return TaskClaim(tid, prio, t, None, stage, robots)


def test_free_robots_that_suffice_take_nothing() -> None:
    low = _claim("low", 0, ClaimStage.APPROACHING, ("d1", "d2"))
    high = _claim("high", 5, ClaimStage.PENDING, ())
    assert preemptions([low], high, 2, ["d3", "d4"]) == []


def test_the_least_urgent_lower_priority_task_gives_its_robots_and_only_as_many_as_needed() -> None:
    claims = [
        _claim("a", 1, ClaimStage.APPROACHING, ("d1", "d2"), t=0.0),
        _claim("b", 1, ClaimStage.NEGOTIATING, ("d3", "d4"), t=3.0),  # less urgent than a
        _claim("c", 0, ClaimStage.APPROACHING, ("d5",), t=1.0),  # lowest priority
    ]
    high = _claim("high", 5, ClaimStage.PENDING, ())
    taken = preemptions(claims, high, 2, [])
    assert taken is not None
    assert [p.victim for p in taken] == ["c", "b"]  # c alone is not enough; b before a
    assert all(p.beneficiary == "high" for p in taken)
    assert "priority 5 over 0" in taken[0].reason
    one = preemptions(claims, high, 1, [])
    assert one is not None and [p.victim for p in one] == ["c"]


@pytest.mark.parametrize(
    ("victim", "why"),
    [
        (_claim("held", 0, ClaimStage.HOLDING, ("d1", "d2")), "holds its box"),
        (_claim("same", 5, ClaimStage.APPROACHING, ("d1", "d2")), "equal priority"),
        (_claim("above", 9, ClaimStage.APPROACHING, ("d1", "d2")), "higher priority"),
    ],
)
def test_a_task_holding_its_box_or_as_urgent_is_never_taken_from(victim, why) -> None:
    high = _claim("high", 5, ClaimStage.PENDING, ())
    assert preemptions([victim], high, 2, []) is None, why


def test_not_enough_even_with_every_victim_takes_nothing() -> None:
    low = _claim("low", 0, ClaimStage.APPROACHING, ("d1",))
    high = _claim("high", 5, ClaimStage.PENDING, ())
    assert preemptions([low], high, 3, ["d9"]) is None


def _grasps(tid: str, eta: np.ndarray) -> GraspTask:
    return GraspTask(tid, (eta,))


def test_one_class_is_assigned_jointly_at_the_joint_optimum() -> None:
    ids = ["d1", "d2", "d3", "d4"]
    # Alone, t1 would take d1 and d2; jointly, t2 needs d2 (only it reaches t2's first grasp).
    e1 = np.array([[1.0, 9.0], [1.0, 1.0], [9.0, 2.0], [9.0, 9.0]])
    e2 = np.array([[np.inf, 9.0], [1.0, 9.0], [np.inf, 9.0], [np.inf, 2.0]])
    bids = [Bids(_claim("t1", 0, ClaimStage.NEGOTIATING, ()), _grasps("t1", e1))]
    bids.append(Bids(_claim("t2", 0, ClaimStage.NEGOTIATING, (), t=1.0), _grasps("t2", e2)))
    res = assign_jointly(ids, bids)
    assert not res.waiting and not res.infeasible
    assert res.teams["t2"].robots == ("d2", "d4")
    assert res.teams["t1"].robots == ("d1", "d3")


def test_a_higher_class_goes_first_even_when_the_joint_makespan_would_be_lower() -> None:
    ids = ["d1", "d2", "d3"]
    e_high = np.array([[1.0, 9.0], [9.0, 1.0], [5.0, 5.0]])
    e_low = np.array([[1.0, 9.0], [9.0, 1.0], [np.inf, np.inf]])
    bids = [
        Bids(_claim("low", 0, ClaimStage.NEGOTIATING, ()), _grasps("low", e_low)),
        Bids(_claim("high", 3, ClaimStage.NEGOTIATING, (), t=2.0), _grasps("high", e_high)),
    ]
    res = assign_jointly(ids, bids)
    assert res.teams["high"].robots == ("d1", "d2")
    assert "low" in res.waiting and "['d1', 'd2']" in res.waiting["low"]
    assert not res.infeasible


def test_a_task_no_robot_can_serve_is_infeasible_not_waiting() -> None:
    ids = ["d1", "d2"]
    bids = [Bids(_claim("t", 0, ClaimStage.NEGOTIATING, ()), _grasps("t", np.full((2, 2), np.inf)))]
    res = assign_jointly(ids, bids)
    assert "t" in res.infeasible and not res.teams and not res.waiting


@pytest.mark.parametrize("seed", range(30))
def test_joint_assignment_against_brute_force_by_class(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_robots = int(rng.integers(3, 7))
    ids = [f"d{i}" for i in range(n_robots)]
    tasks = []
    for t in range(int(rng.integers(1, 4))):
        eta = rng.uniform(1.0, 20.0, (n_robots, 2))
        eta[rng.random(eta.shape) < 0.2] = np.inf
        prio = int(rng.integers(0, 2))
        tasks.append(
            Bids(_claim(f"t{t}", prio, ClaimStage.NEGOTIATING, (), t=t), _grasps(f"t{t}", eta))
        )
    res = assign_jointly(ids, tasks)
    used = [r for team in res.teams.values() for r in team.robots]
    assert len(used) == len(set(used)), "a robot in two teams"
    assert set(res.teams) | set(res.waiting) | set(res.infeasible) == {
        b.claim.task_id for b in tasks
    }
    for b in tasks:
        tid = b.claim.task_id
        if tid in res.teams:
            eta = b.grasps.candidate_eta_s[0]
            for g, r in enumerate(res.teams[tid].robots):
                assert np.isfinite(eta[ids.index(r), g])
    # The highest class's teams are the brute-force optimum over all robots, when it is whole.
    top = (
        max(b.claim.priority for b in tasks if b.claim.task_id not in res.infeasible)
        if (len(res.infeasible) < len(tasks))
        else None
    )
    if top is None:
        return
    cls = [b for b in tasks if b.claim.priority == top and b.claim.task_id not in res.infeasible]
    if all(b.claim.task_id in res.teams for b in cls):
        ref = assign_brute_force(ids, [b.grasps for b in cls])
        got = [res.teams[b.claim.task_id] for b in cls]
        assert max(max(t.eta_s) for t in got) == pytest.approx(ref.makespan_s)
        assert sum(sum(t.eta_s) for t in got) == pytest.approx(ref.total_s)
    # A waiting task of the top class is one the brute force cannot add to the others.
    for b in cls:
        if b.claim.task_id in res.waiting:
            others = [c.grasps for c in cls if c.claim.task_id in res.teams]
            with pytest.raises(InfeasibleAssignmentError):
                assign_brute_force(ids, [*others, b.grasps])
