"""Synchronized schedules: every robot of a team reaches its pre-grasp at one planned time.

    >>> from coordinator.schedule import ScheduleConfig, commit_schedule, update_eta
    >>> cfg = ScheduleConfig(margin_s=1.0, slip_threshold_s=0.5)
    >>> sched, event = commit_schedule("t1", {"d1": 8.0, "d2": 5.0}, now=100.0, config=cfg)
    >>> sched.arrive_at                       # now + max ETA + margin
    109.0
    >>> sched, event = update_eta(sched, "d1", eta_s=10.0, stamp=101.0, now=101.0, config=cfg)
    >>> event.kind, sched.arrive_at           # d1 now arrives at 111 > 109 + 0.5: re-timed
    ('retimed', 112.0)

Times are absolute [s] on the coordinator's clock (the sim clock when a simulator runs). A
robot's predicted arrival is ``stamp + eta_s`` of its latest report (a Plan's ``stamp`` and
``eta_s``). The schedule is re-timed only later, when a predicted arrival slips past
``arrive_at + slip_threshold_s``, or earlier, when every robot could arrive
``advance_threshold_s`` sooner (off by default). Partners then get the new ``arrive_at`` and a
``speed_scale`` so that they slow down or wait, and everyone still arrives together.

Every function is pure: it returns a new :class:`SyncSchedule` and the :class:`ScheduleEvent`
to publish on ``task/<id>/events`` (or None when nothing changed).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Literal

from common.errors import InvalidInputError, UnknownNameError
from common.messages import Plan

EventKind = Literal["committed", "retimed", "advanced", "reassigned", "dropped"]


@dataclass(frozen=True)
class ScheduleConfig:
    """``margin_s``: slack added to the latest arrival [s]. ``slip_threshold_s``: lateness past
    ``arrive_at`` that triggers a re-time [s]. ``advance_threshold_s``: earliness of every robot
    that moves the schedule earlier [s] (None: never). ``min_speed_scale``: the slowest a partner
    is asked to move, in (0, 1]. ``on_time_tolerance_s``: a predicted arrival this close to
    ``arrive_at`` [s] means the robot is already tracking the schedule."""

    margin_s: float = 1.0
    slip_threshold_s: float = 0.5
    advance_threshold_s: float | None = None
    min_speed_scale: float = 0.1
    on_time_tolerance_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("margin_s", "slip_threshold_s", "on_time_tolerance_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InvalidInputError(f"{name} = {v} is not valid: it must be finite and >= 0")
        if self.advance_threshold_s is not None and not self.advance_threshold_s > 0:
            raise InvalidInputError(
                f"advance_threshold_s = {self.advance_threshold_s} is not "
                "valid: give a positive number of seconds or None"
            )
        if not 0 < self.min_speed_scale <= 1:
            raise InvalidInputError(
                f"min_speed_scale = {self.min_speed_scale} is not valid; it must lie in (0, 1]"
            )


@dataclass(frozen=True)
class SyncSchedule:
    """``arrive_at``: the planned time [s] at which every robot reaches pre-grasp.
    ``predicted_arrival[r]``: robot r's latest predicted arrival [s], reported at
    ``reported_at[r]``; ``nominal_eta_s[r]``: its full-speed ETA [s] as of ``nominal_at[r]``."""

    task_id: str
    revision: int
    arrive_at: float
    predicted_arrival: Mapping[str, float]
    nominal_eta_s: Mapping[str, float]
    reported_at: Mapping[str, float]
    nominal_at: Mapping[str, float]
    plan_ids: Mapping[str, int] = field(default_factory=dict)

    @property
    def robots(self) -> tuple[str, ...]:
        return tuple(self.predicted_arrival)

    def lateness_s(self, robot_id: str) -> float:
        """How late robot ``robot_id`` is predicted to be against ``arrive_at`` [s] (< 0: early)."""
        return self._get(self.predicted_arrival, robot_id) - self.arrive_at

    def arrival_spread_s(self) -> float:
        """Spread of the predicted arrivals [s]."""
        v = list(self.predicted_arrival.values())
        return max(v) - min(v) if v else 0.0

    def speed_scale(self, robot_id: str, now: float, config: ScheduleConfig | None = None) -> float:
        """The ``Goal.speed_scale`` that stretches robot ``robot_id``'s full-speed motion to end
        at ``arrive_at``: remaining full-speed ETA over the time left, in [min_speed_scale, 1]."""
        cfg = config or ScheduleConfig()
        eta = self._get(self.nominal_eta_s, robot_id)
        remaining = max(0.0, eta - (now - self._get(self.nominal_at, robot_id)))
        left = self.arrive_at - now
        if left <= 1e-9:
            return 1.0
        return min(1.0, max(cfg.min_speed_scale, remaining / left))

    def wait_s(self, robot_id: str, now: float) -> float:
        """How long robot ``robot_id`` would wait at pre-grasp if it went at full speed [s]."""
        eta = self._get(self.nominal_eta_s, robot_id)
        remaining = max(0.0, eta - (now - self._get(self.nominal_at, robot_id)))
        return max(0.0, self.arrive_at - now - remaining)

    def _get(self, table: Mapping[str, float], robot_id: str) -> float:
        try:
            return table[robot_id]
        except KeyError:
            raise UnknownNameError(
                f"robot {robot_id!r} is not in the schedule of task "
                f"{self.task_id!r}; it has {list(self.robots)}"
            ) from None


@dataclass(frozen=True)
class ScheduleEvent:
    """A schedule change, for ``task/<id>/events``. ``robot_id``: the robot whose report caused
    it ("" for a commit); ``shift_s = new_arrive_at - old_arrive_at``."""

    kind: EventKind
    task_id: str
    revision: int
    stamp: float
    robot_id: str
    old_arrive_at: float
    new_arrive_at: float
    reason: str

    @property
    def shift_s(self) -> float:
        return self.new_arrive_at - self.old_arrive_at

    def as_dict(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "task_id": self.task_id,
            "revision": self.revision,
            "stamp": self.stamp,
            "robot_id": self.robot_id,
            "old_arrive_at": self.old_arrive_at,
            "new_arrive_at": self.new_arrive_at,
            "shift_s": self.shift_s,
            "reason": self.reason,
        }


def _check_eta(robot_id: str, eta_s: float) -> float:
    if not (math.isfinite(eta_s) and eta_s >= 0):
        raise InvalidInputError(
            f"ETA {eta_s} s of robot {robot_id!r} is not valid: it must be finite and >= 0"
        )
    return float(eta_s)


def commit_schedule(
    task_id: str, eta_s: Mapping[str, float], now: float, config: ScheduleConfig | None = None
) -> tuple[SyncSchedule, ScheduleEvent]:
    """The first schedule of a team: ``arrive_at = now + max ETA + margin``."""
    cfg = config or ScheduleConfig()
    if not eta_s:
        raise InvalidInputError(f"task {task_id!r}: a schedule needs at least one robot's ETA")
    etas = {r: _check_eta(r, e) for r, e in eta_s.items()}
    arrive = now + max(etas.values()) + cfg.margin_s
    sched = SyncSchedule(
        task_id,
        0,
        arrive,
        {r: now + e for r, e in etas.items()},
        etas,
        dict.fromkeys(etas, now),
        dict.fromkeys(etas, now),
    )
    worst = max(etas, key=lambda r: etas[r])
    return sched, ScheduleEvent(
        "committed",
        task_id,
        0,
        now,
        "",
        arrive,
        arrive,
        f"slowest robot {worst} ETA {etas[worst]:.2f} s + margin {cfg.margin_s:.2f} s",
    )


def _retime(sched: SyncSchedule, cfg: ScheduleConfig) -> float:
    return max(sched.predicted_arrival.values()) + cfg.margin_s


def update_eta(
    sched: SyncSchedule,
    robot_id: str,
    eta_s: float,
    stamp: float,
    now: float,
    config: ScheduleConfig | None = None,
    plan_id: int | None = None,
) -> tuple[SyncSchedule, ScheduleEvent | None]:
    """Take robot ``robot_id``'s new report (ETA ``eta_s`` [s] as of ``stamp``), and re-time the
    schedule if its predicted arrival slips past ``arrive_at + slip_threshold_s`` (or, with
    ``advance_threshold_s``, if every robot can now arrive that much sooner)."""
    cfg = config or ScheduleConfig()
    sched._get(sched.predicted_arrival, robot_id)  # known robot?
    eta = _check_eta(robot_id, eta_s)
    if stamp < sched.reported_at[robot_id]:
        return sched, None  # older than what we have
    predicted = {**sched.predicted_arrival, robot_id: stamp + eta}
    plan_ids = dict(sched.plan_ids)
    path_changed = plan_id is not None and plan_ids.get(robot_id, plan_id) != plan_id
    if plan_id is not None:
        plan_ids[robot_id] = plan_id
    # A robot slowed to meet arrive_at predicts arrive_at itself: that says nothing new about
    # its full-speed ETA, so only a report off the schedule replaces the nominal ETA.
    nominal, nominal_at = dict(sched.nominal_eta_s), dict(sched.nominal_at)
    if abs(predicted[robot_id] - sched.arrive_at) > cfg.on_time_tolerance_s:
        nominal[robot_id], nominal_at[robot_id] = eta, stamp
    new = replace(
        sched,
        predicted_arrival=predicted,
        nominal_eta_s=nominal,
        nominal_at=nominal_at,
        reported_at={**sched.reported_at, robot_id: stamp},
        plan_ids=plan_ids,
    )
    late = predicted[robot_id] - sched.arrive_at
    if late > cfg.slip_threshold_s:
        arrive = _retime(new, cfg)
        why = f"{robot_id} predicted {late:.2f} s late (threshold {cfg.slip_threshold_s:.2f} s)" + (
            ", path changed" if path_changed else ""
        )
        return _event(new, "retimed", robot_id, arrive, now, why)
    if cfg.advance_threshold_s is not None:
        arrive = max(now, _retime(new, cfg))
        if arrive < sched.arrive_at - cfg.advance_threshold_s:
            return _event(
                new,
                "advanced",
                robot_id,
                arrive,
                now,
                f"every robot can arrive {sched.arrive_at - arrive:.2f} s sooner",
            )
    return new, None


def update_from_plan(
    sched: SyncSchedule, plan: Plan, now: float, config: ScheduleConfig | None = None
) -> tuple[SyncSchedule, ScheduleEvent | None]:
    """:func:`update_eta` from an agent's Plan (its ``stamp``, ``eta_s`` and ``plan_id``)."""
    return update_eta(sched, plan.robot_id, plan.eta_s, plan.stamp, now, config, plan.plan_id)


def _event(
    new: SyncSchedule, kind: EventKind, robot_id: str, arrive: float, now: float, reason: str
) -> tuple[SyncSchedule, ScheduleEvent]:
    out = replace(new, revision=new.revision + 1, arrive_at=arrive)
    return out, ScheduleEvent(
        kind, new.task_id, out.revision, now, robot_id, new.arrive_at, arrive, reason
    )


def replace_robot(
    sched: SyncSchedule,
    lost: str,
    spare: str,
    eta_s: float,
    now: float,
    config: ScheduleConfig | None = None,
) -> tuple[SyncSchedule, ScheduleEvent]:
    """Swap a lost robot for a spare with full-speed ETA ``eta_s`` [s], and re-time so that the
    spare can make it (the schedule only moves later)."""
    cfg = config or ScheduleConfig()
    sched._get(sched.predicted_arrival, lost)
    if spare in sched.predicted_arrival:
        raise InvalidInputError(f"spare robot {spare!r} is already in task {sched.task_id!r}")
    eta = _check_eta(spare, eta_s)

    def swap(table: Mapping[str, float], value: float) -> dict[str, float]:
        return {**{r: v for r, v in table.items() if r != lost}, spare: value}

    new = replace(
        sched,
        predicted_arrival=swap(sched.predicted_arrival, now + eta),
        nominal_eta_s=swap(sched.nominal_eta_s, eta),
        reported_at=swap(sched.reported_at, now),
        nominal_at=swap(sched.nominal_at, now),
        plan_ids={r: p for r, p in sched.plan_ids.items() if r != lost},
    )
    arrive = max(sched.arrive_at, now + eta + cfg.margin_s)
    return _event(
        new,
        "reassigned",
        spare,
        arrive,
        now,
        f"{lost} lost; {spare} replaces it with ETA {eta:.2f} s",
    )
