"""Live agent figures beside the raw Zenoh round trip: MPC and state rates, plan reaction time.

Starts a simulator and three agents (d1, d2 with arms, d3 sensors only) as real processes on a
loopback router, then:

* ``mpc_rate_hz_wall`` / ``mpc_rate_hz_sim``: d1's replans per second on the wall clock and on
  the sim clock while it shuttles between goals: the agent publishes one Plan per replan, the
  wall clock is the observer's receive time of each, the sim clock its ``stamp`` (the sim time of
  the driver state it began from). Each is the 5th percentile over 1 s windows (sliding, in
  steps of ``WINDOW_STEP_S``) of the plans counted in the window. The loop runs on a
  ``1 / mpc_rate_hz`` grid of the sim clock, so 50 Hz is the sim figure's ceiling; a slow loop
  shows on the wall clock even when the simulator, starved too, slows the sim clock with it;
* ``sim_time_dropped_s``: the sim time the paced simulator dropped during that measurement
  (``Clock.dropped_s``, its difference across the window), and ``sim_rtf_measured``, the sim
  clock's advance over the window's wall time;
* ``mpc_rate_hz_reported``: the rate d1 reports in its RobotState (the median; its own count on
  the sim clock, the figure this bench reported as ``mpc_rate_hz`` before);
* ``state_rate_hz``: d1's RobotStates per wall second;
* ``plan_reaction_ms_p50`` / ``_p99``: from d1 publishing a changed Plan (a new goal) to d2
  publishing a Plan that lists it (``peer_plans``), both as received by an observer;
* ``zenoh_rtt_ms_p50``: the named peer: a raw publish -> echo -> receive round trip between two
  sessions on the same router, the transport floor under any reaction time;
* ``detection_error_m``: d3's box detection against the simulator's ground truth.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from common.messages import (
    Clock,
    Goal,
    GoalKind,
    GoalReply,
    Message,
    ObjectDetection,
    Plan,
    RobotMode,
    RobotState,
    Truth,
)
from common.se3 import pose_from_xyzquat
from lab.loopback import Fleet
from sim.world_config import BoxConfig, BoxPose, Pose2D, RobotConfig, WorldConfig

#: The rates' windows [s] and the step they slide by [s].
WINDOW_S = 1.0
WINDOW_STEP_S = 0.1
#: What the MPC loop's rate is held to, on both clocks [Hz], and that no sim time is dropped.
TARGET_MPC_RATE_HZ = 50.0
TARGET_SIM_TIME_DROPPED_S = 0.0
#: The simulator's real-time factor (``comanip sim --rate``).
SIM_RATE = 1.0


def windowed_rates_hz(times: list[float], window_s: float = WINDOW_S) -> list[float]:
    """Events per second in each ``window_s`` window ``[t, t + window_s)`` within the span of
    ``times`` [s], sliding by ``WINDOW_STEP_S`` (none if the span is not a window and a step)."""
    t = np.sort(np.asarray(times, dtype=float))
    if len(t) < 2 or t[-1] - t[0] < window_s + WINDOW_STEP_S:
        return []
    # Edges half a step off the first event, so that events on a grid do not fall on them.
    starts = np.arange(t[0] + WINDOW_STEP_S / 2, t[-1] - window_s, WINDOW_STEP_S)
    counts = np.searchsorted(t, starts + window_s, side="left") - np.searchsorted(
        t, starts, side="left"
    )
    return [float(c) / window_s for c in counts]


def grid_slots_missed(stamps: list[float], period_s: float) -> int:
    """Slots of a ``period_s`` grid [s] with no plan between consecutive ``stamps`` [s]: a gap
    of k periods misses k - 1 (a cycle that overran its period, or the grid started again)."""
    gaps = np.diff(np.sort(np.asarray(stamps, dtype=float)))
    return int(sum(max(0, round(g / period_s) - 1) for g in gaps))


def _max_gap_ms(times: list[float]) -> float:
    """The longest interval between consecutive ``times`` [s], in ms."""
    return float(np.diff(np.sort(times)).max() * 1e3) if len(times) >= 2 else 0.0


def _p5(xs: list[float]) -> float:
    return float(np.percentile(xs, 5)) if xs else 0.0


def _plan_for_goal(goal_id: str) -> Callable[[Message], bool]:
    """Whether a message is a Plan for ``goal_id``."""
    return lambda m: isinstance(m, Plan) and m.goal_id == goal_id


def _plan_listing(peer: str, plan_id: int) -> Callable[[Message], bool]:
    """Whether a message is a Plan that lists ``peer``'s plan ``plan_id`` or a later one."""
    return lambda m: isinstance(m, Plan) and m.peer_plans.get(peer, -1) >= plan_id


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--switches", type=int, default=30, help="goal switches for the reaction time")
    p.add_argument("--rtt-samples", type=int, default=200)
    p.add_argument(
        "--ideal-sensors", action="store_true", help="exact sensors (no lidar or encoder noise)"
    )


def _world() -> WorldConfig:
    return WorldConfig(
        name="bench-agent",
        robots=[
            RobotConfig(id="d1", variant="arm", start=Pose2D(x=-1.2, y=-0.9)),
            RobotConfig(id="d2", variant="arm", start=Pose2D(x=-1.2, y=0.9)),
            RobotConfig(id="d3", variant="sensors", start=Pose2D(x=0.3, y=-2.0)),
        ],
        boxes=[
            BoxConfig(
                name="box1",
                size=(0.5, 0.35, 0.25),
                mass_kg=1.2,
                pose=BoxPose(x=1.5, y=-1.5, yaw=1.0),
            )
        ],
    )


def _rtt(fleet: Fleet, n: int) -> list[float]:
    echo = zenoh.open(fleet.client.to_config())
    got = threading.Event()
    base = f"{fleet.keys.root}/bench/rtt"
    sub_echo = echo.declare_subscriber(
        f"{base}/ping", lambda s: echo.put(f"{base}/pong", s.payload.to_bytes())
    )
    sub = fleet.session.declare_subscriber(f"{base}/pong", lambda s: got.set())
    out = []
    try:
        time.sleep(0.5)  # let the declarations propagate before timing
        for _ in range(n):
            got.clear()
            t0 = time.perf_counter()
            fleet.session.put(f"{base}/ping", b"x" * 64)
            if got.wait(1.0):
                out.append((time.perf_counter() - t0) * 1e3)
    finally:
        sub.undeclare()
        sub_echo.undeclare()
        echo.close()
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="comanip-bench-agent-"))
    wf = tmp / "world.yaml"
    world = _world().with_ideal_sensors() if getattr(args, "ideal_sensors", False) else _world()
    wf.write_text(world.to_yaml())
    # Only what is measured: the robots' states, plans and detections, and the ground truth.
    with Fleet(
        tmp,
        fleet="bench",
        observe=(
            "robot/*/state",
            "robot/*/plan",
            "robot/*/detections",
            "sim/truth",
            "sim/clock",
        ),
    ) as f:
        f.start_sim(wf, rate=str(SIM_RATE))
        for rid in ("d1", "d2", "d3"):
            f.start_agent(rid)
        f.wait_alive({f.keys.robot_alive(r) for r in ("d1", "d2", "d3")} | {f.keys.sim_alive}, 120)
        for rid in ("d1", "d2"):
            f.wait_for(
                f.keys.robot_state(rid),
                lambda m: isinstance(m, RobotState) and m.mode != RobotMode.FAULT,
                60,
            )
        # d2 holds a base goal so that it keeps replanning; it has taken it on (published a
        # Plan for it) before the first switch, so that no reaction includes d2's own new goal
        # (the first one did: 89-209 ms, against 10-20 ms for the rest).
        st2 = f.latest(f.keys.robot_state("d2"))
        assert isinstance(st2, RobotState)
        t_hold = time.monotonic()
        f.query(
            f.keys.robot_goal("d2"),
            Goal(
                goal_id="hold-d2",
                kind=GoalKind.BASE,
                base_pose=np.array([-1.0, 0.9, 0.0]),
                stamp=st2.stamp,
            ),
            GoalReply,
        )
        f.wait_for(
            f.keys.robot_plan("d2"),
            _plan_for_goal("hold-d2"),
            10,
            after=t_hold,
        )
        time.sleep(0.5)
        reactions: list[float] = []
        t_rates = time.monotonic()
        for k in range(args.switches):
            st1 = f.latest(f.keys.robot_state("d1"))
            assert isinstance(st1, RobotState)
            # d1 shuttles along x.
            gx = -1.2 + (0.4 if k % 2 == 0 else 0.0)
            gid = f"switch-{k}"
            t_send = time.monotonic()
            f.query(
                f.keys.robot_goal("d1"),
                Goal(
                    goal_id=gid,
                    kind=GoalKind.BASE,
                    base_pose=np.array([gx, -0.9, 0.0]),
                    stamp=st1.stamp,
                ),
                GoalReply,
            )
            t_a, plan_a = f.wait_for(
                f.keys.robot_plan("d1"),
                _plan_for_goal(gid),
                10,
                after=t_send,
            )
            assert isinstance(plan_a, Plan)
            t_b, _ = f.wait_for(
                f.keys.robot_plan("d2"),
                _plan_listing("d1", plan_a.plan_id),
                10,
                after=t_a,
            )
            reactions.append((t_b - t_a) * 1e3)
            time.sleep(0.3)
        t_end = time.monotonic()
        span = t_end - t_rates
        with f.cond:
            n_states = sum(1 for t, _ in f.samples[f.keys.robot_state("d1")] if t >= t_rates)
            rates = [
                m.mpc_rate_hz
                for t, m in f.samples[f.keys.robot_state("d1")]
                if t >= t_rates + 2.0 and isinstance(m, RobotState)
            ]
            # One Plan per replan; the plan_id makes a repeat count once.
            plans = {
                m.plan_id: (t, m.stamp)
                for t, m in f.samples[f.keys.robot_plan("d1")]
                if t_rates <= t <= t_end and isinstance(m, Plan)
            }
            clocks = [(t, m) for t, m in f.samples[f.keys.sim_clock] if isinstance(m, Clock)]
        before = [m for t, m in clocks if t < t_rates]
        during = [(t, m) for t, m in clocks if t_rates <= t <= t_end]
        first_clock = before[-1] if before else during[0][1]
        last_t, last_clock = during[-1]
        first_t = next(t for t, m in clocks if m is first_clock)
        sim_dropped = last_clock.dropped_s - first_clock.dropped_s
        sim_rtf = (last_clock.stamp - first_clock.stamp) / (last_t - first_t)
        rate_wall = windowed_rates_hz([t for t, _ in plans.values()])
        rate_sim = windowed_rates_hz([stamp for _, stamp in plans.values()])
        gap_wall = _max_gap_ms([t for t, _ in plans.values()])
        gap_sim = _max_gap_ms([stamp for _, stamp in plans.values()])
        missed = grid_slots_missed([stamp for _, stamp in plans.values()], 1.0 / TARGET_MPC_RATE_HZ)
        rtt = _rtt(f, args.rtt_samples)
        truth = f.wait_for(f.keys.sim_truth, lambda m: True, 10)[1]
        assert isinstance(truth, Truth)
        box = next(o for o in truth.objects if o.object_id == "box1")
        det = f.wait_for(
            f.keys.robot_detections("d3"),
            lambda m: isinstance(m, ObjectDetection) and m.n_points > 30,
            20,
        )[1]
        assert isinstance(det, ObjectDetection)
        T = pose_from_xyzquat(box.pose)
        det_err = float(np.linalg.norm(det.position[:2] - T[:2, 3]))
    r = np.array(reactions)
    rtt_p50 = float(np.median(rtt)) if rtt else math.nan
    wall_p5, sim_p5 = _p5(rate_wall), _p5(rate_sim)
    return {
        "mpc_rate_hz_wall": round(wall_p5, 1),
        "mpc_rate_hz_sim": round(sim_p5, 1),
        "mpc_rate_statistic": (
            f"d1's Plans (one per replan) counted in {WINDOW_S:g} s windows sliding by "
            f"{WINDOW_STEP_S:g} s, 5th percentile; wall: the observer's receive time, sim: "
            "the plan's stamp (a count: 1 Hz resolution); the loop runs on a 20 ms grid of "
            "the sim clock"
        ),
        "mpc_rate_windows_wall": len(rate_wall),
        "mpc_rate_windows_sim": len(rate_sim),
        "mpc_rate_hz_wall_min": round(min(rate_wall), 1) if rate_wall else 0.0,
        "mpc_rate_hz_sim_min": round(min(rate_sim), 1) if rate_sim else 0.0,
        "mpc_plans": len(plans),
        "mpc_grid_slots_missed": missed,
        "mpc_plan_gap_ms_max_wall": round(gap_wall, 1),
        "mpc_plan_gap_ms_max_sim": round(gap_sim, 1),
        "mpc_rate_span_wall_s": round(span, 2),
        "mpc_rate_hz_reported": round(float(np.median(rates)) if rates else 0.0, 1),
        "sim_time_dropped_s": round(sim_dropped, 3),
        "sim_time_dropped_s_since_start": round(last_clock.dropped_s, 3),
        "sim_rtf_measured": round(sim_rtf, 3),
        "sim_rate": SIM_RATE,
        "target_mpc_rate_hz": TARGET_MPC_RATE_HZ,
        "target_sim_time_dropped_s": TARGET_SIM_TIME_DROPPED_S,
        "meets_mpc_rate_target": min(wall_p5, sim_p5) >= TARGET_MPC_RATE_HZ,
        "meets_sim_time_dropped_target": sim_dropped <= TARGET_SIM_TIME_DROPPED_S,
        "state_rate_hz": round(n_states / span, 1),
        "plan_reaction_ms_p50": round(float(np.median(r)), 2),
        "plan_reaction_ms_p99": round(float(np.percentile(r, 99)), 2),
        "zenoh_rtt_ms_p50": round(rtt_p50, 3),
        "reaction_vs_rtt_ratio": round(float(np.median(r)) / rtt_p50, 1) if rtt else None,
        "detection_error_m": round(det_err, 4),
        "switches": len(reactions),
    }
