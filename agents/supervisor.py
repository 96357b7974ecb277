"""The agent's supervisor (pure): what the robot is doing, and why.

It owns the mode, the goal in force and the gripper command carried from goal to goal, the one
goal-reached rule (:func:`agents.goals.goal_reached`), and the faults: a driver that went
silent, an MPC that fails or misses its deadline. The node (:mod:`agents.node`) feeds it driver
states, goals and MPC results under its lock, and acts on what it returns:

    sup.on_driver_state(st)              # each new driver state (a clock that went back resets)
    decision = sup.drive(st.stamp)       # hold or track: the control loop's command
    job = sup.mpc_job()                  # what the MPC thread does this cycle
    sup.on_plan(job.goal, plan, st, lag_s, solve_s)

The supervisor reads time only from its arguments and touches no transport and no threads, so
a unit test drives it with made-up states.

The mode follows from the faults and the goal: FAULT while a fault stands; else IDLE without a
goal, STOPPED after a stop, HOLDING once the goal is reached (a hold or a gripper goal is
reached when it is accepted), MOVING before.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from agents.control import ControlPlan, Drive, DriveDecision
from agents.driver import DriverState
from agents.goals import ActiveGoal, GoalRejectedError, check_goal, describe_goal, goal_reached
from agents.settings import AgentSettings
from common.messages import (
    Goal,
    GoalKind,
    GripperCommand,
    MessageError,
    RobotMode,
    check_stamp,
)
from common.robot import RobotModel

log = logging.getLogger("comanip.agent")
Array = NDArray[np.float64]

# The goals the MPC plans for; the others (hold, stop, gripper) keep the robot where it is.
PLANNED_KINDS = frozenset({GoalKind.BASE, GoalKind.EE, GoalKind.TRAJECTORY})
# A goal's stamp may be this old [s] on the driver clock, or this far ahead of it: a
# coordinator's clock runs ahead of this agent's view of the driver's when the machine is
# loaded or a state is late, which is no reason to refuse its goal.
GOAL_MAX_AGE_S = 5.0
GOAL_MAX_FUTURE_S = 3.0
# A trajectory whose end is within this of the current trajectory's end continues it (a carry
# sends a fresh window at the coordinator's rate): IK reached that end already [m].
CONTINUATION_M = 0.3
# A driver clock that goes back by more than this [s] has restarted: states arrive in order,
# and a late one is never this old.
RESTART_JUMP_S = 1.0
# A pressing command integrates the MPC's joint rates over the time since the last one, at most
# this long [s]: after a stall the servo targets move on by a cycle's worth, not the stall's.
MAX_PRESS_DT_S = 0.1
MPC_RATE_WINDOW = 100  # the MPC's rate is measured over its last this many cycles


class Fault(Enum):
    """What put the robot in FAULT."""

    DRIVER = "driver"  # no fresh driver state within driver_timeout_s
    MPC = "mpc"  # the MPC failed, or missed its deadline mpc_max_misses times in a row
    LOCALIZATION = "localization"  # the base pose estimate is lost (agents.localization)


class MpcStep(Enum):
    """What the MPC thread does in a cycle."""

    SKIP = "skip"  # the driver is silent: there is nothing fresh to plan from
    IDLE = "idle"  # no goal to plan for: publish a standing plan
    PLAN = "plan"


@dataclass(frozen=True)
class MpcJob:
    step: MpcStep
    goal: ActiveGoal | None
    cold_start: bool = False  # forget the warm start first (after a fault or a restart)


@dataclass(frozen=True)
class GoalRejected:
    reason: str  # sent back in the GoalReply
    count_as: str = ""  # the RejectCounter's reason for it ("": not counted)
    detail: str = ""


@dataclass(frozen=True)
class GoalCheck:
    """A goal the supervisor would take, still to be checked against the robot (whole-body IK,
    milliseconds: the node runs it outside its lock)."""

    goal: Goal
    q: Array
    now: float
    ik_check: bool
    previous: ActiveGoal | None = None  # the goal in force when this one came

    def run(self, robot: RobotModel) -> ActiveGoal | GoalRejected:
        try:
            return check_goal(
                self.goal, robot, self.q, self.now, ik_check=self.ik_check, previous=self.previous
            )
        except GoalRejectedError as exc:
            return GoalRejected(str(exc), "goal_rejected", str(exc))


@dataclass(frozen=True)
class AgentStatus:
    """What RobotState reports of the supervisor."""

    mode: RobotMode
    goal_id: str
    goal_reached: bool
    fault_reason: str
    mpc_rate_hz: float


class MpcGrid:
    """When the MPC runs: on a grid of ``period_s`` on the driver clock, or at once when woken
    (a peer's Plan for a new goal), so that this robot's next Plan accounts for it a driver
    period later rather than up to an MPC period later."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.next_t = -1.0

    def due(self, t: float, woken: bool) -> bool:
        if t < self.next_t - RESTART_JUMP_S:
            self.next_t = t  # the driver restarted
        if t < self.next_t - 1e-6 and not woken:
            return False
        # Keep to the grid (driver states come every driver period, so "one period after this
        # state" would add up to a driver period of slack per cycle); when behind by more than
        # a period, or off the grid for a peer, start it again from now.
        on_grid = not woken and t - self.next_t < self.period_s
        self.next_t = self.next_t + self.period_s if on_grid else t + self.period_s
        return True


class AgentSupervisor:
    """``robot``: the model goal errors are computed on, in :meth:`on_plan` (the MPC thread's)."""

    def __init__(self, robot: RobotModel, settings: AgentSettings) -> None:
        self.robot = robot
        self.s = settings
        self.goal: ActiveGoal | None = None
        self.plan: ControlPlan | None = None
        self.gripper: GripperCommand | None = None  # the last one commanded, kept across goals
        self.state: DriverState | None = None
        self.fault_reason = ""
        self.mpc_misses = 0
        self.mpc_rate_hz = 0.0
        self._faults: dict[Fault, str] = {}
        self._cold_start = False
        self._press_stamp: float | None = None
        self._mpc_stamps: deque[float] = deque(maxlen=MPC_RATE_WINDOW)

    # --- state ---------------------------------------------------------------------------
    @property
    def mode(self) -> RobotMode:
        if self._faults:
            return RobotMode.FAULT
        goal = self.goal
        if goal is None:
            return RobotMode.IDLE
        if goal.kind == GoalKind.STOP:
            return RobotMode.STOPPED
        return RobotMode.HOLDING if goal.reached else RobotMode.MOVING

    @property
    def faults(self) -> frozenset[Fault]:
        return frozenset(self._faults)

    @property
    def now(self) -> float | None:
        """The newest driver state's stamp [s], None before the first."""
        return self.state.stamp if self.state is not None else None

    def status(self) -> AgentStatus:
        goal = self.goal
        return AgentStatus(
            self.mode,
            goal.goal.goal_id if goal is not None else "",
            goal.reached if goal is not None else False,
            self.fault_reason,
            self.mpc_rate_hz,
        )

    # --- faults --------------------------------------------------------------------------
    def _set_fault(self, fault: Fault, reason: str) -> None:
        if self.mode is not RobotMode.FAULT or self.fault_reason != reason:
            log.warning("fault: %s", reason)
        self._faults[fault] = reason
        self.fault_reason = reason
        self.plan = None

    def _clear_fault(self, fault: Fault) -> None:
        if self._faults.pop(fault, None) is None:
            return
        if self._faults:
            self.fault_reason = next(iter(self._faults.values()))
            return
        log.info("recovered from fault: %s", self.fault_reason)
        self.fault_reason = ""
        self._cold_start = True  # the MPC plans afresh from where the robot is now

    # --- driver --------------------------------------------------------------------------
    def driver_silent(self, latest: DriverState | None, now_wall_s: float) -> bool:
        """Whether the driver's newest state (``latest``) is older than ``driver_timeout_s`` at
        ``now_wall_s`` (the monotonic clock its ``received_wall_s`` is on)."""
        return latest is None or now_wall_s - latest.received_wall_s > self.s.driver_timeout_s

    def on_driver_silent(self) -> None:
        """The driver is silent (:meth:`driver_silent`): the robot stops, in FAULT."""
        self._set_fault(
            Fault.DRIVER, f"no fresh state from the driver for {self.s.driver_timeout_s:.2f} s"
        )

    def on_driver_state(self, st: DriverState) -> bool:
        """Take a new driver state; True when the driver's clock went back (a restarted driver
        or simulator): the goal, the plan and the faults are dropped and the MPC starts cold."""
        restarted = self.state is not None and st.stamp < self.state.stamp - RESTART_JUMP_S
        if restarted:
            assert self.state is not None
            log.warning(
                "driver clock went back from %.2f to %.2f s: driver restarted",
                self.state.stamp,
                st.stamp,
            )
            self.goal, self.plan = None, None
            self._clear_fault(Fault.MPC)
            self.mpc_misses = 0
            self._mpc_stamps.clear()  # the rate is measured on the new clock
            self._cold_start = True
        self.state = st
        self._clear_fault(Fault.DRIVER)
        return restarted

    def on_localization(self, fault: str) -> None:
        """The localizer's verdict with each driver state: a reason puts the robot in FAULT
        (it does not move on a pose it cannot trust); none clears it."""
        if fault:
            self._set_fault(Fault.LOCALIZATION, fault)
        else:
            self._clear_fault(Fault.LOCALIZATION)

    def drive(self, t: float) -> DriveDecision:
        """How the control loop drives the robot at time ``t`` [s]: hold (in FAULT, without a
        goal or a plan, or for a goal the MPC does not plan for), or track the plan, pressing
        for a goal with ``ee_force_n``. A hold keeps the servos' targets, a squeeze included:
        a box held through a fault or a coordinator's hold is still held afterwards."""
        goal, plan = self.goal, self.plan
        gripper = goal.gripper if goal is not None else self.gripper
        end_contact = goal is None or (
            goal.kind not in (GoalKind.HOLD, GoalKind.STOP) and goal.goal.ee_force_n == 0.0
        )
        if (
            self._faults
            or goal is None
            or goal.kind not in PLANNED_KINDS
            or plan is None
            or not plan.ok
        ):
            self._press_stamp = None
            return DriveDecision(Drive.HOLD, gripper, end_contact=end_contact)
        if self.robot.has_arm and goal.goal.ee_force_n > 0.0:
            dt = t - self._press_stamp if self._press_stamp is not None else 0.0
            self._press_stamp = t
            return DriveDecision(
                Drive.PRESS, gripper, goal, plan, end_contact, min(dt, MAX_PRESS_DT_S)
            )
        self._press_stamp = None
        return DriveDecision(Drive.TRACK, gripper, goal, plan, end_contact)

    # --- goals ---------------------------------------------------------------------------
    def screen_goal(self, goal: Goal) -> GoalCheck | GoalRejected:
        """The checks a goal passes before :meth:`GoalCheck.run`: a stamp that is neither
        stale nor too far ahead of the driver clock, a driver state to start from. A trajectory
        that continues the current one skips the IK reachability check."""
        st = self.state
        if st is None:
            return GoalRejected("no driver state yet")
        try:
            check_stamp(goal, st.stamp, GOAL_MAX_AGE_S, max_future_s=GOAL_MAX_FUTURE_S)
        except MessageError as exc:
            return GoalRejected(
                f"rejected: goal stamp {goal.stamp:.2f} s is stale or in the future "
                f"(now {st.stamp:.2f} s)",
                exc.reason,
                exc.detail,
            )
        prev = self.goal
        ik_check = True
        if (
            goal.kind == GoalKind.TRAJECTORY
            and prev is not None
            and prev.kind == GoalKind.TRAJECTORY
            and prev.final_ee is not None
            and goal.traj_poses.shape[0] > 0
        ):
            gap = float(np.linalg.norm(goal.traj_poses[-1, :3] - prev.final_ee[:3, 3]))
            ik_check = gap > CONTINUATION_M
        return GoalCheck(goal, st.q, st.stamp, ik_check, prev)

    def accept_goal(self, active: ActiveGoal) -> None:
        """Put a checked goal in force. A stop drops the plan (and an MPC fault with it: there
        is nothing left to track). Any other goal keeps the current plan until the MPC has
        planned for it (within one MPC period, warm-started), and the gripper command: a goal
        without one keeps the last, a goal with one replaces it."""
        if log.isEnabledFor(logging.DEBUG):
            log.debug("%s at %.2f s accepted", describe_goal(active.goal), active.start_t)
        if active.kind == GoalKind.STOP:
            self.goal, self.plan = active, None
            self._clear_fault(Fault.MPC)
            return
        if active.kind == GoalKind.GRIPPER:
            self.gripper = active.gripper
            active.reached = True
        elif active.gripper is None:
            active.gripper = self.gripper
        else:
            self.gripper = active.gripper
        if active.kind == GoalKind.HOLD:
            active.reached = True
        self.goal = active

    # --- MPC -----------------------------------------------------------------------------
    def mpc_job(self) -> MpcJob:
        if (
            Fault.DRIVER in self._faults or Fault.LOCALIZATION in self._faults
        ) and Fault.MPC not in self._faults:
            return MpcJob(MpcStep.SKIP, self.goal)
        goal = self.goal
        if goal is None or goal.kind not in PLANNED_KINDS:
            return MpcJob(MpcStep.IDLE, goal)
        cold, self._cold_start = self._cold_start, False
        return MpcJob(MpcStep.PLAN, goal, cold)

    def on_mpc_error(self, exc: Exception) -> None:
        self._set_fault(Fault.MPC, f"MPC failed: {type(exc).__name__}: {exc}"[:200])

    def on_plan(
        self, goal: ActiveGoal, plan: ControlPlan, st: DriverState, lag_s: float, solve_s: float
    ) -> None:
        """Take the MPC's plan for ``goal`` from driver state ``st``. ``lag_s``: how far the
        driver clock ran on while it was computed; ``solve_s``: the wall time it took. A plan
        later than ``mpc_deadline_factor`` periods, or without a solution, is a miss;
        ``mpc_max_misses`` in a row are an MPC fault, and the next plan in time ends it."""
        self._mpc_stamps.append(st.stamp)
        if len(self._mpc_stamps) >= 2:
            span = self._mpc_stamps[-1] - self._mpc_stamps[0]
            self.mpc_rate_hz = (len(self._mpc_stamps) - 1) / span if span > 0 else 0.0
        period = 1.0 / self.s.mpc_rate_hz
        if lag_s > self.s.mpc_deadline_factor * period or not plan.ok:
            self.mpc_misses += 1
            if self.mpc_misses >= self.s.mpc_max_misses:
                why = (
                    "no solution"
                    if not plan.ok
                    else f"{solve_s * 1e3:.0f} ms per cycle, {lag_s * 1e3:.0f} ms of driver time"
                )
                self._set_fault(
                    Fault.MPC, f"MPC missed its deadline {self.mpc_misses} times ({why})"
                )
        else:
            self.mpc_misses = 0
            self._clear_fault(Fault.MPC)
        if self.goal is not goal:
            return  # a new goal came while this plan was computed
        self.plan = plan
        if not goal.reached and goal_reached(
            goal, self.robot, st.q, st.dq, st.stamp, self.s.goal_settle_speed
        ):
            goal.reached, goal.reached_at = True, st.stamp
            log.info("goal %s reached at %.2f s", goal.goal.goal_id, st.stamp)
