"""`comanip bench sim` runs end to end: a short run, its figures held to their targets' order of
magnitude (a tenth of the target; the targets themselves are for the full run on a quiet
machine), its counts to what the world's rates give."""

from __future__ import annotations

import argparse

import pytest

from bench import sim as bench_sim

pytestmark = pytest.mark.integration

SECONDS = 0.4


def test_bench_sim_reports_its_figures_and_conditions() -> None:
    out = bench_sim.run(argparse.Namespace(world="thesis", seconds=SECONDS))
    # The conditions: four robots, four VLP-16-like lidars, at the world's resolution and at the
    # VLP-16's own.
    assert out["robots"] == 4 and out["lidars"] == 4
    assert out["lidar_columns"] == 360 and out["lidar_beams"] == 16
    assert out["lidar_rays"] == 4 * 16 * 360
    assert out["lidar_columns_vlp16"] == bench_sim.VLP16_COLUMNS == 1800
    assert out["lidar_beams_vlp16"] == 16 and out["lidar_rays_vlp16"] == 4 * 16 * 1800
    assert out["lidar_rate_hz"] == out["lidar_rate_hz_vlp16"] == 10.0
    for suffix in ("", "_vlp16"):
        # The figures, each within an order of magnitude of its target.
        assert out[f"rtf_step_only{suffix}"] >= bench_sim.TARGET_STEP_ONLY / 10
        assert out[f"rtf_with_zenoh{suffix}"] >= bench_sim.TARGET_WITH_ZENOH / 10
        assert out[f"rtf_peer_mj_step{suffix}"] >= bench_sim.TARGET_STEP_ONLY / 10
        # The simulator's own loop does more than bare mj_step, and the Zenoh node more still,
        # but not an order of magnitude more.
        assert 0.1 <= out[f"ratio_step_only_to_peer{suffix}"] <= 1.2
        assert 0.02 <= out[f"ratio_with_zenoh_to_peer{suffix}"] <= 1.2
        # The Zenoh run is SECONDS / 2 of sim time: a joint state per robot at 100 Hz and a sweep
        # per lidar at 10 Hz, received on loopback. Sensor puts are best effort (Zenoh drops under
        # congestion rather than stall the physics), and the receiver here shares the
        # interpreter with the simulator's loop at its full speed: what it loses measures the CPU
        # it got, not the transport (a third of the joint states with two busy loops on two
        # cores). At most half of either kind.
        zenoh_s = SECONDS / 2
        assert out[f"published_joint_states{suffix}"] == pytest.approx(4 * 100 * zenoh_s, abs=4)
        assert out[f"published_scans{suffix}"] == pytest.approx(4 * 10 * zenoh_s, abs=4)
        for kind, lost in (("joint_states", 0.5), ("scans", 0.5)):
            published = out[f"published_{kind}{suffix}"]
            assert out[f"{kind}{suffix}"] >= published - max(1, lost * published)
