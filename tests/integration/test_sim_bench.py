"""`comanip bench sim` runs end to end (a short run; the figures themselves are not asserted)."""

from __future__ import annotations

import argparse

import pytest

from bench import sim as bench_sim

pytestmark = pytest.mark.integration


def test_bench_sim_reports_the_required_keys() -> None:
    out = bench_sim.run(argparse.Namespace(world="thesis", seconds=0.4))
    for key in ("robots", "lidar_rays", "rtf_step_only", "rtf_with_zenoh", "rtf_peer_mj_step"):
        assert key in out
    assert out["robots"] == 4 and out["lidar_rays"] == 4 * 16 * 360
    assert out["scans"] > 0 and out["joint_states"] > 0
    assert out["rtf_step_only"] > 0 and out["rtf_with_zenoh"] > 0
