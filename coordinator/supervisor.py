"""The task supervisor: the coordinator's decisions, with no transport and no threads.

It takes typed events (a robot's state, plan, liveliness and detections, bid replies, goal
replies, task requests) and returns typed :class:`Actions` (goals to send, bids to ask for,
events to publish). Time comes only from the arguments. It writes every change to its task
store (a :class:`~coordinator.store.TaskStoreLike`) before the actions that publish it leave.

Each unfinished task goes through its :class:`TaskStage`: perceive (a fused box estimate, or
``--oracle`` ground truth) -> negotiate (bids from the capable robots, exact makespan
assignment, synchronized schedule) -> run (the phase machine; goals to the agents; re-timing
from their Plans; hold, reassign or fail when a robot is lost) -> finished. A task resumed from
the store after a restart goes through restore (waiting for its robots) into run.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, cast, get_args

import numpy as np

from common.description import LIDAR_XYZ_ARM, LIDAR_XYZ_SENSORS
from common.errors import ComanipError, InvalidInputError
from common.footprint import FOOTPRINT_HALF_M
from common.messages import (
    OBJECT_AT_RADIUS_M,
    BidReply,
    BidRequest,
    EventKind,
    FleetEntry,
    Goal,
    GoalKind,
    GoalReply,
    ObjectDetection,
    Plan,
    RobotMode,
    RobotState,
    TaskEvent,
    TaskInfo,
    TaskOp,
    TaskReply,
    TaskRequest,
    TaskSpec,
    TaskStatus,
    Truth,
    Variant,
)
from common.robot import RobotModel, load_robot
from common.se3 import matrix_to_quat, pose_from_xyzquat, wrap_angle
from common.site_map import SiteMap, load_site_map
from common.steering import PathSteering
from coordinator import partition, phases
from coordinator.assignment import (
    TeamAssignment,
    eta_from_bids,
    grasp_task_from_eta,
    uncrossed,
)
from coordinator.blockage import (
    Blocker,
    blockers_near_path,
    first_blocked,
    gap_to_footprint,
    with_blockers,
)
from coordinator.carry import (
    CarryLimits,
    CarryTrajectory,
    inter_grasp_distance,
    path_duration_s,
    symmetric_goals,
    timed_path,
)
from coordinator.fusion import Viewing
from coordinator.grasps import (
    GraspCandidate,
    Strategy,
    bid_poses,
    hold_capacity_kg,
    plan_grasps,
    team_size,
)
from coordinator.objects import (
    SQUARE_SIDES_M,
    ObjectEstimate,
    ObjectTracker,
    estimate_from_truth,
)
from coordinator.phases import (
    CARRYING,
    CarryPlan,
    Observations,
    Phase,
    PhaseConfig,
    RobotObservation,
)
from coordinator.planning import (
    TRANSIT_SETTINGS,
    Footprint,
    FootprintChecker,
    PlanFailureReason,
    PlanningFailure,
    PlanningSettings,
    SE2Path,
    UnreachableGoalError,
    plan_se2,
    plan_transit,
    prepare,
    remaining_path,
    require_team_path,
    robot_footprint,
    team_footprint,
)
from coordinator.schedule import (
    ScheduleConfig,
    SyncSchedule,
    commit_schedule,
    replace_robot,
    update_eta,
    update_from_plan,
)
from coordinator.settings import CoordinatorSettings
from coordinator.stance import (
    ForwardKinematics,
    carried_base,
    carried_base_path,
    carried_offset,
    check_goal_clear,
    differential_stance,
    is_differential,
    stance,
)
from coordinator.store import TaskRecord, TaskStoreLike
from coordinator.teams import TeamRefusedError, choose_team, heaviest_kg, min_team_size

#: The synchronized schedule's settings: a robot predicted over 1 s late re-times its team.
SCHEDULE = ScheduleConfig(slip_threshold_s=1.0)

log = logging.getLogger("comanip.coordinator")


class NoGraspFitsError(ComanipError):
    """The task's object, as perceived now, fits no grasp of the task's strategy."""


# A differential carrier's stance heads along the box's way this far along its planned path [m].
FIRST_LEG_M = 0.3

# A line of sight to a box's corner stops this short of it [m]: a corner against a wall is
# seen, the wall's cells reach that far into the free space round it.
LINE_OF_SIGHT_SHORT_M = 0.05


def lidar_xy(base: np.ndarray, variant: str) -> np.ndarray:
    """Where a robot's lidar stands on the site (x, y) [m] with its base at (x, y, yaw)."""
    off = LIDAR_XYZ_ARM if variant == Variant.ARM else LIDAR_XYZ_SENSORS
    c, s = math.cos(float(base[2])), math.sin(float(base[2]))
    return np.array([base[0] + c * off[0] - s * off[1], base[1] + s * off[0] + c * off[1]])


# Bids that no robot answered are asked again this many times before the task fails.
MAX_BID_RETRIES = 2
# A robot's detections within this of its newest one are of the same lidar sweep [s].
SWEEP_S = 0.15
# Phases in which the robots of a task reach the box from opposite sides, their arms nearer
# each other than two robots passing are kept (a narrow box puts the grippers 0.3 m apart).
PARTNER_PHASES = frozenset({Phase.GRASP, Phase.LIFT, Phase.CARRY, Phase.PLACE, Phase.RELEASE})
AVOID_BOX_PHASES = frozenset({Phase.APPROACH, Phase.RETREAT, Phase.HELD})
BASE_TARGET_PHASES = frozenset({Phase.APPROACH, Phase.PRE_GRASP, Phase.GRASP})
# Phases from which a held task waits for its own robots: the box is in their hands.
KEEP_TEAM_PHASES = phases.HOLDING | {Phase.RELEASE, Phase.RETREAT}
# A robot re-timed or resumed on its approach farther than this from its planned transit [m]
# (it gave way to a peer, it was pushed) has its transit planned again from where it is.
TRANSIT_REPLAN_M = 0.3
# Two approach goals whose schedule's arrival agrees within this [s] are one timing.
SAME_ARRIVAL_S = 1e-3


class TaskStage(enum.StrEnum):
    """Where a task is in the supervisor's hands (the phase machine runs in RUN)."""

    PERCEIVE = "perceive"
    NEGOTIATE = "negotiate"
    RESTORE = "restore"
    RUN = "run"
    FINISHED = "finished"


class BidPurpose(enum.Enum):
    """What a bid request is for: a task's team, or a spare for a lost robot."""

    TEAM = enum.auto()
    SPARE = enum.auto()


# --- actions -------------------------------------------------------------------------------


@dataclass(frozen=True)
class SendGoal:
    task_id: str
    robot_id: str
    goal: Goal


@dataclass(frozen=True)
class RequestBids:
    """Ask each of ``robot_ids`` for its bid on ``request``; the replies that come within the
    bid timeout go back through :meth:`TaskSupervisor.on_bids` with ``request.request_id``."""

    robot_ids: tuple[str, ...]
    request: BidRequest


@dataclass(frozen=True)
class PublishEvent:
    """``event`` on its task's key. ``resync``: the node adds ``resync_ms``, the time from
    receiving the Plan that caused it to its goals being sent."""

    event: TaskEvent
    resync: bool = False


@dataclass
class Actions:
    goals: list[SendGoal] = field(default_factory=list)
    bids: list[RequestBids] = field(default_factory=list)
    events: list[PublishEvent] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.goals or self.bids or self.events)


def ee_position_sigma_m(state: RobotState, model: ForwardKinematics) -> float:
    """1 sigma of the robot's ee site position from its pose covariance (none: 0): the base's
    translation and its yaw error times the ee's reach from the base."""
    P = state.pose_covariance
    if P.shape != (9,):
        return 0.0
    cov = P.reshape(3, 3)
    ee = model.fk(state.q)[:2, 3]
    reach = float(np.hypot(*(ee - state.q[:2])))
    var = max(float(cov[0, 0]), float(cov[1, 1])) + reach**2 * max(float(cov[2, 2]), 0.0)
    return math.sqrt(max(var, 0.0))


# --- state ---------------------------------------------------------------------------------


@dataclass
class RobotView:
    """What the coordinator knows of one robot."""

    robot_id: str
    alive: bool = False
    state: RobotState | None = None
    #: The detections of its latest lidar sweep, in the order they came.
    detections: list[ObjectDetection] = field(default_factory=list)


@dataclass(frozen=True)
class TeamBids:
    """A task's team bids as the assignment takes them (:meth:`TaskSupervisor._team_bids`):
    ``eta`` (R, C) [s] over the asked robots, the ways to set the box down at the goal, and
    each robot's reasons (for a refusal)."""

    eta: np.ndarray
    goals: list[np.ndarray]
    reasons: str


@dataclass
class PendingBids:
    request_id: str
    purpose: BidPurpose
    robots: tuple[str, ...]
    asked_at: float  # [s]
    estimate: ObjectEstimate | None = None
    candidates: list[GraspCandidate] = field(default_factory=list)
    index: list[tuple[int, int]] = field(default_factory=list)
    lost: str = ""  # the robot a spare replaces
    # The negotiation round: the tasks that asked for team bids in one tick are assigned
    # jointly once every one of them has its replies.
    round_id: str = ""
    replies: dict[str, BidReply] | None = None


@dataclass(frozen=True)
class TransitTiming:
    """How a robot's approach along its planned transit was timed: for the schedule's arrival
    ``arrive_at`` [s], from ``t0`` [s] at the base pose ``start`` (x, y, yaw). A goal re-sent
    for the same arrival (the box's estimate moved the staging pose) keeps it, so the agent's
    reference goes on where it was."""

    arrive_at: float
    t0: float
    start: np.ndarray


@dataclass
class TaskRunner:
    record: TaskRecord
    spec: TaskSpec
    stage: TaskStage = TaskStage.PERCEIVE
    stage_since: float = 0.0
    bid_retries: int = 0  # negotiations that no robot answered
    pending: PendingBids | None = None
    plan: CarryPlan | None = None
    state: phases.PhaseState | None = None
    schedule: SyncSchedule | None = None
    candidate: int = 0
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    last_goals: dict[str, Goal] = field(default_factory=dict)
    rejections: int = 0
    #: What holds the task (:func:`hold_cause`) as last reported; None when it is not held.
    hold_cause: str | None = None
    last_reject: str = ""
    resume_phase: Phase | None = None
    last_progress: float = -1e9
    # When each robot's end effector first came within the fine tolerance of its pre-grasp.
    arrivals: dict[str, float] = field(default_factory=dict)
    arrivals_reported: bool = False
    # Where each robot's base stands for its pre-grasp: the whole-body IK solution it bid with
    # (its stance to its tool, kept through the grasp and the carry: coordinator.stance).
    base_targets: dict[str, list[float]] = field(default_factory=dict)
    # Each base's pose in the box frame when the box was taken (the carry keeps it).
    base_in_obj: dict[str, np.ndarray] = field(default_factory=dict)
    # Per differential carrier: the carry it steers along and its headings over it.
    steer_paths: dict[str, tuple[CarryTrajectory, PathSteering]] = field(default_factory=dict)
    # The carry's path against what blocks it: when it was last checked, the blockers the last
    # check saw (quantized) and the map with them, since when no way round was found.
    path_checked_at: float = -math.inf
    blockers_key: tuple[tuple[str, int, int, int], ...] = ()
    blocked_map: SiteMap | None = None
    blocked_since: float | None = None
    # Each robot's blockers its transit was last planned again for (their quantized poses).
    transit_blocked_keys: dict[str, tuple[tuple[str, int, int, int], ...]] = field(
        default_factory=dict
    )
    # The timing of each robot's approach along its transit path, as last sent.
    transit_timing: dict[str, TransitTiming] = field(default_factory=dict)
    # Perceived, but waiting for free robots: why (as last reported), and when the box was
    # last perceived meanwhile; "" when not waiting.
    waiting: str = ""
    seen_at: float = 0.0
    # Whether spec.object_id names the task's object: False while a task that names it by a
    # site point (TaskSpec.object_at) has not found it.
    object_found: bool = True
    preempted: bool = False  # pending again after a more urgent task took its robots
    # The makespan of its approach with its best team, alone, in the first round it was in
    # (every robot free as it stood then): its part of a schedule's lower bound [s].
    alone_s: float | None = None
    # Since when its object as perceived fits no grasp of its strategy (None: it fits).
    unfit_since: float | None = None

    @property
    def task_id(self) -> str:
        return self.record.task_id

    @property
    def deadline_at(self) -> float | None:
        d = self.spec.deadline_s
        return None if d is None else self.record.created_at + d


def hold_cause(robots: tuple[str, ...], obs: Observations) -> str:
    """Why the robots of a held task are not all well: lost ones (liveliness gone or not in
    view) and those in fault, with their reason; "" if none is."""
    parts = []
    for r in robots:
        o = obs.robots.get(r)
        if r in obs.lost or o is None:
            parts.append(f"robot {r} lost")
        elif o.mode == RobotMode.FAULT:
            parts.append(f"robot {r} in fault: {o.fault_reason or 'no reason given'}")
    return "; ".join(parts)


def default_phase_config(squeeze_force_n: float | None = None) -> PhaseConfig:
    """The coordinator's phase configuration. Robots publish their state at 100 Hz: a second of
    silence is a lost link, not jitter. The carry turns the box slowly: the robots orbit it,
    their bases moving about 0.8 m from its centre. ``squeeze_force_n``: a flat grasp's squeeze
    [N] (None: the phase machine's); the least the grasp accepts is then at most that."""
    cfg = PhaseConfig(
        max_observation_age_s=1.0,
        fine_tolerance_m=0.015,
        max_stretch_m=0.04,
        height_tolerance_m=0.03,
        carry_limits=CarryLimits(carry_yaw_rate_rad_s=0.12, carry_speed_m_s=0.12),
    )
    if squeeze_force_n is None:
        return cfg
    return replace(
        cfg,
        squeeze_force_n=squeeze_force_n,
        squeeze_min_force_n=min(cfg.squeeze_min_force_n, squeeze_force_n),
    )


def planning_settings(s: CoordinatorSettings) -> tuple[PlanningSettings, PlanningSettings]:
    """The coordinator's planning settings: a team's carry's, and a robot's transit's."""
    carry = PlanningSettings(margin_m=s.planning_margin_m, room_m=s.planning_room_m)
    return carry, replace(TRANSIT_SETTINGS, margin_m=carry.margin_m, room_m=carry.room_m)


class TaskSupervisor:
    """The coordinator's tasks, fleet view and objects; see the module's docstring."""

    def __init__(
        self,
        settings: CoordinatorSettings,
        store: TaskStoreLike,
        models: Mapping[str, ForwardKinematics] | None = None,
        site_map: SiteMap | None = None,
    ) -> None:
        """``models``: the arm robots' kinematics by robot id; those not given are loaded
        (``dingo_gen3lite`` with the robot's mount from ``settings.mounts``). ``site_map``: the
        site's static obstacles (default: loaded from ``settings.site_map``, if any)."""
        self.s = settings
        if site_map is None and settings.site_map is not None:
            site_map = load_site_map(settings.site_map)
        self.site_map = site_map
        # Room to spare where there is (out of the reach of the MPC's static barrier: at a
        # passage's end it held a robot still; along a carry it squeezed the box and let it slip
        # in the pads); where there is no such room (a stance by a shelf), the planning margin.
        self.planning, self.transit_planning = planning_settings(settings)
        if site_map is not None:
            prepare(site_map)
            log.info("site map %s: a carry's team is planned round its obstacles", site_map.source)
        self.store = store
        self.robots: dict[str, RobotView] = {}
        self.runners: dict[str, TaskRunner] = {}
        self.models: dict[str, ForwardKinematics] = dict(models or {})
        self.tracker = ObjectTracker(
            association_radius_m=settings.association_radius_m,
            min_quality=settings.perception_min_quality,
            fleet_wait_s=settings.fleet_wait_s,
            max_length_m=settings.object_max_length_m,
        )
        self.truth: Truth | None = None
        self.sim_time: float | None = None
        self.phase_cfg = default_phase_config(settings.squeeze_force_n)
        self.sched_cfg = SCHEDULE
        self._bid_seq = 0

    # --- events from the network -----------------------------------------------------------
    def _robot(self, rid: str) -> RobotView:
        e = self.robots.get(rid)
        if e is None:
            e = self.robots[rid] = RobotView(rid)
        return e

    def on_liveliness(self, rid: str, alive: bool, now: float) -> Actions:
        e = self._robot(rid)
        e.alive = alive
        return Actions()

    def on_state(self, state: RobotState, now: float) -> Actions:
        self._robot(state.robot_id).state = state
        return Actions()

    def on_detections(self, detection: ObjectDetection, now: float) -> Actions:
        """A robot may see several boxes: keep each of its detections of the latest sweep."""
        e = self._robot(detection.robot_id)
        e.detections = [d for d in e.detections if detection.stamp - d.stamp < SWEEP_S]
        e.detections.append(detection)
        return Actions()

    def on_clock(self, stamp: float) -> None:
        self.sim_time = stamp

    def on_truth(self, truth: Truth) -> None:
        self.truth = truth

    def on_plan(self, plan: Plan, now: float) -> Actions:
        """A robot's new Plan: re-time its task's approach when its ETA slips."""
        out = Actions()
        for runner in list(self.runners.values()):
            st = runner.state
            if (
                runner.stage != TaskStage.RUN
                or runner.plan is None
                or plan.robot_id not in runner.plan.robots
                or st is None
                or st.phase != Phase.APPROACH
                or runner.schedule is None
            ):
                continue
            goal = runner.last_goals.get(plan.robot_id)
            if goal is None or plan.goal_id != goal.goal_id or plan.goal_reached:
                continue
            runner.schedule, ev = update_from_plan(runner.schedule, plan, now, self.sched_cfg)
            if ev is None:
                continue
            res = phases.retime(runner.plan, st, runner.schedule.arrive_at, now, self.phase_cfg)
            self._apply(out, runner, res, now)
            data = {"arrive_at": ev.new_arrive_at, "shift_s": ev.shift_s, "revision": ev.revision}
            self._event(out, runner, EventKind.REPLAN, now, "approach", ev.reason, data, True)
        return out

    def on_goal_reply(self, task_id: str, rid: str, goal: Goal, reply: GoalReply) -> Actions:
        runner = self.runners.get(task_id)
        if runner is not None and not reply.accepted:
            runner.rejections += 1
            runner.last_reject = f"{rid} rejected {goal.kind} goal: {reply.reason}"
            log.warning("task %s: %s", task_id, runner.last_reject)
        return Actions()

    def on_bids(self, request_id: str, replies: Mapping[str, BidReply], now: float) -> Actions:
        """The bids that came for ``request_id`` (robot id -> reply) within the timeout."""
        out = Actions()
        runner = next(
            (
                r
                for r in self.runners.values()
                if r.pending is not None and r.pending.request_id == request_id
            ),
            None,
        )
        if runner is None or runner.pending is None:
            return out  # the task finished, or stopped waiting for them
        if runner.pending.purpose == BidPurpose.TEAM:
            runner.pending.replies = dict(replies)
            self._close_round(out, runner.pending.round_id, now)
            return out
        pending, runner.pending = runner.pending, None
        try:
            self._replace(out, runner, pending, dict(replies), now)
        except ComanipError as exc:
            self._abort(out, runner, str(exc), now)
        return out

    def _close_round(self, out: Actions, round_id: str, now: float) -> None:
        """Once every task of the round has its bids: assign them jointly (by priority class,
        coordinator.partition), start the teams, and put the tasks that got none back to wait."""
        members = [
            r
            for r in self.runners.values()
            if r.pending is not None
            and r.pending.purpose == BidPurpose.TEAM
            and r.pending.round_id == round_id
        ]
        if any(r.pending is not None and r.pending.replies is None for r in members):
            return
        entries: list[tuple[TaskRunner, PendingBids, dict[str, BidReply]]] = []
        for r in members:
            assert r.pending is not None and r.pending.replies is not None
            entries.append((r, r.pending, r.pending.replies))
            r.pending = None
        ids = sorted({rid for _, p, _ in entries for rid in p.robots})
        bids: list[partition.Bids] = []
        matrices: dict[str, TeamBids] = {}
        for runner, pending, replies in entries:
            if not replies and runner.bid_retries < MAX_BID_RETRIES:
                # Nobody answered at all: no evidence that the grasps are out of reach (agents
                # just started, a loaded machine). Ask again from the next tick,
                # MAX_BID_RETRIES times; then the task fails as infeasible.
                log.warning(
                    "task %s: no robot answered the bids within %.0f s; asking again",
                    runner.task_id,
                    self.s.bid_timeout_s,
                )
                runner.stage = TaskStage.PERCEIVE
                runner.bid_retries += 1
                continue
            try:
                tb = self._team_bids(runner, pending, replies)
            except ComanipError as exc:
                self._abort(out, runner, str(exc), now)
                continue
            rows = [ids.index(r) for r in pending.robots]
            E = np.full((len(ids), tb.eta.shape[1]), np.inf)
            E[rows] = tb.eta
            matrices[runner.task_id] = tb
            grasps = grasp_task_from_eta(runner.task_id, E, pending.index)
            bids.append(partition.Bids(self._claim(runner), grasps))
        result = partition.assign_jointly(ids, bids)
        for runner, pending, replies in entries:
            tid = runner.task_id
            if runner.alone_s is None and tid in result.alone_s:
                runner.alone_s = result.alone_s[tid]
            if tid not in matrices or runner.stage == TaskStage.FINISHED:
                continue
            try:
                if tid in result.infeasible:
                    raise ComanipError(self._why_no_team(result.infeasible[tid], matrices[tid]))
                if tid in result.waiting:
                    runner.stage, runner.stage_since = TaskStage.PERCEIVE, now
                    self._wait(out, runner, result.waiting[tid], now)
                    continue
                team = self._uncrossed(result.teams[tid], pending, replies, matrices[tid])
                self._assign(out, runner, pending, replies, matrices[tid], team, now)
            except ComanipError as exc:
                self._abort(out, runner, str(exc), now)

    # --- task requests ---------------------------------------------------------------------
    def on_task_request(
        self, req: TaskRequest, now: float, rejected: int = 0
    ) -> tuple[TaskReply, Actions]:
        """Answer a user's request (``rejected``: the network messages the node has dropped,
        for the fleet view)."""
        out = Actions()
        if req.op == TaskOp.SUBMIT:
            if req.task is None:
                return TaskReply(ok=False, reason="submit needs a task", stamp=now), out
            reason = self._check_spec(req.task)
            if reason:
                return TaskReply(ok=False, reason=reason, stamp=now), out
            record = self.store.create_task(req.task.as_json(), now)
            runner = self._runner(record, req.task, now)
            self.runners[record.task_id] = runner
            self._event(
                out,
                runner,
                EventKind.SUBMITTED,
                now,
                TaskStatus.PENDING.value,
                f"carry {req.task.object_id} to {req.task.goal.tolist()}",
                dict(zip(("goal_x", "goal_y", "goal_yaw"), map(float, req.task.goal), strict=True)),
            )
            info = self._info(self.store.get(record.task_id))
            return TaskReply(ok=True, tasks=[info], stamp=now), out
        if req.op == TaskOp.LIST:
            tasks = [self._info(r, history=False) for r in self.store.list_tasks()]
            return TaskReply(ok=True, tasks=tasks, stamp=now), out
        if req.op == TaskOp.FLEET:
            return TaskReply(ok=True, fleet=self.fleet(), rejected=rejected, stamp=now), out
        try:
            record = self.store.get(req.task_id)
        except ComanipError:
            return TaskReply(ok=False, reason=f"unknown task {req.task_id!r}", stamp=now), out
        if req.op == TaskOp.SHOW:
            return TaskReply(ok=True, tasks=[self._info(record)], stamp=now), out
        # cancel
        if record.finished:
            reason = f"task {req.task_id} is already {record.status}"
            return TaskReply(ok=False, reason=reason, stamp=now), out
        found = self.runners.get(req.task_id)
        if found is not None:
            self._stop_robots(out, found, now)
            self._finish(out, found, TaskStatus.CANCELLED, "cancelled by the user", now)
        else:
            self.store.cancel(req.task_id, now)
        return TaskReply(ok=True, tasks=[self._info(self.store.get(req.task_id))], stamp=now), out

    @staticmethod
    def _runner(
        record: TaskRecord, spec: TaskSpec, now: float, resume_phase: Phase | None = None
    ) -> TaskRunner:
        return TaskRunner(
            record,
            spec,
            stage_since=now,
            resume_phase=resume_phase,
            object_found=spec.object_at is None,
        )

    def _busy(self) -> set[str]:
        """Robots in a task's team, or asked to bid for one."""
        busy = {r for run in self.runners.values() if run.plan is not None for r in run.plan.robots}
        busy.update(r for run in self.runners.values() if run.pending for r in run.pending.robots)
        return busy

    def _check_spec(self, spec: TaskSpec) -> str:
        entries = self.robots
        for rid in spec.robots:
            e = entries.get(rid)
            if e is None or not e.alive:
                alive = sorted(k for k, v in entries.items() if v.alive)
                return f"unknown robot {rid!r}: alive robots are {alive}"
            if e.state is not None and e.state.variant != Variant.ARM:
                return f"robot {rid!r} has no arm and cannot grasp"
        capable = [
            r
            for r, e in entries.items()
            if e.alive
            and e.state is not None
            and e.state.variant == Variant.ARM
            and (not spec.robots or r in spec.robots)
        ]
        # Robots in other tasks' teams count: the task waits for them (or, more urgent, takes
        # them from a less urgent task that does not hold its box).
        need = min_team_size(spec.strategy)
        est = self.object_estimate(spec.object_id) if spec.object_at is None else None
        if est is not None and est.quality >= self.s.perception_min_quality:
            # Seen already: its team is known (and refused now if it cannot be had).
            try:
                need = choose_team(
                    spec.strategy,
                    est.size,
                    spec.mass_kg,
                    squeeze_min_n=self.phase_cfg.squeeze_min_force_n,
                ).n_robots
            except TeamRefusedError as exc:
                return str(exc)
        if len(capable) < need:
            return (
                f"too few capable robots: a carry needs {need} robot{'s' if need > 1 else ''} "
                f"with arms, the fleet has {len(capable)} ({sorted(capable)})"
            )
        objects = self.tracker.objects
        if spec.object_at is not None:
            pass  # found by where it is once perceived (TaskSpec.object_at)
        elif not self.s.oracle and spec.object_id not in objects and objects:
            return f"unknown object {spec.object_id!r}: objects seen are {sorted(objects)}"
        elif self.s.oracle and self.truth is not None:
            names = [o.object_id for o in self.truth.objects]
            if spec.object_id not in names:
                return f"unknown object {spec.object_id!r}: objects are {names}"
        gx, gy, _ = (float(v) for v in spec.goal)
        if max(abs(gx), abs(gy)) > 50.0:
            return f"unreachable goal ({gx}, {gy}): beyond 50 m from the origin"
        if spec.mass_kg is not None:
            cap = heaviest_kg(spec.strategy, self.phase_cfg.squeeze_min_force_n)
            if spec.mass_kg > cap:
                flat = hold_capacity_kg("flat", self.phase_cfg.squeeze_min_force_n)
                hint = f"; a flat grasp holds {flat:.2f} kg" if spec.mass_kg <= flat else ""
                team = "one robot" if spec.strategy == "pinch" else "two robots"
                grasp = "any grasp" if spec.strategy == "auto" else f"a {spec.strategy} grasp"
                return (
                    f"{spec.object_id!r} of {spec.mass_kg:g} kg is too heavy for {grasp} by "
                    f"{team}: it holds at most {cap:.2f} kg{hint}"
                )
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
        runner = self.runners.get(record.task_id)
        pending = record.status == TaskStatus.PENDING
        if runner is not None:
            # With the object it found (a task that named it by a site point) and the grasp
            # chosen for it (auto).
            spec = runner.spec
        elif spec.strategy == "auto" and record.data.get("strategy") in get_args(Strategy):
            spec = spec.model_copy(update={"strategy": record.data["strategy"]})
        return TaskInfo(
            task_id=record.task_id,
            spec=spec,
            status=TaskStatus(record.status),
            phase=record.phase.value,
            # A pending task (preempted, say) has no team, whatever its last one was.
            robots=[] if pending else list(record.data.get("robots", [])),
            failure_reason=record.reason
            if record.status in (TaskStatus.FAILED, TaskStatus.CANCELLED)
            else "",
            created=record.created_at,
            updated=record.updated_at,
            history=hist,
            eta=self._eta(runner),
            waiting=runner.waiting if runner is not None else "",
        )

    @staticmethod
    def _eta(runner: TaskRunner | None) -> float | None:
        """When the task's current leg should end [s] (see TaskInfo.eta)."""
        st = runner.state if runner is not None else None
        if st is None:
            return None
        if st.phase in (Phase.APPROACH, Phase.PRE_GRASP):
            return float(st.arrive_at)
        if st.phase in CARRYING and st.carry is not None:
            return float(st.last_step_at + max(0.0, st.carry.duration_s - st.tau))
        return None

    def fleet(self) -> list[FleetEntry]:
        owners = {
            r: tid
            for tid, run in self.runners.items()
            if run.plan is not None
            for r in run.plan.robots
        }
        out = []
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

    # --- restore ---------------------------------------------------------------------------
    def resume(self, now: float) -> Actions:
        """Take up the store's unfinished tasks (at start-up)."""
        out = Actions()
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
                    record.task_id, Phase.FAILED, now, f"unreadable spec: {exc}"
                )
                continue
            runner = self._runner(record, spec, now, resume_phase=phase)
            stored = record.data.get("object_id")
            if spec.object_at is not None and isinstance(stored, str):
                # The object it had found before the restart.
                runner.spec = spec.model_copy(update={"object_id": stored})
                runner.object_found = True
            if phase in KEEP_TEAM_PHASES:
                try:
                    self._restore_plan(runner)
                except Exception as exc:
                    log.error(
                        "task %s: cannot rebuild its plan (%s): failing it", record.task_id, exc
                    )
                    reason = f"cannot resume after a restart: {exc}"
                    self._finish(out, runner, TaskStatus.FAILED, reason, now)
                    continue
            log.info("resuming task %s from %s (%s)", record.task_id, phase.value, runner.stage)
            self.runners[record.task_id] = runner
        return out

    def _restore_plan(self, runner: TaskRunner) -> None:
        """The plan, box size, candidate and bid stances of a task, from its stored data."""
        data = runner.record.data
        size = tuple(float(v) for v in data["size"])
        if data["strategy"] not in get_args(Strategy):
            raise InvalidInputError(
                f"stored strategy {data['strategy']!r} is not one of {get_args(Strategy)}"
            )
        strategy = cast(Strategy, data["strategy"])
        # The grasp chosen for an auto task is its own from then on (bids for a spare ask for it).
        runner.spec = runner.spec.model_copy(update={"strategy": strategy})
        candidate = int(data["candidate"])
        cand = plan_grasps(np.array(size), strategy)[candidate]
        robots = tuple(str(r) for r in data["robots"])
        runner.plan = CarryPlan(
            runner.task_id,
            strategy,
            robots,
            tuple(cand.grasps),
            np.asarray(data["T_world_obj"], float),
            np.asarray(data.get("goal", runner.spec.goal), float),
            carry_path=np.asarray(data["carry_path"], float) if data.get("carry_path") else None,
            transit_paths={
                str(r): np.asarray(p, float)
                for r, p in dict(data.get("transit_paths") or {}).items()
                if r in robots
            },
        )
        runner.size = (size[0], size[1], size[2])
        runner.candidate = candidate
        runner.base_targets = {
            str(r): [float(v) for v in b]
            for r, b in dict(data.get("base_targets") or {}).items()
            if len(b) == 3 and r in robots
        }
        runner.stage = TaskStage.RESTORE

    def _save_plan(self, runner: TaskRunner, now: float) -> None:
        assert runner.plan is not None
        data = {
            "robots": list(runner.plan.robots),
            "object_id": runner.spec.object_id,
            "candidate": runner.candidate,
            "size": list(runner.size),
            "T_world_obj": np.asarray(runner.plan.T_world_obj).tolist(),
            "strategy": runner.plan.strategy,
            "base_targets": runner.base_targets,
            "goal": np.asarray(runner.plan.goal_xy_yaw, float).tolist(),
        }
        if runner.plan.carry_path is not None:
            data["carry_path"] = np.asarray(runner.plan.carry_path).round(4).tolist()
        if runner.plan.transit_paths:
            data["transit_paths"] = {
                r: np.asarray(p).round(4).tolist() for r, p in runner.plan.transit_paths.items()
            }
        runner.record = self.store.update_data(runner.task_id, data, now)

    # --- the tick --------------------------------------------------------------------------
    def tick(self, now: float, wall_s: float) -> Actions:
        """Advance every unfinished task to ``now`` [s] (``wall_s``: wall time [s], for
        perception's wait for the fleet)."""
        out = Actions()
        if not self.s.oracle:
            self._update_objects(now, wall_s)
        ready: list[TaskRunner] = []
        for runner in [r for r in self.runners.values() if r.stage != TaskStage.FINISHED]:
            if self.runners.get(runner.task_id) is not runner:
                continue  # preempted by a task before it in this tick: its fresh runner waits
            if now < runner.stage_since:
                # The clock went back: a restarted simulator, or a restarted coordinator that
                # took its tasks up on wall time before the sim clock came. The stage's timer
                # starts again.
                runner.stage_since = now
            try:
                if runner.stage == TaskStage.PERCEIVE:
                    if self._perceive(out, runner, now):
                        ready.append(runner)
                else:
                    self._advance(out, runner, now)
            except ComanipError as exc:
                self._abort(out, runner, str(exc), now)
        if ready and not any(
            self._settling(r, now) or self._gathering(r, now, ready) for r in self.runners.values()
        ):
            # (A task whose box is seen but not yet settled joins the round a tick or so later,
            # and one still looking for its box a few seconds later: the tasks submitted
            # together are assigned together.)
            self._open_round(out, ready, now)
        return out

    def _gathering(self, runner: TaskRunner, now: float, ready: list[TaskRunner]) -> bool:
        """Whether the task is new and not yet ready (its object not found or not yet seen
        well): a round waits for it up to ``round_gather_s`` after its submission."""
        return (
            runner.stage == TaskStage.PERCEIVE
            and runner not in ready
            and not runner.waiting
            and not runner.preempted
            and now - runner.stage_since < self.s.round_gather_s
        )

    def _settling(self, runner: TaskRunner, now: float) -> bool:
        """Whether the task's box is perceived and it waits only for perception to settle."""
        if (
            runner.stage != TaskStage.PERCEIVE
            or runner.waiting
            or runner.preempted
            or not runner.object_found
        ):
            return False
        if now - runner.stage_since >= self.s.perception_settle_s:
            return False
        est = self.object_estimate(runner.spec.object_id)
        return est is not None and est.quality >= self.s.perception_min_quality

    def _open_round(self, out: Actions, ready: list[TaskRunner], now: float) -> None:
        """Ask for the team bids of every task ready to negotiate, as one round: each asks the
        free robots it may use, and the round is assigned jointly when all have answered."""
        self._bid_seq += 1
        round_id = f"round-{self._bid_seq}"
        capable = {r.task_id: self._capable(r.spec, set()) for r in ready}
        for runner in ready:
            if self.runners.get(runner.task_id) is not runner:
                continue  # preempted meanwhile
            est = self.object_estimate(runner.spec.object_id)
            if est is None:
                continue
            runner.stage, runner.stage_since = TaskStage.NEGOTIATE, now
            try:
                self._ask_team_bids(out, runner, now, est, capable[runner.task_id], round_id)
                runner.unfit_since = None
            except NoGraspFitsError as exc:
                # Perception's estimate of a small object wavers: wait for it to settle again,
                # for as long as a task waits to perceive its object.
                if runner.unfit_since is None:
                    runner.unfit_since = now
                if now - runner.unfit_since > self.s.perception_timeout_s:
                    self._abort(out, runner, f"{exc} for {self.s.perception_timeout_s:.0f} s", now)
                    continue
                runner.stage, runner.stage_since = TaskStage.PERCEIVE, now
                self._wait(out, runner, f"waiting: {exc}", now)
            except ComanipError as exc:
                self._abort(out, runner, str(exc), now)

    def _abort(self, out: Actions, runner: TaskRunner, reason: str, now: float) -> None:
        self._stop_robots(out, runner, now)
        self._finish(out, runner, TaskStatus.FAILED, reason, now)

    def _update_objects(self, now: float, wall_s: float) -> None:
        alive = [e for e in self.robots.values() if e.alive]
        dets = [
            d for e in alive for d in e.detections if now - d.stamp <= self.s.detection_max_age_s
        ]
        bases = [e.state.q[:3] for e in alive if e.state is not None]
        in_use = self._objects_in_use()
        moving = {
            r.spec.object_id
            for r in self.runners.values()
            if r.stage != TaskStage.FINISHED
            and r.state is not None
            and (r.state.phase in CARRYING or r.state.phase == Phase.HELD)
        }
        unplaced = [
            r for r in self.s.fleet_robots if r not in self.robots or self.robots[r].state is None
        ]
        viewing = Viewing(
            {
                e.robot_id: lidar_xy(e.state.q[:3], e.state.variant)
                for e in alive
                if e.state is not None
            },
            self._line_of_sight if self.site_map is not None else None,
        )
        # Where each task has its box now: carried, on the carry's nominal pose; else where
        # the task holds it to be (the tracker's fit of a box its robots hide drifts).
        held_at = {
            r.spec.object_id: (
                r.state.carry.pose(r.state.tau)[:2, 3]
                if r.spec.object_id in moving and r.state.carry is not None
                else np.asarray(r.state.T_world_obj, float)[:2, 3]
            )
            for r in self.runners.values()
            if r.stage != TaskStage.FINISHED and r.state is not None
        }
        self.tracker.update(
            dets, bases, in_use, unplaced, now, wall_s, moving, viewing, held_at=held_at
        )

    def _objects_in_use(self) -> set[str]:
        """The objects the unfinished tasks have (found, for one named by a site point)."""
        return {
            r.spec.object_id
            for r in self.runners.values()
            if r.stage != TaskStage.FINISHED and r.object_found
        }

    def _line_of_sight(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether a lidar at ``a`` sees the site point ``b`` past the site map's obstacles."""
        assert self.site_map is not None
        return self.site_map.line_of_sight(a, b, LINE_OF_SIGHT_SHORT_M)

    def object_estimate(self, object_id: str) -> ObjectEstimate | None:
        if self.s.oracle:
            return estimate_from_truth(self.truth, object_id)
        return self.tracker.estimate(object_id)

    def _perception_summary(self, object_id: str, now: float) -> str:
        if self.s.oracle:
            found = self.object_estimate(object_id) is not None
            return "ground truth" if found else "ground truth: no such object"
        up = sorted(
            r
            for r, e in self.robots.items()
            if e.alive and e.state is not None and e.state.mode != RobotMode.FAULT
        )
        return self.tracker.summary(object_id, now, up)

    def _advance(self, out: Actions, runner: TaskRunner, now: float) -> None:
        if runner.stage == TaskStage.RESTORE:
            self._restore(out, runner, now)
            return
        if runner.stage != TaskStage.RUN or runner.plan is None or runner.state is None:
            return  # negotiating: waiting for the bids
        if runner.rejections >= self.s.max_goal_rejections:
            raise ComanipError(f"agents keep rejecting goals: {runner.last_reject}")
        obs = self._observations(runner, now)
        st = runner.state
        if st.phase == Phase.HELD:
            self._handle_hold(out, runner, obs, now)
            return
        if st.phase == Phase.PRE_GRASP:  # the approach ends short of the pre-grasps
            self._note_arrivals(out, runner, obs, now)
        if st.phase == Phase.GRASP and now - st.entered_at < self.s.squeeze_dwell_s:
            # Let the squeeze build up before anything is asked of it; a robot lost meanwhile
            # still holds the task at once.
            res = phases.check_robots(runner.plan, st, obs, self.phase_cfg)
            if res is not None and res.transitions:
                self._apply(out, runner, res, now)
                return
            self._progress(out, runner, obs, {}, now)
            return
        if st.phase == Phase.CARRY and self._carry_blocked(out, runner, obs, now):
            return
        if st.phase == Phase.APPROACH and self._transit_blocked(out, runner, now):
            return
        res = phases.step(runner.plan, st, obs, self.phase_cfg)
        self._apply(out, runner, res, now)
        self._progress(out, runner, obs, res.metrics, now)

    # --- the carry's path against what blocks it -------------------------------------------
    def _blockers(self, runner: TaskRunner, now: float) -> list[Blocker]:
        """What stands on the site's free space and will not move out of the way by itself:
        robots of no team that stand still, and perceived objects that no task carries."""
        assert runner.plan is not None
        teams = {
            r
            for x in self.runners.values()
            if x.plan is not None and x.stage == TaskStage.RUN
            for r in x.plan.robots
        }
        out = self._parked_robots(teams | set(runner.plan.robots))
        in_use = self._objects_in_use()
        carried = self.object_estimate(runner.spec.object_id)
        for name, obj in self.tracker.objects.items():
            f = obj.fused
            if name in in_use or now - f.stamp > self.s.blocker_max_age_s:
                continue
            if f.quality < self.s.perception_min_quality:
                continue
            xy = np.asarray(f.position[:2], float)
            if carried is not None and float(np.linalg.norm(xy - carried.T_world_obj[:2, 3])) < (
                self.s.association_radius_m
            ):
                continue  # a second view of the carried box, not something else
            T = f.pose()
            yaw = math.atan2(T[1, 0], T[0, 0])
            out.append(
                Blocker(
                    name,
                    (float(xy[0]), float(xy[1]), yaw),
                    (float(f.size[0]) / 2, float(f.size[1]) / 2),
                )
            )
        return out

    def _team_footprint(self, runner: TaskRunner) -> Footprint:
        assert runner.plan is not None
        T = runner.plan.T_world_obj
        box = (float(T[0, 3]), float(T[1, 3]), math.atan2(T[1, 0], T[0, 0]))
        bases = {r: runner.base_targets[r] for r in runner.plan.robots}
        return team_footprint(box, runner.size, bases)

    def _carry_blocked(
        self, out: Actions, runner: TaskRunner, obs: Observations, now: float
    ) -> bool:
        """Check the rest of the carry against the blockers (``path_check_period_s``): a path
        that now runs into one is planned again round it from where the box is (``REPLAN``),
        and without a way round the team holds the box where it is until the way clears or
        ``blocked_grace_s`` runs out. True when this tick's goals are sent here."""
        st, plan = runner.state, runner.plan
        assert st is not None and plan is not None and st.carry is not None
        if self.site_map is None or now - runner.path_checked_at < self.s.path_check_period_s:
            return runner.blocked_since is not None
        runner.path_checked_at = now
        carry = st.carry
        end = phases.carry_segment_end(carry)
        taus = np.linspace(st.tau, end, max(2, math.ceil((end - st.tau) / 0.25)))
        poses = np.array([carry.xyz_yaw(float(t))[[0, 1, 3]] for t in taus])
        fp = self._team_footprint(runner)
        near = blockers_near_path(
            self._blockers(runner, now), poses, fp.radius_m + self.planning.margin_m
        )
        # Something the team already touches is no obstacle ahead of it: a view of its own
        # robots or of the box in their hands that perception took for an object.
        near = [b for b in near if gap_to_footprint(fp, poses[0], b) > self.planning.margin_m]
        key = tuple(sorted(b.quantized() for b in near))
        if key != runner.blockers_key:
            runner.blockers_key = key
            runner.blocked_map = with_blockers(self.site_map, near) if near else None
        if runner.blocked_map is None:
            return self._unblock(out, runner, now, "nothing in the way")
        # Ahead of the box only: what the team stands beside now is no obstacle to its path.
        ahead = poses[np.hypot(*(poses[:, :2] - poses[0, :2]).T) > 0.1]
        k = first_blocked(runner.blocked_map, fp, ahead, self.planning.margin_m)
        if k is None:
            return self._unblock(out, runner, now, "the way is clear")
        names = ", ".join(b.name for b in near)
        start = tuple(float(v) for v in poses[0])
        res = plan_se2(
            runner.blocked_map, fp, start, plan.goal_xy_yaw, self.planning, "the team with the box"
        )
        if isinstance(res, SE2Path):
            runner.plan = replace(plan, carry_path=res.poses)
            runner.blocked_since = None
            self._save_plan(runner, now)
            detail = (
                f"the path is blocked by {names} {math.hypot(*(ahead[k, :2] - poses[0, :2])):.1f} m "
                f"ahead: planned again round it ({res.length_m:.1f} m, {res.plan_ms:.0f} ms)"
            )
            data = {"path_length_m": res.length_m, "plan_ms": res.plan_ms}
            self._event(out, runner, EventKind.REPLAN, now, st.phase.value, detail, data)
            self._apply(
                out, runner, phases.reroute(runner.plan, st, obs, now, detail, self.phase_cfg), now
            )
            return True
        if runner.blocked_since is None:
            runner.blocked_since = now
            detail = f"the path is blocked by {names} and there is no way round ({res.detail}): holding the box"
            self._event(out, runner, EventKind.HELD, now, st.phase.value, detail)
        elif now - runner.blocked_since > self.s.blocked_grace_s:
            self._fail(
                out,
                runner,
                f"the path stayed blocked by {names} for {self.s.blocked_grace_s:.0f} s with no "
                "way round",
                now,
            )
            return True
        self._apply(out, runner, phases.hold_in_place(plan, st, obs, self.phase_cfg), now)
        return True

    def _transit_blocked(self, out: Actions, runner: TaskRunner, now: float) -> bool:
        """Check the rest of each robot's transit against the blockers (``path_check_period_s``):
        a way that now runs into one is planned again round it from where the robot is, and the
        team's approach re-timed for the longer way (``REPLAN``). Without a way round the robot
        keeps its approach (the MPC keeps it off what it meets) and the planner's reason is
        logged once for those blockers. True when this tick's goals are sent here."""
        st, plan = runner.state, runner.plan
        assert st is not None and plan is not None
        if self.site_map is None or now - runner.path_checked_at < self.s.path_check_period_s:
            return False
        runner.path_checked_at = now
        blockers = self._blockers(runner, now)
        fp = robot_footprint()
        margin = self.planning.margin_m
        for rid in plan.robots:
            e = self.robots.get(rid)
            goal = stance(
                plan, runner.base_targets, rid, plan.T_world_obj @ plan.grasp_of(rid).T_obj_pregrasp
            )
            if e is None or e.state is None or goal is None:
                continue
            here = np.asarray(e.state.q[:3], float)
            ahead = remaining_path(plan.transit_paths.get(rid), here, goal)
            waiting = [*blockers, *self._arrived_partners(runner, rid)]
            near = blockers_near_path(waiting, ahead, fp.radius_m + margin)
            near = [b for b in near if gap_to_footprint(fp, here.tolist(), b) > margin]
            if not near:
                continue
            blocked = with_blockers(self.site_map, near)
            k = first_blocked(blocked, fp, ahead, margin)
            if k is None:
                continue
            key = tuple(sorted(b.quantized() for b in near))
            if runner.transit_blocked_keys.get(rid) == key:
                continue  # planned for these already (or no way round them)
            runner.transit_blocked_keys[rid] = key
            names = ", ".join(b.name for b in near)
            try:
                tp = self._transit(
                    rid, here, goal, [*self._transit_blockers(plan, runner.size), *near]
                )
            except UnreachableGoalError as exc:
                log.warning(
                    "task %s: %s's transit is blocked by %s and %s; it keeps its approach",
                    runner.task_id,
                    rid,
                    names,
                    exc,
                )
                continue
            return self._take_transit(out, runner, rid, tp, names, ahead, k, now)
        return False

    def _take_transit(
        self,
        out: Actions,
        runner: TaskRunner,
        rid: str,
        tp: SE2Path,
        names: str,
        ahead: np.ndarray,
        k: int,
        now: float,
    ) -> bool:
        """``rid``'s new transit ``tp`` (round ``names``, which block its old way at ``ahead[k]``)
        in the plan, the schedule re-timed for it and the approach goals sent again."""
        assert runner.plan is not None and runner.state is not None
        paths = {r: p for r, p in runner.plan.transit_paths.items() if r != rid}
        paths[rid] = tp.poses
        runner.plan = replace(runner.plan, transit_paths=paths)
        runner.transit_timing.pop(rid, None)
        self._save_plan(runner, now)
        cfg = self.phase_cfg
        along = path_duration_s(tp.poses, cfg.transit_speed_m_s, cfg.transit_yaw_rate_rad_s)
        arrive = runner.state.arrive_at
        if runner.schedule is not None:
            runner.schedule, ev = update_eta(runner.schedule, rid, along, now, now, self.sched_cfg)
            if ev is not None:
                arrive = ev.new_arrive_at
        dist = math.hypot(*(ahead[k, :2] - ahead[0, :2]))
        detail = (
            f"{rid}'s transit is blocked by {names} {dist:.1f} m ahead: planned again round it "
            f"({tp.length_m:.1f} m, {tp.plan_ms:.0f} ms)"
        )
        data = {"path_length_m": tp.length_m, "plan_ms": tp.plan_ms, "arrive_at": arrive}
        self._event(out, runner, EventKind.REPLAN, now, "approach", detail, data)
        res = phases.retime(runner.plan, runner.state, arrive, now, self.phase_cfg)
        self._apply(out, runner, res, now)
        return True

    def _unblock(self, out: Actions, runner: TaskRunner, now: float, why: str) -> bool:
        if runner.blocked_since is None:
            return False
        assert runner.state is not None
        runner.blocked_since = None
        self._event(out, runner, EventKind.RESUMED, now, runner.state.phase.value, why)
        return False

    def _perceive(self, out: Actions, runner: TaskRunner, now: float) -> bool:
        """Whether the task is ready to negotiate: its box perceived (for perception_settle_s)
        and two free capable robots, taken from less urgent tasks if need be. A task perceived
        but short of free robots waits for them; its deadline, if any, ends the wait."""
        deadline = runner.deadline_at
        if deadline is not None and now > deadline:
            why = f" ({runner.waiting})" if runner.waiting else ""
            raise ComanipError(
                f"deadline passed: the task was to be done by t = {deadline:.1f} s and had no "
                f"team yet{why}"
            )
        if runner.spec.object_at is not None and not runner.object_found:
            self._find_object(runner)
        est = self.object_estimate(runner.spec.object_id) if runner.object_found else None
        seen = est is not None and est.quality >= self.s.perception_min_quality
        if runner.waiting:
            if seen:
                runner.seen_at = now
                return self._enough_robots(out, runner, now)
            if now - runner.seen_at > self.s.perception_timeout_s:
                self._not_perceived(runner, now)
            return False
        able = self._capable(runner.spec, set(), busy_too=True)
        need = min_team_size(runner.spec.strategy)
        if len(able) < need and now - runner.stage_since <= self.s.perception_timeout_s:
            return False  # a robot in a passing fault (a late driver state): wait for it
        if seen and now - runner.stage_since >= self.s.perception_settle_s:
            assert est is not None
            need = self._choose_team(runner, est)
            if len(able) < need:
                raise ComanipError(
                    f"too few capable robots: a carry needs {need} robot"
                    f"{'s' if need > 1 else ''} with arms, the fleet has {able} up"
                )
            runner.seen_at = now
            return self._enough_robots(out, runner, now)
        if now - runner.stage_since > self.s.perception_timeout_s:
            self._not_perceived(runner, now)
        return False

    def _find_object(self, runner: TaskRunner) -> None:
        """The task names its object by a site point: the nearest object perceived (or, with
        ``--oracle``, in the truth) within OBJECT_AT_RADIUS_M of it that no other task has."""
        assert runner.spec.object_at is not None
        at = np.asarray(runner.spec.object_at, float)
        taken = {
            r.spec.object_id
            for r in self.runners.values()
            if r is not runner and r.stage != TaskStage.FINISHED and r.object_found
        }
        if self.s.oracle:
            where = {
                o.object_id: np.asarray(o.pose[:2], float)
                for o in (self.truth.objects if self.truth is not None else [])
            }
        else:
            where = {
                n: np.asarray(o.fused.position[:2], float) for n, o in self.tracker.objects.items()
            }
        near = sorted(
            (float(np.linalg.norm(p - at)), n)
            for n, p in where.items()
            if n not in taken and float(np.linalg.norm(p - at)) <= OBJECT_AT_RADIUS_M
        )
        if not near:
            return
        name = near[0][1]
        runner.spec = runner.spec.model_copy(update={"object_id": name})
        runner.object_found = True
        log.info("task %s: the object at %s is %s", runner.task_id, at.tolist(), name)

    def _not_perceived(self, runner: TaskRunner, now: float) -> None:
        if not runner.object_found:
            assert runner.spec.object_at is not None
            x, y = runner.spec.object_at
            seen = sorted(self.tracker.objects) if not self.s.oracle else "in the truth"
            raise ComanipError(
                f"no object perceived within {OBJECT_AT_RADIUS_M} m of ({x:.2f}, {y:.2f}) in "
                f"{self.s.perception_timeout_s:.0f} s (objects: {seen})"
            )
        summary = self._perception_summary(runner.spec.object_id, now)
        raise ComanipError(
            f"object {runner.spec.object_id!r} not perceived within "
            f"{self.s.perception_timeout_s:.0f} s ({summary})"
        )

    def _choose_team(self, runner: TaskRunner, est: ObjectEstimate) -> int:
        """The task's grasp and team size from its object as perceived (coordinator.teams;
        ``TeamRefusedError`` fails the task with the reason), fixed once: a task asking for ``auto``
        takes the strategy chosen. The team's size."""
        choice = choose_team(
            runner.spec.strategy,
            est.size,
            runner.spec.mass_kg,
            squeeze_min_n=self.phase_cfg.squeeze_min_force_n,
        )
        if runner.spec.strategy == "auto":
            log.info("task %s: %s", runner.task_id, choice.why)
            runner.spec = runner.spec.model_copy(update={"strategy": choice.strategy})
        return choice.n_robots

    def _enough_robots(self, out: Actions, runner: TaskRunner, now: float) -> bool:
        """Whether free capable robots for the task's team are there, once the less urgent
        tasks it may take robots from (coordinator.partition) have given them back."""
        need = team_size(runner.spec.strategy)
        free = self._capable(runner.spec, set())
        if len(free) >= need:
            return True
        if self._take_robots(out, runner, need, free, now):
            return len(self._capable(runner.spec, set())) >= need
        busy = sorted(set(self._capable(runner.spec, set(), busy_too=True)) - set(free))
        self._wait(out, runner, f"waiting for robots: {busy} are in other tasks", now)
        return False

    def _take_robots(
        self, out: Actions, runner: TaskRunner, need: int, free: Sequence[str], now: float
    ) -> bool:
        """Preempt the least urgent tasks of a lower priority that do not hold their box, so
        that ``runner`` has ``need`` robots it may use; False (nothing taken) if they would not
        be enough."""
        usable = set(self._capable(runner.spec, set(), busy_too=True))
        claims = []
        for other in self.runners.values():
            if other is runner or other.stage == TaskStage.FINISHED:
                continue
            c = self._claim(other)
            claims.append(replace(c, robots=tuple(r for r in c.robots if r in usable)))
        taken = partition.preemptions(claims, self._claim(runner), need, free)
        if not taken:
            return False
        for p in taken:
            self._preempt(out, self.runners[p.victim], p.reason, now)
        return True

    def _claim(self, runner: TaskRunner) -> partition.TaskClaim:
        """The task as partitioning sees it (coordinator.partition.TaskClaim)."""
        stage = partition.ClaimStage.PENDING
        robots: tuple[str, ...] = ()
        st = runner.state
        if runner.plan is not None and (runner.stage != TaskStage.RUN or st is None):
            stage, robots = partition.ClaimStage.HOLDING, runner.plan.robots  # restoring
        elif runner.plan is not None and st is not None:
            phase = (st.held_from or Phase.APPROACH) if st.phase == Phase.HELD else st.phase
            before_grasp = phase in (Phase.APPROACH, Phase.PRE_GRASP)
            stage = (
                partition.ClaimStage.APPROACHING if before_grasp else partition.ClaimStage.HOLDING
            )
            robots = runner.plan.robots
        elif runner.pending is not None:
            stage, robots = partition.ClaimStage.NEGOTIATING, runner.pending.robots
        return partition.TaskClaim(
            runner.task_id,
            runner.spec.priority,
            runner.record.created_at,
            runner.deadline_at,
            stage,
            tuple(robots),
        )

    def _preempt(self, out: Actions, victim: TaskRunner, reason: str, now: float) -> None:
        """``victim`` gives its robots back (they hold where they are) and is pending again,
        as if just submitted; its event says for whom."""
        tid = victim.task_id
        log.info("task %s: %s", tid, reason)
        self._stop_robots(out, victim, now)
        victim.pending = None
        victim.stage = TaskStage.FINISHED  # this runner is done with; a fresh one waits
        self.store.record_phase(tid, Phase.PENDING, now, reason)
        # A team changed: counted by the fleet's figures (comanip demo --world fleet).
        data = {"repartition": 1.0}
        self._event(out, victim, EventKind.PREEMPTED, now, Phase.PENDING.value, reason, data)
        self.runners[tid] = fresh = self._runner(self.store.get(tid), victim.spec, now)
        fresh.preempted = True

    def _wait(self, out: Actions, runner: TaskRunner, why: str, now: float) -> None:
        """The task waits for free robots; a change of why is an event."""
        if why != runner.waiting:
            data = {} if runner.alone_s is None else {"alone_makespan_s": runner.alone_s}
            self._event(out, runner, EventKind.WAITING, now, Phase.PENDING.value, why, data)
        if not runner.waiting:
            runner.seen_at = now
        runner.waiting = why

    def _capable(self, spec: TaskSpec, exclude: set[str], busy_too: bool = False) -> list[str]:
        """The arm robots up that ``spec`` may use, not in ``exclude`` nor (unless
        ``busy_too``) in a task's team."""
        busy = set() if busy_too else self._busy()
        return sorted(
            r
            for r, e in self.robots.items()
            if e.alive
            and e.state is not None
            and e.state.variant == Variant.ARM
            and e.state.mode != RobotMode.FAULT
            and r not in busy
            and r not in exclude
            and (not spec.robots or r in spec.robots)
        )

    def _observations(self, runner: TaskRunner, now: float) -> Observations:
        assert runner.plan is not None
        robs: dict[str, RobotObservation] = {}
        lost: set[str] = set()
        for rid in runner.plan.robots:
            e = self.robots.get(rid)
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
                position_sigma_m=ee_position_sigma_m(st, model),
                lift_load_n=float(st.ee_load_n[2]) if st.ee_load_n.size == 3 else None,
                push_load_n=(
                    float(np.hypot(st.ee_load_n[0], st.ee_load_n[1]))
                    if st.ee_load_n.size == 3
                    else None
                ),
            )
        est = self.object_estimate(runner.spec.object_id)
        phase = runner.state.phase if runner.state is not None else None
        if est is not None and phase in (Phase.LIFT, Phase.PLACE) and not self.s.oracle:
            # A 16-beam lidar places a box's top and bottom edges only to a beam spacing (7 cm
            # at 2 m): the height of a held box comes from the grippers holding it (contact).
            est = None
        if (
            est is not None
            and runner.state is not None
            and phase in (Phase.APPROACH, Phase.PRE_GRASP)
        ):
            # Before the grasp the box stands still: take small corrections from confident
            # estimates, not jumps (a robot's arm near the box can pull a view off it).
            moved = float(np.linalg.norm(est[0][:2, 3] - runner.state.T_world_obj[:2, 3]))
            if (
                est.quality < self.s.perception_min_quality
                or moved > self.s.approach_max_correction_m
            ):
                est = None
        heard = max(
            [self.sim_time if self.sim_time is not None else -math.inf]
            + [e.state.stamp for e in self.robots.values() if e.state is not None]
        )
        return Observations(
            now=now,
            robots=robs,
            object_pose=est.T_world_obj if est else None,
            object_stamp=est.stamp if est else -math.inf,
            lost=frozenset(lost),
            heard_s=heard if math.isfinite(heard) else None,
        )

    def _turn_differential_stances(
        self,
        runner: TaskRunner,
        replies: Mapping[str, BidReply],
        pending: PendingBids,
        team: TeamAssignment,
        T_obj: np.ndarray,
        goal: np.ndarray,
        path: SE2Path | None,
    ) -> dict[str, list[float]]:
        """A differential carrier's stance heads along its carry (:func:`differential_stance`):
        the stances it turned, as they were."""
        box_start = (float(T_obj[0, 3]), float(T_obj[1, 3]), math.atan2(T_obj[1, 0], T_obj[0, 0]))
        # The box's way at the start: towards its goal, or along its planned path (whose yaw,
        # unwrapped from the start's, turns the way the box does).
        toward = [float(v) for v in goal]
        toward[2] = box_start[2] + wrap_angle(toward[2] - box_start[2])
        if path is not None and len(path.poses) > 1:
            p = path.poses
            along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p[:, :2], axis=0).T))])
            k = min(int(np.searchsorted(along, FIRST_LEG_M)), len(p) - 1)
            toward = [float(p[k, 0]), float(p[k, 1]), box_start[2] + float(p[k, 2] - p[0, 2])]
        unturned: dict[str, list[float]] = {}
        for g, rid in enumerate(team.robots):
            e = self.robots.get(rid)
            model = self._model(rid, Variant.ARM)
            if e is None or e.state is None or not is_differential(e.state) or model is None:
                continue
            assert isinstance(model, RobotModel)
            q = replies[rid].q[pending.index.index((team.candidate, g))]
            limits = (float(model.limits.lower[3]), float(model.limits.upper[3]))
            mount = model.description.mount.xyz
            bid = runner.base_targets[rid]
            runner.base_targets[rid], turn = differential_stance(
                bid, float(q[3]), limits, mount, box_start, toward
            )
            if turn:
                unturned[rid] = bid
                log.info(
                    "task %s: %s's stance turned %.2f rad to head along the carry (differential; "
                    "the box from %s towards %s)",
                    runner.task_id,
                    rid,
                    turn,
                    [round(v, 2) for v in box_start],
                    [round(v, 2) for v in toward],
                )
        return unturned

    def _model(self, rid: str, variant: str) -> ForwardKinematics | None:
        if variant != Variant.ARM:
            return None
        if rid not in self.models:
            self.models[rid] = load_robot("dingo_gen3lite", mount=self.s.mounts.get(rid))
        return self.models[rid]

    # --- negotiation -----------------------------------------------------------------------
    def _ask_bids(
        self,
        out: Actions,
        runner: TaskRunner,
        pending: PendingBids,
        poses: np.ndarray,
        T_obj: np.ndarray,
        size: np.ndarray,
    ) -> None:
        """Ask ``pending.robots`` for their bids on ``poses`` (C, 7) at the box ``T_obj``
        (4, 4) of ``size`` (3,) [m]; the runner waits for them."""
        runner.pending = pending
        press, least = self._press_need(runner.spec.strategy)
        req = BidRequest(
            request_id=pending.request_id,
            poses=poses,
            object_position=T_obj[:3, 3].copy(),
            object_yaw=math.atan2(T_obj[1, 0], T_obj[0, 0]),
            object_size=size,
            stamp=max(pending.asked_at, 0.0),
            press_force_n=press,
            press_min_force_n=least,
            staging_offset_m=self.phase_cfg.staging_offset_m,
        )
        out.bids.append(RequestBids(pending.robots, req))

    def _press_need(self, strategy: str) -> tuple[float, float]:
        """What a bid's stance must let its arm press with [N]: a flat grasp's squeeze and the
        least the grasp accepts; a pinch presses nothing along the tool."""
        if strategy != "flat":
            return 0.0, 0.0
        return self.phase_cfg.squeeze_force_n, self.phase_cfg.squeeze_min_force_n

    def _ask_team_bids(
        self,
        out: Actions,
        runner: TaskRunner,
        now: float,
        est: ObjectEstimate,
        robots: Sequence[str],
        round_id: str,
    ) -> None:
        need = team_size(runner.spec.strategy)
        if len(robots) < need:
            raise ComanipError(
                f"too few capable robots: need {need} free arm robot{'s' if need > 1 else ''}, "
                f"have {robots}"
            )
        candidates = plan_grasps(est.size, runner.spec.strategy)
        if not candidates:
            raise NoGraspFitsError(
                f"its object as perceived now ({np.round(est.size, 3).tolist()} m) fits no "
                f"{runner.spec.strategy} grasp"
            )
        poses, index = bid_poses(candidates, est.T_world_obj, "pregrasp")
        req_id = f"{runner.task_id}-{int(now * 1000) % 10**9}"
        pending = PendingBids(
            req_id,
            BidPurpose.TEAM,
            tuple(robots),
            now,
            est,
            list(candidates),
            list(index),
            round_id=round_id,
        )
        self._ask_bids(out, runner, pending, poses, est.T_world_obj, est.size)

    def _without_unplaceable(
        self,
        E: np.ndarray,
        pending: PendingBids,
        replies: dict[str, BidReply],
        robots: list[str],
        goals: Sequence[np.ndarray],
    ) -> np.ndarray:
        """The ETA matrix without the grasp candidates whose team (the box and a base at each
        grasp's bid stance) would not fit at the goal on the site map (set down any of the
        ways ``goals`` that are the same box there), when another candidate would: a box the x
        faces' team cannot set down between two shelves may fit with the y faces'. With no
        candidate that fits, the matrix is left as it is and the team's path refuses the goal
        with its reason."""
        assert pending.estimate is not None and self.site_map is not None
        T_obj, size = pending.estimate[0], pending.estimate[1]
        box = (float(T_obj[0, 3]), float(T_obj[1, 3]), math.atan2(T_obj[1, 0], T_obj[0, 0]))
        fits: dict[int, bool] = {}
        for c in {ci for ci, _ in pending.index}:
            bases: dict[str, list[float]] = {}
            for k, (ci, g) in enumerate(pending.index):
                if ci != c:
                    continue
                feasible = np.flatnonzero(np.isfinite(E[:, k]))
                if len(feasible):
                    bases[f"grasp{g}"] = [float(v) for v in replies[robots[feasible[0]]].q[k][:3]]
            if len(bases) < len(pending.candidates[c].grasps):
                continue  # not every grasp has a robot: the assignment leaves it out anyway
            fp = team_footprint(box, size, bases)
            checker = FootprintChecker(self.site_map, fp, self.planning.sample_spacing_m)
            fits[c] = any(
                checker.clear([float(v) for v in g], self.planning.margin_m) for g in goals
            )
        if not any(fits.values()) or all(fits.values()):
            return E
        out = E.copy()
        for k, (ci, _g) in enumerate(pending.index):
            if not fits.get(ci, True):
                out[:, k] = np.inf
        dropped = [pending.candidates[c].name for c, ok in sorted(fits.items()) if not ok]
        log.info("%s left out for the goal %s: their team does not fit there", dropped, goals[0])
        return out

    def _with_detours(
        self,
        E: np.ndarray,
        pending: PendingBids,
        replies: dict[str, BidReply],
        robots: list[str],
    ) -> tuple[np.ndarray, dict[str, str]]:
        """The ETA matrix with each robot's way to each stance it bid for planned on the site
        map (round the box and the robots of no team standing still): a bid's ETA is for the
        straight way, so the way round adds what it takes longer at the transit's speed, and a
        stance the robot cannot get to is no bid (a robot whose footprint overlaps something
        where it stands keeps its bids as they are: it may yet back out). A robot that must go
        round the box to the far face then loses it to one already on that side. With it, for
        each robot that lost a bid so, the first reason."""
        assert pending.estimate is not None and self.site_map is not None
        T_obj, size = pending.estimate[0], pending.estimate[1]
        box = Blocker(
            "the box",
            (float(T_obj[0, 3]), float(T_obj[1, 3]), math.atan2(T_obj[1, 0], T_obj[0, 0])),
            (float(size[0]) / 2, float(size[1]) / 2),
        )
        site = with_blockers(self.site_map, [box, *self._parked_robots(set(robots))])
        cfg = self.phase_cfg
        speed, turn = cfg.transit_speed_m_s, cfg.transit_yaw_rate_rad_s
        out = E.copy()
        unreachable: dict[str, str] = {}
        for i, rid in enumerate(robots):
            e = self.robots.get(rid)
            if e is None or e.state is None:
                continue
            start = np.asarray(e.state.q[:3], float)
            for k in np.flatnonzero(np.isfinite(E[i])):
                goal = np.asarray(replies[rid].q[k][:3], float)
                try:
                    tp = self._transit(rid, start, goal, site_map=site)
                except UnreachableGoalError as exc:
                    if exc.failure.reason == PlanFailureReason.START_IN_COLLISION:
                        break  # pressed against something where it stands: its bids as they are
                    log.info("%s's bid on %s dropped: %s", rid, pending.index[k], exc)
                    unreachable.setdefault(rid, str(exc))
                    out[i, k] = np.inf
                    continue
                if not tp.straight:
                    straight = np.array([start, goal])
                    extra = path_duration_s(tp.poses, speed, turn) - path_duration_s(
                        straight, speed, turn
                    )
                    out[i, k] += max(0.0, extra)
        return out, unreachable

    def _team_bids(
        self, runner: TaskRunner, pending: PendingBids, replies: dict[str, BidReply]
    ) -> TeamBids:
        """A task's bids as the assignment takes them: the ETA matrix with each robot's way
        round the site's obstacles, without the candidates whose team would not fit at the
        goal, and the ways to set the box down there."""
        assert pending.estimate is not None
        T_obj, size, _, _ = pending.estimate
        robots = list(pending.robots)
        E = eta_from_bids(robots, replies, len(pending.index))
        box_yaw = math.atan2(T_obj[1, 0], T_obj[0, 0])
        # A box set down turned by half a turn (a square one: a quarter) is the same box in the
        # same place: of the ways to set it down, the team turns the least (on a site, the one
        # whose path is quickest, among those its team fits at).
        square = abs(float(size[0]) - float(size[1])) < SQUARE_SIDES_M
        goals = symmetric_goals(runner.spec.goal, box_yaw, math.pi / 2 if square else math.pi)
        if self.site_map is not None:
            E, unreachable = self._with_detours(E, pending, replies, robots)
            E = self._without_unplaceable(E, pending, replies, robots, goals)
        else:
            unreachable = {}
        reasons = "; ".join(
            f"{r}: {', '.join(sorted(set(replies[r].reasons)) or ['ok'])}" for r in replies
        )
        reasons += "".join(f"; {why}" for why in unreachable.values())
        return TeamBids(E, list(goals), reasons)

    @staticmethod
    def _why_no_team(why: str, tb: TeamBids) -> str:
        return f"no feasible assignment ({why}); bids: {tb.reasons or 'none answered'}"

    def _uncrossed(
        self,
        team: TeamAssignment,
        pending: PendingBids,
        replies: dict[str, BidReply],
        tb: TeamBids,
    ) -> TeamAssignment:
        """The team with its two robots swapped between the grasps when their ways to their
        stances cross (coordinator.assignment.uncrossed): the same robots, the same task."""
        if len(team.robots) != 2:
            return team
        starts = {
            r: e.state.q[:2]
            for r in team.robots
            if (e := self.robots.get(r)) is not None and e.state is not None
        }
        if len(starts) != 2:
            return team
        eta: dict[tuple[str, int], float] = {}
        stances: dict[tuple[str, int], np.ndarray] = {}
        for rid in team.robots:
            row = pending.robots.index(rid)
            for g in (0, 1):
                col = pending.index.index((team.candidate, g))
                eta[(rid, g)] = float(tb.eta[row, col])
                if np.isfinite(eta[(rid, g)]):
                    stances[(rid, g)] = np.asarray(replies[rid].q[col][:2], float)
        if len(stances) < 4:
            return team
        out = uncrossed(team, eta, starts, stances)
        if out is not team:
            log.info(
                "task %s: %s and %s take each other's grasps: their ways there crossed",
                team.task_id,
                *team.robots,
            )
        return out

    def _assign(
        self,
        out: Actions,
        runner: TaskRunner,
        pending: PendingBids,
        replies: dict[str, BidReply],
        tb: TeamBids,
        team: TeamAssignment,
        now: float,
    ) -> None:
        """Start the phase machine with the team the round gave the task. The schedule starts
        when the bids were asked for (``pending.asked_at``), as the robots' ETAs do."""
        assert pending.estimate is not None
        t0 = pending.asked_at
        T_obj, size, quality, _ = pending.estimate
        spec, tid, goals = runner.spec, runner.task_id, tb.goals
        runner.waiting = ""
        cand = pending.candidates[team.candidate]
        for g, rid in enumerate(team.robots):
            col = pending.index.index((team.candidate, g))
            runner.base_targets[rid] = [float(v) for v in replies[rid].q[col][:3]]
        others = {
            r: e.state
            for r, e in self.robots.items()
            if r not in team.robots and e.alive and e.state is not None
        }
        path = None
        if self.site_map is not None:
            # Refused before any goal leaves: the team's footprint must reach the goal.
            box_start = (
                float(T_obj[0, 3]),
                float(T_obj[1, 3]),
                math.atan2(T_obj[1, 0], T_obj[0, 0]),
            )
            bases = {r: runner.base_targets[r] for r in team.robots}
            path, goal = self._team_path(box_start, goals, size, bases)
        else:
            goal = goals[0]
        unturned = self._turn_differential_stances(
            runner, replies, pending, team, T_obj, goal, path
        )
        check_goal_clear(
            goal, team.robots, T_obj, size, runner.base_targets, others, self.s.goal_clearance_m
        )
        # Chosen when the object was perceived (_choose_team).
        assert spec.strategy != "auto"
        plan = CarryPlan(
            tid,
            cast(Strategy, spec.strategy),
            tuple(team.robots),
            tuple(cand.grasps),
            T_obj,
            goal,
            # A straight carry is clear of the site's obstacles: it keeps its own trajectory.
            carry_path=path.poses if path is not None and not path.straight else None,
        )
        # Refused before any goal leaves too: each robot's base must reach its staging pose.
        transits = self._plan_transits(
            plan, runner.base_targets, [float(v) for v in size], unturned
        )
        # A straight transit is clear: that robot's approach is the straight one it always was.
        detours = {r: p for r, p in transits.items() if not p.straight}
        runner.candidate = team.candidate
        runner.size = (float(size[0]), float(size[1]), float(size[2]))
        runner.plan = replace(plan, transit_paths={r: p.poses for r, p in detours.items()})
        etas = dict(zip(team.robots, team.eta_s, strict=True))
        cfg = self.phase_cfg
        for rid, tp in detours.items():
            # The bid's ETA is for the straight way; the way round takes its own time, from
            # when the goals leave.
            along = path_duration_s(tp.poses, cfg.transit_speed_m_s, cfg.transit_yaw_rate_rad_s)
            etas[rid] = max(float(etas[rid]), now - t0 + along)
        runner.schedule, ev = commit_schedule(tid, etas, t0, self.sched_cfg)
        self._save_plan(runner, t0)
        data: dict[str, float] = {
            "makespan_s": max(team.eta_s),
            "arrive_at": runner.schedule.arrive_at,
            "perception_quality": quality,
        }
        if runner.alone_s is not None:
            data["alone_makespan_s"] = runner.alone_s
        if path is not None:
            data.update(path_length_m=path.length_m, plan_ms=path.plan_ms)
        for rid, tp in transits.items():
            # Each transit's length, planning time and end: the base's pose at its staging pose.
            data[f"{rid}_transit_m"] = tp.length_m
            data[f"{rid}_transit_ms"] = tp.plan_ms
            data[f"{rid}_transit_straight"] = float(tp.straight)
            for axis, v in zip(("x", "y", "yaw"), tp.poses[-1], strict=True):
                data[f"{rid}_staging_base_{axis}"] = float(v)
        for rid, wg in zip(team.robots, cand.in_world(T_obj), strict=True):
            data[f"{rid}_grasp_x"] = float(wg.contact_world[0])
            data[f"{rid}_grasp_y"] = float(wg.contact_world[1])
        detail = f"{cand.name}: " + ", ".join(
            f"{r} -> {g.name} (ETA {e:.1f} s)"
            for r, g, e in zip(team.robots, cand.grasps, team.eta_s, strict=True)
        )
        self._event(out, runner, EventKind.ASSIGNED, now, "approach", detail, data)
        data = {"arrive_at": ev.new_arrive_at, "revision": ev.revision}
        self._event(out, runner, EventKind.REPLAN, now, "approach", ev.reason, data)
        res = phases.start_task(runner.plan, t0, runner.schedule.arrive_at, self.phase_cfg)
        runner.stage = TaskStage.RUN
        self._apply(out, runner, res, now)

    def _team_path(
        self,
        box_start: tuple[float, float, float],
        goals: Sequence[np.ndarray],
        size: np.ndarray,
        bases: Mapping[str, Sequence[float]],
    ) -> tuple[SE2Path, np.ndarray]:
        """The team's path to the quickest of the ``goals`` it can reach (the ways the box can
        be set down there) and that goal; UnreachableGoalError, the first goal's reason, without
        one."""
        assert self.site_map is not None
        found: list[tuple[float, SE2Path, np.ndarray]] = []
        first: UnreachableGoalError | None = None
        lim = self.phase_cfg.carry_limits
        for goal in goals:
            try:
                path = require_team_path(self.site_map, box_start, goal, size, bases, self.planning)
            except UnreachableGoalError as exc:
                first = first or exc
                continue
            took = path_duration_s(path.poses, lim.carry_speed_m_s, lim.carry_yaw_rate_rad_s)
            found.append((took, path, goal))
        if not found:
            assert first is not None
            raise first
        _, path, goal = min(found, key=lambda f: f[0])
        return path, goal

    def _approach_base(
        self, runner: TaskRunner, plan: CarryPlan, T_world_obj: np.ndarray, rid: str
    ) -> np.ndarray | None:
        """Where ``rid``'s base stands at the end of its approach: the stance of its bid to its
        pre-grasp of the box at ``T_world_obj`` (None without a bid)."""
        tool = T_world_obj @ plan.grasp_of(rid).T_obj_pregrasp
        return stance(plan, runner.base_targets, rid, tool)

    def _transit_blockers(self, plan: CarryPlan, size: Sequence[float]) -> list[Blocker]:
        """What a robot's transit goes round besides the site map's obstacles: the task's box
        where it stands, the other tasks' robots and objects standing still, and the robots of
        no team (the sensor robots watching) where they stand; not the robot's partners, which
        move."""
        T = plan.T_world_obj
        box = Blocker(
            "the box",
            (float(T[0, 3]), float(T[1, 3]), math.atan2(T[1, 0], T[0, 0])),
            (float(size[0]) / 2, float(size[1]) / 2),
        )
        return [box, *self._parked_robots(set(plan.robots))]

    def _parked_robots(self, exclude: set[str]) -> list[Blocker]:
        """Every robot in view but ``exclude`` whose base is slower than ``parked_speed_m_s``,
        as its footprint where it stands."""
        out = []
        for rid, e in self.robots.items():
            st = e.state
            if rid in exclude or not e.alive or st is None:
                continue
            if float(np.linalg.norm(st.base_twist[:2])) > self.s.parked_speed_m_s:
                continue
            x, y, yaw = (float(v) for v in st.q[:3])
            out.append(Blocker(rid, (x, y, yaw), FOOTPRINT_HALF_M))
        return out

    def _transit(
        self,
        rid: str,
        start: np.ndarray,
        goal: np.ndarray,
        blockers: Sequence[Blocker] = (),
        site_map: SiteMap | None = None,
    ) -> SE2Path:
        """``rid``'s base path from ``start`` to ``goal`` on the site map (or ``site_map``, one
        with its blockers drawn in already) with ``blockers`` drawn in, its footprint kept the
        planning margin from them and the static obstacles; UnreachableGoalError without one."""
        assert self.site_map is not None
        site = site_map or self.site_map
        site = with_blockers(site, blockers) if blockers else site
        res = plan_transit(site, start, goal, self.transit_planning)
        if isinstance(res, PlanningFailure):
            where = [round(float(v), 3) for v in goal]
            raise UnreachableGoalError(
                res,
                f"robot {rid}'s staging pose (base at {where}) cannot be reached ({res.reason})",
            )
        return res

    def _plan_transits(
        self,
        plan: CarryPlan,
        base_targets: dict[str, list[float]],
        size: Sequence[float],
        unturned: Mapping[str, list[float]] | None = None,
    ) -> dict[str, SE2Path]:
        """Each robot's transit from where it stands to its base's pose at its staging pose,
        round the box of ``size`` and the robots standing still (without a map, or for a robot
        not in view or without a bid: none). A differential carrier whose turned stance
        (``unturned``: its stance before the turn) cannot be reached goes back to its bid's."""
        if self.site_map is None:
            return {}
        blockers = self._transit_blockers(plan, size)
        out: dict[str, SE2Path] = {}
        for rid in plan.robots:
            e = self.robots.get(rid)
            goal = stance(
                plan, base_targets, rid, plan.T_world_obj @ plan.grasp_of(rid).T_obj_pregrasp
            )
            if e is None or e.state is None or goal is None:
                continue
            start = np.asarray(e.state.q[:3], float)
            waiting = self._partner_stances(plan, base_targets, rid)
            try:
                out[rid] = self._staging_transit(rid, start, goal, blockers, waiting)
            except UnreachableGoalError as exc:
                if not unturned or rid not in unturned:
                    raise
                log.info("task %s: %s; its stance turned back", plan.task_id, exc)
                base_targets[rid] = unturned[rid]
                T_pre = plan.T_world_obj @ plan.grasp_of(rid).T_obj_pregrasp
                goal = stance(plan, base_targets, rid, T_pre)
                assert goal is not None
                out[rid] = self._staging_transit(rid, start, goal, blockers, waiting)
        return out

    def _staging_transit(
        self,
        rid: str,
        start: np.ndarray,
        goal: np.ndarray,
        blockers: Sequence[Blocker],
        waiting: Sequence[Blocker],
    ) -> SE2Path:
        """``rid``'s transit to its staging pose, off where its partners will wait if it can."""
        try:
            return self._transit(rid, start, goal, [*blockers, *waiting])
        except UnreachableGoalError:
            # No way that keeps off where the partners will wait: the straight rule of the
            # MPC's moving obstacles keeps them apart instead.
            return self._transit(rid, start, goal, blockers)

    def _partner_stances(
        self, plan: CarryPlan, base_targets: Mapping[str, list[float]], rid: str
    ) -> list[Blocker]:
        """The footprints of ``rid``'s partners at their staging stances: where each stands
        still waiting for the team, so ``rid``'s way round the box should not cross them."""
        out = []
        for r in plan.robots:
            T_pre = plan.T_world_obj @ plan.grasp_of(r).T_obj_pregrasp
            at = None if r == rid else stance(plan, base_targets, r, T_pre)
            if at is not None:
                pose = (float(at[0]), float(at[1]), float(at[2]))
                out.append(Blocker(f"{r}'s stance", pose, FOOTPRINT_HALF_M))
        return out

    def _arrived_partners(self, runner: TaskRunner, rid: str) -> list[Blocker]:
        """``rid``'s partners standing still within ``stance_reached_m`` of their staging
        stances, as their footprints where they stand: they wait there for ``rid``, which must
        go round them (a partner still on its way moves out of the way by itself)."""
        plan = runner.plan
        assert plan is not None
        out = []
        for r in plan.robots:
            e = self.robots.get(r)
            if r == rid or e is None or not e.alive or e.state is None:
                continue
            st = e.state
            at = self._approach_base(runner, plan, plan.T_world_obj, r)
            if at is None or float(np.linalg.norm(st.base_twist[:2])) > self.s.parked_speed_m_s:
                continue
            x, y, yaw = (float(v) for v in st.q[:3])
            if math.hypot(x - float(at[0]), y - float(at[1])) <= self.s.stance_reached_m:
                out.append(Blocker(r, (x, y, yaw), FOOTPRINT_HALF_M))
        return out

    def _restore(self, out: Actions, runner: TaskRunner, now: float) -> None:
        """A task resumed from the store once its robots are back in view."""
        assert runner.plan is not None and runner.resume_phase is not None
        obs = self._observations(runner, now)
        if len(obs.robots) < len(runner.plan.robots):
            if now - runner.stage_since > self.s.lost_grace_s:
                missing = sorted(set(runner.plan.robots) - set(obs.robots))
                raise ComanipError(f"cannot resume after a restart: robots {missing} not seen")
            return
        res = phases.restore(runner.plan, runner.resume_phase, now, now + 1.0, obs, self.phase_cfg)
        runner.stage = TaskStage.RUN
        self._apply(out, runner, res, now)

    # --- holds -----------------------------------------------------------------------------
    def _handle_hold(self, out: Actions, runner: TaskRunner, obs: Observations, now: float) -> None:
        """A held task: resume it when its robots are well, or (before the grasp) replace a
        lost robot by a spare; fail it when nobody comes back within ``lost_grace_s``."""
        assert runner.plan is not None and runner.state is not None
        st = runner.state
        held_from = st.held_from or Phase.APPROACH
        bad = [
            r
            for r in runner.plan.robots
            if r in obs.lost or (r in obs.robots and obs.robots[r].mode == RobotMode.FAULT)
        ]
        cause = hold_cause(runner.plan.robots, obs)
        if cause and cause != runner.hold_cause:
            # The cause of a hold can change under it (a robot in a passing fault is then
            # killed): say so, or the operator keeps reading the first reason.
            if runner.hold_cause is not None:
                detail = f"{cause} (was: {runner.hold_cause})"
                self._event(out, runner, EventKind.HELD, now, Phase.HELD.value, detail)
            runner.hold_cause = cause
        if not bad and len(obs.robots) == len(runner.plan.robots):
            runner.pending = None  # a spare's bids are not needed any more
            arrive = (
                max(runner.schedule.arrive_at, now + 1.0)
                if runner.schedule is not None
                else now + 2.0
            )
            res = phases.resume_hold(runner.plan, st, now, arrive, "robots back", self.phase_cfg)
            self._apply(out, runner, res, now)
            return
        expired = now - st.entered_at > self.s.lost_grace_s
        if held_from in KEEP_TEAM_PHASES:
            # The box is in the partners' hands: no new robot can take over mid-grasp. The
            # partners hold; the lost robot has lost_grace_s to come back.
            if expired:
                self._fail(
                    out,
                    runner,
                    f"robots {bad} did not come back within "
                    f"{self.s.lost_grace_s:.0f} s while the box was held",
                    now,
                )
            return
        # Before the grasp: a robot in fault may recover (its watchdog clears when the cause
        # does): wait for it up to lost_grace_s. A robot whose liveliness is gone is replaced by
        # a spare, or the task fails.
        lost_ids = [r for r in runner.plan.robots if r in obs.lost or r not in obs.robots]
        if not lost_ids:
            if expired:
                why = f"robots {bad} stayed in fault for {self.s.lost_grace_s:.0f} s"
                self._fail(out, runner, why, now)
            return
        if runner.pending is not None:
            return  # the spares' bids are on their way
        lost = lost_ids[0]
        spares = self._capable(runner.spec, set(runner.plan.robots))
        if not spares and self._take_robots(out, runner, 1, [], now):
            # A less urgent task that had not grasped its box gave its robots back.
            spares = self._capable(runner.spec, set(runner.plan.robots))
        if not spares:
            # Nobody can take over: the partners hold and the lost robot has lost_grace_s to
            # come back (a partition heals, a crashed agent is restarted), as when the box is held.
            if expired:
                self._fail(
                    out,
                    runner,
                    f"robot {lost} lost and no spare capable robot; it did not "
                    f"come back within {self.s.lost_grace_s:.0f} s",
                    now,
                )
            return
        T_pre = st.T_world_obj @ runner.plan.grasp_of(lost).T_obj_pregrasp
        pose = np.concatenate([T_pre[:3, 3], matrix_to_quat(T_pre[:3, :3])])[None, :]
        self._bid_seq += 1
        req_id = f"{runner.task_id}-spare-{self._bid_seq}"
        pending = PendingBids(req_id, BidPurpose.SPARE, tuple(spares), now, lost=lost)
        self._ask_bids(out, runner, pending, pose, st.T_world_obj, np.array(runner.size))

    def _replace(
        self,
        out: Actions,
        runner: TaskRunner,
        pending: PendingBids,
        replies: dict[str, BidReply],
        now: float,
    ) -> None:
        """The spares' bids for a lost robot's grasp: the quickest feasible one replaces it."""
        st = runner.state
        if (
            runner.stage != TaskStage.RUN
            or runner.plan is None
            or st is None
            or st.phase != Phase.HELD
            or pending.lost not in runner.plan.robots
        ):
            return
        best = min(
            ((float(r.eta_s[0]), rid) for rid, r in replies.items() if bool(r.feasible[0])),
            default=None,
        )
        lost = pending.lost
        if best is None:
            self._fail(out, runner, f"robot {lost} lost; no spare can reach its grasp", now)
            return
        eta, spare = best
        assert runner.schedule is not None
        t0 = pending.asked_at  # the spare's ETA runs from its bid
        runner.schedule, ev = replace_robot(runner.schedule, lost, spare, eta, t0, self.sched_cfg)
        runner.plan = runner.plan.with_robot(lost, spare)
        self._save_plan(runner, t0)
        data = {"arrive_at": ev.new_arrive_at, "repartition": 1.0}
        self._event(out, runner, EventKind.REPLAN, now, "held", ev.reason, data)
        why = f"{spare} replaces {lost}"
        res = phases.resume_hold(
            runner.plan, st, t0, runner.schedule.arrive_at, why, self.phase_cfg
        )
        self._apply(out, runner, res, now)

    def _fail(self, out: Actions, runner: TaskRunner, reason: str, now: float) -> None:
        assert runner.plan is not None and runner.state is not None
        res = phases.fail(runner.plan, runner.state, now, reason, self.phase_cfg)
        self._apply(out, runner, res, now)

    # --- results ---------------------------------------------------------------------------
    def _apply(self, out: Actions, runner: TaskRunner, res: phases.StepResult, now: float) -> None:
        """Take a phase step's result: store and publish its transitions, send its goals."""
        runner.state = res.state
        kinds = {
            Phase.HELD: EventKind.HELD,
            Phase.FAILED: EventKind.FAILED,
            Phase.DONE: EventKind.DONE,
        }
        for tr in res.transitions:
            self.store.record_phase(runner.task_id, tr.to_phase, tr.stamp, tr.reason)
            kind = kinds.get(tr.to_phase, EventKind.PHASE)
            if tr.from_phase == Phase.HELD:
                runner.hold_cause = None
                if tr.to_phase not in phases.TERMINAL:
                    kind = EventKind.RESUMED
            if tr.from_phase == Phase.PRE_GRASP and tr.to_phase == Phase.GRASP:
                self._note_arrivals(out, runner, None, tr.stamp, at_grasp=True)
            self._event(out, runner, kind, now, tr.to_phase.value, tr.reason, {})
            if tr.to_phase in phases.TERMINAL:
                runner.stage = TaskStage.FINISHED
                self.runners.pop(runner.task_id, None)
        if res.goals:
            self._send_goals(out, runner, res.goals, now)

    def _finish(
        self, out: Actions, runner: TaskRunner, status: TaskStatus, reason: str, now: float
    ) -> None:
        tid = runner.task_id
        if status == TaskStatus.CANCELLED:
            self.store.cancel(tid, now, reason)
        else:
            end = Phase.FAILED if status == TaskStatus.FAILED else Phase.DONE
            self.store.record_phase(tid, end, now, reason)
        runner.stage = TaskStage.FINISHED
        runner.pending = None
        kind = EventKind(status.value)
        phase = status.value if status != TaskStatus.CANCELLED else ""
        self._event(out, runner, kind, now, phase, reason)
        self.runners.pop(tid, None)

    def _stop_robots(self, out: Actions, runner: TaskRunner, now: float) -> None:
        if runner.plan is None:
            return
        stamp = max(now, 0.0)
        goal_id = f"{runner.task_id}-hold-{int(stamp * 1000)}"
        goals = {
            r: Goal(goal_id=goal_id, kind=GoalKind.HOLD, stamp=stamp) for r in runner.plan.robots
        }
        self._send_goals(out, runner, goals, now)

    def _event(
        self,
        out: Actions,
        runner: TaskRunner,
        kind: EventKind,
        now: float,
        phase: str = "",
        detail: str = "",
        data: Mapping[str, float] | None = None,
        resync: bool = False,
    ) -> None:
        msg = TaskEvent(
            task_id=runner.task_id,
            kind=kind,
            phase=phase,
            detail=detail[:500],
            data={k: float(v) for k, v in (data or {}).items() if math.isfinite(float(v))},
            stamp=max(now, 0.0),
        )
        out.events.append(PublishEvent(msg, resync))

    def _send_goals(
        self, out: Actions, runner: TaskRunner, goals: Mapping[str, Goal], now: float
    ) -> None:
        """Each goal with what the agents need beside the phase's reference: the box to keep
        clear of, the partners at the box, and where the base stands."""
        update: dict[str, Any] = {"stamp": max(now, 0.0)}
        st, plan = runner.state, runner.plan
        # (A pinch's retreat starts with the fingers round the object: kept off it, they would
        # swing sideways rather than back out, and knock a small object over.)
        fingers_round = (
            st is not None
            and plan is not None
            and st.phase == Phase.RETREAT
            and plan.strategy == "pinch"
        )
        if (
            st is not None
            and st.phase in AVOID_BOX_PHASES
            and runner.size[0] > 0
            and not fingers_round
        ):
            # Getting to and away from the box: the agents' MPCs keep their bodies and arms off
            # it (the grasp itself and the held phases touch it on purpose).
            T = st.T_world_obj
            yaw = math.atan2(T[1, 0], T[0, 0])
            update["avoid_boxes"] = np.array([[T[0, 3], T[1, 3], T[2, 3], yaw, *runner.size]])
        holding = (
            st is not None
            and plan is not None
            and (
                st.phase in PARTNER_PHASES
                or (st.phase == Phase.HELD and st.held_from in PARTNER_PHASES)
            )
        )
        for rid, goal in goals.items():
            extra = dict(update)
            if holding and plan is not None:
                # At the box together: each keeps clear of the other's base, not of its arm.
                extra["partners"] = [r for r in plan.robots if r != rid]
            if 0.0 < goal.arrive_at < now:
                # A goal sent again after its synchronized arrival has passed (the box's
                # estimate moved the targets): as soon as possible, not at a time gone by.
                extra["arrive_at"] = 0.0
            if plan is not None and st is not None:
                extra.update(self._base_extra(runner, plan, st, rid, goal, now))
            goal = goal.model_copy(update=extra)
            runner.last_goals[rid] = goal
            out.goals.append(SendGoal(runner.task_id, rid, goal))

    def _base_extra(
        self,
        runner: TaskRunner,
        plan: CarryPlan,
        st: phases.PhaseState,
        rid: str,
        goal: Goal,
        now: float,
    ) -> dict[str, Any]:
        """Where the base stands for ``goal``: ``base_pose`` for the tool goals up to the grasp
        (and, on an approach round the site's obstacles, ``traj_times``/``traj_base`` along
        the robot's planned transit), ``traj_base`` along a carry's trajectory."""
        if st.phase in BASE_TARGET_PHASES and goal.kind == GoalKind.EE and goal.ee_pose.size == 7:
            # The base stands where the robot's own bid put it for its pre-grasp, clear of
            # the box and of its own arm, and comes along as the arm reaches in to grasp.
            if st.phase == Phase.APPROACH:
                # Short of the pre-grasp the base already stands where it will for it: the
                # last, synchronized stretch to the pre-grasp is the arm's alone, as quick
                # for a robot whose base is slow as for its partners.
                base = self._approach_base(runner, plan, st.T_world_obj, rid)
            else:
                base = stance(plan, runner.base_targets, rid, pose_from_xyzquat(goal.ee_pose))
            if base is not None:
                extra: dict[str, Any] = {"base_pose": base}
                if st.phase == Phase.APPROACH:
                    extra.update(self._transit_extra(runner, rid, goal, base, now))
                return extra
        if goal.kind == GoalKind.TRAJECTORY and goal.traj_poses.shape[0]:
            e = self.robots.get(rid)
            state = e.state if e is not None else None
            M = carried_offset(
                plan,
                runner.base_targets,
                runner.base_in_obj,
                rid,
                state,
                self._model(rid, Variant.ARM),
            )
            if M is not None:
                base = carried_base(goal, M)
                if state is not None and is_differential(state) and st.carry is not None:
                    # A base that cannot move sideways heads along its travel over the whole
                    # carry, which a window alone cannot tell.
                    cached = runner.steer_paths.get(rid)
                    if cached is None or cached[0] is not st.carry:
                        path = carried_base_path(st.carry, phases.held_grasp(plan, st, rid), M)
                        # The arm's first joint axis keeps to the stance's way as it turns.
                        arm = self._model(rid, Variant.ARM)
                        pivot = (
                            arm.description.mount.xyz[:2]
                            if isinstance(arm, RobotModel)
                            else (0.0, 0.0)
                        )
                        steering = PathSteering.along(path, pivot_xy=pivot)
                        cached = runner.steer_paths[rid] = (st.carry, steering)
                    base = cached[1].steer(base)
                return {"traj_base": base}
        return {}

    def _transit_extra(
        self, runner: TaskRunner, rid: str, goal: Goal, base: np.ndarray, now: float
    ) -> dict[str, Any]:
        """The approach goal's base path (``traj_times``, ``traj_base``, the ``arrive_at`` it
        ends at) along ``rid``'s planned transit to ``base``, or nothing: no map, or a transit
        whose straight motion is clear (the goal stays the straight one).

        A goal re-sent for the same arrival keeps its timing (only the end moves with the
        box's estimate). A new one (re-timed, resumed) starts from the robot's pose now, along
        the path from its pose nearest to the robot; a robot farther than TRANSIT_REPLAN_M from
        its path, or one that had none, is planned for again from where it is."""
        assert runner.plan is not None
        if self.site_map is None:
            return {}
        cfg = self.phase_cfg
        path = runner.plan.transit_paths.get(rid)
        timing = runner.transit_timing.get(rid)
        e = self.robots.get(rid)
        if timing is not None and abs(goal.arrive_at - timing.arrive_at) <= SAME_ARRIVAL_S:
            # The same arrival: a straight approach stays straight, a path keeps its timing.
            if path is None:
                return {}
            start, t0 = timing.start, timing.t0
        else:
            if e is None or e.state is None:
                return {}
            start = np.asarray(e.state.q[:3], float)
            t0 = now
            off = (
                math.inf
                if path is None
                else float(np.min(np.hypot(path[:, 0] - start[0], path[:, 1] - start[1])))
            )
            # The first goals follow the transit planned at the assignment; later ones plan
            # again when the robot has left its path (a straight one included).
            if rid in runner.transit_timing and off > TRANSIT_REPLAN_M:
                path = self._replan_transit(runner, rid, start, base, path, now)
            runner.transit_timing[rid] = TransitTiming(goal.arrive_at, t0, start)
            if path is None:
                return {}
        times, poses = timed_path(
            path,
            start,
            base,
            t0,
            cfg.transit_speed_m_s,
            cfg.transit_yaw_rate_rad_s,
            end_t=goal.arrive_at,
            dt_s=cfg.transit_dt_s,
        )
        if times[-1] <= now + 0.1:
            # The path is behind the robot (it waits at its staging pose for a partner): a
            # moved staging pose is a straight step.
            return {}
        return {"traj_times": times, "traj_base": poses, "arrive_at": float(times[-1])}

    def _replan_transit(
        self,
        runner: TaskRunner,
        rid: str,
        start: np.ndarray,
        base: np.ndarray,
        old: np.ndarray | None,
        now: float,
    ) -> np.ndarray | None:
        """A new transit for ``rid`` from ``start`` to ``base``, kept in the plan: its poses,
        or None when the straight motion is clear. Without a path from there the robot keeps
        ``old`` (its planned path, or the straight approach) and the failure is logged."""
        assert runner.plan is not None
        try:
            tp = self._transit(rid, start, base, self._transit_blockers(runner.plan, runner.size))
        except UnreachableGoalError as exc:
            log.warning("task %s: %s; %s keeps its approach", runner.task_id, exc, rid)
            return old
        paths = {r: p for r, p in runner.plan.transit_paths.items() if r != rid}
        if not tp.straight:
            paths[rid] = tp.poses
        runner.plan = replace(runner.plan, transit_paths=paths)
        self._save_plan(runner, now)
        log.info(
            "task %s: %s's transit planned again from (%.2f, %.2f): %s, %.2f m",
            runner.task_id,
            rid,
            start[0],
            start[1],
            "straight" if tp.straight else "round the obstacles",
            tp.length_m,
        )
        return None if tp.straight else tp.poses

    def _note_arrivals(
        self,
        out: Actions,
        runner: TaskRunner,
        obs: Observations | None,
        now: float,
        at_grasp: bool = False,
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
            if (
                rid in runner.arrivals
                or o is None
                or goal.kind != GoalKind.EE
                or goal.ee_pose.size != 7
            ):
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
                if r in runner.plan.robots and g.kind == GoalKind.EE
            ]
            if scheduled:
                data["arrive_at"] = max(scheduled)
            phase = runner.state.phase.value if runner.state else ""
            detail = "every robot at its pre-grasp"
            self._event(out, runner, EventKind.ARRIVED, now, phase, detail, data)

    def _progress(
        self,
        out: Actions,
        runner: TaskRunner,
        obs: Observations,
        metrics: Mapping[str, float],
        now: float,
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
            if g.kind == GoalKind.TRAJECTORY and g.traj_times.size:
                i = int(np.clip(np.searchsorted(g.traj_times, now), 0, len(g.traj_times) - 1))
                ref = g.traj_poses[i]
                data[f"ee_error_m_{rid}"] = float(np.linalg.norm(o.ee_pose[:3, 3] - ref[:3]))
            elif g.kind == GoalKind.EE and g.ee_pose.size:
                data[f"ee_error_m_{rid}"] = float(np.linalg.norm(o.ee_pose[:3, 3] - g.ee_pose[:3]))
        if runner.state.phase in phases.CARRYING and len(runner.plan.robots) >= 2:
            # While the box is off the floor (the squeeze before it closes the grasp in).
            a, b = runner.plan.robots[:2]
            if a in obs.robots and b in obs.robots:
                data["inter_grasp_m"] = inter_grasp_distance(
                    obs.robots[a].ee_pose, obs.robots[b].ee_pose
                )
        if obs.object_pose is not None:
            data["object_x"] = float(obs.object_pose[0, 3])
            data["object_y"] = float(obs.object_pose[1, 3])
            data["object_z"] = float(obs.object_pose[2, 3])
        phase = runner.state.phase.value
        self._event(out, runner, EventKind.PROGRESS, now, phase, "", data)
