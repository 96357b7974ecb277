"""Several tasks in one supervisor on fake time: joint assignment of the tasks submitted
together, waiting for busy robots, preemption by a more urgent task, a team repaired with a
robot of a less urgent one, and deadlines (the fake robots of test_coordinator_supervisor)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from common.messages import (
    BidRequest,
    EventKind,
    ObjectTruth,
    TaskOp,
    TaskRequest,
    TaskSpec,
    Truth,
)
from coordinator.phases import Phase
from coordinator.settings import CoordinatorSettings
from coordinator.store import TaskStore
from coordinator.supervisor import TaskSupervisor
from tests.unit.test_coordinator_supervisor import FakeArm, FakeFleet

# Two boxes 4 m apart and four robots, two by each: the quick teams are the near pairs.
BOXES = {"box1": ((1.0, 0.0, 0.15), (0.6, 0.4, 0.3)), "box2": ((1.0, -4.0, 0.15), (0.6, 0.4, 0.3))}
GOALS = {"box1": (2.0, 1.5, 0.0), "box2": (2.0, -5.5, 0.0)}
ROBOTS = {
    "d1": ((0.0, 0.5, 0.0), 0.0),
    "d2": ((2.0, -0.5, math.pi), 0.0),
    "d3": ((0.0, -4.5, 0.0), 0.0),
    "d4": ((2.0, -3.5, math.pi), 0.0),
}


def _eta(fleet: FakeFleet):
    def eta(rid: str, req: BidRequest) -> float:
        # From where the robot stands now, at 0.5 m/s, plus a second to settle.
        return 1.0 + float(np.linalg.norm(fleet.base[rid][:2] - req.object_position[:2])) / 0.5

    return eta


def _release(fleet: FakeFleet, *rids: str) -> None:
    """The robots kept still move again, to the last goal each was sent."""
    fleet.still -= set(rids)
    for rid in rids:
        last = [g for r, g in fleet.goals if r == rid]
        if last:
            fleet._apply(rid, last[-1])


def _fleet(tmp_path: Path, store: TaskStore, robots=ROBOTS, boxes=BOXES) -> FakeFleet:
    settings = CoordinatorSettings(
        db_path=str(tmp_path / "tasks.db"), oracle=True, fleet_robots=tuple(robots)
    )
    sup = TaskSupervisor(settings, store, models=dict.fromkeys(robots, FakeArm()))
    fleet = FakeFleet(sup, robots=robots, boxes=boxes)
    fleet.eta = _eta(fleet)
    fleet.run(0.2)
    return fleet


@pytest.fixture
def store(tmp_path: Path):
    with TaskStore(tmp_path / "tasks.db") as s:
        yield s


def _submit(fleet: FakeFleet, obj: str, **kw) -> str:
    spec = TaskSpec(object_id=obj, goal=np.array(GOALS[obj]), **kw)
    reply, actions = fleet.sup.on_task_request(
        TaskRequest(op=TaskOp.SUBMIT, task=spec, stamp=fleet.now), fleet.now
    )
    assert reply.ok, reply.reason
    fleet.handle(actions)
    return reply.tasks[0].task_id


def _events(fleet: FakeFleet, tid: str, kind: EventKind) -> list:
    return [e for e in fleet.events if e.task_id == tid and e.kind == kind]


def _team(store: TaskStore, tid: str) -> set[str]:
    return set(store.get(tid).data.get("robots", []))


def _finished(store: TaskStore, *tids: str):
    return lambda: all(store.get(t).status in ("done", "failed", "cancelled") for t in tids)


def test_tasks_submitted_together_are_assigned_jointly_and_run_at_once(tmp_path, store) -> None:
    fleet = _fleet(tmp_path, store)
    t1, t2 = _submit(fleet, "box1"), _submit(fleet, "box2")
    fleet.run(fleet.now + 2.0)
    (a1,), (a2,) = _events(fleet, t1, EventKind.ASSIGNED), _events(fleet, t2, EventKind.ASSIGNED)
    assert a1.stamp == a2.stamp, "one negotiation round for both"
    assert _team(store, t1) == {"d1", "d2"} and _team(store, t2) == {"d3", "d4"}
    fleet.run(900.0, stop=_finished(store, t1, t2))
    assert store.get(t1).status == "done" and store.get(t2).status == "done"


def test_a_round_waits_a_little_for_a_task_submitted_with_it_whose_box_is_not_yet_seen(
    tmp_path, store
) -> None:
    """box2 is not in sight when both tasks are submitted and comes into sight 2 s later (a
    sensor's view of it clears): the round waits for it, and the two are assigned together,
    each to the pair by it, not box1 to whichever two robots were nearest and box2 to the rest."""
    fleet = _fleet(tmp_path, store, boxes={"box1": BOXES["box1"]})
    t1, t2 = _submit(fleet, "box1"), _submit_at(fleet, BOXES["box2"][0][:2], GOALS["box2"])
    fleet.run(fleet.now + 2.0)
    assert not _events(fleet, t1, EventKind.ASSIGNED), "box1 waited for box2's task"
    fleet.sup.on_truth(
        Truth(
            objects=[
                ObjectTruth(object_id=o, pose=np.array([*xyz, 1.0, 0, 0, 0]), size=np.array(sz))
                for o, (xyz, sz) in BOXES.items()
            ],
            stamp=fleet.now,
        )
    )
    fleet.run(fleet.now + 2.0)
    (a1,), (a2,) = _events(fleet, t1, EventKind.ASSIGNED), _events(fleet, t2, EventKind.ASSIGNED)
    assert a1.stamp == a2.stamp, "one negotiation round for both"
    assert _team(store, t1) == {"d1", "d2"} and _team(store, t2) == {"d3", "d4"}
    # Each task's own best approach alone, for the fleet's lower bound.
    assert a1.data["alone_makespan_s"] > 0.0 and a2.data["alone_makespan_s"] > 0.0


def test_a_task_whose_box_stays_unseen_holds_a_round_up_no_longer_than_round_gather_s(
    tmp_path, store
) -> None:
    fleet = _fleet(tmp_path, store, boxes={"box1": BOXES["box1"]})
    t1 = _submit(fleet, "box1")
    _submit_at(fleet, BOXES["box2"][0][:2], GOALS["box2"])
    gather = fleet.sup.s.round_gather_s
    fleet.run(fleet.now + gather + 2.0)
    (a1,) = _events(fleet, t1, EventKind.ASSIGNED)
    assert gather <= a1.stamp <= gather + 1.5


def test_a_small_object_goes_to_one_robot_and_a_box_to_two_in_one_round(tmp_path, store) -> None:
    """The coordinator sizes each team from its object: a part narrow and light enough for one
    gripper to the one robot by it, the box to the pair by it, assigned together."""
    robots = {r: ROBOTS[r] for r in ("d1", "d2", "d3")}
    boxes = {"box1": BOXES["box1"], "part1": ((1.0, -4.0, 0.09), (0.08, 0.02, 0.18))}
    fleet = _fleet(tmp_path, store, robots, boxes)
    sup = fleet.sup
    tids = {}
    for obj, goal in (("box1", GOALS["box1"]), ("part1", (2.0, -5.0, 0.0))):
        spec = TaskSpec(object_id=obj, goal=np.array(goal))
        reply, actions = sup.on_task_request(
            TaskRequest(op=TaskOp.SUBMIT, task=spec, stamp=fleet.now), fleet.now
        )
        assert reply.ok, reply.reason
        fleet.handle(actions)
        tids[obj] = reply.tasks[0].task_id
    fleet.run(fleet.now + 2.0)
    (a1,), (a2,) = (_events(fleet, tids[o], EventKind.ASSIGNED) for o in ("box1", "part1"))
    assert a1.stamp == a2.stamp, "one negotiation round for both"
    assert _team(store, tids["box1"]) == {"d1", "d2"} and _team(store, tids["part1"]) == {"d3"}
    fleet.run(900.0, stop=_finished(store, *tids.values()))
    assert all(store.get(t).status == "done" for t in tids.values()), [
        store.get(t).reason for t in tids.values()
    ]
    shown = {o: sup._info(store.get(t)).spec.strategy for o, t in tids.items()}
    assert shown == {"box1": "flat", "part1": "pinch"}


def test_a_more_urgent_task_preempts_an_approaching_one_and_it_runs_afterwards(
    tmp_path, store
) -> None:
    robots = {r: ROBOTS[r] for r in ("d1", "d2", "d3")}
    fleet = _fleet(tmp_path, store, robots)
    fleet.still = {"d1", "d2"}  # the low task's team stays on its approach
    low = _submit(fleet, "box1")
    fleet.run(2.0)
    assert _team(store, low) == {"d1", "d2"} and fleet.phase_of(low) == Phase.APPROACH
    high = _submit(fleet, "box2", priority=5)
    fleet.run(fleet.now + 2.0)
    (pre,) = _events(fleet, low, EventKind.PREEMPTED)
    assert high in pre.detail and "priority 5 over 0" in pre.detail
    assert store.get(low).status == "pending"
    assert "d3" in _team(store, high) and len(_team(store, high)) == 2
    fleet.run(fleet.now + 2.0)
    assert _events(fleet, low, EventKind.WAITING), "the low task waits for its robots again"
    _release(fleet, "d1", "d2")
    fleet.run(900.0, stop=_finished(store, high, low))
    assert store.get(high).status == "done" and store.get(low).status == "done"
    # The low task's second team came after the high task's was done with its robots.
    assigned = _events(fleet, low, EventKind.ASSIGNED)
    assert len(assigned) == 2


def test_a_task_holding_its_box_is_never_preempted(tmp_path, store) -> None:
    robots = {r: ROBOTS[r] for r in ("d1", "d2", "d3")}
    fleet = _fleet(tmp_path, store, robots)
    low = _submit(fleet, "box1")
    fleet.run(600.0, stop=lambda: fleet.phase_of(low) in (Phase.LIFT, Phase.CARRY))
    assert fleet.phase_of(low) in (Phase.LIFT, Phase.CARRY)
    high = _submit(fleet, "box2", priority=5)
    fleet.run(fleet.now + 3.0)
    assert not _events(fleet, low, EventKind.PREEMPTED)
    (wait,) = _events(fleet, high, EventKind.WAITING)
    assert "waiting for robots" in wait.detail
    fleet.run(900.0, stop=_finished(store, high, low))
    assert store.get(low).status == "done" and store.get(high).status == "done"


def test_a_team_that_lost_a_robot_takes_one_from_a_less_urgent_task(tmp_path, store) -> None:
    fleet = _fleet(tmp_path, store)
    fleet.still = set(ROBOTS)  # both teams stay on their approach
    high = _submit(fleet, "box1", priority=3)
    low = _submit(fleet, "box2")
    fleet.run(2.0)
    assert _team(store, high) == {"d1", "d2"} and _team(store, low) == {"d3", "d4"}
    fleet.lose("d1")
    fleet.run(fleet.now + 3.0)
    (pre,) = _events(fleet, low, EventKind.PREEMPTED)
    assert high in pre.detail
    team = _team(store, high)
    assert "d1" not in team and len(team & {"d3", "d4"}) == 1, team
    assert any("replaces d1" in e.detail for e in _events(fleet, high, EventKind.RESUMED))
    _release(fleet, *ROBOTS)
    fleet.run(900.0, stop=_finished(store, high))
    assert store.get(high).status == "done"


def test_a_task_still_waiting_at_its_deadline_fails_with_why(tmp_path, store) -> None:
    robots = {r: ROBOTS[r] for r in ("d1", "d2", "d3")}
    fleet = _fleet(tmp_path, store, robots)
    fleet.still = {"d1", "d2"}
    first = _submit(fleet, "box1", priority=5)
    fleet.run(2.0)
    late = _submit(fleet, "box2", deadline_s=4.0)  # less urgent: it cannot take robots
    fleet.run(fleet.now + 6.0)
    rec = store.get(late)
    assert rec.status == "failed"
    assert "deadline passed" in rec.reason and "waiting for robots" in rec.reason, rec.reason
    assert store.get(first).status == "active"


def test_a_task_names_its_object_by_where_it_is(tmp_path, store) -> None:
    fleet = _fleet(tmp_path, store)
    near_box2 = (1.2, -3.8)  # 0.28 m from box2
    tid = _submit_at(fleet, near_box2, GOALS["box2"])
    # Another task for the same spot finds no object there that is not taken.
    again = _submit_at(fleet, near_box2, GOALS["box2"])
    # (The round waits round_gather_s for the other task, still looking for its object.)
    fleet.run(fleet.now + fleet.sup.s.round_gather_s + 3.0)
    assert fleet.sup.runners[tid].spec.object_id == "box2"
    assert _team(store, tid) == {"d3", "d4"}  # the pair by box2
    fleet.run(fleet.now + 40.0, stop=_finished(store, again))
    rec = store.get(again)
    assert rec.status == "failed" and "no object perceived within 0.5 m of (1.20, -3.80)" in (
        rec.reason
    ), rec.reason


def _submit_at(fleet: FakeFleet, at: tuple[float, float], goal) -> str:
    spec = TaskSpec(object_at=at, goal=np.array(goal))
    reply, actions = fleet.sup.on_task_request(
        TaskRequest(op=TaskOp.SUBMIT, task=spec, stamp=fleet.now), fleet.now
    )
    assert reply.ok, reply.reason
    fleet.handle(actions)
    return reply.tasks[0].task_id


def test_a_task_whose_object_fits_no_grasp_as_perceived_now_waits_then_fails(
    tmp_path, store, monkeypatch
) -> None:
    """Perception's estimate of a small part wavers while its task waits for robots: at the
    round it may fit no pinch for a moment. The task waits for it to fit again (and is assigned
    when it does), or fails with the reason after perception_timeout_s: it never takes the
    round, or the coordinator's tick, down."""
    import coordinator.supervisor as supervisor

    robots = {r: ROBOTS[r] for r in ("d1",)}
    boxes = {"part1": ((1.0, 0.0, 0.09), (0.08, 0.02, 0.18))}
    fits = {"now": False}
    real = supervisor.plan_grasps
    monkeypatch.setattr(
        supervisor,
        "plan_grasps",
        lambda size, strategy: real(size, strategy) if fits["now"] else [],
    )
    fleet = _fleet(tmp_path, store, robots, boxes)
    spec = TaskSpec(object_id="part1", goal=np.array((2.0, -1.0, 0.0)))
    reply, actions = fleet.sup.on_task_request(
        TaskRequest(op=TaskOp.SUBMIT, task=spec, stamp=fleet.now), fleet.now
    )
    fleet.handle(actions)
    tid = reply.tasks[0].task_id
    fleet.run(fleet.now + 3.0)
    assert not _events(fleet, tid, EventKind.ASSIGNED)
    (wait,) = _events(fleet, tid, EventKind.WAITING)
    assert "fits no pinch grasp" in wait.detail, wait.detail
    fits["now"] = True
    fleet.run(fleet.now + 3.0)
    assert _events(fleet, tid, EventKind.ASSIGNED)
    # A second part that never fits: failed with why, once perception's patience is out.
    fits["now"] = False
    boxes2 = {"part2": ((1.0, -2.0, 0.09), (0.08, 0.02, 0.18))}
    fleet2 = _fleet(tmp_path / "b", TaskStore(tmp_path / "b.db"), {"d3": ROBOTS["d3"]}, boxes2)
    spec = TaskSpec(object_id="part2", goal=np.array((2.0, -3.0, 0.0)))
    reply, actions = fleet2.sup.on_task_request(
        TaskRequest(op=TaskOp.SUBMIT, task=spec, stamp=fleet2.now), fleet2.now
    )
    fleet2.handle(actions)
    tid2 = reply.tasks[0].task_id
    fleet2.run(fleet2.now + fleet2.sup.s.perception_timeout_s + 5.0)
    (failed,) = _events(fleet2, tid2, EventKind.FAILED)
    assert "fits no pinch grasp" in failed.detail, failed.detail
