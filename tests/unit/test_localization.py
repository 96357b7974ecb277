"""The localizer's pure core: scan matching to a map and the EKF's fusion with odometry, on
synthetic sweeps of the thesis arena (its walls at +-3 m) with known offsets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.localization import (
    LocalizationSettings,
    Localizer,
    MapMatcher,
    MatchFailure,
    between,
    compose,
)
from common.se3 import wrap_angle
from sim.site_map import world_site_map
from sim.world_config import load_world

SETTINGS = LocalizationSettings()


@pytest.fixture(scope="module")
def matcher() -> MapMatcher:
    return MapMatcher(world_site_map(load_world("thesis")), SETTINGS)


def sweep(
    pose: tuple[float, float, float],
    rng: np.random.Generator,
    sigma_m: float = 0.03,
    n: int = 720,
    half: float = 3.0,
) -> np.ndarray:
    """Points (base frame, at three heights) of rays from ``pose`` to the walls of a square
    arena of half side ``half``, with range noise ``sigma_m``."""
    a = np.linspace(-math.pi, math.pi, n, endpoint=False)
    wa = pose[2] + a
    dx, dy = np.cos(wa), np.sin(wa)
    with np.errstate(divide="ignore"):
        tx = np.where(dx > 0, (half - pose[0]) / dx, (-half - pose[0]) / dx)
        ty = np.where(dy > 0, (half - pose[1]) / dy, (-half - pose[1]) / dy)
    r = np.minimum(np.abs(tx), np.abs(ty)) + rng.normal(0.0, sigma_m, n)
    pts = [np.column_stack((r * np.cos(a), r * np.sin(a), np.full(n, z))) for z in (0.1, 0.2, 0.3)]
    return np.concatenate(pts)


def test_se2_compose_and_between_are_inverse() -> None:
    a, b = (1.0, -2.0, 3.0), (0.3, 0.4, -2.9)
    c = compose(a, between(a, b))
    assert c[:2] == pytest.approx(b[:2]) and wrap_angle(c[2] - b[2]) == pytest.approx(
        0.0, abs=1e-12
    )


@pytest.mark.parametrize(
    "offset", [(0.0, 0.0, 0.0), (0.05, -0.03, 0.02), (-0.15, 0.1, -0.05), (0.2, 0.2, 0.08)]
)
def test_a_sweep_matches_from_an_offset_guess(
    matcher: MapMatcher, offset: tuple[float, float, float]
) -> None:
    rng = np.random.default_rng(7)
    true = (-1.6, -0.4, 0.3)
    guess = (true[0] + offset[0], true[1] + offset[1], true[2] + offset[2])
    m = matcher.match(matcher.select(sweep(true, rng)), guess)
    assert m.ok, m.failure
    assert math.hypot(m.pose[0] - true[0], m.pose[1] - true[1]) < 0.005
    assert abs(wrap_angle(m.pose[2] - true[2])) < 0.003
    # The covariance is a proper one and says millimetres, not metres.
    assert np.all(np.linalg.eigvalsh(m.covariance) > 0)
    assert math.sqrt(m.covariance[0, 0]) < 0.02


def test_the_robot_itself_and_the_floor_are_not_matched(matcher: MapMatcher) -> None:
    pts = np.array([[0.3, 0.0, 0.5], [2.0, 0.0, 0.01], [2.0, 0.0, 0.3]])
    assert matcher.select(pts).shape == (1, 2)


def test_a_sweep_of_another_room_does_not_match(matcher: MapMatcher) -> None:
    rng = np.random.default_rng(3)
    # A 4 m room: its walls are a metre off every wall of the map.
    m = matcher.match(matcher.select(sweep((0.0, 0.0, 0.0), rng, half=2.0)), (0.0, 0.0, 0.0))
    assert m.failure in (MatchFailure.TOO_FEW_INLIERS, MatchFailure.LARGE_RESIDUAL)
    few = matcher.match(np.zeros((5, 2)), (0.0, 0.0, 0.0))
    assert few.failure is MatchFailure.TOO_FEW_POINTS


def _drive(localizer: Localizer, rng: np.random.Generator, slip: float, steps: int) -> tuple:
    """A base driving a circle; odometry over-reads every increment by ``slip`` and turns
    slightly; a sweep every 10 odometry samples."""
    true = (-1.0, -1.0, 0.0)
    odom = true
    errors, odom_errors = [], []
    for k in range(1, steps + 1):
        inc = (0.004, 0.0, 0.004)
        true = compose(true, inc)
        odom = compose(odom, (inc[0] * (1 + slip), inc[0] * slip, inc[2] * (1 + slip)))
        t = k * 0.01
        localizer.on_odometry(t, odom)
        if k % 10 == 0:
            localizer.on_scan(t, sweep(true, rng))
        e = localizer.estimate(odom)
        errors.append(math.hypot(e[0] - true[0], e[1] - true[1]))
        odom_errors.append(math.hypot(odom[0] - true[0], odom[1] - true[1]))
    return errors, odom_errors


def test_the_filter_holds_the_pose_where_odometry_drifts(matcher: MapMatcher) -> None:
    rng = np.random.default_rng(11)
    loc = Localizer(matcher, SETTINGS)
    errors, odom_errors = _drive(loc, rng, slip=0.03, steps=1000)
    assert max(odom_errors) > 0.1  # 3 % of 4 m along and across
    assert max(errors[50:]) < 0.02 and not loc.fault
    assert loc.matches >= 95 and loc.rejected == 0
    P = loc.covariance()
    assert np.all(np.linalg.eigvalsh(P) > 0) and math.sqrt(P[0, 0]) < 0.02


def test_the_filter_faults_when_sweeps_stop_matching(matcher: MapMatcher) -> None:
    rng = np.random.default_rng(5)
    loc = Localizer(matcher, SETTINGS)
    loc.on_odometry(0.0, (0.0, 0.0, 0.0))
    for k in range(1, SETTINGS.max_failed_matches + 1):
        loc.on_odometry(k * 0.1, (0.0, 0.0, 0.0))
        loc.on_scan(k * 0.1, sweep((0.0, 0.0, 0.0), rng, half=2.0))
    assert loc.fault.startswith("localization lost") and "do not match the site map" in loc.fault


def test_a_match_far_from_the_prediction_is_an_outlier(matcher: MapMatcher) -> None:
    rng = np.random.default_rng(9)
    loc = Localizer(matcher, SETTINGS)
    loc.on_odometry(0.0, (0.0, 0.0, 0.0))
    loc.on_scan(0.0, sweep((0.0, 0.0, 0.0), rng))
    # The robot is carried 0.2 m without its wheels turning: the match disagrees with the
    # (millimetre-certain) filter and is rejected, not followed.
    for k in range(1, 4):
        loc.on_odometry(k * 0.1, (0.0, 0.0, 0.0))
        m = loc.on_scan(k * 0.1, sweep((0.2, 0.0, 0.0), rng))
        assert m is not None
    assert loc.last_match is not None and loc.last_match.failure is MatchFailure.OUTLIER


def test_an_initial_pose_places_an_odometry_frame_that_starts_elsewhere(
    matcher: MapMatcher,
) -> None:
    rng = np.random.default_rng(2)
    true = (1.0, -0.5, 0.4)
    # The robot's odometry starts at zero, as a real base's does.
    loc = Localizer(matcher, SETTINGS, initial_pose=(1.02, -0.48, 0.41))
    for k in range(5):
        loc.on_odometry(k * 0.1, (0.0, 0.0, 0.0))
        loc.on_scan(k * 0.1, sweep(true, rng))
    e = loc.estimate((0.0, 0.0, 0.0))
    assert math.hypot(e[0] - true[0], e[1] - true[1]) < 0.005 and not loc.fault


def test_matches_that_keep_agreeing_against_the_filter_relocalize_it(matcher: MapMatcher) -> None:
    rng = np.random.default_rng(4)
    loc = Localizer(matcher, SETTINGS)
    loc.on_odometry(0.0, (0.0, 0.0, 0.0))
    loc.on_scan(0.0, sweep((0.0, 0.0, 0.0), rng))
    n = SETTINGS.relocalize_after
    for k in range(1, n + 1):
        loc.on_odometry(k * 0.1, (0.0, 0.0, 0.0))
        loc.on_scan(k * 0.1, sweep((0.2, 0.0, 0.0), rng))
    # The pushed robot is where the map says, and the filter goes on from there.
    assert loc.relocalized == 1 and loc.last_match is not None and loc.last_match.ok
    e = loc.estimate((0.0, 0.0, 0.0))
    assert abs(e[0] - 0.2) < 0.01 and abs(e[1]) < 0.01 and not loc.fault


def test_a_driver_clock_that_goes_back_restarts_the_estimate(matcher: MapMatcher) -> None:
    rng = np.random.default_rng(6)
    loc = Localizer(matcher, SETTINGS)
    for k in range(30):
        loc.on_odometry(10.0 + k * 0.1, (0.0, 0.0, 0.0))
        loc.on_scan(10.0 + k * 0.1, sweep((0.0, 0.0, 0.0), rng))
    # A restarted simulator: time 0 again and the robot back at its start, elsewhere.
    start = (-1.0, 1.0, 0.2)
    loc.on_odometry(0.0, start)
    loc.on_scan(0.0, sweep(start, rng))
    e = loc.estimate(start)
    assert math.hypot(e[0] - start[0], e[1] - start[1]) < 0.01
    assert loc.last_match is not None and loc.last_match.ok and not loc.fault
