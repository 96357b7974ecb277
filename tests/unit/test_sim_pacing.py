"""The paced simulator's schedule: wait when ahead, never run faster than the rate to catch up."""

from __future__ import annotations

import pytest

from sim.node import PACING_MAX_LAG_S, pace


def test_ahead_of_the_schedule_it_waits_the_difference():
    # 1.0 s of sim at rate 0.5 is due at 2.0 s of wall time.
    wait, drop = pace(1.0, 1.5, 0.5)
    assert wait == pytest.approx(0.5) and drop == 0.0


def test_a_little_behind_it_runs_on_without_dropping():
    wait, drop = pace(1.0, 2.0 + PACING_MAX_LAG_S / 2, 0.5)
    assert wait == 0.0 and drop == 0.0


def test_far_behind_it_drops_the_backlog_beyond_the_allowed_lag():
    # Starved for 0.3 s: the schedule moves on by all but the allowed lag, so the next steps
    # come at the rate, not in a burst.
    wait, drop = pace(1.0, 2.3, 0.5)
    assert wait == 0.0
    assert drop == pytest.approx(0.3 - PACING_MAX_LAG_S)
    # With the schedule moved on, the loop is just the allowed lag behind.
    wait, again = pace(1.0, 2.3 - drop, 0.5)
    assert wait == 0.0 and again == pytest.approx(0.0, abs=1e-12)
