"""bench planning: its carriers stand at the box's x faces, and a small run on the lab's map
gives every figure (planning itself is tested in test_coordinator_planning.py)."""

from __future__ import annotations

import argparse
import math

import pytest

from bench.planning import add_arguments, run, team_bases
from comanip.site_scenario import STANCE_M


def test_the_carriers_face_the_box_from_its_x_faces() -> None:
    bases = team_bases((1.0, 2.0, math.pi / 2), 0.6)
    assert bases["d1"] == pytest.approx((1.0, 2.0 - 0.3 - STANCE_M, math.pi / 2))
    assert bases["d2"] == pytest.approx((1.0, 2.0 + 0.3 + STANCE_M, -math.pi / 2))


def test_a_small_run_reports_every_figure() -> None:
    p = argparse.ArgumentParser()
    add_arguments(p)
    out = run(p.parse_args(["--site", "lab", "--n", "2", "--ref-n", "1"]))
    assert out["site"] == "lab" and out["n"] == 2
    planned = out["carry_planned"] + round(out["carry_straight_fraction"] * 2)
    assert planned + sum(out["carry_failed"].values()) == 2
    assert out["transit_planned"] + sum(out["transit_failed"].values()) == 2
    assert set(out["within_target"]) == set(out["targets"])
    with pytest.raises(ValueError, match="--n 0"):
        run(p.parse_args(["--n", "0"]))
