"""Footprint geometry (common/footprint.py): the gap between rectangles."""

from __future__ import annotations

import math

import pytest

from common.description import FOOTPRINT_M
from common.footprint import footprint_gap_m


def test_gap_between_footprints_side_by_side_turned_and_overlapping() -> None:
    length, width = FOOTPRINT_M
    # Side by side along y, 0.3 m apart.
    assert footprint_gap_m((0.0, 0.0, 0.0), (0.0, width + 0.3, 0.0)) == pytest.approx(0.3)
    # Nose to tail along x, and the second one turned by 90 degrees.
    assert footprint_gap_m((0.0, 0.0, 0.0), (length + 0.2, 0.0, 0.0)) == pytest.approx(0.2)
    assert footprint_gap_m(
        (0.0, 0.0, 0.0), (length / 2 + width / 2 + 0.2, 0.0, math.pi / 2)
    ) == pytest.approx(0.2)
    # Corner to corner on the diagonal: the corners' distance.
    d = 0.1 / math.sqrt(2)
    assert footprint_gap_m((0.0, 0.0, 0.0), (length + d, width + d, 0.0)) == pytest.approx(0.1)
    assert footprint_gap_m((0.0, 0.0, 0.0), (0.3, 0.1, 1.0)) == 0.0
    # A box of its own extents against a robot.
    assert footprint_gap_m((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.25, 0.175)) == pytest.approx(
        1.0 - 0.25 - length / 2
    )
