"""Dynamic task partitioning: which pending task gets robots first, which tasks share one joint
assignment, and whose robots a more urgent task (or a team that lost a robot) may take.

Pure: the supervisor gives it the tasks' claims and the bids' ETAs and applies what it decides.

    >>> a = TaskClaim("t1", priority=0, submitted_at=0.0)
    >>> b = TaskClaim("t2", priority=5, submitted_at=1.0)
    >>> [c.task_id for c in by_urgency([a, b])]
    ['t2', 't1']

Rules (thesis: dynamic task partitioning for tasks that need several agents):
  * urgency orders tasks: higher priority first, then the earlier deadline, then the earlier
    submission;
  * the tasks negotiating together are assigned jointly, one priority class after the other:
    a class's tasks share one makespan-optimal assignment over the robots the higher classes
    left; most urgent first, a task joins it only if all can still be assigned together, and
    one that cannot waits for the next round;
  * a task whose team holds its box is never taken from; robots are taken only from less urgent
    tasks of a lower priority, least urgent first, and only as many tasks as the need takes.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from coordinator.assignment import (
    Assignment,
    GraspTask,
    InfeasibleAssignmentError,
    TeamAssignment,
    assign_makespan,
)


class ClaimStage(enum.Enum):
    """How far a task is: what may be taken from it."""

    PENDING = enum.auto()  # no robots yet (perceiving, or waiting for free robots)
    NEGOTIATING = enum.auto()  # asked its robots for bids
    APPROACHING = enum.auto()  # a team, moving to its grasps: it can give robots back
    HOLDING = enum.auto()  # the box is (being) taken: its team is never split


@dataclass(frozen=True)
class TaskClaim:
    """A task as partitioning sees it: its urgency and the robots it holds."""

    task_id: str
    priority: int = 0
    submitted_at: float = 0.0
    deadline_at: float | None = None  # [s] sim time, None: no deadline
    stage: ClaimStage = ClaimStage.PENDING
    robots: tuple[str, ...] = ()


def urgency(c: TaskClaim) -> tuple[float, float, float, str]:
    """Sort key, most urgent first."""
    deadline = math.inf if c.deadline_at is None else c.deadline_at
    return (-float(c.priority), deadline, c.submitted_at, c.task_id)


def by_urgency(claims: Iterable[TaskClaim]) -> list[TaskClaim]:
    return sorted(claims, key=urgency)


@dataclass(frozen=True)
class Preemption:
    """Take ``robots`` from ``victim`` (which goes back to pending) for ``beneficiary``."""

    victim: str
    beneficiary: str
    robots: tuple[str, ...]
    reason: str


def preemptions(
    claims: Sequence[TaskClaim], beneficiary: TaskClaim, need: int, free: Sequence[str]
) -> list[Preemption] | None:
    """The fewest, least urgent tasks to take robots from so that ``beneficiary`` has ``need``
    robots (``free`` ones first). Only tasks of a lower priority that do not hold their box
    give robots. [] when the free robots suffice; None when even every such task would not."""
    have = len(set(free))
    if have >= need:
        return []
    victims = [
        c
        for c in claims
        if c.task_id != beneficiary.task_id
        and c.priority < beneficiary.priority
        and c.stage != ClaimStage.HOLDING
        and c.robots
    ]
    out: list[Preemption] = []
    for v in reversed(by_urgency(victims)):
        why = (
            f"preempted by task {beneficiary.task_id} (priority {beneficiary.priority} "
            f"over {v.priority}): it needs {need} robots and {have} were free"
        )
        out.append(Preemption(v.task_id, beneficiary.task_id, v.robots, why))
        have += len(v.robots)
        if have >= need:
            return out
    return None


@dataclass(frozen=True)
class Bids:
    """One negotiating task's ETAs: its grasp task over the shared robot list."""

    claim: TaskClaim
    grasps: GraspTask


@dataclass(frozen=True)
class JointResult:
    """Teams for the tasks that got one; each other task with why it has none.
    ``infeasible``: tasks no robot set of this round could serve at all (their own bids),
    as against tasks that only lost to more urgent ones (``waiting``)."""

    teams: dict[str, TeamAssignment]
    waiting: dict[str, str]
    infeasible: dict[str, str]
    #: Each feasible task's makespan [s] with its best team of this round's robots, alone: the
    #: bound no joint assignment beats for it.
    alone_s: dict[str, float] = field(default_factory=dict)


def assign_jointly(robot_ids: Sequence[str], bids: Sequence[Bids]) -> JointResult:
    """Assign the negotiating tasks by priority class, each class jointly (see the module)."""
    teams: dict[str, TeamAssignment] = {}
    waiting: dict[str, str] = {}
    infeasible: dict[str, str] = {}
    ids = list(robot_ids)
    alone: dict[str, float] = {}
    for b in bids:
        try:
            alone[b.claim.task_id] = assign_makespan(ids, b.grasps).makespan_s
        except InfeasibleAssignmentError as exc:
            infeasible[b.claim.task_id] = str(exc)
    left = [b for b in bids if b.claim.task_id not in infeasible]
    of = {b.claim.task_id: b for b in left}
    taken: set[str] = set()
    for prio in sorted({b.claim.priority for b in left}, reverse=True):
        # Most urgent first: each task joins the class's served ones if all of them can still
        # be assigned together (re-optimised jointly); a task that cannot waits.
        served: list[str] = []
        best: Assignment | None = None
        group = by_urgency(b.claim for b in left if b.claim.priority == prio)
        try:  # the whole class at once: one solve when the free robots serve it all
            best = assign_makespan(
                ids, [without_robots(of[c.task_id].grasps, ids, taken) for c in group]
            )
            group, served = [], [c.task_id for c in group]
        except InfeasibleAssignmentError:
            pass
        for c in group:
            tasks = [without_robots(of[t].grasps, ids, taken) for t in (*served, c.task_id)]
            try:
                best = assign_makespan(ids, tasks)
                served.append(c.task_id)
            except InfeasibleAssignmentError:
                if taken:
                    waiting[c.task_id] = (
                        f"waiting for robots: more urgent tasks took {sorted(taken)}"
                    )
                elif served:
                    waiting[c.task_id] = f"waiting for robots: {served} took the ones it can use"
                else:
                    waiting[c.task_id] = "waiting for robots: none free can serve it"
        if best is not None:
            for t in best.teams:
                teams[t.task_id] = t
                taken.update(t.robots)
    return JointResult(teams, waiting, infeasible, alone)


def without_robots(g: GraspTask, ids: Sequence[str], taken: Collection[str]) -> GraspTask:
    """``g`` with the taken robots' rows infeasible."""
    if not taken:
        return g
    rows = np.array([r in taken for r in ids])
    mats = []
    for m in g.candidate_eta_s:
        m = np.array(m, float)
        m[rows, :] = np.inf
        mats.append(m)
    return GraspTask(g.task_id, tuple(mats))
