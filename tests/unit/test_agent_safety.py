"""The base safety filter (agents/safety.py): footprint gaps and the filtered twist."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.safety import Neighbour, filter_base_twist
from comanip.report import footprint_distance
from common.errors import InvalidInputError
from common.footprint import footprint_corners, nearest_points


def test_nearest_points_match_a_dense_boundary_sampling() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        a = (0.0, 0.0, rng.uniform(-math.pi, math.pi))
        r, th = rng.uniform(0.9, 2.0), rng.uniform(-math.pi, math.pi)
        b = (r * math.cos(th), r * math.sin(th), rng.uniform(-math.pi, math.pi))
        gap, pa, pb = nearest_points(footprint_corners(a), footprint_corners(b))
        sampled = footprint_distance(a, b)
        # The sampling (12 points per edge) only ever overestimates the true gap.
        assert gap <= sampled + 1e-9
        assert sampled - gap < 0.02
        assert abs(float(np.hypot(*(pa - pb))) - gap) < 1e-9


def test_overlapping_footprints_have_no_gap() -> None:
    gap, _, _ = nearest_points(footprint_corners((0, 0, 0)), footprint_corners((0.3, 0.1, 0.4)))
    assert gap == 0.0


def test_a_clear_peer_leaves_the_command_alone() -> None:
    u = np.array([0.4, 0.1, 0.2])
    res = filter_base_twist((0, 0, 0), u, [Neighbour((3.0, 0.0, 0.0))], 0.12, 2.0)
    assert not res.active
    assert np.array_equal(res.twist, u)


def test_moving_away_or_alongside_is_not_restricted() -> None:
    # A peer just in front (gap 0.11 m, under the clearance): backing off is allowed as asked.
    peer = [Neighbour((0.69 + 0.11, 0.0, 0.0))]
    back = filter_base_twist((0, 0, 0), np.array([-0.3, 0.0, 0.0]), peer, 0.12, 2.0)
    assert np.allclose(back.twist, [-0.3, 0.0, 0.0])


def _head_on(filtered: bool, clearance: float = 0.12) -> list[float]:
    """Two robots driving head on at 0.5 m/s for 6 s, integrated at 100 Hz: the footprint gaps."""
    dt = 0.01
    a, b = np.array([0.0, 0.0, 0.0]), np.array([2.0, 0.05, math.pi])
    gaps = []
    for _ in range(600):
        u = np.array([0.5, 0.0, 0.0])
        ua = filter_base_twist(a, u, [Neighbour(tuple(b))], clearance, 2.0).twist if filtered else u
        ub = filter_base_twist(b, u, [Neighbour(tuple(a))], clearance, 2.0).twist if filtered else u
        for pose, v in ((a, ua), (b, ub)):
            c, s = math.cos(pose[2]), math.sin(pose[2])
            pose += dt * np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
        gaps.append(nearest_points(footprint_corners(a), footprint_corners(b))[0])
    return gaps


def test_head_on_approach_is_slowed_to_the_barrier_and_keeps_the_clearance() -> None:
    gaps = _head_on(filtered=True)
    assert min(gaps) >= 0.12 - 0.005
    assert gaps[-1] < 0.12 + 0.03, "they close in up to the clearance, not stop far away"
    # Control: unfiltered, the same run drives one footprint into the other.
    assert min(_head_on(filtered=False)) == 0.0


def test_a_robot_below_the_clearance_is_pushed_back_out() -> None:
    peer = [Neighbour((0.69 + 0.05, 0.0, 0.0))]
    res = filter_base_twist((0, 0, 0), np.zeros(3), peer, 0.12, 2.0)
    assert res.active and res.twist[0] < 0.0
    assert res.min_gap_m == pytest.approx(0.05)


def test_two_peers_at_once_are_both_respected() -> None:
    peers = [Neighbour((0.69 + 0.13, 0.0, 0.0)), Neighbour((0.0, 0.52 + 0.13, 0.0))]
    u = np.array([0.5, 0.5, 0.0])
    res = filter_base_twist((0, 0, 0), u, peers, 0.12, 2.0)
    # Each closing speed within its barrier: 0.5 * 2.0 * (0.13 - 0.12) = 0.01 m/s.
    assert res.twist[0] <= 0.01 + 1e-3 and res.twist[1] <= 0.01 + 1e-3


def test_differential_base_is_filtered_in_its_own_twist() -> None:
    peer = [Neighbour((0.69 + 0.15, 0.0, 0.0))]
    res = filter_base_twist((0, 0, 0), np.array([0.5, 0.0]), peer, 0.12, 2.0, kind="diff")
    assert res.active and res.twist.shape == (2,) and res.twist[0] <= 0.03 + 1e-3


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"kind": "tank"}, "tank"),
        ({"clearance_m": -0.1}, "clearance_m"),
        ({"rate_per_s": 0.0}, "rate_per_s"),
    ],
)
def test_bad_settings_are_named(kwargs: dict, needle: str) -> None:
    args = {"clearance_m": 0.12, "rate_per_s": 2.0, "kind": "omni", **kwargs}
    with pytest.raises(InvalidInputError, match=needle):
        filter_base_twist((0, 0, 0), np.zeros(3), [], **args)
