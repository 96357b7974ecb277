"""The task supervisor on fake time, without Zenoh or threads: fake robots answer its goals and
bids at once, and a real task store on a temporary file records what it does. A whole carry, a
hold while the box is held, a reassignment to a spare robot, a restore after a restart, and the
detection bookkeeping."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from common.footprint import FOOTPRINT_HALF_M
from common.messages import (
    BidReply,
    BidRequest,
    EventKind,
    Goal,
    GoalKind,
    GoalReply,
    ObjectDetection,
    ObjectTruth,
    Plan,
    RobotMode,
    RobotState,
    TaskEvent,
    TaskOp,
    TaskRequest,
    TaskSpec,
    TaskStatus,
    Truth,
)
from common.se3 import exp3, log3, planar_pose, pose_from_xyzquat, pose_to_xyzquat, wrap_angle
from common.site_map import Cell, SiteMap
from coordinator.blockage import Blocker, with_blockers
from coordinator.carry import CarryLimits
from coordinator.phases import Phase
from coordinator.planning import FootprintChecker, robot_footprint, team_footprint
from coordinator.settings import CoordinatorSettings
from coordinator.store import TaskStore
from coordinator.supervisor import Actions, TaskStage, TaskSupervisor

BOX_XYZ = (1.0, 0.0, 0.15)
BOX_SIZE = (0.6, 0.4, 0.3)
GOAL = (2.0, 1.0, 0.4)
# Where the robots stand, and how long each says it needs to its grasp [s]: d3 is the slowest,
# so d1 and d2 are the team and d3 is the spare.
ROBOTS = {
    "d1": ((0.0, -1.0, 0.0), 3.0),
    "d2": ((2.0, 1.0, math.pi), 3.5),
    "d3": ((-2.0, -2.0, 0.0), 8.0),
}
DT = 0.05


class FakeArm:
    """Kinematics whose joint coordinates are the end effector's pose: q = (base x, y, yaw,
    ee position (3), ee rotation vector (3))."""

    nq = 9

    def fk(self, q: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = exp3(np.asarray(q[6:9], float))
        T[:3, 3] = q[3:6]
        return T


class FakeFleet:
    """Robots that reach every goal at once (ee goals exactly, trajectories at their first
    sample), press as hard as asked, close their grippers on the box, accept every goal and bid
    on every grasp as feasible."""

    def __init__(
        self,
        sup: TaskSupervisor,
        box_size: tuple[float, float, float] = BOX_SIZE,
        robots: dict[str, tuple[tuple[float, float, float], float]] = ROBOTS,
        boxes: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]]
        | None = None,
        eta: object = None,
    ) -> None:
        """``robots``: each robot's base pose and ETA; ``boxes``: each object's position and
        size (default box1 at BOX_XYZ); ``eta(robot, request)``, if given, each bid's ETA."""
        self.sup = sup
        self.now = 0.0
        self.robots = robots
        self.eta = eta
        self.base = {r: np.array(b, float) for r, (b, _) in robots.items()}
        self.ee = {r: planar_pose(b[0], b[1], b[2], 0.6) for r, (b, _) in robots.items()}
        self.force = dict.fromkeys(robots, 0.0)
        self.grip = dict.fromkeys(robots, 0.0)
        self.effort = dict.fromkeys(robots, 0.0)
        self.alive = set(robots)
        self.events: list[TaskEvent] = []
        self.goals: list[tuple[str, Goal]] = []
        self.bid_requests: list[tuple[tuple[str, ...], BidRequest]] = []
        self.answer_bids = True
        # Robots that take their goals but do not move (to see goals re-sent on the way).
        self.still: set[str] = set()
        boxes = boxes or {"box1": (BOX_XYZ, box_size)}
        self.sup.on_truth(
            Truth(
                objects=[
                    ObjectTruth(
                        object_id=oid, pose=np.array([*xyz, 1.0, 0.0, 0.0, 0.0]), size=np.array(sz)
                    )
                    for oid, (xyz, sz) in boxes.items()
                ],
                stamp=0.0,
            )
        )
        for r in robots:
            self.handle(sup.on_liveliness(r, True, 0.0))
        self.publish()

    # --- what the robots do --------------------------------------------------------------
    def handle(self, actions: Actions) -> None:
        self.events += [e.event for e in actions.events]
        for g in actions.goals:
            if g.robot_id not in self.alive:
                continue
            self.goals.append((g.robot_id, g.goal))
            self._apply(g.robot_id, g.goal)
            reply = GoalReply(goal_id=g.goal.goal_id, accepted=True, stamp=self.now)
            self.handle(self.sup.on_goal_reply(g.task_id, g.robot_id, g.goal, reply))
        for b in actions.bids:
            self.bid_requests.append((b.robot_ids, b.request))
            replies = {
                r: self._bid(r, b.request)
                for r in b.robot_ids
                if r in self.alive and self.answer_bids
            }
            self.handle(self.sup.on_bids(b.request.request_id, replies, self.now))

    def _apply(self, rid: str, g: Goal) -> None:
        if rid in self.still:
            return
        self.force[rid] = g.ee_force_n
        if g.kind == GoalKind.EE:
            self.ee[rid] = pose_from_xyzquat(g.ee_pose)
        elif g.kind == GoalKind.TRAJECTORY:
            self.ee[rid] = pose_from_xyzquat(g.traj_poses[0])
        if g.base_pose.size == 3:
            self.base[rid] = np.array(g.base_pose, float)
        if g.gripper is not None:
            # Closing, the fingers stop on the object (short of meeting) with the effort asked.
            closing = g.gripper.mode == "force"
            self.grip[rid] = 0.1 if closing else g.gripper.value
            self.effort[rid] = g.gripper.value if closing else 0.0

    def _bid(self, rid: str, req: BidRequest) -> BidReply:
        n = req.poses.shape[0]
        q = np.zeros((n, 9))
        for i, p in enumerate(req.poses):
            # The base stands 0.6 m out from the pre-grasp, facing the box.
            out = p[:2] - req.object_position[:2]
            out = out / max(float(np.linalg.norm(out)), 1e-9)
            xy = p[:2] + 0.6 * out
            q[i, :3] = (xy[0], xy[1], math.atan2(-out[1], -out[0]))
            q[i, 3:] = self._q(pose_from_xyzquat(p))[3:]
        return BidReply(
            request_id=req.request_id,
            robot_id=rid,
            feasible=np.ones(n, bool),
            eta_s=np.full(
                n,
                self.robots[rid][1] if self.eta is None else self.eta(rid, req),  # type: ignore[operator]
            ),
            q=q,
            stamp=self.now,
        )

    def _q(self, T_ee: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        q = np.zeros(9)
        q[:3] = base if base is not None else 0.0
        q[3:6] = T_ee[:3, 3]
        q[6:9] = log3(T_ee[:3, :3])
        return q

    def publish(self) -> None:
        for r in sorted(self.alive):
            state = RobotState(
                robot_id=r,
                variant="arm",
                mode=RobotMode.HOLDING if self.force[r] or self.effort[r] else RobotMode.MOVING,
                q=self._q(self.ee[r], self.base[r]),
                dq=np.zeros(9),
                base_twist=np.zeros(3),
                gripper_position_rad=self.grip[r],
                gripper_effort=self.effort[r],
                ee_force_n=self.force[r],
                stamp=self.now,
            )
            self.handle(self.sup.on_state(state, self.now))

    # --- time ----------------------------------------------------------------------------
    def run(self, until: float, stop: object = None) -> None:
        """Tick every DT until ``until`` [s] or ``stop()``."""
        while self.now < until - 1e-9:
            if callable(stop) and stop():
                return
            self.now += DT
            self.sup.on_clock(self.now)
            self.publish()
            self.handle(self.sup.tick(self.now, self.now))

    def lose(self, rid: str) -> None:
        self.alive.discard(rid)
        self.handle(self.sup.on_liveliness(rid, False, self.now))

    def back(self, rid: str) -> None:
        self.alive.add(rid)
        self.handle(self.sup.on_liveliness(rid, True, self.now))

    # --- what the tests read -------------------------------------------------------------
    def kinds(self) -> list[EventKind]:
        return [e.kind for e in self.events if e.kind != EventKind.PROGRESS]

    def phase_of(self, task_id: str) -> Phase | None:
        run = self.sup.runners.get(task_id)
        return run.state.phase if run is not None and run.state is not None else None


def _settings(tmp_path: Path, **kw: object) -> CoordinatorSettings:
    return CoordinatorSettings(
        db_path=str(tmp_path / "tasks.db"), oracle=True, fleet_robots=tuple(ROBOTS), **kw
    )


def _supervisor(settings: CoordinatorSettings, store: TaskStore) -> TaskSupervisor:
    return TaskSupervisor(settings, store, models=dict.fromkeys(ROBOTS, FakeArm()))


@pytest.fixture
def store(tmp_path: Path):
    with TaskStore(tmp_path / "tasks.db") as s:
        yield s


def _submit(fleet: FakeFleet, robots: tuple[str, ...] = ()) -> str:
    req = TaskRequest(
        op=TaskOp.SUBMIT,
        task=TaskSpec(object_id="box1", goal=np.array(GOAL), robots=list(robots)),
        stamp=fleet.now,
    )
    reply, actions = fleet.sup.on_task_request(req, fleet.now)
    assert reply.ok, reply.reason
    fleet.handle(actions)
    return reply.tasks[0].task_id


def _status(store: TaskStore, tid: str) -> str:
    return store.get(tid).status


def test_a_whole_carry_goes_through_every_stage_and_phase_to_done(tmp_path, store) -> None:
    sup = _supervisor(_settings(tmp_path), store)
    fleet = FakeFleet(sup)
    fleet.run(0.5)
    tid = _submit(fleet)
    assert sup.runners[tid].stage == TaskStage.PERCEIVE
    fleet.run(600.0, stop=lambda: tid not in sup.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason
    # The team is the quickest pair; the spare was asked and not taken.
    (asked, _req), *_ = fleet.bid_requests
    assert set(asked) == set(ROBOTS)
    assert store.get(tid).data["robots"] == ["d1", "d2"]
    assert {r for r, _ in fleet.goals} == {"d1", "d2"}
    kinds = fleet.kinds()
    assert kinds[:3] == [EventKind.SUBMITTED, EventKind.ASSIGNED, EventKind.REPLAN]
    assert EventKind.ARRIVED in kinds and kinds[-1] == EventKind.DONE
    phases = [e.phase for e in fleet.events if e.kind == EventKind.PHASE]
    assert phases == [
        "approach",
        "pre_grasp",
        "grasp",
        "lift",
        "carry",
        "place",
        "release",
        "retreat",
    ]
    # Every phase went to the store before its event; the history has them all.
    hist = [h.phase for h in store.history(tid)]
    assert hist[0] == Phase.PENDING and hist[-1] == Phase.DONE
    # The bases stood at the bids' stances up to the grasp, and went along in the carry.
    assert any(g.base_pose.size == 3 for _, g in fleet.goals if g.kind == GoalKind.EE)
    assert any(g.traj_base.shape[0] for _, g in fleet.goals if g.kind == GoalKind.TRAJECTORY)
    assert any(g.partners for _, g in fleet.goals)
    # No goal asks a robot to arrive at a time already gone when it is sent.
    assert all(g.arrive_at == 0.0 or g.arrive_at >= g.stamp for _, g in fleet.goals)
    # The box ended at the goal.
    placed = planar_pose(GOAL[0], GOAL[1], GOAL[2], BOX_XYZ[2])
    plan_robots = ("d1", "d2")
    mid = np.mean([fleet.ee[r][:2, 3] for r in plan_robots], axis=0)
    assert np.linalg.norm(mid - placed[:2, 3]) < 0.05


def test_a_robot_lost_with_the_box_in_hand_holds_the_task_until_it_comes_back(
    tmp_path, store
) -> None:
    sup = _supervisor(_settings(tmp_path), store)
    fleet = FakeFleet(sup)
    tid = _submit(fleet)
    fleet.run(600.0, stop=lambda: fleet.phase_of(tid) == Phase.CARRY)
    assert fleet.phase_of(tid) == Phase.CARRY
    fleet.lose("d2")
    fleet.run(fleet.now + 1.0)
    assert fleet.phase_of(tid) == Phase.HELD and _status(store, tid) == TaskStatus.HELD
    held = [e for e in fleet.events if e.kind == EventKind.HELD]
    assert held and "robot d2 lost" in held[-1].detail
    # The partner holds still: its last goal is a hold. No spare is asked mid-grasp.
    assert [g.kind for r, g in fleet.goals if r == "d1"][-1] == GoalKind.HOLD
    assert len(fleet.bid_requests) == 1
    fleet.run(fleet.now + 5.0)
    assert fleet.phase_of(tid) == Phase.HELD
    fleet.back("d2")
    fleet.run(600.0, stop=lambda: tid not in sup.runners)
    assert EventKind.RESUMED in fleet.kinds()
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason


def test_a_hold_fails_the_task_when_the_robot_stays_away(tmp_path, store) -> None:
    sup = _supervisor(_settings(tmp_path, lost_grace_s=5.0), store)
    fleet = FakeFleet(sup)
    tid = _submit(fleet)
    fleet.run(600.0, stop=lambda: fleet.phase_of(tid) == Phase.LIFT)
    fleet.lose("d1")
    fleet.run(fleet.now + 10.0, stop=lambda: tid not in sup.runners)
    assert _status(store, tid) == TaskStatus.FAILED
    assert "did not come back within 5 s while the box was held" in store.get(tid).reason
    assert fleet.kinds()[-1] == EventKind.FAILED


def test_a_robot_lost_before_the_grasp_is_replaced_by_the_spare(tmp_path, store) -> None:
    sup = _supervisor(_settings(tmp_path), store)
    fleet = FakeFleet(sup)
    tid = _submit(fleet)
    fleet.run(600.0, stop=lambda: fleet.phase_of(tid) == Phase.APPROACH)
    fleet.lose("d2")
    fleet.run(fleet.now + 1.0)
    # The spare was asked to bid on d2's pre-grasp and took it over.
    spare_bids = [(asked, req) for asked, req in fleet.bid_requests if "spare" in req.request_id]
    assert [asked for asked, _ in spare_bids] == [("d3",)]
    assert spare_bids[0][1].poses.shape == (1, 7)
    assert store.get(tid).data["robots"] == ["d1", "d3"]
    assert sup.runners[tid].plan is not None and sup.runners[tid].plan.robots == ("d1", "d3")
    resumed = [e for e in fleet.events if e.kind == EventKind.RESUMED]
    assert resumed and "d3 replaces d2" in resumed[-1].detail
    fleet.run(600.0, stop=lambda: tid not in sup.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason
    assert any(r == "d3" and g.kind == GoalKind.TRAJECTORY for r, g in fleet.goals)


def test_no_spare_that_answers_fails_the_task(tmp_path, store) -> None:
    sup = _supervisor(_settings(tmp_path), store)
    fleet = FakeFleet(sup)
    tid = _submit(fleet)
    fleet.run(600.0, stop=lambda: fleet.phase_of(tid) == Phase.APPROACH)
    fleet.answer_bids = False
    fleet.lose("d2")
    fleet.run(fleet.now + 1.0, stop=lambda: tid not in sup.runners)
    assert _status(store, tid) == TaskStatus.FAILED
    assert "no spare can reach its grasp" in store.get(tid).reason


def test_a_restarted_supervisor_restores_a_carry_from_the_store(tmp_path, store) -> None:
    settings = _settings(tmp_path)
    sup = _supervisor(settings, store)
    fleet = FakeFleet(sup)
    tid = _submit(fleet)
    fleet.run(600.0, stop=lambda: fleet.phase_of(tid) == Phase.CARRY)
    fleet.run(fleet.now + 2.0)
    assert fleet.phase_of(tid) == Phase.CARRY
    # The coordinator restarts: a new supervisor on the same store, the robots where they are.
    sup2 = _supervisor(settings, store)
    fleet.sup = sup2
    fleet.events.clear()
    fleet.handle(sup2.resume(fleet.now))
    assert sup2.runners[tid].stage == TaskStage.RESTORE
    assert sup2.runners[tid].plan is not None and sup2.runners[tid].plan.robots == ("d1", "d2")
    for r in ROBOTS:
        fleet.handle(sup2.on_liveliness(r, True, fleet.now))
    fleet.run(fleet.now + 0.2)
    assert sup2.runners[tid].stage == TaskStage.RUN
    assert store.history(tid)[-1].reason == "resumed from carry"
    assert fleet.phase_of(tid) == Phase.CARRY
    fleet.run(600.0, stop=lambda: tid not in sup2.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason


def test_a_task_resumed_on_wall_time_before_its_grasp_negotiates_again_on_sim_time(
    tmp_path, store
) -> None:
    settings = _settings(tmp_path)
    fleet = FakeFleet(_supervisor(settings, store))
    tid = _submit(fleet)
    fleet.run(600.0, stop=lambda: fleet.phase_of(tid) == Phase.APPROACH)
    # The coordinator restarts and takes its tasks up on wall time, before the sim clock comes.
    truth = fleet.sup.truth
    assert truth is not None
    sup2 = _supervisor(settings, store)
    fleet.sup = sup2
    sup2.on_truth(truth)
    fleet.handle(sup2.resume(1.7e9))
    assert sup2.runners[tid].stage == TaskStage.PERCEIVE
    for r in ROBOTS:
        fleet.handle(sup2.on_liveliness(r, True, fleet.now))
    fleet.run(fleet.now + 5.0)
    assert sup2.runners[tid].stage == TaskStage.RUN, store.get(tid).reason
    fleet.run(600.0, stop=lambda: tid not in sup2.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason


def test_a_restored_task_whose_robots_never_come_fails(tmp_path, store) -> None:
    settings = _settings(tmp_path, lost_grace_s=3.0)
    sup = _supervisor(settings, store)
    fleet = FakeFleet(sup)
    tid = _submit(fleet)
    fleet.run(600.0, stop=lambda: fleet.phase_of(tid) == Phase.LIFT)
    sup2 = _supervisor(settings, store)
    fleet.sup = sup2
    fleet.alive.clear()
    fleet.handle(sup2.resume(fleet.now))
    fleet.run(fleet.now + 5.0, stop=lambda: tid not in sup2.runners)
    assert _status(store, tid) == TaskStatus.FAILED
    assert "robots ['d1', 'd2'] not seen" in store.get(tid).reason


def test_bids_nobody_answers_are_asked_again_then_fail_the_task(tmp_path, store) -> None:
    sup = _supervisor(_settings(tmp_path), store)
    fleet = FakeFleet(sup)
    fleet.answer_bids = False
    tid = _submit(fleet)
    fleet.run(60.0, stop=lambda: tid not in sup.runners)
    assert len(fleet.bid_requests) == 3  # the first and MAX_BID_RETRIES more
    assert _status(store, tid) == TaskStatus.FAILED
    assert "no feasible assignment" in store.get(tid).reason


def test_a_cancel_holds_the_robots_and_finishes_the_task(tmp_path, store) -> None:
    sup = _supervisor(_settings(tmp_path), store)
    fleet = FakeFleet(sup)
    tid = _submit(fleet)
    fleet.run(600.0, stop=lambda: fleet.phase_of(tid) == Phase.PRE_GRASP)
    reply, actions = sup.on_task_request(
        TaskRequest(op=TaskOp.CANCEL, task_id=tid, stamp=fleet.now), fleet.now
    )
    fleet.handle(actions)
    assert reply.ok and reply.tasks[0].status == TaskStatus.CANCELLED
    assert tid not in sup.runners
    assert {g.kind for _, g in fleet.goals[-2:]} == {GoalKind.HOLD}
    assert fleet.kinds()[-1] == EventKind.CANCELLED


def test_a_submit_needs_two_arm_robots_up(tmp_path, store) -> None:
    sup = _supervisor(_settings(tmp_path), store)
    fleet = FakeFleet(sup)
    fleet.run(0.2)
    fleet.lose("d2")
    fleet.lose("d3")
    req = TaskRequest(op=TaskOp.SUBMIT, task=TaskSpec(goal=np.array(GOAL)), stamp=fleet.now)
    reply, _ = sup.on_task_request(req, fleet.now)
    assert not reply.ok and "too few capable robots" in reply.reason and "['d1']" in reply.reason


def test_a_task_whose_robots_are_busy_waits_for_them(tmp_path, store) -> None:
    sup = _supervisor(_settings(tmp_path), store)
    fleet = FakeFleet(sup)
    fleet.run(0.2)
    first = _submit(fleet, robots=("d1", "d2"))
    fleet.run(1.5)  # d1 and d2 are the first task's
    second = _submit(fleet, robots=("d1", "d3"))
    fleet.run(5.0)
    waits = [e for e in fleet.events if e.task_id == second and e.kind == EventKind.WAITING]
    assert len(waits) == 1 and "d1" in waits[0].detail, waits
    assert _status(store, second) == "pending" and _status(store, first) == "active"
    fleet.run(600.0, stop=lambda: _status(store, second) in ("done", "failed"))
    assert _status(store, first) == "done" and _status(store, second) == "done"
    assert set(store.get(second).data["robots"]) == {"d1", "d3"}


@pytest.mark.parametrize(
    ("strategy", "mass_kg", "squeeze_n", "ok"),
    [
        ("two-finger", 1.3, None, True),
        ("two-finger", 1.8, None, False),
        ("two-finger", None, None, True),  # not declared: the loads tell once it is lifted
        ("flat", 2.0, None, True),
        ("flat", 2.0, 4.0, False),  # two pads pressed with 4 N hold 1.22 kg
    ],
)
def test_a_box_its_grasp_cannot_hold_is_refused_with_the_figures(
    tmp_path, store, strategy, mass_kg, squeeze_n, ok
) -> None:
    sup = _supervisor(_settings(tmp_path, squeeze_force_n=squeeze_n), store)
    fleet = FakeFleet(sup)
    fleet.run(0.2)
    spec = TaskSpec(goal=np.array(GOAL), strategy=strategy, mass_kg=mass_kg)
    reply, _ = sup.on_task_request(TaskRequest(op=TaskOp.SUBMIT, task=spec, stamp=1.0), fleet.now)
    assert reply.ok == ok, reply.reason
    if ok:
        assert reply.tasks[0].spec.mass_kg == mass_kg  # kept in the store
    else:
        assert f"of {mass_kg:g} kg is too heavy for a {strategy} grasp" in reply.reason
        assert "holds at most" in reply.reason
        assert store.list_tasks() == []  # nothing created, nothing moved
    if strategy == "two-finger" and not ok:
        assert "a flat grasp holds 2.45 kg" in reply.reason


def _det(rid: str, x: float, stamp: float) -> ObjectDetection:
    return ObjectDetection(
        stamp=stamp,
        robot_id=rid,
        position=np.array([x, 0.0, 0.15]),
        yaw=0.0,
        size=np.array([0.5, 0.3, 0.3]),
        covariance=np.full(4, 1e-3),
        quality=1.0,
        n_points=40,
    )


def test_a_fresh_detection_of_one_box_never_overwrites_another_boxs(tmp_path, store) -> None:
    sup = _supervisor(_settings(tmp_path), store)
    a0, b = _det("d1", 1.0, 1.0), _det("d1", 3.0, 1.1)
    sup.on_detections(a0, 1.1)
    sup.on_detections(b, 1.1)
    # The next sweep's view of box a: the old one of a is out of the sweep window, b's is not.
    a1 = _det("d1", 1.0, 1.2)
    sup.on_detections(a1, 1.2)
    assert sup.robots["d1"].detections == [b, a1]
    # Another robot's detections are its own.
    sup.on_detections(_det("d2", 1.0, 1.2), 1.2)
    assert sup.robots["d1"].detections == [b, a1]
    assert len(sup.robots["d2"].detections) == 1


def test_fused_perception_names_the_box_from_the_robots_detections(tmp_path, store) -> None:
    sup = _supervisor(
        CoordinatorSettings(db_path=str(tmp_path / "t.db"), fleet_robots=("d1", "d2")), store
    )
    for r in ("d1", "d2"):
        sup.on_liveliness(r, True, 0.0)
        q = np.zeros(9)
        q[:3] = ROBOTS[r][0]
        sup.on_state(
            RobotState(
                robot_id=r,
                variant="arm",
                mode="idle",
                q=q,
                dq=np.zeros(9),
                base_twist=np.zeros(3),
                stamp=1.0,
            ),
            1.0,
        )
        sup.on_detections(_det(r, 1.0, 1.0), 1.0)
    sup.tick(1.05, 1.05)
    assert sorted(sup.tracker.objects) == ["box1"]
    est = sup.object_estimate("box1")
    assert est is not None and abs(est.T_world_obj[0, 3] - 1.0) < 0.01
    np.testing.assert_allclose(pose_to_xyzquat(est.T_world_obj)[:3], [1.0, 0.0, 0.15], atol=0.01)


def _site(column_at: tuple[float, float] | None) -> SiteMap:
    """A walled 10 x 10 m site round the origin, with a column 0.6 m across at ``column_at``."""
    res = 0.05
    n = round(10.0 / res)
    cells = np.full((n, n), Cell.FREE, dtype=np.int8)
    cells[:2, :] = cells[-2:, :] = cells[:, :2] = cells[:, -2:] = Cell.OCCUPIED
    if column_at is not None:
        c = -5.0 + (np.arange(n) + 0.5) * res
        X, Y = np.meshgrid(c, c)
        cells[np.hypot(X - column_at[0], Y - column_at[1]) < 0.3] = Cell.OCCUPIED
    return SiteMap(cells, res, (-5.0, -5.0, 0.0), source="test site")


def test_a_carry_whose_goal_the_team_cannot_reach_fails_before_any_goal(tmp_path, store) -> None:
    sup = TaskSupervisor(
        _settings(tmp_path),
        store,
        models=dict.fromkeys(ROBOTS, FakeArm()),
        site_map=_site(GOAL[:2]),
    )
    fleet = FakeFleet(sup)
    fleet.run(0.5)
    tid = _submit(fleet)
    fleet.run(
        60.0, stop=lambda: tid not in sup.runners or sup.runners[tid].stage == TaskStage.FINISHED
    )
    assert _status(store, tid) == TaskStatus.FAILED
    reason = store.get(tid).reason
    assert "goal [2.0, 1.0, 0.4] cannot be reached (goal_in_collision)" in reason, reason
    assert "overlaps an obstacle on test site" in reason
    assert fleet.goals == []  # nothing moved
    assert fleet.kinds() == [EventKind.SUBMITTED, EventKind.FAILED]
    assert reason in fleet.events[-1].detail


def test_a_carry_on_a_clear_site_map_plans_the_teams_path_and_runs(tmp_path, store) -> None:
    sup = TaskSupervisor(
        _settings(tmp_path), store, models=dict.fromkeys(ROBOTS, FakeArm()), site_map=_site(None)
    )
    fleet = FakeFleet(sup)
    fleet.run(0.5)
    tid = _submit(fleet)
    fleet.run(600.0, stop=lambda: tid not in sup.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason
    assigned = next(e for e in fleet.events if e.kind == EventKind.ASSIGNED)
    straight = math.hypot(GOAL[0] - BOX_XYZ[0], GOAL[1] - BOX_XYZ[1])
    assert assigned.data["path_length_m"] == pytest.approx(straight)  # nothing in the way
    assert assigned.data["plan_ms"] > 0


@pytest.mark.parametrize("site", [False, True], ids=["open", "site map"])
def test_a_goal_given_half_a_turn_round_sets_the_box_down_the_near_way(
    tmp_path, store, site: bool
) -> None:
    sup = TaskSupervisor(
        _settings(tmp_path),
        store,
        models=dict.fromkeys(ROBOTS, FakeArm()),
        site_map=_site(None) if site else None,
    )
    fleet = FakeFleet(sup)
    fleet.run(0.5)
    turned = (GOAL[0], GOAL[1], GOAL[2] - math.pi)
    req = TaskRequest(
        op=TaskOp.SUBMIT,
        task=TaskSpec(object_id="box1", goal=np.array(turned), robots=[]),
        stamp=fleet.now,
    )
    reply, actions = sup.on_task_request(req, fleet.now)
    assert reply.ok, reply.reason
    fleet.handle(actions)
    tid = reply.tasks[0].task_id
    fleet.run(600.0, stop=lambda: tid not in sup.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason
    # The box (at yaw 0) is set down at yaw 0.4, the same box in the same place as at 0.4 - pi,
    # rather than turned most of a half turn on the way.
    assert store.get(tid).data["goal"] == pytest.approx(list(GOAL))
    placed = planar_pose(GOAL[0], GOAL[1], GOAL[2], BOX_XYZ[2])
    mid = np.mean([fleet.ee[r][:2, 3] for r in ("d1", "d2")], axis=0)
    assert np.linalg.norm(mid - placed[:2, 3]) < 0.05


def test_the_site_map_comes_from_the_settings(tmp_path, store) -> None:
    lab = Path(__file__).resolve().parents[2] / "agents" / "sites" / "lab" / "map.yaml"
    sup = _supervisor(_settings(tmp_path, site_map=str(lab)), store)
    assert sup.site_map is not None and sup.site_map.source == str(lab)
    assert _supervisor(_settings(tmp_path), store).site_map is None


def test_the_carry_follows_the_teams_path_round_a_wall(tmp_path, store) -> None:
    res, half = 0.05, 7.0
    n = round(2 * half / res)
    cells = np.full((n, n), Cell.FREE, dtype=np.int8)
    cells[:2, :] = cells[-2:, :] = cells[:, :2] = cells[:, -2:] = Cell.OCCUPIED
    c = -half + (np.arange(n) + 0.5) * res
    X, Y = np.meshgrid(c, c)
    cells[(np.abs(Y - 2.0) < 0.1) & (X > -0.5) & (X < 2.5)] = Cell.OCCUPIED  # across the way
    site = SiteMap(cells, res, (-half, -half, 0.0), source="walled site")
    sup = TaskSupervisor(
        _settings(tmp_path), store, models=dict.fromkeys(ROBOTS, FakeArm()), site_map=site
    )
    # A brisk carry: the way round the wall is long.
    sup.phase_cfg = dataclasses.replace(
        sup.phase_cfg, carry_limits=CarryLimits(carry_speed_m_s=0.5, carry_yaw_rate_rad_s=0.5)
    )
    fleet = FakeFleet(sup)
    fleet.run(0.5)
    goal = (1.0, 4.0, 0.0)
    req = TaskRequest(
        op=TaskOp.SUBMIT, task=TaskSpec(object_id="box1", goal=np.array(goal)), stamp=fleet.now
    )
    reply, actions = sup.on_task_request(req, fleet.now)
    assert reply.ok, reply.reason
    fleet.handle(actions)
    tid = reply.tasks[0].task_id
    fleet.run(600.0, stop=lambda: fleet.phase_of(tid) == Phase.CARRY)
    runner = sup.runners[tid]
    assert runner.plan is not None and runner.plan.carry_path is not None
    assert runner.state is not None and runner.state.carry is not None
    traj = runner.state.carry
    poses = np.array([traj.xyz_yaw(float(t)) for t in np.linspace(0, traj.duration_s, 400)])
    assert np.max(np.abs(poses[:, 0] - 1.0)) > 1.5  # round the wall's end, not through it
    fp = team_footprint(
        (BOX_XYZ[0], BOX_XYZ[1], 0.0),
        BOX_SIZE,
        {r: runner.base_targets[r] for r in runner.plan.robots},
    )
    checker = FootprintChecker(site, fp, 0.05)
    assert min(checker.clearance_m(p[[0, 1, 3]]) for p in poses) > 0.0
    # The coordinator restarts mid-carry: the path comes back from the store, and the carry
    # goes on along it from where the box is.
    fleet.run(fleet.now + 5.0)
    sup2 = TaskSupervisor(
        _settings(tmp_path), store, models=dict.fromkeys(ROBOTS, FakeArm()), site_map=site
    )
    sup2.phase_cfg = sup.phase_cfg
    fleet.sup = sup2
    fleet.handle(sup2.resume(fleet.now))
    restored = sup2.runners[tid].plan
    assert restored is not None and restored.carry_path is not None
    np.testing.assert_allclose(restored.carry_path, runner.plan.carry_path, atol=1e-4)
    for r in ROBOTS:
        fleet.handle(sup2.on_liveliness(r, True, fleet.now))
    fleet.run(900.0, stop=lambda: tid not in sup2.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason


def _wall_site(wall: object, half: float = 7.0) -> SiteMap:
    """A walled site of 2 ``half`` a side round the origin, occupied where ``wall(X, Y)``."""
    res = 0.05
    n = round(2 * half / res)
    cells = np.full((n, n), Cell.FREE, dtype=np.int8)
    cells[:2, :] = cells[-2:, :] = cells[:, :2] = cells[:, -2:] = Cell.OCCUPIED
    c = -half + (np.arange(n) + 0.5) * res
    X, Y = np.meshgrid(c, c)
    assert callable(wall)
    cells[wall(X, Y)] = Cell.OCCUPIED
    return SiteMap(cells, res, (-half, -half, 0.0), source="walled site")


def _approach_goals(fleet: FakeFleet, rid: str) -> list[Goal]:
    return [g for r, g in fleet.goals if r == rid and "-approach-" in g.goal_id]


def test_an_approach_behind_a_wall_follows_the_robots_planned_transit(tmp_path, store) -> None:
    """d1 starts south of a wall that lies between it and its staging pose: its approach goal
    carries its planned base path, timed; d2's way is clear and its goal is the straight one.
    A goal re-sent for a moved box keeps the timing; a re-time after d1 has left its path plans
    it again from where d1 is."""
    site = _wall_site(lambda X, Y: (np.abs(Y + 2.0) < 0.1) & (X > -1.5) & (X < 3.0))
    sup = TaskSupervisor(
        _settings(tmp_path), store, models=dict.fromkeys(ROBOTS, FakeArm()), site_map=site
    )
    fleet = FakeFleet(sup)
    start = np.array([1.0, -3.0, 0.0])
    fleet.base["d1"], fleet.ee["d1"] = start.copy(), planar_pose(1.0, -3.0, 0.0, 0.6)
    # d2 west of the box: its straight way to the -x face passes beside the box, not over it.
    fleet.base["d2"], fleet.ee["d2"] = np.array([-1.0, 1.0, 0.0]), planar_pose(-1.0, 1.0, 0.0, 0.6)
    fleet.still = {"d1"}
    fleet.run(0.5)
    # The team is asked for: the spare d3 would otherwise be quicker than d1's way round.
    tid = _submit(fleet, robots=("d1", "d2"))
    fleet.run(2.0)
    assert fleet.phase_of(tid) == Phase.APPROACH
    (g1,) = _approach_goals(fleet, "d1")
    (g2,) = _approach_goals(fleet, "d2")
    # d2: the goal of a site without obstacles.
    assert g2.traj_times.size == 0 and g2.traj_base.shape == (0, 3) and g2.base_pose.shape == (3,)
    # d1: along its path from where it stands to its staging base, at the transit's limits.
    times, path = g1.traj_times, g1.traj_base
    assert times.ndim == 1 and len(times) >= 2 and path.shape == (len(times), 3)
    assert np.all(np.diff(times) > 0) and g1.arrive_at == pytest.approx(times[-1])
    np.testing.assert_allclose(path[0], start, atol=1e-9)
    np.testing.assert_allclose(path[-1, :2], g1.base_pose[:2], atol=1e-6)
    cfg = sup.phase_cfg
    speed = np.hypot(*np.diff(path[:, :2], axis=0).T) / np.diff(times)
    assert speed.max() <= cfg.transit_speed_m_s * 1.05
    assert np.max(np.abs(np.diff(path[:, 2])) / np.diff(times)) <= cfg.transit_yaw_rate_rad_s * 1.05
    checker = FootprintChecker(site, robot_footprint(), 0.05)
    assert min(checker.clearance_m(p) for p in path) > 0.0
    line = np.linspace(start, [*g1.base_pose[:2], start[2]], 100)
    assert min(checker.clearance_m(p) for p in line) <= 0.0  # the straight way is blocked
    # The schedule waits for the way round: both arrive at its end.
    assert g2.arrive_at == pytest.approx(sup.runners[tid].schedule.arrive_at)
    assert g2.arrive_at >= times[-1] - 1e-6
    assigned = next(e for e in fleet.events if e.kind == EventKind.ASSIGNED)
    assert assigned.data["d1_transit_m"] > float(np.hypot(*(path[-1, :2] - start[:2]))) + 1.0
    stored = store.get(tid).data["transit_paths"]
    assert list(stored) == ["d1"]
    np.testing.assert_allclose(stored["d1"], sup.runners[tid].plan.transit_paths["d1"], atol=1e-4)

    # The box is seen 3 cm off: the goals are re-sent for the same arrival, on the same clock.
    sup.on_truth(
        Truth(
            objects=[
                ObjectTruth(
                    object_id="box1",
                    pose=np.array([BOX_XYZ[0] + 0.03, BOX_XYZ[1], BOX_XYZ[2], 1.0, 0, 0, 0]),
                    size=np.array(BOX_SIZE),
                )
            ],
            stamp=fleet.now,
        )
    )
    fleet.run(fleet.now + 0.5)
    g1b = _approach_goals(fleet, "d1")[-1]
    assert g1b.goal_id != g1.goal_id
    np.testing.assert_allclose(g1b.traj_times, times)
    np.testing.assert_allclose(g1b.traj_base[0], path[0], atol=1e-9)
    np.testing.assert_allclose(g1b.traj_base[-1, :2], g1b.base_pose[:2], atol=1e-6)
    assert abs(g1b.base_pose[0] - g1.base_pose[0]) == pytest.approx(0.03, abs=1e-6)

    # d1 has been pushed west of the wall's end, off its path; its Plan says it is late: the
    # re-timed approach goes from there, planned again.
    fleet.base["d1"] = np.array([-2.0, -2.6, 0.0])
    fleet.run(fleet.now + 0.2)
    old = sup.runners[tid].plan.transit_paths["d1"]
    late = Plan(
        robot_id="d1",
        plan_id=7,
        goal_id=g1b.goal_id,
        times=np.array([fleet.now]),
        base=fleet.base["d1"][None, :],
        ee=np.zeros((0, 7)),
        sphere_centres=np.zeros((1, 0, 3)),
        sphere_radii=np.zeros(0),
        eta_s=times[-1] - fleet.now + 20.0,
        stamp=fleet.now,
    )
    fleet.handle(sup.on_plan(late, fleet.now))
    g1c = _approach_goals(fleet, "d1")[-1]
    assert g1c.goal_id != g1b.goal_id and g1c.arrive_at > g1b.arrive_at
    new = sup.runners[tid].plan.transit_paths.get("d1")
    assert new is not None and not np.array_equal(new, old)
    np.testing.assert_allclose(g1c.traj_base[0], fleet.base["d1"], atol=1e-9)
    assert g1c.traj_times[0] == pytest.approx(fleet.now)
    assert min(checker.clearance_m(p) for p in g1c.traj_base) > 0.0

    # d1 gets there: the carry runs to the end.
    fleet.still = set()
    fleet._apply("d1", g1c)
    fleet.run(fleet.now + 600.0, stop=lambda: tid not in sup.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason


def _d1_in_a_pen(tmp_path: Path, store: TaskStore) -> FakeFleet:
    """A fleet on a walled site where d1 stands in a closed pen, running."""
    site = _wall_site(
        lambda X, Y: (
            (((np.abs(Y + 2.0) < 0.1) | (np.abs(Y + 4.0) < 0.1)) & (X > -0.5) & (X < 2.5))
            | (((np.abs(X + 0.5) < 0.1) | (np.abs(X - 2.5) < 0.1)) & (Y > -4.1) & (Y < -1.9))
        )
    )
    sup = TaskSupervisor(
        _settings(tmp_path), store, models=dict.fromkeys(ROBOTS, FakeArm()), site_map=site
    )
    fleet = FakeFleet(sup)
    fleet.base["d1"] = np.array([1.0, -3.0, 0.0])
    fleet.run(0.5)
    return fleet


def test_a_robot_whose_staging_pose_cannot_be_reached_fails_the_task_before_any_goal(
    tmp_path, store
) -> None:
    fleet = _d1_in_a_pen(tmp_path, store)
    sup = fleet.sup
    tid = _submit(fleet, robots=("d1", "d2"))
    fleet.run(
        60.0, stop=lambda: tid not in sup.runners or sup.runners[tid].stage == TaskStage.FINISHED
    )
    assert _status(store, tid) == TaskStatus.FAILED
    reason = store.get(tid).reason
    assert "no feasible assignment" in reason, reason
    assert "robot d1's staging pose (base at [" in reason, reason
    assert "cannot be reached (no_path)" in reason and "closed off from the start" in reason
    assert fleet.goals == []  # nothing moved
    assert fleet.kinds() == [EventKind.SUBMITTED, EventKind.FAILED]


def test_a_robot_that_cannot_get_out_is_not_chosen_when_another_can_go(tmp_path, store) -> None:
    # d1, the quickest by its bids, stands in a closed pen: the spare d3 goes instead.
    fleet = _d1_in_a_pen(tmp_path, store)
    sup = fleet.sup
    tid = _submit(fleet)
    fleet.run(600.0, stop=lambda: tid not in sup.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason
    assert store.get(tid).data["robots"] == ["d2", "d3"] or set(store.get(tid).data["robots"]) == {
        "d2",
        "d3",
    }
    assert not [r for r, _ in fleet.goals if r == "d1"]


def test_the_transit_paths_come_back_from_the_store(tmp_path, store) -> None:
    site = _wall_site(lambda X, Y: (np.abs(Y + 2.0) < 0.1) & (X > -1.5) & (X < 3.0))
    sup = TaskSupervisor(
        _settings(tmp_path), store, models=dict.fromkeys(ROBOTS, FakeArm()), site_map=site
    )
    fleet = FakeFleet(sup)
    fleet.base["d1"] = np.array([1.0, -3.0, 0.0])
    fleet.base["d2"], fleet.ee["d2"] = np.array([-1.0, 1.0, 0.0]), planar_pose(-1.0, 1.0, 0.0, 0.6)
    fleet.run(0.5)
    tid = _submit(fleet, robots=("d1", "d2"))
    fleet.run(200.0, stop=lambda: fleet.phase_of(tid) == Phase.LIFT)
    plan = sup.runners[tid].plan
    assert plan is not None and "d1" in plan.transit_paths
    sup2 = TaskSupervisor(
        _settings(tmp_path), store, models=dict.fromkeys(ROBOTS, FakeArm()), site_map=site
    )
    sup2.resume(fleet.now)
    restored = sup2.runners[tid].plan
    assert restored is not None and list(restored.transit_paths) == ["d1"]
    np.testing.assert_allclose(restored.transit_paths["d1"], plan.transit_paths["d1"], atol=1e-4)


def _open_site(half: float = 7.0, door_at_y: float | None = None) -> SiteMap:
    """A walled square site round the origin; with ``door_at_y``, a wall across it there with
    a 1.6 m door round x = 1."""
    res = 0.05
    n = round(2 * half / res)
    cells = np.full((n, n), Cell.FREE, dtype=np.int8)
    cells[:2, :] = cells[-2:, :] = cells[:, :2] = cells[:, -2:] = Cell.OCCUPIED
    if door_at_y is not None:
        c = -half + (np.arange(n) + 0.5) * res
        X, Y = np.meshgrid(c, c)
        cells[(np.abs(Y - door_at_y) < 0.1) & (np.abs(X - 1.0) > 0.8)] = Cell.OCCUPIED
    return SiteMap(cells, res, (-half, -half, 0.0), source="open site")


def _brisk_carry(
    tmp_path: Path,
    store: TaskStore,
    site: SiteMap,
    goal: tuple[float, float, float],
    size: tuple[float, float, float] = BOX_SIZE,
) -> tuple[FakeFleet, str]:
    """A brisk carry of the box (of ``size``) to ``goal`` on ``site``, submitted."""
    sup = TaskSupervisor(
        _settings(tmp_path), store, models=dict.fromkeys(ROBOTS, FakeArm()), site_map=site
    )
    sup.phase_cfg = dataclasses.replace(
        sup.phase_cfg, carry_limits=CarryLimits(carry_speed_m_s=0.5, carry_yaw_rate_rad_s=0.5)
    )
    fleet = FakeFleet(sup, size)
    fleet.run(0.5)
    req = TaskRequest(
        op=TaskOp.SUBMIT, task=TaskSpec(object_id="box1", goal=np.array(goal)), stamp=fleet.now
    )
    reply, actions = sup.on_task_request(req, fleet.now)
    assert reply.ok, reply.reason
    fleet.handle(actions)
    return fleet, reply.tasks[0].task_id


def _carry_north(
    tmp_path: Path, store: TaskStore, site: SiteMap, goal_y: float = 4.0
) -> tuple[FakeFleet, str]:
    """A carry of the box from (1, 0) to (1, ``goal_y``), run until it is on its way."""
    fleet, tid = _brisk_carry(tmp_path, store, site, (1.0, goal_y, 0.0))
    fleet.run(600.0, stop=lambda: fleet.phase_of(tid) == Phase.CARRY)
    return fleet, tid


def test_a_robot_parked_on_the_carrys_path_is_planned_round(tmp_path, store) -> None:
    site = _open_site()
    fleet, tid = _carry_north(tmp_path, store, site)
    sup = fleet.sup
    assert sup.runners[tid].plan.carry_path is None  # the straight line, planned clear
    fleet.base["d3"] = np.array([1.0, 2.6, 0.3])  # parks on the straight line, 2.6 m ahead
    parked_at = fleet.now
    fleet.run(fleet.now + 1.0)
    replans = [
        e for e in fleet.events if e.kind == EventKind.REPLAN and "blocked by d3" in e.detail
    ]
    assert replans, [e.detail for e in fleet.events[-5:]]
    assert replans[0].stamp - parked_at <= 1.0  # within a second of parking
    runner = sup.runners[tid]
    assert runner.plan is not None and runner.plan.carry_path is not None
    assert runner.state is not None and runner.state.phase == Phase.CARRY
    traj = runner.state.carry
    assert traj is not None
    poses = np.array(
        [traj.xyz_yaw(float(t))[[0, 1, 3]] for t in np.linspace(0, traj.duration_s, 300)]
    )
    blocked = with_blockers(site, [Blocker("d3", (1.0, 2.6, 0.3), FOOTPRINT_HALF_M)])
    fp = sup._team_footprint(runner)
    checker = FootprintChecker(blocked, fp, 0.05)
    assert min(checker.clearance_m(p) for p in poses) > 0.0, "the new way keeps clear of d3"
    fleet.run(900.0, stop=lambda: tid not in sup.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason


def test_a_carry_with_no_way_round_holds_the_box_until_the_way_clears(tmp_path, store) -> None:
    # The team turns to pass a door; a robot parks in the door, too wide to pass beside.
    site = _open_site(door_at_y=2.6)
    fleet, tid = _carry_north(tmp_path, store, site, goal_y=4.5)
    sup = fleet.sup
    assert sup.runners[tid].plan.carry_path is not None
    fleet.base["d3"] = np.array([1.0, 2.6, 0.0])
    fleet.run(fleet.now + 3.0)
    held = [e for e in fleet.events if e.kind == EventKind.HELD and "no way round" in e.detail]
    assert held and "d3" in held[0].detail
    runner = sup.runners[tid]
    assert runner.state is not None and runner.state.phase == Phase.CARRY
    tau = runner.state.tau
    fleet.run(fleet.now + 2.0)
    assert runner.state.tau == tau, "the box stays where it is"
    fleet.base["d3"] = np.array([-4.0, -4.0, 0.0])  # drives off
    fleet.run(fleet.now + 1.0)
    assert any(e.kind == EventKind.RESUMED for e in fleet.events[-40:])
    fleet.run(900.0, stop=lambda: tid not in sup.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason


def test_a_robot_parked_on_a_transit_is_planned_round_and_the_approach_retimed(
    tmp_path, store
) -> None:
    sup = TaskSupervisor(
        _settings(tmp_path), store, models=dict.fromkeys(ROBOTS, FakeArm()), site_map=_site(None)
    )
    fleet = FakeFleet(sup)
    start = np.array([1.0, -3.5, math.pi / 2])
    fleet.base["d1"], fleet.ee["d1"] = start.copy(), planar_pose(*start[:2], start[2], 0.6)
    fleet.still = {"d1"}  # d1 waits where it is until d3 has parked on its way
    fleet.run(0.5)
    tid = _submit(fleet)
    fleet.run(2.0)
    runner = sup.runners[tid]
    assert fleet.phase_of(tid) == Phase.APPROACH and "d1" in runner.plan.robots
    (g1,) = _approach_goals(fleet, "d1")
    assert g1.traj_base.shape == (0, 3), "the straight way is clear"
    staging = g1.base_pose[:2]
    park = (start[:2] + staging) / 2
    fleet.base["d3"] = np.array([park[0], park[1], 0.0])  # parks across d1's way
    parked_at = fleet.now
    fleet.run(fleet.now + 1.0)
    replans = [
        e
        for e in fleet.events
        if e.kind == EventKind.REPLAN and "d1's transit is blocked by d3" in e.detail
    ]
    assert replans, [e.detail for e in fleet.events[-5:]]
    assert replans[0].stamp - parked_at <= 1.0  # within a second of parking
    g1b = _approach_goals(fleet, "d1")[-1]
    assert g1b.traj_base.shape[0] >= 2, "the approach now carries a path round d3"
    blocked = with_blockers(_site(None), [Blocker("d3", (*park, 0.0), FOOTPRINT_HALF_M)])
    checker = FootprintChecker(blocked, robot_footprint(), 0.05)
    assert min(checker.clearance_m(p) for p in g1b.traj_base) > 0.0
    np.testing.assert_allclose(g1b.traj_base[-1, :2], g1b.base_pose[:2], atol=1e-6)
    # The way round is longer: the team's arrival moved back for it, the partner's too.
    assert g1b.arrive_at > g1.arrive_at
    assert _approach_goals(fleet, "d2")[-1].arrive_at == pytest.approx(g1b.arrive_at)
    # Planned once for d3 where it stands, not again at every check.
    n = len(replans)
    fleet.run(fleet.now + 2.0)
    assert len([e for e in fleet.events if e.kind == EventKind.REPLAN and "d3" in e.detail]) == n
    fleet.still = set()
    fleet._apply("d1", _approach_goals(fleet, "d1")[-1])  # d1 drives the goal it holds
    fleet.run(900.0, stop=lambda: tid not in sup.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason


def test_the_grasp_pair_whose_team_fits_at_the_goal_is_chosen(tmp_path, store) -> None:
    # The goal lies in a channel along y, 1.3 m wide: the team across the box's x faces
    # (the quicker pair here) is 2.6 m long along x and cannot stand there; the y faces' can.
    def channel(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return (np.abs(np.abs(X - 2.0) - 0.75) < 0.1) & (Y > 1.5) & (Y < 3.8)

    goal = (2.0, 2.7, 0.0)

    open_fleet, open_tid = _brisk_carry(tmp_path, store, _site(None), goal)
    open_fleet.run(5.0, stop=lambda: open_fleet.phase_of(open_tid) == Phase.APPROACH)
    chosen = next(e for e in open_fleet.events if e.kind == EventKind.ASSIGNED).detail
    assert chosen.startswith("x faces"), chosen
    fleet, tid = _brisk_carry(tmp_path, store, _wall_site(channel), goal)
    fleet.run(900.0, stop=lambda: tid not in fleet.sup.runners)
    assert _status(store, tid) == TaskStatus.DONE, store.get(tid).reason
    assigned = next(e for e in fleet.events if e.kind == EventKind.ASSIGNED)
    assert assigned.detail.startswith("y faces"), assigned.detail


def test_a_transit_goes_round_the_box_and_a_parked_robot(tmp_path, store) -> None:
    # d1 and d2 both start east of the box, and posts stand where the y faces' stances would:
    # one of them grasps the west face, and its straight way runs over the box.
    site = _wall_site(lambda X, Y: np.hypot(X - BOX_XYZ[0], np.abs(Y) - 0.85) < 0.2)
    sup = TaskSupervisor(
        _settings(tmp_path), store, models=dict.fromkeys(ROBOTS, FakeArm()), site_map=site
    )
    fleet = FakeFleet(sup)
    fleet.base["d1"], fleet.ee["d1"] = np.array([2.2, -1.0, math.pi]), planar_pose(2.2, -1, 3, 0.6)
    fleet.run(0.5)
    task = TaskSpec(object_id="box1", goal=np.array([1.0, 3.0, 0.0]), robots=["d1", "d2"])
    reply, actions = sup.on_task_request(
        TaskRequest(op=TaskOp.SUBMIT, task=task, stamp=fleet.now), fleet.now
    )
    assert reply.ok, reply.reason
    fleet.handle(actions)
    tid = reply.tasks[0].task_id
    fleet.run(2.0)
    runner = sup.runners[tid]
    assert runner.plan is not None
    west = min(runner.plan.robots, key=lambda r: runner.base_targets[r][0])
    (goal,) = _approach_goals(fleet, west)
    start = np.asarray(goal.traj_base[0], float)
    box = Blocker("box", (BOX_XYZ[0], BOX_XYZ[1], 0.0), (BOX_SIZE[0] / 2, BOX_SIZE[1] / 2))
    d3 = Blocker("d3", ROBOTS["d3"][0], FOOTPRINT_HALF_M)
    checker = FootprintChecker(with_blockers(site, [box, d3]), robot_footprint(), 0.05)
    line = np.linspace(start, [*runner.base_targets[west][:2], start[2]], 100)
    assert min(checker.clearance_m(p) for p in line) <= 0.0, "the straight way crosses the box"
    assert goal.traj_base.shape[0] >= 2, "the approach carries a path round the box"
    assert min(checker.clearance_m(p) for p in goal.traj_base) > 0.0


def test_a_transit_round_the_box_keeps_off_where_the_partner_will_wait(tmp_path, store) -> None:
    # A corridor 2.4 m wide along x with the box in it: both robots start east of the box, so
    # one passes beside it to the west face, by where its partner will stand at the east face.
    site = _wall_site(lambda X, Y: np.abs(Y) > 1.2)
    sup = TaskSupervisor(
        _settings(tmp_path), store, models=dict.fromkeys(ROBOTS, FakeArm()), site_map=site
    )
    fleet = FakeFleet(sup)
    for rid, (x, y) in {"d1": (3.4, 0.0), "d2": (2.8, -0.5)}.items():
        fleet.base[rid], fleet.ee[rid] = np.array([x, y, math.pi]), planar_pose(x, y, 3, 0.6)
    fleet.run(0.5)
    task = TaskSpec(object_id="box1", goal=np.array([-2.0, 0.0, 0.0]), robots=["d1", "d2"])
    reply, actions = sup.on_task_request(
        TaskRequest(op=TaskOp.SUBMIT, task=task, stamp=fleet.now), fleet.now
    )
    assert reply.ok, reply.reason
    fleet.handle(actions)
    fleet.run(2.0)
    tid = reply.tasks[0].task_id
    assert tid in sup.runners, (store.get(tid).reason, [e.detail for e in fleet.events])
    runner = sup.runners[tid]
    assert runner.plan is not None
    west, east = sorted(runner.plan.robots, key=lambda r: runner.base_targets[r][0])
    (goal,) = _approach_goals(fleet, west)
    assert goal.traj_base.shape[0] >= 2, "the approach carries a path beside the box"
    waits = Blocker("east", tuple(runner.base_targets[east][:3]), FOOTPRINT_HALF_M)
    checker = FootprintChecker(with_blockers(site, [waits]), robot_footprint(), 0.05)
    assert min(checker.clearance_m(p) for p in goal.traj_base) > 0.0
    # On the way, a partner standing at its stance is a blocker of the transit; one that is
    # not there yet is not.
    fleet.base[east] = np.array(runner.base_targets[east][:3], float)
    fleet.publish()
    assert [b.name for b in sup._arrived_partners(runner, west)] == [east]
    fleet.base[east][0] += 0.5
    fleet.publish()
    assert sup._arrived_partners(runner, west) == []


def test_each_robot_takes_the_face_on_its_own_side_of_the_box(tmp_path, store) -> None:
    # The bids' ETAs are the same for every face (the straight way): d2 starts east of the box,
    # d1 west. The straight way to the far face runs over the box; the way round takes longer.
    sup = TaskSupervisor(
        _settings(tmp_path), store, models=dict.fromkeys(ROBOTS, FakeArm()), site_map=_site(None)
    )
    fleet = FakeFleet(sup)
    for rid, (x, yaw) in {"d1": (-1.2, 0.0), "d2": (3.2, math.pi)}.items():
        fleet.base[rid], fleet.ee[rid] = np.array([x, 0.0, yaw]), planar_pose(x, 0.0, yaw, 0.6)
    fleet.still = {"d1", "d2"}
    fleet.run(0.5)
    tid = _submit(fleet)
    fleet.run(2.0)
    runner = sup.runners[tid]
    assert runner.plan is not None and set(runner.plan.robots) == {"d1", "d2"}
    assigned = next(e for e in fleet.events if e.kind == EventKind.ASSIGNED)
    assert assigned.data["d1_transit_straight"] == 1.0, assigned.detail
    assert assigned.data["d2_transit_straight"] == 1.0, assigned.detail
    assert runner.base_targets["d2"][0] > BOX_XYZ[0] > runner.base_targets["d1"][0]


@pytest.mark.parametrize("square", [True, False], ids=["square box", "long box"])
def test_a_square_box_may_be_set_down_a_quarter_turn_round(tmp_path, store, square: bool) -> None:
    # Posts where the y faces' stances would be at the start: only the x faces can be taken.
    # The goal lies in a channel along y with its yaw along x: the x faces' team is 2.6 m long
    # there and cannot stand in it. A square box set down a quarter turn round is the same box
    # in the same place, and its team then stands along the channel; a long one is refused.
    def site_walls(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        posts = np.hypot(X - BOX_XYZ[0], np.abs(Y) - 0.85) < 0.2
        channel = (np.abs(np.abs(X - 2.0) - 0.75) < 0.1) & (Y > 1.5) & (Y < 3.8)
        return posts | channel

    size = (0.42, 0.40, 0.3) if square else BOX_SIZE
    fleet, tid = _brisk_carry(tmp_path, store, _wall_site(site_walls), (2.0, 2.7, 0.0), size)
    fleet.run(900.0, stop=lambda: tid not in fleet.sup.runners)
    rec = store.get(tid)
    if not square:
        assert rec.status == TaskStatus.FAILED and "cannot be reached" in rec.reason, rec.reason
        return
    assert rec.status == TaskStatus.DONE, rec.reason
    assert next(e for e in fleet.events if e.kind == EventKind.ASSIGNED).detail.startswith(
        "x faces"
    )
    assert abs(wrap_angle(rec.data["goal"][2])) == pytest.approx(math.pi / 2)


def test_a_squeeze_setting_is_the_grasps_squeeze_and_caps_the_least_it_accepts(
    tmp_path, store
) -> None:
    default = _supervisor(_settings(tmp_path), store)
    assert default._press_need("flat") == (20.0, 8.0)
    soft = _supervisor(_settings(tmp_path, squeeze_force_n=5.0), store)
    assert soft._press_need("flat") == (5.0, 5.0)
    firm = _supervisor(_settings(tmp_path, squeeze_force_n=30.0), store)
    assert firm._press_need("flat") == (30.0, 8.0)
    assert firm._press_need("two-finger") == (0.0, 0.0)
    for bad in (0.0, -1.0, 41.0):
        with pytest.raises(ValueError, match="squeeze_force_n"):
            _settings(tmp_path, squeeze_force_n=bad)
