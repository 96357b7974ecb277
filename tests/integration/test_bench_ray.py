"""`comanip bench scenarios --ray auto`: each demo a Ray task on a local Ray instance (real Ray,
real demos: simulator, agents, coordinator on the node's loopback), gathered and summarized as
without Ray, with each node's throughput."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.integration, pytest.mark.timeout(900)]


def test_a_campaign_runs_its_demos_as_ray_tasks_and_reports_per_node(tmp_path: Path) -> None:
    out = tmp_path / "scenarios.json"
    runs = tmp_path / "runs"
    env = {**os.environ, "MUJOCO_GL": "osmesa", "RAY_ADDRESS": ""}  # a local instance
    # One fleet at a time on this machine's two cores (--cpus-per-scenario 2).
    cmd = [
        sys.executable, "-m", "comanip", "bench", "scenarios", "--n", "2", "--seed0", "1000",
        "--peer-n", "0", "--ideal-n", "0", "--ray", "auto", "--timeout-s", "240",
        "--runs-dir", str(runs), "--json", "--out", str(out),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        _, err = proc.communicate(timeout=800)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # the bench stops its Ray tasks and their demos
        proc.communicate(timeout=90)
        raise
    assert proc.returncode == 0, err[-2000:]
    result = json.loads(out.read_text())["result"]
    assert result["n"] == 2 and result["seeds"] == [1000, 1001]
    # Both demos ran on the node: each gave its own result or was stopped at the limit (how far
    # a carry gets depends on the machine's load, not on Ray).
    for failed in result["failed_seeds"]:
        assert "printed no result" not in failed["reason"], failed
    ray = result["ray"]
    assert ray["address"] == "auto" and ray["cpus_per_scenario"] == 2.0
    (node,) = ray["nodes"].values()
    assert node["scenarios"] == 2 and node["scenarios_per_hour"] > 0
    # Each demo kept its report on the node that ran it, in a folder of its own.
    (campaign,) = runs.iterdir()
    assert sorted(p.name for p in campaign.iterdir()) == ["seed1000", "seed1001"]
    for seed in ("seed1000", "seed1001"):
        (report,) = (campaign / seed).iterdir()
        assert (report / "logs").is_dir() and any((report / "logs").iterdir())
