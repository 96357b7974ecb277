"""The coordinator process: fleet view, perception fusion, grasp planning, negotiation, phase
sequencing, replanning, the SQLite task store and the task queryable. Transport lives here; the
decisions are the pure cores of this package (grasps, assignment, schedule, carry, fusion,
phases, store).

One loop ticks at ``tick_hz`` on the sim clock (wall time when there is no simulator). Each
unfinished task goes through: perceive (a fused box estimate, or ``--oracle`` ground truth) ->
negotiate (bids from the capable robots, exact makespan assignment, synchronized schedule) ->
run (the phase machine; goals to the agents; re-timing from their Plans; hold, reassign or fail
when a robot is lost) -> finished. Every change is written to the store before it is published.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from pydantic import BaseModel, ConfigDict, Field

from common.description import on_footprints
from common.errors import ComanipError, InvalidInputError
from common.footprint import FOOTPRINT_HALF_M, footprint_gap_m
from common.keys import Keys
from common.messages import (
    BidReply,
    BidRequest,
    Clock,
    FleetEntry,
    Goal,
    GoalReply,
    MessageError,
    ObjectDetection,
    Plan,
    RejectCounter,
    RobotState,
    TaskEvent,
    TaskInfo,
    TaskReply,
    TaskRequest,
    TaskSpec,
    Truth,
    check_stamp,
    decode,
    encode,
)
from common.robot import RobotModel, load_robot
from common.se3 import matrix_to_quat, planar_pose, pose_from_xyzquat, poses_from_xyzquat
from common.zenoh_config import ZenohSettings, downsampling
from coordinator import phases
from coordinator.assignment import (
    InfeasibleAssignmentError,
    assign_makespan,
    eta_from_bids,
    grasp_task_from_eta,
)
from coordinator.carry import CarryLimits, inter_grasp_distance
from coordinator.fusion import FusedObject, NoDetectionError, fuse_detections
from coordinator.grasps import GraspCandidate, bid_poses, plan_grasps
from coordinator.phases import CarryPlan, Observations, Phase, PhaseConfig, RobotObservation
from coordinator.schedule import (
    ScheduleConfig,
    SyncSchedule,
    commit_schedule,
    replace_robot,
    update_from_plan,
)
from coordinator.store import TaskRecord, TaskStore, default_db_path

log = logging.getLogger("comanip.coordinator")

# A detection centred within this of a robot's footprint is that robot, not a box [m].
ROBOT_MARGIN_M = 0.05
# Bids that no robot answered are asked again this many times before the task fails.
MAX_BID_RETRIES = 2

TERMINAL_STATUS = ("done", "failed", "cancelled")
# Phases in which the robots of a task reach the box from opposite sides, their arms nearer
# each other than two robots passing are kept (a narrow box puts the grippers 0.3 m apart).
PARTNER_PHASES = frozenset({Phase.GRASP, Phase.LIFT, Phase.CARRY, Phase.PLACE, Phase.RELEASE})
# How often a robot that is lost but heard from is asked for its liveliness token [s].
LIVELINESS_RECHECK_S = 1.0
# A robot lost for this long (its states arriving or not) may have a split Zenoh session with
# this coordinator: a reconnect that joined its stale session leaves one side without the
# other's declarations. Reopening this coordinator's session (a new Zenoh id) heals it [s, wall].
SPLIT_SESSION_S = 5.0
SPLIT_REOPEN_MIN_INTERVAL_S = 20.0
AVOID_BOX_PHASES = frozenset({Phase.APPROACH, Phase.RETREAT, Phase.HELD})
BASE_TARGET_PHASES = frozenset({Phase.APPROACH, Phase.PRE_GRASP, Phase.GRASP})


class CoordinatorSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    db_path: str = Field(default_factory=lambda: str(default_db_path()))
    oracle: bool = False
    tick_hz: float = Field(default=20.0, ge=1.0, le=200.0)
    progress_hz: float = Field(default=5.0, ge=0.1, le=50.0)
    bid_timeout_s: float = Field(default=15.0, gt=0.0)
    goal_timeout_s: float = Field(default=5.0, gt=0.0)
    perception_timeout_s: float = Field(default=30.0, gt=0.0)
    perception_min_quality: float = Field(default=0.2, ge=0.0, le=1.0)
    perception_settle_s: float = Field(default=1.0, ge=0.0)
    detection_max_age_s: float = Field(default=1.0, gt=0.0)
    association_radius_m: float = Field(default=0.4, gt=0.0)
    approach_max_correction_m: float = Field(default=0.05, gt=0.0)
    squeeze_dwell_s: float = Field(default=2.0, ge=0.0)
    # Perception names no new object until every robot of ``fleet_robots`` has sent its state
    # (a robot's body fits as a box), or for this long after the first detection [s, wall].
    fleet_wait_s: float = Field(default=20.0, ge=0.0)
    # Nor one longer than this [m]: no box two Gen3 Lites carry, but a wall's corner seen as an
    # L (1.0 m long fragments at the arena's corners were named box1 before the box, seed 1012).
    object_max_length_m: float = Field(default=0.85, gt=0.0)
    # A carry's robots must end at least this far [m] from every robot outside the team (the
    # footprints' gap at their stances round the goal box), or the task fails at once.
    goal_clearance_m: float = Field(default=0.10, ge=0.0)
    lost_grace_s: float = Field(default=30.0, ge=0.0)
    max_goal_rejections: int = Field(default=10, ge=1)
    max_payload_bytes: int = Field(default=1_048_576, ge=1024)
    mounts: dict[str, dict[str, Any]] = Field(default_factory=dict)
    # Robots' states are taken at this rate (Zenoh ingress downsampling, per robot of the fleet).
    fleet_robots: tuple[str, ...] = ()
    state_rate_hz: float = Field(default=25.0, gt=0.0, le=1000.0)
    plan_rate_hz: float = Field(default=10.0, gt=0.0, le=1000.0)


class GoalSender:
    """Sends each robot's goals from a thread of its own, the newest goal only.

    A send can block: Zenoh queues a query on a congested link, and a link that went down
    silently stays congested until its lease runs out. On the coordinator's tick that would
    stall every task (the partners' holds too) for as long; here only that robot's own goals
    wait, and a goal that is still waiting when a newer one comes is replaced by it."""

    def __init__(self, send: Any) -> None:
        self._send = send  # send(key, payload, handler) -> None
        self._cond = threading.Condition()
        self._pending: dict[str, tuple[str, bytes, Any]] = {}
        self._threads: dict[str, threading.Thread] = {}
        self._stopped = False

    def send(self, rid: str, key: str, payload: bytes, handler: Any) -> None:
        with self._cond:
            if self._stopped:
                return
            self._pending[rid] = (key, payload, handler)
            if rid not in self._threads:
                t = threading.Thread(
                    target=self._loop, args=(rid,), name=f"goals-{rid}", daemon=True
                )
                self._threads[rid] = t
                t.start()
            self._cond.notify_all()

    def _loop(self, rid: str) -> None:
        while True:
            with self._cond:
                while rid not in self._pending and not self._stopped:
                    self._cond.wait()
                if self._stopped:
                    return
                key, payload, handler = self._pending.pop(rid)
            try:
                self._send(key, payload, handler)
            except Exception:  # a session closing under a send; the next goal tries again
                log.exception("sending a goal to %s failed", rid)

    def stop(self, timeout_s: float = 2.0) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
        for t in self._threads.values():
            t.join(timeout_s)


@dataclass
class RobotEntry:
    robot_id: str
    alive: bool = False
    state: RobotState | None = None
    plan: Plan | None = None
    detections: dict[int, ObjectDetection] = field(default_factory=dict)
    lost_at: float | None = None
    # When a robot lost but still heard from was last asked for its liveliness token [s, wall].
    recheck_at: float = -math.inf
    # Since when states arrive although its liveliness is withdrawn [s, wall] (said once a loss).
    heard_lost_since: float | None = None
    lost_mono: float = math.inf  # when its liveliness was withdrawn [s, wall]
    reopened_for: float | None = None  # the loss (lost_at) the session was reopened for


@dataclass
class TrackedObject:
    object_id: str
    fused: FusedObject
    first_seen: float


def on_robot(xy: np.ndarray, bases: list[np.ndarray], margin_m: float = ROBOT_MARGIN_M) -> bool:
    """Whether the point ``xy`` lies on a robot's footprint (grown by ``margin_m``), the robots
    standing at ``bases`` (x, y, yaw). A box's centre is at least half its width off every base
    it stands beside."""
    return bool(on_footprints(np.asarray(xy, dtype=float)[None, :2], bases, margin_m)[0])


@dataclass
class TaskRunner:
    record: TaskRecord
    spec: TaskSpec
    stage: str = "perceive"  # perceive -> negotiate -> run -> finished
    stage_since: float = 0.0
    bid_retries: int = 0  # negotiations that no robot answered
    plan: CarryPlan | None = None
    state: phases.PhaseState | None = None
    schedule: SyncSchedule | None = None
    candidate: int = 0
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    last_goals: dict[str, Goal] = field(default_factory=dict)
    rejections: int = 0
    #: What holds the task (``_hold_cause``) as last reported; None when it is not held.
    hold_cause: str | None = None
    last_reject: str = ""
    resume_phase: Phase | None = None
    last_progress: float = -1e9
    # When each robot's end effector first came within the fine tolerance of its pre-grasp.
    arrivals: dict[str, float] = field(default_factory=dict)
    arrivals_reported: bool = False
    # Where each robot's base stands for its pre-grasp: the whole-body IK solution it bid with
    # (its stance to its tool, kept through the grasp and the carry: Coordinator._stance).
    base_targets: dict[str, list[float]] = field(default_factory=dict)
    # Each base's pose in the box frame when the box was taken (the carry keeps it).
    base_in_obj: dict[str, np.ndarray] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)


class Coordinator:
    def __init__(self, settings: CoordinatorSettings, zenoh_settings: ZenohSettings) -> None:
        self.s = settings
        self.keys: Keys = zenoh_settings.keys
        rates = {self.keys.robot_state(r): settings.state_rate_hz for r in settings.fleet_robots}
        rates.update(
            {self.keys.robot_plan(r): settings.plan_rate_hz for r in settings.fleet_robots}
        )
        if rates:
            zenoh_settings = dataclasses.replace(
                zenoh_settings, extra={**zenoh_settings.extra, "downsampling": downsampling(rates)}
            )
        self.z = zenoh_settings
        self.rejects = RejectCounter(log)
        self.lock = threading.RLock()
        self.robots: dict[str, RobotEntry] = {}
        self.objects: dict[str, TrackedObject] = {}
        self.unplaced_since: float | None = None  # [s, wall]
        self.truth: Truth | None = None
        self.sim_time: float | None = None
        self.sim_time_wall: float = 0.0
        self.runners: dict[str, TaskRunner] = {}
        self.models: dict[str, RobotModel] = {}
        # Robots publish their state at 100 Hz: a second of silence is a lost link, not jitter.
        # The carry turns the box slowly: the robots orbit it, their bases moving about 0.8 m
        # from its centre.
        self.phase_cfg = PhaseConfig(
            max_observation_age_s=1.0,
            fine_tolerance_m=0.015,
            max_stretch_m=0.04,
            height_tolerance_m=0.03,
            carry_limits=CarryLimits(carry_yaw_rate_rad_s=0.12, carry_speed_m_s=0.12),
        )
        self.sched_cfg = ScheduleConfig(slip_threshold_s=1.0)
        self.stop_event = threading.Event()
        self.started = threading.Event()
        self.goal_sender = GoalSender(self._get_goal)
        self.reopened_at = -math.inf  # when the session was last reopened [s, wall]
        self.session_reopens = 0
        self.session_lost = False  # a reopen failed: run() stops and exits 1
        Path(self.s.db_path).parent.mkdir(parents=True, exist_ok=True)
        self.store = TaskStore(self.s.db_path)

    # --- time ------------------------------------------------------------------------------
    def now(self) -> float:
        """Sim time, extrapolated from the last clock message by the wall time since; wall time
        when no simulator clock has been seen."""
        with self.lock:
            if self.sim_time is None:
                return time.time()
            return self.sim_time + min(time.monotonic() - self.sim_time_wall, 0.2)

    # --- lifecycle -------------------------------------------------------------------------
    def run(self, stop_event: threading.Event | None = None) -> int:
        if stop_event is not None:
            self.stop_event = stop_event
        entities = self._open_session()
        try:
            self._resume_from_store()
            log.info(
                "coordinator up on fleet %s (store %s, %s)",
                self.z.fleet,
                self.s.db_path,
                "oracle perception" if self.s.oracle else "fused perception",
            )
            self.started.set()
            period = 1.0 / self.s.tick_hz
            while not self.stop_event.wait(period):
                try:
                    split = self._split_robot()
                    if split is not None:
                        entities = self._reopen_session(entities, split)
                    self._tick()
                except Exception:  # a bug in one tick must not take the coordinator down
                    log.exception("coordinator tick failed")
        finally:
            self.goal_sender.stop()
            self._close_session(entities)
            self.store.close()
        log.info("coordinator stopped (rejected messages: %s)", self.rejects.by_reason())
        return 1 if self.session_lost else 0

    def _resume_from_store(self) -> None:
        for record, phase in self.store.resume_points():
            try:
                spec = TaskSpec.model_validate(
                    {**record.spec, "goal": np.asarray(record.spec["goal"], float)}
                )
            except Exception as exc:
                log.error(
                    "task %s in the store has an unreadable spec (%s): failing it",
                    record.task_id,
                    exc,
                )
                self.store.record_phase(
                    record.task_id, Phase.FAILED, self.now(), f"unreadable spec: {exc}"
                )
                continue
            runner = TaskRunner(record, spec, stage_since=self.now())
            runner.resume_phase = phase
            data = record.data
            if phase in phases.HOLDING or phase in (Phase.RELEASE, Phase.RETREAT):
                try:
                    runner.plan, runner.size, runner.candidate = self._plan_from_data(
                        record.task_id, spec, data
                    )
                    runner.base_targets = {
                        str(r): [float(v) for v in b]
                        for r, b in dict(data.get("base_targets") or {}).items()
                        if len(b) == 3 and r in runner.plan.robots
                    }
                    runner.stage = "restore"
                except Exception as exc:
                    log.error(
                        "task %s: cannot rebuild its plan (%s): failing it", record.task_id, exc
                    )
                    self._finish(runner, "failed", f"cannot resume after a restart: {exc}")
                    continue
            log.info("resuming task %s from %s (%s)", record.task_id, phase.value, runner.stage)
            self.runners[record.task_id] = runner

    # --- network input ---------------------------------------------------------------------
    def _robot(self, rid: str) -> RobotEntry:
        e = self.robots.get(rid)
        if e is None:
            e = self.robots[rid] = RobotEntry(rid)
        return e

    def _open_session(self) -> list[Any]:
        """Open the Zenoh session and declare everything on it; returns what to undeclare."""
        session = zenoh.open(self.z.to_config())
        self.session = session
        self.pub_events: dict[str, Any] = {}
        entities: list[Any] = [
            session.liveliness().declare_subscriber(
                self.keys.all_robots("alive"), self._on_alive, history=True
            ),
            session.declare_subscriber(self.keys.all_robots("state"), self._on_state),
            session.declare_subscriber(self.keys.all_robots("plan"), self._on_plan),
            session.declare_subscriber(self.keys.all_robots("detections"), self._on_detection),
            session.declare_subscriber(self.keys.sim_clock, self._on_clock),
        ]
        if self.s.oracle:
            entities.append(session.declare_subscriber(self.keys.sim_truth, self._on_truth))
        entities.append(session.declare_queryable(self.keys.coordinator_tasks, self._on_tasks))
        entities.append(session.liveliness().declare_token(self.keys.coordinator_alive))
        return entities

    def _close_session(self, entities: list[Any]) -> None:
        session = self.session
        for e in reversed(entities):  # the token first: peers see this coordinator leave
            try:
                e.undeclare()
            except Exception as exc:  # a session Zenoh has closed already
                log.debug("undeclare failed: %s", exc)
        for pub in list(self.pub_events.values()):
            try:
                pub.undeclare()
            except Exception as exc:
                log.debug("undeclare failed: %s", exc)
        try:
            session.close()
        except Exception as exc:  # closed already (a reopen that failed)
            log.debug("close failed: %s", exc)

    def _split_robot(self) -> str | None:
        """A robot whose session with this coordinator may be split, if it is time to act on
        it: lost for SPLIT_SESSION_S, heard from meanwhile or not (a split can carry nothing either way: a CI
        run had the coordinator's new link to the robot join the robot's stale session, and
        neither side heard from the other again, while the robot was back for everyone else).
        Once per loss of a robot."""
        now = time.monotonic()
        if now - self.reopened_at < SPLIT_REOPEN_MIN_INTERVAL_S:
            return None
        with self.lock:
            for rid, e in self.robots.items():
                if e.alive or e.lost_at is None or e.reopened_for == e.lost_at:
                    continue
                if now - e.lost_mono >= SPLIT_SESSION_S:
                    e.reopened_for = e.lost_at
                    return rid
        return None

    def _reopen_session(self, entities: list[Any], rid: str) -> list[Any]:
        """Close this coordinator's Zenoh session and open a new one (a new Zenoh id): every
        peer's session with the old one ends, the split one included, and each forms a fresh one
        with the new, declarations and all. Tasks, robots and objects are kept; a held task
        resumes when the robot's token comes back."""
        self.session_reopens += 1
        log.warning(
            "robot %s has been lost for %.0f s: its Zenoh session with this coordinator may be "
            "split (a reconnect joined into a stale session, eclipse-zenoh/zenoh#2806). Reopening "
            "this coordinator's session (%d so far)",
            rid,
            SPLIT_SESSION_S,
            self.session_reopens,
        )
        self.reopened_at = time.monotonic()
        with self.lock:
            for e in self.robots.values():
                e.heard_lost_since = None
        self._close_session(entities)
        for _attempt in range(10):
            try:
                return self._open_session()
            except Exception:
                log.exception("reopening the Zenoh session failed; trying again in 0.5 s")
                time.sleep(0.5)
        # No session: nothing this process can do. Its tasks are in the store; a supervisor's
        # restart resumes them.
        log.error("cannot reopen the Zenoh session: stopping")
        self.session_lost = True
        self.stop_event.set()
        return []

    def _on_alive(self, sample: Any) -> None:
        key = str(sample.key_expr)
        try:
            rid = self.keys.robot_id_of(key)
        except InvalidInputError:
            self.rejects.reject(key, "bad_key", "liveliness key without a robot id")
            return
        with self.lock:
            e = self._robot(rid)
            e.alive = sample.kind == zenoh.SampleKind.PUT
            e.lost_at = None if e.alive else self.now()
            e.lost_mono = math.inf if e.alive else time.monotonic()
            e.heard_lost_since = None
        log.info("robot %s %s", rid, "joined" if e.alive else "lost (liveliness withdrawn)")

    def _decode(self, cls: type[Any], sample: Any) -> Any:
        key = str(sample.key_expr)
        msg = self.rejects.decode(cls, key, sample.payload.to_bytes(), self.s.max_payload_bytes)
        if msg is None:
            return None
        if self.sim_time is not None and not isinstance(msg, Clock):
            try:
                check_stamp(msg, self.now(), max_age_s=10.0, max_future_s=2.0)
            except MessageError as exc:
                self.rejects.reject(key, exc.reason, exc.detail)
                return None
        rid = getattr(msg, "robot_id", None)
        if rid is not None:
            try:
                if self.keys.robot_id_of(key) != rid:
                    self.rejects.reject(
                        key, "wrong_robot", f"{cls.__name__} of {rid!r} on another robot's key"
                    )
                    return None
            except InvalidInputError:
                self.rejects.reject(key, "bad_key", "not a robot key")
                return None
        return msg

    def _on_state(self, sample: Any) -> None:
        msg = self._decode(RobotState, sample)
        if msg is None:
            return
        with self.lock:
            e = self._robot(msg.robot_id)
            e.state = msg
            rx = time.monotonic()
            heard_lost = not e.alive and msg.mode != "stopped"
            first = heard_lost and e.heard_lost_since is None and e.lost_at is not None
            if first:
                e.heard_lost_since = rx
            recheck = heard_lost and rx - e.recheck_at >= LIVELINESS_RECHECK_S
            if recheck:
                e.recheck_at = rx
        if first:
            log.info(
                "robot %s publishes again with its liveliness withdrawn: asking for its token",
                msg.robot_id,
            )
        if recheck:
            # A robot withdrawn (its link went down) that publishes again: its token is back too,
            # but a peer mesh that re-forms after a partition can drop the liveliness put. Ask.
            self.session.liveliness().get(
                self.keys.robot_alive(msg.robot_id),
                handler=self._on_alive_reply,
                timeout=LIVELINESS_RECHECK_S,
            )

    def _on_alive_reply(self, reply: Any) -> None:
        if reply.ok is not None:
            self._on_alive(reply.ok)

    def _on_plan(self, sample: Any) -> None:
        msg = self._decode(Plan, sample)
        if msg is None:
            return
        with self.lock:
            self._robot(msg.robot_id).plan = msg
        self._on_plan_update(msg)

    def _on_detection(self, sample: Any) -> None:
        msg = self._decode(ObjectDetection, sample)
        if msg is None:
            return
        with self.lock:
            e = self._robot(msg.robot_id)
            # A robot may see several boxes; keep its detections of the last sweep by position.
            e.detections = {k: d for k, d in e.detections.items() if msg.stamp - d.stamp < 0.15}
            e.detections[len(e.detections)] = msg

    def _on_clock(self, sample: Any) -> None:
        msg = self._decode(Clock, sample)
        if msg is not None:
            with self.lock:
                if self.sim_time is not None and msg.stamp < self.sim_time - 1.0:
                    log.warning(
                        "sim clock went back from %.2f to %.2f s: simulator restarted",
                        self.sim_time,
                        msg.stamp,
                    )
                self.sim_time, self.sim_time_wall = msg.stamp, time.monotonic()

    def _on_truth(self, sample: Any) -> None:
        msg = self._decode(Truth, sample)
        if msg is not None:
            with self.lock:
                self.truth = msg

    # --- task queryable --------------------------------------------------------------------
    def _reply(self, query: Any, reply: TaskReply) -> None:
        query.reply(query.key_expr, encode(reply))

    def _on_tasks(self, query: Any) -> None:
        now = self.now()
        payload = query.payload
        if payload is None:
            self.rejects.reject(self.keys.coordinator_tasks, "empty", "query without payload")
            self._reply(query, TaskReply(ok=False, reason="empty request", stamp=now))
            return
        req = self.rejects.decode(
            TaskRequest, self.keys.coordinator_tasks, payload.to_bytes(), self.s.max_payload_bytes
        )
        if req is None:
            self._reply(query, TaskReply(ok=False, reason="malformed request", stamp=now))
            return
        try:
            reply = self._handle(req, now)
        except ComanipError as exc:
            reply = TaskReply(ok=False, reason=str(exc)[:500], stamp=now)
        except Exception as exc:  # a bug must not leave the caller without an answer
            log.exception("task request %s failed", req.op)
            reply = TaskReply(
                ok=False, reason=f"internal error: {type(exc).__name__}: {exc}"[:500], stamp=now
            )
        self._reply(query, reply)

    def _handle(self, req: TaskRequest, now: float) -> TaskReply:
        if req.op == "submit":
            if req.task is None:
                return TaskReply(ok=False, reason="submit needs a task", stamp=now)
            reason = self._check_spec(req.task)
            if reason:
                return TaskReply(ok=False, reason=reason, stamp=now)
            spec_json = req.task.as_json()
            record = self.store.create_task(spec_json, now)
            runner = TaskRunner(record, req.task, stage_since=now)
            with self.lock:
                self.runners[record.task_id] = runner
            self._event(
                record.task_id,
                "submitted",
                "pending",
                f"carry {req.task.object_id} to {req.task.goal.tolist()}",
            )
            return TaskReply(ok=True, tasks=[self._info(self.store.get(record.task_id))], stamp=now)
        if req.op == "list":
            return TaskReply(
                ok=True,
                tasks=[self._info(r, history=False) for r in self.store.list_tasks()],
                stamp=now,
            )
        if req.op == "fleet":
            return TaskReply(ok=True, fleet=self._fleet(), rejected=self.rejects.total, stamp=now)
        try:
            record = self.store.get(req.task_id)
        except ComanipError:
            return TaskReply(ok=False, reason=f"unknown task {req.task_id!r}", stamp=now)
        if req.op == "show":
            return TaskReply(ok=True, tasks=[self._info(record)], stamp=now)
        # cancel
        if record.finished:
            return TaskReply(
                ok=False, reason=f"task {req.task_id} is already {record.status}", stamp=now
            )
        with self.lock:
            found = self.runners.get(req.task_id)
        if found is not None:
            runner = found
            with runner.lock:
                self._stop_robots(runner, "task cancelled")
                self._finish(runner, "cancelled", "cancelled by the user")
        else:
            self.store.cancel(req.task_id, now)
        return TaskReply(ok=True, tasks=[self._info(self.store.get(req.task_id))], stamp=now)

    def _check_spec(self, spec: TaskSpec) -> str:
        with self.lock:
            entries = dict(self.robots)
            busy = {
                r for run in self.runners.values() if run.plan is not None for r in run.plan.robots
            }
        for rid in spec.robots:
            e = entries.get(rid)
            if e is None or not e.alive:
                return f"unknown robot {rid!r}: alive robots are {sorted(k for k, v in entries.items() if v.alive)}"
            if e.state is not None and e.state.variant != "arm":
                return f"robot {rid!r} has no arm and cannot grasp"
        capable = [
            r
            for r, e in entries.items()
            if e.alive
            and e.state is not None
            and e.state.variant == "arm"
            and (not spec.robots or r in spec.robots)
        ]
        free = [r for r in capable if r not in busy]
        if len(free) < 2:
            return (
                f"too few capable robots: a carry needs 2 free robots with arms, found {len(free)} "
                f"({sorted(free)}; busy: {sorted(busy)})"
            )
        if not self.s.oracle and spec.object_id not in self.objects and self.objects:
            return f"unknown object {spec.object_id!r}: objects seen are {sorted(self.objects)}"
        if (
            self.s.oracle
            and self.truth is not None
            and spec.object_id not in [o.object_id for o in self.truth.objects]
        ):
            return f"unknown object {spec.object_id!r}: objects are {[o.object_id for o in self.truth.objects]}"
        gx, gy, _ = (float(v) for v in spec.goal)
        if max(abs(gx), abs(gy)) > 50.0:
            return f"unreachable goal ({gx}, {gy}): beyond 50 m from the origin"
        return ""

    def _info(self, record: TaskRecord, history: bool = True) -> TaskInfo:
        spec = TaskSpec.model_validate(
            {**record.spec, "goal": np.asarray(record.spec.get("goal", [0, 0, 0]), float)}
        )
        hist = []
        if history:
            hist = [
                {"stamp": h.stamp, "phase": h.phase.value, "status": h.status, "reason": h.reason}
                for h in self.store.history(record.task_id)
            ][-200:]
        return TaskInfo(
            task_id=record.task_id,
            spec=spec,
            status=record.status,
            phase=record.phase.value,
            robots=list(record.data.get("robots", [])),
            failure_reason=record.reason if record.status in ("failed", "cancelled") else "",
            created=record.created_at,
            updated=record.updated_at,
            history=hist,
        )

    def _fleet(self) -> list[FleetEntry]:
        out = []
        with self.lock:
            owners = {
                r: tid
                for tid, run in self.runners.items()
                if run.plan is not None
                for r in run.plan.robots
            }
            for rid, e in sorted(self.robots.items()):
                st = e.state
                out.append(
                    FleetEntry(
                        robot_id=rid,
                        alive=e.alive,
                        variant=st.variant if st else "",
                        mode=st.mode if st else "",
                        fault_reason=st.fault_reason if st else "",
                        base_pose=[float(v) for v in st.q[:3]] if st is not None else [],
                        stamp=st.stamp if st else 0.0,
                        task_id=owners.get(rid, ""),
                    )
                )
        return out

    # --- publishing ------------------------------------------------------------------------
    def _event(
        self,
        task_id: str,
        kind: str,
        phase: str = "",
        detail: str = "",
        data: Mapping[str, float] | None = None,
    ) -> None:
        msg = TaskEvent(
            task_id=task_id,
            kind=kind,
            phase=phase,
            detail=detail[:500],  # type: ignore[arg-type]
            data={k: float(v) for k, v in (data or {}).items() if math.isfinite(float(v))},
            stamp=max(self.now(), 0.0),
        )
        pubs = self.pub_events
        pub = pubs.get(task_id)
        try:
            if pub is None:
                pub = pubs[task_id] = self.session.declare_publisher(self.keys.task_events(task_id))
            pub.put(encode(msg))
        except Exception as exc:  # the session reopened under it: the store has the event
            log.warning("task %s: event %s not published: %s", task_id, kind, exc)
        if kind not in ("progress",):
            log.info("task %s: %s %s %s", task_id, kind, phase, detail)

    def _get_goal(self, key: str, payload: bytes, handler: Any) -> None:
        self.session.get(key, handler=handler, payload=payload, timeout=self.s.goal_timeout_s)

    def _send_goals(self, runner: TaskRunner, goals: Mapping[str, Goal]) -> None:
        stamp = max(self.now(), 0.0)
        update: dict[str, Any] = {"stamp": stamp}
        st = runner.state
        if st is not None and st.phase in AVOID_BOX_PHASES and runner.size[0] > 0:
            # Getting to and away from the box: the agents' MPCs keep their bodies and arms off
            # it (the grasp itself and the held phases touch it on purpose).
            T = st.T_world_obj
            yaw = math.atan2(T[1, 0], T[0, 0])
            update["avoid_boxes"] = np.array([[T[0, 3], T[1, 3], T[2, 3], yaw, *runner.size]])
        holding = (
            st is not None
            and runner.plan is not None
            and (
                st.phase in PARTNER_PHASES
                or (st.phase == Phase.HELD and st.held_from in PARTNER_PHASES)
            )
        )
        for rid, goal in goals.items():
            extra = dict(update)
            if holding and runner.plan is not None:
                # At the box together: each keeps clear of the other's base, not of its arm.
                extra["partners"] = [r for r in runner.plan.robots if r != rid]
            if (
                st is not None
                and st.phase in BASE_TARGET_PHASES
                and goal.kind == "ee"
                and goal.ee_pose.size == 7
            ):
                # The base stands where the robot's own bid put it for its pre-grasp, clear of
                # the box and of its own arm, and comes along as the arm reaches in to grasp.
                tool = pose_from_xyzquat(goal.ee_pose)
                if st.phase == Phase.APPROACH:
                    # Short of the pre-grasp the base already stands where it will for it: the
                    # last, synchronized stretch to the pre-grasp is the arm's alone, as quick
                    # for a robot whose base is slow as for its partners.
                    tool = st.T_world_obj @ runner.plan.grasp_of(rid).T_obj_pregrasp
                base = self._stance(runner, rid, tool)
                if base is not None:
                    extra["base_pose"] = base
            if goal.kind == "trajectory" and goal.traj_poses.shape[0] and runner.plan is not None:
                base = self._carried_base(runner, rid, goal)
                if base is not None:
                    extra["traj_base"] = base
            goal = goal.model_copy(update=extra)
            runner.last_goals[rid] = goal
            tid = runner.record.task_id

            def on_reply(reply: Any, rid: str = rid, goal: Goal = goal, tid: str = tid) -> None:
                if reply.ok is None:
                    return
                try:
                    gr = decode(GoalReply, reply.ok.payload.to_bytes())
                except Exception:
                    self.rejects.reject(
                        self.keys.robot_goal(rid), "bad_reply", "goal reply not valid"
                    )
                    return
                if not gr.accepted:
                    runner.rejections += 1
                    runner.last_reject = f"{rid} rejected {goal.kind} goal: {gr.reason}"
                    log.warning("task %s: %s", tid, runner.last_reject)

            self.goal_sender.send(rid, self.keys.robot_goal(rid), encode(goal), on_reply)

    def _stance(self, runner: TaskRunner, rid: str, T_tool: np.ndarray) -> np.ndarray | None:
        """The base pose (x, y, yaw) that stands to the tool pose ``T_tool`` (4, 4) as the
        robot's bid stood to its pre-grasp: the bid chose that stance so that the arm holds
        its load with effort to spare and clear of its own base. None without a bid."""
        M = self._stance_offset(runner, rid)
        if M is None:
            return None
        T = T_tool @ M
        return np.array([T[0, 3], T[1, 3], math.atan2(T[1, 0], T[0, 0])])

    def _stance_offset(self, runner: TaskRunner, rid: str) -> np.ndarray | None:
        """The bid's base pose in its pre-grasp's frame (4, 4): T_tool times it is the stance."""
        if runner.plan is None or rid not in runner.base_targets or rid not in runner.plan.robots:
            return None
        T_pre = runner.plan.T_world_obj @ runner.plan.grasp_of(rid).T_obj_pregrasp
        b = runner.base_targets[rid]
        return np.linalg.solve(T_pre, planar_pose(float(b[0]), float(b[1]), float(b[2])))

    def _carried_base(self, runner: TaskRunner, rid: str, goal: Goal) -> np.ndarray | None:
        """While the box is carried, each base keeps its bid's stance to its end effector's
        reference (:meth:`_stance`), or, without one (a task restored from the store), the pose
        relative to the box it had when the carry began: (K, 3) base poses for the goal's
        samples."""
        assert runner.plan is not None
        M = self._stance_offset(runner, rid)
        if M is not None:
            T = poses_from_xyzquat(goal.traj_poses) @ M
            return np.stack([T[:, 0, 3], T[:, 1, 3], np.arctan2(T[:, 1, 0], T[:, 0, 0])], axis=1)
        G = runner.plan.grasp_of(rid).T_obj_grasp
        G_inv = np.linalg.inv(G)
        if rid not in runner.base_in_obj:
            with self.lock:
                e = self.robots.get(rid)
                st_msg = e.state if e is not None else None
            model = self._model(rid, "arm")
            if st_msg is None or model is None:
                return None
            T_obj = model.fk(st_msg.q) @ G_inv
            T_base = planar_pose(float(st_msg.q[0]), float(st_msg.q[1]), float(st_msg.q[2]))
            runner.base_in_obj[rid] = np.linalg.inv(T_obj) @ T_base
        rel = runner.base_in_obj[rid]
        T_base = poses_from_xyzquat(goal.traj_poses) @ (G_inv @ rel)
        return np.stack(
            [T_base[:, 0, 3], T_base[:, 1, 3], np.arctan2(T_base[:, 1, 0], T_base[:, 0, 0])], axis=1
        )

    def _stop_robots(self, runner: TaskRunner, why: str) -> None:
        if runner.plan is None:
            return
        now = max(self.now(), 0.0)
        goals = {
            r: Goal(
                goal_id=f"{runner.record.task_id}-hold-{int(now * 1000)}", kind="hold", stamp=now
            )
            for r in runner.plan.robots
        }
        self._send_goals(runner, goals)

    # --- perception ------------------------------------------------------------------------
    def _update_objects(self, now: float) -> None:
        with self.lock:
            dets = [
                d
                for e in self.robots.values()
                if e.alive
                for d in e.detections.values()
                if now - d.stamp <= self.s.detection_max_age_s
            ]
            bases = [e.state.q[:3] for e in self.robots.values() if e.alive and e.state is not None]
            in_use = {r.spec.object_id for r in self.runners.values() if r.stage != "finished"}
            unplaced = [
                r
                for r in self.s.fleet_robots
                if r not in self.robots or self.robots[r].state is None
            ]
        # A robot that its observer did not know of yet (an agent's first sweeps, before the
        # peer's state came) is no box: its body fits as one, and the first such fit would take
        # a box's name. The fleet's robots all report where they stand.
        dets = [d for d in dets if not on_robot(d.position[:2], bases)]
        # Nor an object taken before a robot's state came (in Docker compose the coordinator
        # was up first and named d4's and d1's bodies box1 and box2; `carry box1` drove to d4).
        for name in [
            n
            for n, o in self.objects.items()
            if n not in in_use and on_robot(o.fused.position[:2], bases)
        ]:
            log.info(
                "object %s at %s is a robot's body: dropped",
                name,
                np.round(self.objects[name].fused.position, 3).tolist(),
            )
            del self.objects[name]
        # New objects wait until every robot of the fleet has said where it stands (for at most
        # ``fleet_wait_s`` from the first detection: a robot that never comes does not hold
        # perception up for good).
        if not unplaced:
            self.unplaced_since = None
        elif dets and self.unplaced_since is None:
            self.unplaced_since = time.monotonic()
            log.info(
                "robots %s have not sent their states yet: no new object for up to %.0f s",
                unplaced,
                self.s.fleet_wait_s,
            )
        may_add = (
            self.unplaced_since is None
            or time.monotonic() - self.unplaced_since > self.s.fleet_wait_s
        )
        groups: list[list[ObjectDetection]] = []
        for d in sorted(dets, key=lambda d: -d.quality):
            for g in groups:
                if np.linalg.norm(g[0].position[:2] - d.position[:2]) < self.s.association_radius_m:
                    if all(x.robot_id != d.robot_id for x in g):
                        g.append(d)
                    break
            else:
                groups.append([d])
        for g in groups:
            try:
                fused = fuse_detections(g, now, object_id=g[0].object_id)
            except NoDetectionError:
                continue
            match = None
            for name, obj in self.objects.items():
                if (
                    np.linalg.norm(obj.fused.position[:2] - fused.position[:2])
                    < self.s.association_radius_m
                ):
                    match = name
                    break
            # Objects carried by robots move: track by nearest position. A new object needs a
            # confident estimate (a wall fragment or a single face seen once is not one).
            if match is None and (
                fused.quality < self.s.perception_min_quality
                or not may_add
                or float(fused.size[0]) > self.s.object_max_length_m
            ):
                continue
            if match is None:
                match = next(f"box{k}" for k in itertools.count(1) if f"box{k}" not in self.objects)
                self.objects[match] = TrackedObject(match, fused, now)
                log.info(
                    "new object %s at %s size %s",
                    match,
                    np.round(fused.position, 3).tolist(),
                    np.round(fused.size, 3).tolist(),
                )
            else:
                self.objects[match] = TrackedObject(match, fused, self.objects[match].first_seen)

    def _object_estimate(
        self, object_id: str, now: float
    ) -> tuple[np.ndarray, np.ndarray, float, float] | None:
        """(T_world_obj (4,4), size (3,), quality, stamp) or None."""
        if self.s.oracle:
            with self.lock:
                truth = self.truth
            if truth is None:
                return None
            for o in truth.objects:
                if o.object_id == object_id:
                    T = pose_from_xyzquat(o.pose)
                    yaw = math.atan2(T[1, 0], T[0, 0])
                    T = planar_pose(float(T[0, 3]), float(T[1, 3]), yaw, float(T[2, 3]))
                    size = np.asarray(o.size, float)
                    if size[1] > size[0]:
                        size = size[[1, 0, 2]]
                        T = planar_pose(
                            float(T[0, 3]), float(T[1, 3]), yaw + math.pi / 2, float(T[2, 3])
                        )
                    return T, size, 1.0, truth.stamp
            return None
        obj = self.objects.get(object_id)
        if obj is None:
            return None
        f = obj.fused
        return f.pose(), np.asarray(f.size, float), float(f.quality), float(f.stamp)

    def _perception_summary(self, object_id: str, now: float) -> str:
        """Why an object is not (yet) perceived well enough: its fused estimate's quality, age,
        the robots behind it and the detections fusion dropped, and the robots that see it."""
        if self.s.oracle:
            return (
                "ground truth: no such object"
                if self._object_estimate(object_id, now) is None
                else "ground truth"
            )
        obj = self.objects.get(object_id)
        if obj is None:
            return f"objects: {sorted(self.objects)}"
        f = obj.fused
        dropped = "; ".join(f"{r}: {why}" for r, why in f.rejected) or "none"
        with self.lock:
            capable = sorted(
                r
                for r, e in self.robots.items()
                if e.alive and e.state is not None and e.state.mode != "fault"
            )
        return (
            f"fused quality {f.quality:.2f} of at least {self.s.perception_min_quality}, {f.age_s(now):.1f} s old, "
            f"from {', '.join(f.robot_ids) or 'no robot'}; dropped: {dropped}; robots up: {capable}"
        )

    # --- the loop --------------------------------------------------------------------------
    def _tick(self) -> None:
        now = self.now()
        if not self.s.oracle:
            self._update_objects(now)
        with self.lock:
            runners = [r for r in self.runners.values() if r.stage != "finished"]
        for runner in runners:
            with runner.lock:
                if runner.stage == "finished":
                    continue
                try:
                    self._advance(runner, now)
                except ComanipError as exc:
                    self._stop_robots(runner, str(exc))
                    self._finish(runner, "failed", str(exc))

    def _advance(self, runner: TaskRunner, now: float) -> None:
        if now < runner.stage_since:
            # The clock went back: a restarted simulator, or a restarted coordinator that took
            # its tasks up on wall time before the sim clock came. The stage's timer starts again.
            runner.stage_since = now
        if runner.stage == "perceive":
            est = self._object_estimate(runner.spec.object_id, now)
            ready = len(self._capable(runner.spec, set())) >= 2
            if not ready and now - runner.stage_since <= self.s.perception_timeout_s:
                return  # a robot in a passing fault (a late driver state): wait for it
            if (
                est is not None
                and est[2] >= self.s.perception_min_quality
                and now - runner.stage_since >= self.s.perception_settle_s
            ):
                runner.stage, runner.stage_since = "negotiate", now
                self._negotiate(runner, now, est)
            elif now - runner.stage_since > self.s.perception_timeout_s:
                raise ComanipError(
                    f"object {runner.spec.object_id!r} not perceived within "
                    f"{self.s.perception_timeout_s:.0f} s ({self._perception_summary(runner.spec.object_id, now)})"
                )
            return
        if runner.stage == "restore":
            self._restore(runner, now)
            return
        if runner.stage != "run" or runner.plan is None or runner.state is None:
            return
        if runner.rejections >= self.s.max_goal_rejections:
            raise ComanipError(f"agents keep rejecting goals: {runner.last_reject}")
        obs = self._observations(runner, now)
        if runner.state.phase == Phase.HELD:
            self._handle_hold(runner, obs, now)
            return
        if runner.state.phase == Phase.PRE_GRASP:  # the approach ends short of the pre-grasps
            self._note_arrivals(runner, obs, now)
        if (
            runner.state.phase == Phase.GRASP
            and now - runner.state.entered_at < self.s.squeeze_dwell_s
        ):
            # Let the squeeze build up before anything is asked of it; a robot lost meanwhile
            # still holds the task at once.
            res = phases.check_robots(runner.plan, runner.state, obs, self.phase_cfg)
            if res is not None and res.transitions:
                self._apply(runner, res, now)
                return
            self._progress(runner, obs, {}, now)
            return
        res = phases.step(runner.plan, runner.state, obs, self.phase_cfg)
        self._apply(runner, res, now)
        self._progress(runner, obs, res.metrics, now)

    def _note_arrivals(
        self, runner: TaskRunner, obs: Observations | None, now: float, at_grasp: bool = False
    ) -> None:
        """A robot arrives at its pre-grasp when its end effector first comes within the fine
        tolerance of it (the pre-grasp phase's own criterion; the coarse one says little), and
        not before the end of the timed profile that takes every robot there together
        (``Goal.arrive_at``): a robot on time is that close in the profile's tail, still moving,
        so only lateness spreads the arrivals. Once every robot has arrived, the arrivals and
        their spread go out in an "arrived" event; robots that the grasp starts without (the
        pre-grasp criterion saw them there at its tick) arrive at ``now``."""
        if runner.plan is None or runner.arrivals_reported:
            return
        tol = self.phase_cfg.fine_tolerance_m
        for rid, goal in runner.last_goals.items():
            o = obs.robots.get(rid) if obs is not None else None
            if rid in runner.arrivals or o is None or goal.kind != "ee" or goal.ee_pose.size != 7:
                continue
            if (
                o.stamp >= goal.arrive_at
                and float(np.linalg.norm(o.ee_pose[:3, 3] - goal.ee_pose[:3])) <= tol
            ):
                runner.arrivals[rid] = o.stamp
        if at_grasp:
            for rid in runner.plan.robots:
                runner.arrivals.setdefault(rid, now)
        if all(r in runner.arrivals for r in runner.plan.robots):
            runner.arrivals_reported = True
            times = [runner.arrivals[r] for r in runner.plan.robots]
            data = {f"arrival_{r}": runner.arrivals[r] for r in runner.plan.robots}
            data["arrival_spread_s"] = max(times) - min(times)
            scheduled = [
                g.arrive_at
                for r, g in runner.last_goals.items()
                if r in runner.plan.robots and g.kind == "ee"
            ]
            if scheduled:
                data["arrive_at"] = max(scheduled)
            self._event(
                runner.record.task_id,
                "arrived",
                runner.state.phase.value if runner.state else "",
                "every robot at its pre-grasp",
                data,
            )

    def _apply(self, runner: TaskRunner, res: phases.StepResult, now: float) -> None:
        runner.state = res.state
        tid = runner.record.task_id
        for tr in res.transitions:
            status_phase = tr.to_phase
            self.store.record_phase(tid, status_phase, tr.stamp, tr.reason)
            kind = {"held": "held", "failed": "failed", "done": "done"}.get(
                tr.to_phase.value, "phase"
            )
            if tr.from_phase == Phase.HELD and tr.to_phase not in (Phase.FAILED, Phase.DONE):
                kind = "resumed"
            if tr.from_phase == Phase.HELD:
                runner.hold_cause = None
            if tr.from_phase == Phase.PRE_GRASP and tr.to_phase == Phase.GRASP:
                self._note_arrivals(runner, None, tr.stamp, at_grasp=True)
            self._event(tid, kind, tr.to_phase.value, tr.reason, {})
            if tr.to_phase in (Phase.DONE, Phase.FAILED):
                runner.stage = "finished"
                with self.lock:
                    self.runners.pop(tid, None)
        if res.goals:
            self._send_goals(runner, res.goals)

    def _finish(self, runner: TaskRunner, status: str, reason: str) -> None:
        tid = runner.record.task_id
        if status == "cancelled":
            self.store.cancel(tid, self.now(), reason)
        else:
            self.store.record_phase(
                tid, Phase.FAILED if status == "failed" else Phase.DONE, self.now(), reason
            )
        runner.stage = "finished"
        self._event(tid, status, status if status != "cancelled" else "", reason)
        with self.lock:
            self.runners.pop(tid, None)

    def _observations(self, runner: TaskRunner, now: float) -> Observations:
        assert runner.plan is not None
        robs: dict[str, RobotObservation] = {}
        lost: set[str] = set()
        with self.lock:
            entries = {r: self.robots.get(r) for r in runner.plan.robots}
        for rid, e in entries.items():
            if e is None or not e.alive:
                lost.add(rid)
                continue
            st = e.state
            if st is None:
                continue
            model = self._model(rid, st.variant)
            if model is None or st.q.shape != (model.nq,):
                continue
            robs[rid] = RobotObservation(
                robot_id=rid,
                stamp=st.stamp,
                ee_pose=model.fk(st.q),
                gripper_position_rad=st.gripper_position_rad,
                gripper_effort=st.gripper_effort,
                mode=st.mode,
                fault_reason=st.fault_reason,
                ee_force_n=st.ee_force_n,
                reached_tau=None,
            )
        est = self._object_estimate(runner.spec.object_id, now)
        if (
            est is not None
            and runner.state is not None
            and runner.state.phase in (Phase.LIFT, Phase.PLACE)
            and not self.s.oracle
        ):
            # A 16-beam lidar places a box's top and bottom edges only to a beam spacing (7 cm
            # at 2 m): the height of a held box comes from the grippers holding it (contact).
            est = None
        if (
            est is not None
            and runner.state is not None
            and runner.state.phase in (Phase.APPROACH, Phase.PRE_GRASP)
        ):
            # Before the grasp the box stands still: take small corrections from confident
            # estimates, not jumps (a robot's arm near the box can pull a view off it).
            moved = float(np.linalg.norm(est[0][:2, 3] - runner.state.T_world_obj[:2, 3]))
            if est[2] < self.s.perception_min_quality or moved > self.s.approach_max_correction_m:
                est = None
        with self.lock:
            heard = max(
                [self.sim_time if self.sim_time is not None else -math.inf]
                + [e.state.stamp for e in self.robots.values() if e.state is not None]
            )
        return Observations(
            now=now,
            robots=robs,
            object_pose=est[0] if est else None,
            object_stamp=est[3] if est else -math.inf,
            lost=frozenset(lost),
            heard_s=heard if math.isfinite(heard) else None,
        )

    def _model(self, rid: str, variant: str) -> RobotModel | None:
        if variant != "arm":
            return None
        if rid not in self.models:
            self.models[rid] = load_robot("dingo_gen3lite", mount=self.s.mounts.get(rid))
        return self.models[rid]

    def _progress(
        self, runner: TaskRunner, obs: Observations, metrics: Mapping[str, float], now: float
    ) -> None:
        if (
            now - runner.last_progress < 1.0 / self.s.progress_hz
            or runner.plan is None
            or runner.state is None
        ):
            return
        runner.last_progress = now
        data: dict[str, float] = {k: float(v) for k, v in metrics.items()}
        for rid in runner.plan.robots:
            o = obs.robots.get(rid)
            g = runner.last_goals.get(rid)
            if o is None or g is None:
                continue
            if g.kind == "trajectory" and g.traj_times.size:
                i = int(np.clip(np.searchsorted(g.traj_times, now), 0, len(g.traj_times) - 1))
                ref = g.traj_poses[i]
                data[f"ee_error_m_{rid}"] = float(np.linalg.norm(o.ee_pose[:3, 3] - ref[:3]))
            elif g.kind == "ee" and g.ee_pose.size:
                data[f"ee_error_m_{rid}"] = float(np.linalg.norm(o.ee_pose[:3, 3] - g.ee_pose[:3]))
        if runner.state.phase in phases.CARRYING and len(runner.plan.robots) >= 2:
            # While the box is off the floor (the squeeze before it closes the grasp in).
            a, b = runner.plan.robots[:2]
            if a in obs.robots and b in obs.robots:
                data["inter_grasp_m"] = inter_grasp_distance(
                    obs.robots[a].ee_pose, obs.robots[b].ee_pose
                )
        if obs.object_pose is not None:
            data["object_x"], data["object_y"] = (
                float(obs.object_pose[0, 3]),
                float(obs.object_pose[1, 3]),
            )
            data["object_z"] = float(obs.object_pose[2, 3])
        self._event(runner.record.task_id, "progress", runner.state.phase.value, "", data)

    # --- negotiation -----------------------------------------------------------------------
    def _capable(self, spec: TaskSpec, exclude: set[str]) -> list[str]:
        with self.lock:
            busy = {
                r for run in self.runners.values() if run.plan is not None for r in run.plan.robots
            }
            return sorted(
                r
                for r, e in self.robots.items()
                if e.alive
                and e.state is not None
                and e.state.variant == "arm"
                and e.state.mode != "fault"
                and r not in busy
                and r not in exclude
                and (not spec.robots or r in spec.robots)
            )

    def _bids(
        self,
        robot_ids: list[str],
        poses: np.ndarray,
        T_obj: np.ndarray,
        size: np.ndarray,
        req_id: str,
    ) -> dict[str, BidReply]:
        yaw = math.atan2(T_obj[1, 0], T_obj[0, 0])
        req = BidRequest(
            request_id=req_id,
            poses=poses,
            object_position=T_obj[:3, 3].copy(),
            object_yaw=yaw,
            object_size=size,
            stamp=max(self.now(), 0.0),
        )
        payload = encode(req)
        replies: dict[str, BidReply] = {}
        done = threading.Condition()

        def collect(rid: str) -> Any:
            def on_reply(reply: Any) -> None:
                if reply.ok is None:
                    return
                try:
                    msg = decode(BidReply, reply.ok.payload.to_bytes())
                except Exception:
                    self.rejects.reject(
                        self.keys.robot_bid(rid), "bad_reply", "bid reply not valid"
                    )
                    return
                if msg.robot_id == rid and msg.request_id == req_id:
                    with done:
                        replies[rid] = msg
                        done.notify_all()

            return on_reply

        for rid in robot_ids:
            self.session.get(
                self.keys.robot_bid(rid),
                handler=collect(rid),
                payload=payload,
                timeout=self.s.bid_timeout_s,
            )
        deadline = time.monotonic() + self.s.bid_timeout_s
        with done:
            while len(replies) < len(robot_ids) and time.monotonic() < deadline:
                done.wait(0.1)
        return dict(replies)

    def _negotiate(
        self,
        runner: TaskRunner,
        now: float,
        est: tuple[np.ndarray, np.ndarray, float, float],
        exclude: set[str] | None = None,
    ) -> None:
        T_obj, size, quality, _ = est
        spec, tid = runner.spec, runner.record.task_id
        robots = self._capable(spec, exclude or set())
        if len(robots) < 2:
            raise ComanipError(f"too few capable robots: need 2 free arm robots, have {robots}")
        candidates = plan_grasps(size, spec.strategy)
        poses, index = bid_poses(candidates, T_obj, "pregrasp")
        replies = self._bids(robots, poses, T_obj, size, f"{tid}-{int(now * 1000) % 10**9}")
        if not replies and runner.stage == "negotiate" and runner.bid_retries < MAX_BID_RETRIES:
            # Nobody answered at all: no evidence that the grasps are out of reach (agents just
            # started, a loaded machine). Ask again from the next tick, MAX_BID_RETRIES times;
            # then the task fails as infeasible.
            log.warning(
                "task %s: no robot answered the bids within %.0f s; asking again",
                tid,
                self.s.bid_timeout_s,
            )
            runner.stage = "perceive"
            runner.bid_retries += 1
            return
        E = eta_from_bids(robots, replies, len(poses))
        try:
            assignment = assign_makespan(robots, grasp_task_from_eta(tid, E, index))
        except InfeasibleAssignmentError as exc:
            reasons = "; ".join(
                f"{r}: {', '.join(sorted(set(replies[r].reasons)) or ['ok'])}" for r in replies
            )
            raise ComanipError(
                f"no feasible assignment ({exc}); bids: {reasons or 'none answered'}"
            ) from None
        team = assignment.team(tid)
        cand: GraspCandidate = candidates[team.candidate]
        for g, rid in enumerate(team.robots):
            col = index.index((team.candidate, g))
            runner.base_targets[rid] = [float(v) for v in replies[rid].q[col][:3]]
        self._check_goal_clear(spec, team.robots, T_obj, size, runner.base_targets)
        runner.candidate, runner.size = (
            team.candidate,
            (float(size[0]), float(size[1]), float(size[2])),
        )
        runner.plan = CarryPlan(
            tid,
            spec.strategy,
            tuple(team.robots),
            tuple(cand.grasps),
            T_obj,
            np.asarray(spec.goal, float),
        )
        runner.schedule, ev = commit_schedule(
            tid, dict(zip(team.robots, team.eta_s, strict=True)), now, self.sched_cfg
        )
        self._save_plan(runner, now)
        data: dict[str, float] = {
            "makespan_s": assignment.makespan_s,
            "arrive_at": runner.schedule.arrive_at,
            "perception_quality": quality,
        }
        for rid, wg in zip(team.robots, cand.in_world(T_obj), strict=True):
            data[f"{rid}_grasp_x"], data[f"{rid}_grasp_y"] = (
                float(wg.contact_world[0]),
                float(wg.contact_world[1]),
            )
        self._event(
            tid,
            "assigned",
            "approach",
            f"{cand.name}: "
            + ", ".join(
                f"{r} -> {g.name} (ETA {e:.1f} s)"
                for r, g, e in zip(team.robots, cand.grasps, team.eta_s, strict=True)
            ),
            data,
        )
        self._event(
            tid,
            "replan",
            "approach",
            ev.reason,
            {"arrive_at": ev.new_arrive_at, "revision": ev.revision},
        )
        res = phases.start_task(runner.plan, now, runner.schedule.arrive_at, self.phase_cfg)
        runner.stage = "run"
        self._apply(runner, res, now)

    def _check_goal_clear(
        self,
        spec: TaskSpec,
        team: tuple[str, ...] | list[str],
        T_obj: np.ndarray,
        size: np.ndarray,
        base_targets: Mapping[str, list[float]],
    ) -> None:
        """Fail a carry that would end with its box or its robots on a robot outside the team (a
        sensors robot parked by the goal): the carriers would push against it until the carry's
        timeout."""
        x, y, yaw = (float(v) for v in spec.goal)
        G = planar_pose(x, y, yaw, float(T_obj[2, 3])) @ np.linalg.inv(T_obj)
        with self.lock:
            others = {
                r: e.state
                for r, e in self.robots.items()
                if r not in team and e.alive and e.state is not None
            }
        ends: list[tuple[str, tuple[float, float, float], tuple[float, float]]] = [
            ("the box", (x, y, yaw), (float(size[0]) / 2, float(size[1]) / 2))
        ]
        for rid in team:
            bx, by, byaw = base_targets[rid]
            end = G @ planar_pose(bx, by, byaw, 0.0)
            ends.append(
                (
                    rid,
                    (float(end[0, 3]), float(end[1, 3]), math.atan2(end[1, 0], end[0, 0])),
                    FOOTPRINT_HALF_M,
                )
            )
        for who, pose, half in ends:
            for other, st in others.items():
                gap = footprint_gap_m(pose, st.q[:3], half)
                if gap < self.s.goal_clearance_m:
                    raise InvalidInputError(
                        f"goal {[round(float(v), 3) for v in spec.goal]} is not clear: {who} would end the carry at "
                        f"({pose[0]:.2f}, {pose[1]:.2f}), {gap:.2f} m from {other} ({st.variant}, {st.mode}) "
                        f"at ({st.q[0]:.2f}, {st.q[1]:.2f}), under the {self.s.goal_clearance_m} m needed: "
                        f"choose a goal clear of {other} or move it away"
                    )

    def _save_plan(self, runner: TaskRunner, now: float) -> None:
        assert runner.plan is not None
        data = {
            "robots": list(runner.plan.robots),
            "candidate": runner.candidate,
            "size": list(runner.size),
            "T_world_obj": np.asarray(runner.plan.T_world_obj).tolist(),
            "strategy": runner.plan.strategy,
            "base_targets": runner.base_targets,
        }
        runner.record = self.store.update_data(runner.record.task_id, data, now)

    def _plan_from_data(
        self, tid: str, spec: TaskSpec, data: Mapping[str, Any]
    ) -> tuple[CarryPlan, tuple[float, float, float], int]:
        size = tuple(float(v) for v in data["size"])
        cand = plan_grasps(np.array(size), str(data["strategy"]))[int(data["candidate"])]
        plan = CarryPlan(
            tid,
            str(data["strategy"]),
            tuple(data["robots"]),
            tuple(cand.grasps),  # type: ignore[arg-type]
            np.asarray(data["T_world_obj"], float),
            np.asarray(spec.goal, float),
        )
        return plan, size, int(data["candidate"])  # type: ignore[return-value]

    def _restore(self, runner: TaskRunner, now: float) -> None:
        """A task resumed from the store once its robots are back in view."""
        assert runner.plan is not None and runner.resume_phase is not None
        obs = self._observations(runner, now)
        if len(obs.robots) < len(runner.plan.robots):
            if now - runner.stage_since > self.s.lost_grace_s:
                missing = sorted(set(runner.plan.robots) - set(obs.robots))
                raise ComanipError(f"cannot resume after a restart: robots {missing} not seen")
            return
        res = phases.restore(runner.plan, runner.resume_phase, now, now + 1.0, obs, self.phase_cfg)
        runner.stage = "run"
        self._apply(runner, res, now)

    # --- replanning ------------------------------------------------------------------------
    def _on_plan_update(self, plan: Plan) -> None:
        t_rx = time.perf_counter()
        with self.lock:
            runners = [
                r
                for r in self.runners.values()
                if r.stage == "run" and r.plan is not None and plan.robot_id in r.plan.robots
            ]
        for runner in runners:
            with runner.lock:
                st = runner.state
                if (
                    st is None
                    or st.phase != Phase.APPROACH
                    or runner.schedule is None
                    or runner.plan is None
                ):
                    continue
                goal = runner.last_goals.get(plan.robot_id)
                if goal is None or plan.goal_id != goal.goal_id or plan.goal_reached:
                    continue
                now = self.now()
                runner.schedule, ev = update_from_plan(runner.schedule, plan, now, self.sched_cfg)
                if ev is None:
                    continue
                res = phases.retime(runner.plan, st, runner.schedule.arrive_at, now, self.phase_cfg)
                self._apply(runner, res, now)
                # resync_ms: from receiving the slipping Plan to the re-timed goals being sent.
                self._event(
                    runner.record.task_id,
                    "replan",
                    "approach",
                    ev.reason,
                    {
                        "arrive_at": ev.new_arrive_at,
                        "shift_s": ev.shift_s,
                        "revision": ev.revision,
                        "resync_ms": (time.perf_counter() - t_rx) * 1e3,
                    },
                )

    def _handle_hold(self, runner: TaskRunner, obs: Observations, now: float) -> None:
        assert runner.plan is not None and runner.state is not None
        st = runner.state
        held_from = st.held_from or Phase.APPROACH
        bad = [
            r
            for r in runner.plan.robots
            if r in obs.lost or (r in obs.robots and obs.robots[r].mode == "fault")
        ]
        cause = _hold_cause(runner.plan.robots, obs)
        if cause and cause != runner.hold_cause:
            # The cause of a hold can change under it (a robot in a passing fault is then
            # killed): say so, or the operator keeps reading the first reason.
            if runner.hold_cause is not None:
                self._event(
                    runner.record.task_id,
                    "held",
                    Phase.HELD.value,
                    f"{cause} (was: {runner.hold_cause})",
                )
            runner.hold_cause = cause
        if not bad and len(obs.robots) == len(runner.plan.robots):
            arrive = (
                max(runner.schedule.arrive_at, now + 1.0)
                if runner.schedule is not None
                else now + 2.0
            )
            res = phases.resume_hold(runner.plan, st, now, arrive, "robots back", self.phase_cfg)
            self._apply(runner, res, now)
            return
        if held_from in phases.HOLDING or held_from in (Phase.RELEASE, Phase.RETREAT):
            # The box is in the partners' hands: no new robot can take over mid-grasp. The
            # partners hold; the lost robot has lost_grace_s to come back.
            if now - st.entered_at > self.s.lost_grace_s:
                self._apply(
                    runner,
                    phases.fail(
                        runner.plan,
                        st,
                        now,
                        f"robots {bad} did not come back within "
                        f"{self.s.lost_grace_s:.0f} s while the box was held",
                        self.phase_cfg,
                    ),
                    now,
                )
            return
        # Before the grasp: a robot in fault may recover (its watchdog clears when the cause
        # does): wait for it up to lost_grace_s. A robot whose liveliness is gone is replaced by
        # a spare, or the task fails.
        lost_ids = [r for r in runner.plan.robots if r in obs.lost or r not in obs.robots]
        if not lost_ids:
            if now - st.entered_at > self.s.lost_grace_s:
                self._apply(
                    runner,
                    phases.fail(
                        runner.plan,
                        st,
                        now,
                        f"robots {bad} stayed in fault for {self.s.lost_grace_s:.0f} s",
                        self.phase_cfg,
                    ),
                    now,
                )
            return
        lost = lost_ids[0]
        spares = self._capable(runner.spec, set(runner.plan.robots))
        if not spares:
            # Nobody can take over: the partners hold and the lost robot has lost_grace_s to
            # come back (a partition heals, a crashed agent is restarted), as when the box is held.
            if now - st.entered_at > self.s.lost_grace_s:
                self._apply(
                    runner,
                    phases.fail(
                        runner.plan,
                        st,
                        now,
                        f"robot {lost} lost and no spare capable robot; it did not "
                        f"come back within {self.s.lost_grace_s:.0f} s",
                        self.phase_cfg,
                    ),
                    now,
                )
            return
        grasp = runner.plan.grasp_of(lost)
        T_obj = st.T_world_obj
        pose = np.array(
            [
                np.concatenate(
                    [(T_obj @ grasp.T_obj_pregrasp)[:3, 3], _quat(T_obj @ grasp.T_obj_pregrasp)]
                )
            ]
        )
        replies = self._bids(
            spares, pose, T_obj, np.array(runner.size), f"{runner.record.task_id}-spare"
        )
        best = min(
            ((float(r.eta_s[0]), rid) for rid, r in replies.items() if bool(r.feasible[0])),
            default=None,
        )
        if best is None:
            self._apply(
                runner,
                phases.fail(
                    runner.plan,
                    st,
                    now,
                    f"robot {lost} lost; no spare can reach its grasp",
                    self.phase_cfg,
                ),
                now,
            )
            return
        eta, spare = best
        assert runner.schedule is not None
        runner.schedule, ev = replace_robot(runner.schedule, lost, spare, eta, now, self.sched_cfg)
        runner.plan = runner.plan.with_robot(lost, spare)
        self._save_plan(runner, now)
        self._event(
            runner.record.task_id, "replan", "held", ev.reason, {"arrive_at": ev.new_arrive_at}
        )
        res = phases.resume_hold(
            runner.plan,
            st,
            now,
            runner.schedule.arrive_at,
            f"{spare} replaces {lost}",
            self.phase_cfg,
        )
        self._apply(runner, res, now)


def _hold_cause(robots: tuple[str, ...], obs: Observations) -> str:
    """Why the robots of a held task are not all well: lost ones (liveliness gone or not in
    view) and those in fault, with their reason; "" if none is."""
    parts = []
    for r in robots:
        o = obs.robots.get(r)
        if r in obs.lost or o is None:
            parts.append(f"robot {r} lost")
        elif o.mode == "fault":
            parts.append(f"robot {r} in fault: {o.fault_reason or 'no reason given'}")
    return "; ".join(parts)


def _quat(T: np.ndarray) -> np.ndarray:
    return matrix_to_quat(T[:3, :3])


def main(
    settings: CoordinatorSettings,
    zenoh_settings: ZenohSettings,
    stop_event: threading.Event | None = None,
) -> int:
    return Coordinator(settings, zenoh_settings).run(stop_event)
