"""Live agent figures beside the raw Zenoh round trip: MPC and state rates, plan reaction time.

Starts a simulator and three agents (d1, d2 with arms, d3 sensors only) as real processes on a
loopback router, then:

* ``mpc_rate_hz`` / ``state_rate_hz``: achieved rates while d1 and d2 move;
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


def _plan_for_goal(goal_id: str) -> Callable[[Message], bool]:
    """Whether a message is a Plan for ``goal_id``."""
    return lambda m: isinstance(m, Plan) and m.goal_id == goal_id


def _plan_listing(peer: str, plan_id: int) -> Callable[[Message], bool]:
    """Whether a message is a Plan that lists ``peer``'s plan ``plan_id`` or a later one."""
    return lambda m: isinstance(m, Plan) and m.peer_plans.get(peer, -1) >= plan_id


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--switches", type=int, default=30, help="goal switches for the reaction time")
    p.add_argument("--rtt-samples", type=int, default=200)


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
    wf.write_text(_world().to_yaml())
    # Only what is measured: the robots' states, plans and detections, and the ground truth.
    with Fleet(
        tmp,
        fleet="bench",
        observe=("robot/*/state", "robot/*/plan", "robot/*/detections", "sim/truth"),
    ) as f:
        f.start_sim(wf)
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
        span = time.monotonic() - t_rates
        with f.cond:
            n_states = sum(1 for t, _ in f.samples[f.keys.robot_state("d1")] if t >= t_rates)
        rates = [
            m.mpc_rate_hz
            for t, m in f.samples[f.keys.robot_state("d1")]
            if t >= t_rates + 2.0 and isinstance(m, RobotState)
        ]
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
    return {
        "mpc_rate_hz": round(float(np.median(rates)) if rates else 0.0, 1),
        "state_rate_hz": round(n_states / span, 1),
        "plan_reaction_ms_p50": round(float(np.median(r)), 2),
        "plan_reaction_ms_p99": round(float(np.percentile(r, 99)), 2),
        "zenoh_rtt_ms_p50": round(rtt_p50, 3),
        "reaction_vs_rtt_ratio": round(float(np.median(r)) / rtt_p50, 1) if rtt else None,
        "detection_error_m": round(det_err, 4),
        "switches": len(reactions),
    }
