"""bench.scenarios' summary: a timed-out demo counts at the limit, and every failed seed is named."""

from __future__ import annotations

import argparse

import pytest

from bench.scenarios import RANDOM_SEED0_RANGE, add_arguments, draw_seed0, summarize


def test_a_timeout_counts_at_the_limit_in_the_median_wall_time():
    results = [
        {"seed": 1, "success": True, "sim_duration_s": 50.0, "wall_s": 100.0},
        {"seed": 2, "success": True, "sim_duration_s": 60.0, "wall_s": 120.0},
        {"seed": 3, "success": False, "timed_out": True, "failure_reason": "demo did not finish"},
    ]
    out = summarize(results, timeout_s=400.0)
    assert out["median_wall_s"] == 120.0  # not (0 + 100 + 120) / ...: the timeout is 400 s
    assert out["max_wall_s"] == 400.0
    assert out["timed_out"] == 1
    assert out["success_rate"] == round(2 / 3, 3)
    assert out["median_sim_duration_s"] == 55.0


def test_every_failed_seed_is_listed_with_its_reason():
    results = [
        {"seed": 10, "success": False, "failure_reason": "grasp lost", "wall_s": 90.0},
        {"seed": 11, "success": True, "sim_duration_s": 40.0, "wall_s": 80.0},
        {"seed": 12, "success": False, "timed_out": True, "wall_s": 400.0, "failure_reason": "t/o"},
    ]
    out = summarize(results, timeout_s=400.0)
    assert out["failed_seeds"] == [
        {"seed": 10, "reason": "grasp lost"},
        {"seed": 12, "reason": "t/o"},
    ]
    assert out["failures"] == {"grasp lost": 1, "t/o": 1}
    assert out["timed_out"] == 1
    assert out["median_wall_s"] == 90.0


def test_a_refused_task_is_counted_apart_from_the_tried_ones_with_its_reason():
    reason = "the coordinator refused the task: 'box1' of 1.9 kg is too heavy"
    results = [
        {"seed": 1, "success": True, "sim_duration_s": 50.0, "wall_s": 100.0},
        {"seed": 2, "success": False, "refused": True, "failure_reason": reason, "wall_s": 9.0},
        {"seed": 3, "success": False, "failure_reason": "grasp lost", "wall_s": 90.0},
    ]
    out = summarize(results, timeout_s=400.0)
    assert out["success_rate"] == 0.5  # of the two tried
    assert out["success_rate_drawn"] == round(1 / 3, 3)
    assert out["refused"] == 1
    assert out["refused_seeds"] == [{"seed": 2, "reason": reason}]
    assert out["failed_seeds"] == [{"seed": 3, "reason": "grasp lost"}]


def test_no_results():
    out = summarize([], timeout_s=400.0)
    assert out["success_rate"] == 0.0
    assert out["median_wall_s"] is None and out["timed_out"] == 0 and out["failed_seeds"] == []


def test_seed0_takes_an_integer_or_random_and_refuses_the_rest():
    p = argparse.ArgumentParser()
    add_arguments(p)
    assert p.parse_args([]).seed0 == 1000
    assert p.parse_args(["--seed0", "2024"]).seed0 == 2024
    assert p.parse_args(["--seed0", "random"]).seed0 is None
    for bad in ("-3", "many", "1.5"):
        with pytest.raises(SystemExit):
            p.parse_args(["--seed0", bad])
    drawn = {draw_seed0() for _ in range(20)}
    assert len(drawn) > 1  # fresh each time
    assert all(RANDOM_SEED0_RANGE[0] <= s < RANDOM_SEED0_RANGE[1] for s in drawn)


def test_ray_campaigns_report_each_nodes_throughput_over_its_span() -> None:
    from bench.campaign import node_throughput

    def on(node: str, started: float, finished: float, wall: float) -> dict:
        n = {"node_id": node, "hostname": f"h-{node}", "started": started, "finished": finished}
        return {"success": True, "wall_s": wall, "node": n}

    results = [on("a", 0.0, 100.0, 100.0), on("a", 100.0, 180.0, 80.0), on("b", 5.0, 95.0, 90.0)]
    out = node_throughput([*results, {"success": False}])  # a result without a node is skipped
    assert out["a"] == {
        "hostname": "h-a",
        "scenarios": 2,
        "span_s": 180.0,
        "scenarios_per_hour": 40.0,
        "median_wall_s": 90.0,
    }
    assert out["b"]["scenarios"] == 1 and out["b"]["scenarios_per_hour"] == 40.0
    with pytest.raises(ValueError, match="cpus-per-scenario 0"):
        from bench.campaign import run_campaign

        run_campaign([], "auto", 0.0)


def test_a_stuck_demo_is_killed_with_every_process_below_it() -> None:
    import subprocess
    import sys

    from bench.scenarios import descendants, kill_tree

    # A parent whose child starts a session of its own, as the demo's processes do.
    code = (
        "import subprocess, sys, time; "
        "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'], "
        "start_new_session=True); print('up', flush=True); time.sleep(60)"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert parent.stdout is not None and parent.stdout.readline().strip() == "up"
    (child,) = descendants(parent.pid)
    kill_tree(parent.pid)
    parent.wait(timeout=10)
    for _ in range(100):
        try:
            with open(f"/proc/{child}/stat", encoding="ascii") as f:
                state = f.read().rsplit(")", 1)[1].split()[0]
        except FileNotFoundError:
            break
        if state == "Z":  # killed, waiting for init to reap it
            break
        __import__("time").sleep(0.05)
    else:
        raise AssertionError(f"process {child} below the demo outlived it")


def test_scenarios_on_a_site_have_their_own_result_file() -> None:
    import argparse

    from bench.scenarios import result_name

    assert result_name(argparse.Namespace(site="thesis")) == "scenarios"
    assert result_name(argparse.Namespace(site="lab")) == "scenarios_lab"
    for site, base, name in (
        ("thesis", "omni", "scenarios"),
        ("thesis", "differential", "scenarios_differential"),
        ("lab", "mixed", "scenarios_lab_mixed"),
    ):
        assert result_name(argparse.Namespace(site=site, base=base)) == name
    two = argparse.Namespace(site="thesis", base="omni", strategy="two-finger")
    assert result_name(two) == "scenarios_two_finger"
