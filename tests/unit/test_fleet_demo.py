"""The fleet demo's figures from recorded events and ground truth (pure: no processes)."""

from __future__ import annotations

import time

import pytest

from comanip.fleet_demo import FleetRecord, fleet_figures, fleet_rate, repartition_ms, task_bound_s
from common.messages import EventKind, TaskEvent

GOALS = {"box1": (1.0, 0.0, 0.0), "part1": (2.0, 2.0, 0.0)}


def ev(tid: str, kind: EventKind, t: float, phase: str = "", **data: float) -> TaskEvent:
    return TaskEvent(task_id=tid, kind=kind, phase=phase, data=data, stamp=t)


def _record(done_part: bool = True, part_xy: tuple[float, float] = (2.02, 2.0)) -> FleetRecord:
    rec = FleetRecord()
    rec.events = {
        "t1": [
            ev("t1", EventKind.SUBMITTED, 1.0),
            ev("t1", EventKind.ASSIGNED, 3.0, "approach", alone_makespan_s=10.0),
            ev("t1", EventKind.PHASE, 14.0, "pre_grasp"),
            ev("t1", EventKind.DONE, 60.0, "done"),
        ],
        "t2": [
            ev("t2", EventKind.SUBMITTED, 1.0),
            # Waiting first (the bound counts its alone approach from that round), then served.
            ev("t2", EventKind.WAITING, 3.0, "pending", alone_makespan_s=5.0),
            ev("t2", EventKind.ASSIGNED, 40.0, "approach", alone_makespan_s=5.0),
            ev("t2", EventKind.PREEMPTED, 42.0, "pending", repartition=1.0),
            ev("t2", EventKind.ASSIGNED, 50.0, "approach"),
            ev("t2", EventKind.PHASE, 52.0, "pre_grasp"),
            ev("t2", EventKind.PHASE, 58.0, "pre_grasp"),
        ]
        + ([ev("t2", EventKind.DONE, 90.0, "done")] if done_part else []),
    }
    rec.start_z = {"box1": 0.125, "part1": 0.09}
    rec.max_z = {"box1": 0.23, "part1": 0.2}
    rec.final = {"box1": [1.01, 0.0, 0.125, 1, 0, 0, 0], "part1": [*part_xy, 0.09, 1, 0, 0, 0]}
    rec.min_gap_m, rec.min_gap_pair = 0.21, ("d1", "d3")
    return rec


def test_the_figures_of_a_fleet_run() -> None:
    tasks = {"box1": "t1", "part1": "t2"}
    f = fleet_figures(_record(), tasks, {"box1": 1.0, "part1": 1.0}, GOALS)
    assert f["success"] and (f["tasks_submitted"], f["tasks_done"], f["tasks_failed"]) == (2, 2, 0)
    assert f["makespan_s"] == pytest.approx(89.0)
    # box1: 2 s to its round + 10 s approach + 46 s from its pre-grasp; part1: 2 + 5 + 32 (its
    # last arrival at the pre-grasp).
    assert f["tasks"]["box1"]["bound_s"] == pytest.approx(58.0)
    assert f["tasks"]["part1"]["bound_s"] == pytest.approx(39.0)
    assert f["makespan_lower_bound_s"] == pytest.approx(58.0)
    assert f["makespan_ratio"] == pytest.approx(89.0 / 58.0, abs=1e-3)
    assert f["repartitions"] == 1 and f["min_clearance_m"] == pytest.approx(0.21)
    assert f["box_final_error_m_max"] == pytest.approx(0.02, abs=1e-4)


def test_a_task_done_but_off_its_goal_or_unfinished_is_no_success() -> None:
    tasks = {"box1": "t1", "part1": "t2"}
    off = fleet_figures(_record(part_xy=(2.5, 2.0)), tasks, {"box1": 1.0, "part1": 1.0}, GOALS)
    assert not off["success"] and "from its goal" in off["tasks"]["part1"]["reason"]
    rec = _record(done_part=False)
    left = fleet_figures(rec, tasks, {"box1": 1.0, "part1": 1.0}, GOALS)
    assert not left["success"] and left["tasks_failed"] == 1 and left["makespan_s"] is None
    assert left["tasks"]["part1"]["status"] == "unfinished"
    assert task_bound_s(rec.events["t2"], 1.0) is None


def test_the_repartition_time_is_the_loss_to_the_new_member_s_first_goal() -> None:
    rec = FleetRecord()
    t = time.monotonic()
    rec.lost_wall = {"d1": t}
    rec.goal_wall = {
        "d2": [(t + 0.01, "task-a-approach-3-d2")],  # the lost robot's partner: not new
        "d3": [(t - 1.0, "task-b-approach-1-d3"), (t + 0.02, "task-b-hold-5")],
        "d4": [(t + 0.09, "task-a-approach-4-d3")],
    }
    assert repartition_ms(rec, "d1", "task-a", ("d1", "d2")) == pytest.approx(90.0, abs=0.5)
    assert repartition_ms(rec, None, None) is None


def test_the_fleet_s_clock_shares_the_cores_among_its_robots() -> None:
    assert fleet_rate(8, cores=2) == 0.25 and fleet_rate(4, cores=2) == 0.5
    assert fleet_rate(8, cores=16) == 1.0
