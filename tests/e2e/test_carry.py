"""The cooperative carry end to end: a simulator, four agents and a coordinator as real
processes on a loopback router (multicast off), the task submitted through the user CLI."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from comanip.demo import resolve_rate
from comanip.report import MIN_LIFT_M
from comanip.scenario import Scenario, site_scenario, world_for
from common.messages import TaskEvent, TaskReply, TaskRequest, TaskSpec, Truth
from coordinator.phases import PhaseConfig
from coordinator.settings import CoordinatorSettings
from lab.loopback import Fleet
from tests.until import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]
# The demo test's timeout [s]: about 110 s on a loaded two-core machine, but above its own
# bounds (the demo's task limit, 320 s of wall time at --rate auto, 0.5 there; 400 s for the
# whole run, then 60 s to stop), so that they fail first and say why.
DEMO_TIMEOUT_S = 600

ROBOTS = ("d1", "d2", "d3", "d4")
SCENARIO = Scenario(
    box_size=(0.5, 0.35, 0.25), box_mass_kg=1.2, box_pose=(0.0, 0.0, 0.0), goal=(1.2, 0.6, 0.5)
)


def start_fleet(
    f: Fleet,
    tmp: Path,
    slow: dict[str, float] | None = None,
    oracle: bool = False,
    scenario: Scenario = SCENARIO,
    rate: str = "1.0",
    coordinator_args: tuple[str, ...] = (),
) -> Path:
    """Simulator, the four agents (``slow``: base speed scale per robot, a fault flag) and the
    coordinator, all up and seen by the coordinator."""
    wf = tmp / "world.yaml"
    wf.write_text(world_for(scenario).to_yaml())
    f.start_sim(wf, rate=rate)
    for rid in ROBOTS:
        extra = ["--base-speed-scale", str(slow[rid])] if slow and rid in slow else []
        f.start_agent(rid, *extra)
    start_coordinator(f, tmp, oracle, coordinator_args)
    f.wait_alive(
        {f.keys.robot_alive(r) for r in ROBOTS} | {f.keys.sim_alive, f.keys.coordinator_alive}, 120
    )
    replies: list[TaskReply] = []

    def sees_the_fleet() -> bool:
        reply = f.query(f.keys.coordinator_tasks, TaskRequest(op="fleet"), TaskReply)
        assert isinstance(reply, TaskReply)
        replies.append(reply)
        up = sum(1 for e in reply.fleet if e.alive and e.variant and e.mode != "fault")
        return up == len(ROBOTS)

    wait_until(
        sees_the_fleet,
        60,
        "the coordinator to see the fleet",
        poll_s=0.2,
        show=lambda: replies[-1].fleet,
    )
    return wf


def start_coordinator(
    f: Fleet, tmp: Path, oracle: bool = False, extra: tuple[str, ...] = ()
) -> None:
    args = ["coordinator", "--db", str(tmp / "tasks.db"), *extra]
    if oracle:
        args.append("--oracle")
    f.start("coordinator", *args)


def submit(f: Fleet) -> str:
    spec = TaskSpec(object_id="box1", goal=np.array(SCENARIO.goal), strategy="flat")
    reply = f.query(f.keys.coordinator_tasks, TaskRequest(op="submit", task=spec), TaskReply)
    assert isinstance(reply, TaskReply) and reply.ok, reply
    return reply.tasks[0].task_id


def events(f: Fleet, task_id: str) -> list[TaskEvent]:
    with f.cond:
        return [
            m for _, m in f.samples.get(f.keys.task_events(task_id), []) if isinstance(m, TaskEvent)
        ]


def wait_event(f: Fleet, task_id: str, pred, timeout_s: float, after: float = 0.0) -> TaskEvent:
    _, ev = f.wait_for(
        f.keys.task_events(task_id),
        lambda m: isinstance(m, TaskEvent) and pred(m),
        timeout_s,
        after=after,
    )
    assert isinstance(ev, TaskEvent)
    return ev


def wait_under_way(f: Fleet, rid: str, after: float, timeout_s: float = 30.0) -> None:
    """Until ``rid`` moves on a goal it got after monotonic time ``after`` (its approach)."""
    f.wait_for(
        f.keys.robot_state(rid),
        lambda m: m.mode == "moving" and bool(m.goal_id) and not m.goal_reached,
        timeout_s,
        after=after,
    )


def test_agent_killed_mid_approach_fails_with_a_reason(tmp_path):
    with Fleet(tmp_path) as f:
        start_fleet(f, tmp_path)
        tid = submit(f)
        t_assigned, _ = f.wait_for(
            f.keys.task_events(tid), lambda m: isinstance(m, TaskEvent) and m.kind == "assigned", 60
        )
        wait_under_way(f, "d1", t_assigned)
        # The time first: the coordinator may hold the task before kill() has reaped the process.
        t_kill = time.monotonic()
        f.procs["agent-d1"].kill()
        # d1 may have been held for a passing fault just before (a late driver state on a
        # loaded machine): the coordinator then reports the hold's new cause.
        held = wait_event(
            f,
            tid,
            lambda m: (
                m.kind in ("held", "failed")
                and ("robot d1 lost" in m.detail or "robot d1 silent" in m.detail)
            ),
            20,
            after=t_kill,
        )
        assert held.kind == "held", held.detail
        # The thesis fleet has no spare robot with an arm: the partner holds while d1 has the
        # coordinator's grace period (30 s of its clock, the sim's) to come back; it does not, so
        # the task fails, with the reason, when the grace is over (events carry the sim time; a
        # loaded machine runs the sim slower than real time, so the wall-time bound only keeps a
        # hang from lasting).
        end = wait_event(f, tid, lambda m: m.kind in ("failed", "done"), 120, after=t_kill)
        assert end.kind == "failed" and "d1" in end.detail and "spare" in end.detail
        grace = CoordinatorSettings().lost_grace_s
        # (Measured from the hold: one for a passing fault may have begun a little earlier.)
        assert end.stamp - held.stamp <= grace + 5.0, (held.stamp, end.stamp)
        # Nothing hangs: the coordinator still answers and the partner holds.
        reply = f.query(f.keys.coordinator_tasks, TaskRequest(op="show", task_id=tid), TaskReply)
        assert isinstance(reply, TaskReply) and reply.tasks[0].status == "failed"


def test_a_slowed_robot_is_waited_for_and_both_reach_pre_grasp_together(tmp_path):
    """d1's base runs at 0.15 of its speed (a fault flag its MPC does not know of): the partners
    wait short of their pre-grasps for the last one (re-timed if its Plans show it slipping),
    go the rest of the way on one timed profile, and arrive within 0.5 s of each other."""
    with Fleet(tmp_path) as f:
        # At the demo's sim rate for this machine: timing is what is measured.
        rate = resolve_rate("auto")
        start_fleet(f, tmp_path, slow={"d1": 0.15}, rate=rate)
        tid = submit(f)
        wait_event(f, tid, lambda m: m.kind == "assigned", 60 / float(rate))
        arrived = wait_event(f, tid, lambda m: m.kind in ("arrived", "failed"), 240 / float(rate))
        assert arrived.kind == "arrived", arrived.detail
        assert arrived.data["arrival_spread_s"] <= 0.5, arrived.data
        # The synchronized stretch: every robot waited at its staging pose for the others.
        staged = [e for e in events(f, tid) if e.kind == "phase" and e.phase == "pre_grasp"]
        assert staged and "staging pose" in staged[0].detail, [e.detail for e in events(f, tid)]


def test_a_box_sliding_out_of_a_soft_squeeze_is_not_held_grasped_again_twice_then_fails(
    tmp_path,
):
    """Pads squeezing 0.5 N (friction 1.5: 1.5 N of hold) on a 1.2 kg box: it stays on the
    floor as they rise along its faces (a tall box: they stay on them). The coordinator sees
    the pads bear none of it (the agents' measured loads), grasps it again from the pre-grasp
    twice, then fails with the reason; the box never left the floor (the simulator's truth)."""
    tall = dataclasses.replace(SCENARIO, box_size=(0.5, 0.35, 0.4))
    with Fleet(tmp_path) as f:
        start_fleet(f, tmp_path, scenario=tall, coordinator_args=("--squeeze-n", "0.5"))
        tid = submit(f)
        end = wait_event(f, tid, lambda m: m.kind in ("failed", "done"), 400)
        assert end.kind == "failed", end.detail
        assert "box not held" in end.detail and "after 2 regrasps" in end.detail, end.detail
        evs = events(f, tid)
        again = [e for e in evs if e.kind == "phase" and e.phase == "pre_grasp"][1:]
        assert len(again) == 2 and all("grasping it again" in e.detail for e in again), [
            (e.kind, e.phase, e.detail) for e in evs
        ]
        # Each time within 2 s of the end of the lift's rise (the carry phase's start; the rise
        # itself slows with the time scaling, as a loaded machine's robots lag).
        rises = [e for e in evs if e.kind == "phase" and e.phase == "carry"]
        for rise, back in zip(rises, [*again, end], strict=True):
            assert 0.0 <= back.stamp - rise.stamp <= 2.0, (rise.stamp, back.stamp, back.detail)
        with f.cond:
            truth = [m for _, m in f.samples.get(f.keys.sim_truth, []) if isinstance(m, Truth)]
        z = [float(o.pose[2]) for m in truth for o in m.objects if o.object_id == "box1"]
        assert z and max(z) - min(z) < MIN_LIFT_M, (min(z), max(z))


def test_coordinator_killed_and_restarted_resumes_the_task(tmp_path):
    with Fleet(tmp_path) as f:
        start_fleet(f, tmp_path)
        tid = submit(f)
        t_assigned, _ = f.wait_for(
            f.keys.task_events(tid), lambda m: isinstance(m, TaskEvent) and m.kind == "assigned", 60
        )
        wait_under_way(f, "d1", t_assigned)
        f.procs["coordinator"].kill()
        # The old coordinator's token goes with its session; only then is "alive" the new one.
        f.wait_gone({f.keys.coordinator_alive})
        start_coordinator(f, tmp_path)
        f.wait_alive({f.keys.coordinator_alive}, 60)
        # The store had the task: the new coordinator answers for it and takes it up again.
        reply = f.query(f.keys.coordinator_tasks, TaskRequest(op="show", task_id=tid), TaskReply)
        assert isinstance(reply, TaskReply) and reply.ok and reply.tasks[0].task_id == tid
        assert any(h["phase"] == "approach" for h in reply.tasks[0].history)
        ev = wait_event(
            f,
            tid,
            lambda m: (
                m.kind in ("failed", "assigned") or (m.kind == "phase" and m.phase == "pre_grasp")
            ),
            150,
        )
        assert ev.kind != "failed", ev.detail
        listed = f.query(f.keys.coordinator_tasks, TaskRequest(op="list"), TaskReply)
        assert isinstance(listed, TaskReply) and [t.task_id for t in listed.tasks] == [tid]


def test_cli_rejects_what_cannot_be_done(tmp_path):
    with Fleet(tmp_path) as f:
        start_fleet(f, tmp_path)
        base = [sys.executable, "-m", "comanip", "task", "carry", *f.client.to_args()]
        for extra, needle in (
            (["--object", "box1", "--to", "1,1,0", "--robots", "d1,d9"], "unknown robot"),
            (["--object", "box1", "--to", "1,1,0", "--robots", "d1,d3"], "no arm"),
            (["--object", "box1", "--to", "90,1,0"], "unreachable goal"),
        ):
            p = subprocess.run(base + extra, capture_output=True, text=True, timeout=60)
            assert p.returncode != 0 and needle in p.stderr, (extra, p.stdout, p.stderr)
        # A goal on a robot outside the team (d4, parked): the box would end on it. The task
        # fails as soon as its team is known, with the reason, instead of pushing into d4.
        reply = f.query(f.keys.coordinator_tasks, TaskRequest(op="fleet"), TaskReply)
        assert isinstance(reply, TaskReply)
        d4 = next(e for e in reply.fleet if e.robot_id == "d4")
        spec = TaskSpec(
            object_id="box1",
            goal=np.array([d4.base_pose[0], d4.base_pose[1], 0.0]),
            strategy="flat",
        )
        sub = f.query(f.keys.coordinator_tasks, TaskRequest(op="submit", task=spec), TaskReply)
        assert isinstance(sub, TaskReply) and sub.ok, sub
        tid = sub.tasks[0].task_id
        end = wait_event(f, tid, lambda m: m.kind in ("failed", "assigned", "done"), 90)
        assert end.kind == "failed" and "not clear" in end.detail and "d4" in end.detail, end.detail


@contextlib.contextmanager
def demo(*args: str, **popen: Any) -> Iterator[subprocess.Popen[str]]:
    """``comanip demo <args>`` as a child process, told to stop with SIGTERM on the way out if it
    still runs (a test that failed or timed out): the demo then stops its fleet. A SIGKILL
    would leave the fleet running, its processes in sessions of their own."""
    proc = subprocess.Popen([sys.executable, "-m", "comanip", "demo", *args], text=True, **popen)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()


def assert_carried(result: dict[str, Any], stderr: str) -> None:
    """A demo's carry succeeded by the simulator's ground truth: the box placed within the
    coordinator's tolerances and lifted on the way."""
    assert result["success"], (result["failure_reason"], stderr[-3000:])
    cfg = PhaseConfig()
    assert result["box_final_error_m"] <= cfg.goal_tolerance_m, result
    assert result["box_final_yaw_error_rad"] <= cfg.goal_tolerance_rad, result
    assert result["box_max_lift_m"] >= MIN_LIFT_M, result


@pytest.mark.timeout(DEMO_TIMEOUT_S)
def test_demo_runs_end_to_end_reports_and_leaves_nothing_behind():
    # The default demo: datasheet sensor noise, every agent localizing on the site map.
    with demo("--json", stdout=subprocess.PIPE, stderr=subprocess.PIPE) as p:
        stdout, stderr = p.communicate(timeout=400)
    result = json.loads(stdout.strip().splitlines()[-1])
    for key in (
        "success",
        "failure_reason",
        "sim_duration_s",
        "wall_s",
        "box_final_error_m",
        "box_final_yaw_error_rad",
        "max_grasp_stretch_m",
        "min_clearance_m",
        "mpc_rate_hz_min",
        "localization_error_m_max",
        "report_dir",
    ):
        assert key in result, key
    assert (p.returncode == 0) == bool(result["success"])
    # The default carry succeeds, with the box placed within the coordinator's tolerances (the
    # simulator's ground truth), lifted on the way and the grasp held.
    assert_carried(result, stderr)
    assert result["max_grasp_stretch_m"] <= PhaseConfig().max_stretch_m, result
    # Every agent localized on the site map all along (no ground truth in the loop): the worst
    # moment of four robots over the run, where odometry alone drifts by tens of centimetres
    # (`bench localization` has the distribution: p95 about 1 cm).
    assert result["localization_error_m_max"] <= 0.04, result
    report = Path(result["report_dir"])
    for name in ("metrics.json", "events.json", "progress.json", "topdown.png", "world.yaml"):
        assert (report / name).is_file(), name
    events = json.loads((report / "events.json").read_text())
    # Perception found the box and the coordinator negotiated the grasp and started the approach.
    assert any(e["kind"] == "assigned" for e in events), events[:5]
    assert any(e["kind"] == "phase" and e["phase"] == "approach" for e in events)
    assert result["mpc_rate_hz_min"] is not None and result["mpc_rate_hz_min"] > 0
    assert result["min_clearance_m"] is not None and result["min_clearance_m"] >= 0.05
    check_run_mcap(report / "run.mcap", result["sim_duration_s"])
    left = subprocess.run(["pgrep", "-f", f"{report}/world.yaml"], capture_output=True, text=True)
    assert left.stdout.strip() == "", f"processes left behind: {left.stdout}"


def test_the_lab_demo_carries_the_box_round_the_partition_without_touching_anything():
    # The lab's own task: the box west of the partition, its goal east of it; the team with the
    # box is wider than the partition's 1.2 m opening, so its planned path turns it through.
    with demo("--site", "lab", "--json", stdout=subprocess.PIPE, stderr=subprocess.PIPE) as p:
        stdout, stderr = p.communicate(timeout=600)
    result = json.loads(stdout.strip().splitlines()[-1])
    assert result["success"], (result["failure_reason"], stderr[-3000:])
    # A planned path, not the straight line (which the planner reports at its own length): it
    # swerves to take the team through the opening, a few centimetres longer.
    scenario = site_scenario("lab")
    straight = float(np.hypot(*np.subtract(scenario.goal[:2], scenario.box_pose[:2])))
    assert result["path_length_m"] > straight + 0.01, result
    assert result["plan_ms"] > 0.0, result
    # No robot and not the box ever touched an obstacle or a wall (the simulator's contacts),
    # and each kept the planner's margin (ground truth against the world's exact shapes).
    assert result["static_contacts"] == [], result["static_contacts"]
    assert result["min_static_clearance_m"] >= 0.05, result
    assert result["box_final_error_m"] <= PhaseConfig().goal_tolerance_m, result
    assert result["min_clearance_m"] >= 0.05, result


@pytest.mark.timeout(DEMO_TIMEOUT_S)
@pytest.mark.parametrize("base", ["mixed"])
def test_a_team_with_differential_carriers_carries_the_default_box(base):
    # The default scenario with one carrier on a differential base (no sideways motion): the box
    # goes at an angle to the stances, across d2's heading. Both carriers differential ("base"
    # differential) passed 5 of 6 runs: in one, re-timings of the approach restarted the
    # turned stance's last turn until the approach timed out (docs/control.md).
    with demo("--base", base, "--json", stdout=subprocess.PIPE, stderr=subprocess.PIPE) as p:
        stdout, stderr = p.communicate(timeout=400)
    result = json.loads(stdout.strip().splitlines()[-1])
    assert_carried(result, stderr)
    assert result["min_clearance_m"] >= 0.05, result
    report = Path(result["report_dir"])
    world = yaml.safe_load((report / "world.yaml").read_text())
    kinds = {r["id"]: r.get("base", "omni") for r in world["robots"]}
    assert kinds["d2"] == "differential" and kinds["d1"] == ("omni" if base == "mixed" else base)
    # A differential carrier drove along its travel: carrying the box across its heading it
    # turned on the spot first (the simulator's ground truth of its base).
    with (report / "run.mcap").open("rb") as fh:
        yaws = [
            json.loads(m.data)["robots"]["d2"][2]
            for _s, _c, m in make_reader(fh).iter_messages(topics=["/truth"])
        ]
    turned = np.abs(np.unwrap(np.asarray(yaws)) - yaws[0])
    assert float(np.max(turned)) > 0.6, float(np.max(turned))


@pytest.mark.timeout(DEMO_TIMEOUT_S)
def test_the_default_box_carried_by_two_finger_pinches_of_its_corner_edges():
    # The thesis's second grasp: each robot pinches one of two diagonally opposite vertical
    # edges between its fingers' pads, under the default sensor noise.
    with demo(
        "--strategy", "two-finger", "--json", stdout=subprocess.PIPE, stderr=subprocess.PIPE
    ) as p:
        stdout, stderr = p.communicate(timeout=500)
    result = json.loads(stdout.strip().splitlines()[-1])
    assert_carried(result, stderr)
    assert result["regrasps"] == 0, result
    # Held up, the box was in both robots' hands all along, each pinch pressing with newtons
    # (the simulator's contacts, as the run's record has them).
    report = Path(result["report_dir"])
    with (report / "run.mcap").open("rb") as fh:
        truth = [
            json.loads(m.data) for _s, _c, m in make_reader(fh).iter_messages(topics=["/truth"])
        ]
    z0 = truth[0]["objects"][0]["z"]
    up = [t["objects"][0] for t in truth if t["objects"][0]["z"] > z0 + 0.05]
    assert len(up) > 50, len(up)
    for o in up:
        assert set(o["contact_forces_n"]) == {"d1", "d2"}, o
        assert min(o["contact_forces_n"].values()) > 2.0, o


def check_run_mcap(path: Path, sim_duration_s: float) -> None:
    """The run's MCAP, read with the ``mcap`` reader and its protobuf decoder: every channel
    with Foxglove's schema, the whole run in sim time, and the task's end in its log."""
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {ch.topic: ch for ch in summary.channels.values()}
        want = {"/tf", "/scene", "/events", "/tasks", "/map", "/map/obstacles", "/truth"} | {
            f"/robots/{r}/state" for r in ROBOTS
        }
        assert want <= set(topics), sorted(topics)
        for topic, schema in (
            ("/tf", "foxglove.FrameTransforms"),
            ("/scene", "foxglove.SceneUpdate"),
            ("/events", "foxglove.Log"),
            ("/map", "foxglove.Grid"),
            ("/map/obstacles", "foxglove.SceneUpdate"),
        ):
            assert summary.schemas[topics[topic].schema_id].name == schema
        counts = {
            summary.channels[c].topic: n
            for c, n in summary.statistics.channel_message_counts.items()
        }
        times = [m.log_time for _s, _c, m in reader.iter_messages(topics=["/tf"])]
        span_s = (max(times) - min(times)) / 1e9
        # Log times are sim time: the recording spans the run, at several scenes a second.
        assert span_s >= 0.9 * sim_duration_s, (span_s, sim_duration_s)
        assert counts["/tf"] >= 5 * span_s, counts
        lines = [p.message for _s, _c, _m, p in reader.iter_decoded_messages(topics=["/events"])]
        assert any(line.startswith("done") for line in lines), lines[-5:]
        boxes = {
            e.id
            for _s, _c, _m, p in reader.iter_decoded_messages(topics=["/scene"])
            for e in p.entities
            if e.id.startswith("truth/")
        }
        assert boxes, "the simulator's box is in the scene"
        # The physics' squeeze on the box, per robot, while it was held.
        squeezes = [
            f
            for _s, _c, m in reader.iter_messages(topics=["/truth"])
            for o in json.loads(m.data)["objects"]
            for f in o["contact_forces_n"].values()
        ]
        assert max(squeezes, default=0.0) > 5.0, "contact forces in the record"


def wait_fleet_up(runs: Path, timeout_s: float = 90.0) -> None:
    """Until the coordinator of the demo writing under ``runs`` has seen every robot join."""

    def up() -> bool:
        logs = list(runs.glob("*/logs/coordinator.log"))
        text = logs[0].read_text(errors="replace") if logs else ""
        return all(f"robot {r} joined" in text for r in ROBOTS)

    wait_until(up, timeout_s, f"the demo's fleet up (its coordinator's log in {runs})", poll_s=0.2)


def test_a_demo_stopped_by_sigterm_or_sigint_leaves_nothing_behind(tmp_path):
    # Killed with SIGTERM, a benchmark once SIGKILLed its demo and left a whole fleet running
    # (the demo, started as a shell's background job, had SIGINT ignored).
    for sig in (signal.SIGTERM, signal.SIGINT):
        runs = tmp_path / sig.name
        with demo(
            "--json",
            "--runs-dir",
            str(runs),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
        ) as proc:
            # The whole fleet up: the coordinator has seen every robot join.
            wait_fleet_up(runs)
            world = next(runs.glob("*/world.yaml"))
            assert subprocess.run(
                ["pgrep", "-f", str(world)], capture_output=True, text=True
            ).stdout.strip()
            proc.send_signal(sig)
            out, _ = proc.communicate(timeout=60)
        assert proc.returncode != 0
        assert json.loads(out.strip().splitlines()[-1])["failure_reason"] == "interrupted"
        left = subprocess.run(["pgrep", "-f", str(world)], capture_output=True, text=True)
        assert left.stdout.strip() == "", f"processes left behind after {sig.name}: {left.stdout}"
