"""Simulator real-time factor: physics + sensors, and the full Zenoh interface, against plain mj_step.

Three runs on the same world (``thesis.yaml`` by default: four robots, four lidars at 10 Hz):

* ``rtf_peer_mj_step`` (the peer): bare ``mujoco.mj_step`` of the same model, no driver loop,
  no sensors;
* ``rtf_step_only``: :meth:`SimWorld.step` with the driver loop at 100 Hz, the lidars at their
  rate and a :class:`JointState` per robot at 100 Hz, no network;
* ``rtf_with_zenoh``: :class:`SimNode` at ``--rate max`` on a loopback Zenoh session, with a
  second session subscribed to every joint state and scan (it counts them and decodes the first
  of each kind: decoding is the receivers' work, in their own processes).

Real-time factor = sim seconds / wall seconds. The peer and the step-only run alternate in
segments of ``--segment`` sim seconds on the same machine, so a neighbour's load falls on both:
``rtf_step_only`` and ``rtf_peer_mj_step`` are the medians of their segments, ``*_p99`` the
segment at the slow tail (the 1st percentile of the real-time factor, i.e. the 99th of the
wall time per sim second), and ``ratio_step_only_to_peer`` the median of the per-pair ratios.
Each run also reports ``*_cpu``: sim seconds per CPU second of this process (all its threads),
which a loaded machine disturbs less; the load average is reported too.
``rtf_step_only_arm_lidars`` repeats the step-only run with the lidars of the arm robots only
(d1, d2), the reading of "both lidars".
"""

from __future__ import annotations

import argparse
import os
import threading
import time
from typing import Any

import mujoco
import numpy as np

from common.messages import JointState, Scan, decode
from common.zenoh_config import loopback_pair
from sim.world import SimWorld
from sim.world_config import LidarConfig, load_world

TARGET_STEP_ONLY = 20.0
TARGET_WITH_ZENOH = 5.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--world", default="thesis", help="world YAML or name (default thesis)")
    parser.add_argument("--seconds", type=float, default=10.0, help="sim seconds per run")
    parser.add_argument(
        "--segment", type=float, default=0.5, help="sim seconds per timed segment (default 0.5)"
    )


def _peer_data(world: SimWorld) -> mujoco.MjData:
    d = mujoco.MjData(world.model)
    d.qpos[:] = world.data.qpos
    d.ctrl[:] = world.data.ctrl
    return d


def _peer(world: SimWorld, d: mujoco.MjData, seconds: float) -> tuple[float, float]:
    """Bare ``mj_step`` of the world's model on its own data ``d``: (rtf, rtf per CPU s)."""
    n = round(seconds / world.timestep_s)
    t0, c0 = time.perf_counter(), time.process_time()
    mujoco.mj_step(world.model, d, n)
    sim_s = n * world.timestep_s
    return sim_s / (time.perf_counter() - t0), sim_s / (time.process_time() - c0)


def _step_only(world: SimWorld, seconds: float) -> tuple[float, float]:
    """The simulator's own loop without a network: physics, driver ticks, lidars, and a joint
    state per robot at its rate: (rtf, rtf per CPU s)."""
    js_every = max(1, round(1.0 / (world.config.joint_state_rate_hz * world.timestep_s)))
    n = max(1, round(seconds / world.timestep_s) // js_every)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        world.step(js_every)
        for rid in world.robot_ids:
            world.joint_state(rid)
    sim_s = n * js_every * world.timestep_s
    return sim_s / (time.perf_counter() - t0), sim_s / (time.process_time() - c0)


def _segments(seconds: float, segment: float) -> tuple[int, float]:
    n = max(1, round(seconds / max(segment, 1e-3)))
    return n, seconds / n


def _median(xs: list[float]) -> float:
    return float(np.median(xs))


def _slow_tail(xs: list[float]) -> float:
    """The real-time factor of the slow tail: the 1st percentile (the 99th of wall time)."""
    return float(np.percentile(xs, 1))


def _interleaved(world: SimWorld, seconds: float, segment: float) -> dict[str, list[float]]:
    """Peer and step-only segments one after the other, so the same machine load falls on
    both."""
    n, seg = _segments(seconds, segment)
    d = _peer_data(world)
    out: dict[str, list[float]] = {"peer": [], "peer_cpu": [], "step": [], "step_cpu": []}
    for _ in range(n):
        rtf, cpu = _peer(world, d, seg)
        out["peer"].append(rtf)
        out["peer_cpu"].append(cpu)
        rtf, cpu = _step_only(world, seg)
        out["step"].append(rtf)
        out["step_cpu"].append(cpu)
    return out


def _with_zenoh(world: SimWorld, seconds: float) -> tuple[float, float, dict[str, int]]:
    import zenoh

    from sim.node import SimNode

    listen, connect = loopback_pair()
    keys = listen.keys
    got = {"joint_states": 0, "scans": 0}
    lock = threading.Lock()

    # The receivers are other processes (agents); here a second session counts what arrives and
    # decodes the first message of each kind, so the decoding cost stays out of the sim's figure.
    def on_js(sample: Any) -> None:
        with lock:
            if got["joint_states"] == 0:
                decode(JointState, sample.payload.to_bytes())
            got["joint_states"] += 1

    def on_scan(sample: Any) -> None:
        with lock:
            if got["scans"] == 0:
                decode(Scan, sample.payload.to_bytes())
            got["scans"] += 1

    with zenoh.open(listen.to_config()) as sim_session, zenoh.open(connect.to_config()) as client:
        client.declare_subscriber(f"{keys.root}/sim/robot/*/joint_state", on_js)
        client.declare_subscriber(f"{keys.root}/sim/robot/*/scan", on_scan)
        node = SimNode(world, sim_session, keys, rate=None)
        c0 = time.process_time()
        try:
            stats = node.run(threading.Event(), duration_s=seconds)
        finally:
            node.close()
        cpu = stats.sim_s / (time.process_time() - c0)
    return (
        stats.rtf,
        cpu,
        dict(got, published_joint_states=stats.joint_states, published_scans=stats.scans),
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    config = load_world(args.world)
    world = SimWorld(config)
    world.step_for(0.5)  # settle
    segment = getattr(args, "segment", 0.5)
    runs = _interleaved(world, args.seconds, segment)
    peer, peer_cpu = _median(runs["peer"]), _median(runs["peer_cpu"])
    step_only, step_only_cpu = _median(runs["step"]), _median(runs["step_cpu"])
    ratios = [s / p for s, p in zip(runs["step"], runs["peer"], strict=True)]
    zenoh_rtf, zenoh_cpu, counts = _with_zenoh(world, args.seconds / 2)
    arm_only = config.model_copy(
        update={
            "robots": [
                r
                if r.variant == "arm"
                else r.model_copy(update={"lidar": LidarConfig(enabled=False)})
                for r in config.robots
            ]
        }
    )
    two = SimWorld(arm_only)
    two.step_for(0.5)
    n, seg = _segments(args.seconds, segment)
    two_runs = [_step_only(two, seg) for _ in range(n)]
    step_two = _median([r for r, _ in two_runs])
    step_two_cpu = _median([c for _, c in two_runs])
    return {
        "world": world.config.name,
        "robots": len(world.robot_ids),
        "lidars": sum(1 for r in world.config.robots if r.lidar.enabled),
        "lidar_rays": world.lidar_rays,
        "lidar_rate_hz": max((r.lidar.rate_hz for r in world.config.robots), default=0.0),
        "physics_hz": 1.0 / world.timestep_s,
        "peer": "plain mujoco.mj_step of the same model, no driver loop or sensors",
        "segments": len(runs["step"]),
        "segment_sim_s": round(args.seconds / len(runs["step"]), 3),
        "rtf_peer_mj_step": round(peer, 2),
        "rtf_peer_mj_step_p99": round(_slow_tail(runs["peer"]), 2),
        "rtf_step_only": round(step_only, 2),
        "rtf_step_only_p99": round(_slow_tail(runs["step"]), 2),
        "rtf_with_zenoh": round(zenoh_rtf, 2),
        "rtf_peer_mj_step_cpu": round(peer_cpu, 2),
        "rtf_step_only_cpu": round(step_only_cpu, 2),
        "rtf_with_zenoh_cpu": round(zenoh_cpu, 2),
        "rtf_step_only_arm_lidars": round(step_two, 2),
        "rtf_step_only_arm_lidars_cpu": round(step_two_cpu, 2),
        "lidar_rays_arm_lidars": two.lidar_rays,
        "ratio_step_only_to_peer": round(_median(ratios), 3),
        "ratio_step_only_to_peer_p99": round(_slow_tail(ratios), 3),
        "ratio_with_zenoh_to_peer": round(zenoh_rtf / peer, 3),
        "target_rtf_step_only": TARGET_STEP_ONLY,
        "target_rtf_with_zenoh": TARGET_WITH_ZENOH,
        "meets_step_only_target": step_only >= TARGET_STEP_ONLY,
        "meets_with_zenoh_target": zenoh_rtf >= TARGET_WITH_ZENOH,
        "load_average_1min": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
        **counts,
    }
