"""The MPC-rate statistics of `comanip bench agent`: windowed counts and missed grid slots."""

from __future__ import annotations

import pytest

from bench.agent import grid_slots_missed, windowed_rates_hz


def test_a_steady_50_hz_loop_counts_50_in_every_window():
    stamps = [0.02 * k for k in range(251)]  # 5 s
    rates = windowed_rates_hz(stamps)
    assert rates and all(r == pytest.approx(50.0) for r in rates)


def test_a_stall_shows_in_the_windows_that_hold_it():
    # 0.2 s without a plan at 2 s: the windows over it count 40.
    stamps = [0.02 * k for k in range(251) if not 2.0 < 0.02 * k < 2.2 - 1e-9]
    rates = windowed_rates_hz(stamps)
    assert min(rates) == pytest.approx(41.0) and max(rates) == pytest.approx(50.0)


def test_a_span_shorter_than_a_window_has_no_windows():
    assert windowed_rates_hz([0.0, 0.5, 0.9]) == []


def test_missed_grid_slots_are_the_gaps_beyond_one_period():
    assert grid_slots_missed([0.0, 0.02, 0.04, 0.1, 0.12], 0.02) == 2
    assert grid_slots_missed([0.0, 0.01, 0.02], 0.02) == 0
