"""Synchronized schedules: commit, re-time on slip, partners slow down, events."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import InvalidInputError, UnknownNameError
from common.messages import Plan
from coordinator.schedule import (
    ScheduleConfig,
    commit_schedule,
    replace_robot,
    update_eta,
    update_from_plan,
)

CFG = ScheduleConfig(margin_s=1.0, slip_threshold_s=0.5)


def test_commit_sets_one_arrival_for_everyone() -> None:
    s, ev = commit_schedule("t1", {"d1": 8.0, "d2": 5.0}, now=100.0, config=CFG)
    assert s.arrive_at == 109.0 and s.revision == 0
    assert ev.kind == "committed" and "d1" in ev.reason
    # The faster partner is slowed so that both arrive at 109: 5 s of motion over 9 s.
    assert s.speed_scale("d2", 100.0, CFG) == pytest.approx(5.0 / 9.0)
    assert s.wait_s("d2", 100.0) == pytest.approx(4.0)
    assert s.speed_scale("d1", 100.0, CFG) == pytest.approx(8.0 / 9.0)


def test_small_slips_within_the_threshold_do_not_retime() -> None:
    s, _ = commit_schedule("t1", {"d1": 8.0, "d2": 5.0}, now=100.0, config=CFG)
    s2, ev = update_eta(s, "d1", eta_s=8.4, stamp=101.0, now=101.0, config=CFG)  # 109.4 <= 109.5
    assert ev is None and s2.arrive_at == 109.0 and s2.lateness_s("d1") == pytest.approx(0.4)


def test_a_slip_beyond_the_threshold_retimes_and_partners_slow_down() -> None:
    s, _ = commit_schedule("t1", {"d1": 8.0, "d2": 5.0}, now=100.0, config=CFG)
    s, ev = update_eta(s, "d1", eta_s=12.0, stamp=102.0, now=102.0, config=CFG)
    assert ev is not None and ev.kind == "retimed" and ev.robot_id == "d1"
    assert ev.old_arrive_at == 109.0 and ev.new_arrive_at == 115.0 and ev.shift_s == 6.0
    assert s.revision == 1 and ev.revision == 1 and "late" in ev.reason
    assert ev.as_dict()["shift_s"] == 6.0
    # Simulate both robots moving at their scaled speed: they arrive together.
    now = 102.0
    arrivals = {}
    for rid in ("d1", "d2"):
        remaining_full_speed = s.nominal_eta_s[rid] - (now - s.nominal_at[rid])
        arrivals[rid] = now + remaining_full_speed / s.speed_scale(rid, now, CFG)
    assert abs(arrivals["d1"] - arrivals["d2"]) < 1.0 + 1e-9  # within the margin
    assert arrivals["d2"] == pytest.approx(s.arrive_at)


def test_a_robot_tracking_the_schedule_keeps_its_full_speed_eta() -> None:
    s, _ = commit_schedule("t1", {"d1": 8.0, "d2": 5.0}, now=100.0, config=CFG)
    # d2, slowed down, reports that it will arrive exactly at arrive_at: no news.
    s2, ev = update_eta(s, "d2", eta_s=8.0, stamp=101.0, now=101.0, config=CFG)
    assert ev is None and s2.nominal_eta_s["d2"] == 5.0 and s2.nominal_at["d2"] == 100.0


def test_stale_reports_are_ignored_and_unknown_robots_rejected() -> None:
    s, _ = commit_schedule("t1", {"d1": 8.0, "d2": 5.0}, now=100.0, config=CFG)
    s2, ev = update_eta(s, "d1", eta_s=30.0, stamp=99.0, now=101.0, config=CFG)
    assert ev is None and s2 is s
    with pytest.raises(UnknownNameError, match="d9"):
        update_eta(s, "d9", eta_s=1.0, stamp=101.0, now=101.0, config=CFG)
    with pytest.raises(InvalidInputError, match="ETA"):
        update_eta(s, "d1", eta_s=float("nan"), stamp=101.0, now=101.0, config=CFG)
    with pytest.raises(InvalidInputError):
        commit_schedule("t1", {}, now=0.0)
    with pytest.raises(InvalidInputError, match="min_speed_scale"):
        ScheduleConfig(min_speed_scale=0.0)


def test_advance_moves_the_schedule_earlier_only_when_enabled() -> None:
    cfg = ScheduleConfig(margin_s=1.0, slip_threshold_s=0.5, advance_threshold_s=1.0)
    s, _ = commit_schedule("t1", {"d1": 8.0, "d2": 5.0}, now=100.0, config=cfg)
    s2, ev = update_eta(s, "d1", eta_s=4.0, stamp=101.0, now=101.0, config=cfg)
    # d1 at 105, d2 at 105: arrive_at 106 instead of 109.
    assert ev is not None and ev.kind == "advanced" and s2.arrive_at == pytest.approx(106.0)
    s3, ev = update_eta(s, "d1", eta_s=4.0, stamp=101.0, now=101.0, config=CFG)
    assert ev is None and s3.arrive_at == 109.0


def test_update_from_plan_and_path_change_in_the_reason() -> None:
    s, _ = commit_schedule("t1", {"d1": 8.0, "d2": 5.0}, now=100.0, config=CFG)

    def plan(plan_id: int, eta: float, stamp: float) -> Plan:
        return Plan(
            stamp=stamp,
            robot_id="d1",
            plan_id=plan_id,
            times=np.array([stamp]),
            base=np.zeros((1, 3)),
            ee=np.zeros((0, 7)),
            sphere_centres=np.zeros((1, 0, 3)),
            sphere_radii=np.zeros(0),
            eta_s=eta,
        )

    s, ev = update_from_plan(s, plan(1, 7.0, 101.0), now=101.0, config=CFG)
    assert ev is None and s.plan_ids["d1"] == 1
    s, ev = update_from_plan(s, plan(2, 10.0, 102.0), now=102.0, config=CFG)
    assert ev is not None and "path changed" in ev.reason and s.arrive_at == 113.0


def test_replace_a_lost_robot_with_a_spare() -> None:
    s, _ = commit_schedule("t1", {"d1": 8.0, "d2": 5.0}, now=100.0, config=CFG)
    s2, ev = replace_robot(s, "d1", "d3", eta_s=12.0, now=103.0, config=CFG)
    assert ev.kind == "reassigned" and set(s2.robots) == {"d2", "d3"}
    assert s2.arrive_at == 116.0 and s2.revision == 1
    with pytest.raises(InvalidInputError, match="already"):
        replace_robot(s, "d1", "d2", eta_s=1.0, now=103.0)
