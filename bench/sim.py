"""Simulator real-time factor: physics + sensors, and the full Zenoh interface, against plain mj_step.

Three runs on the same world (``thesis.yaml`` by default: four robots, four lidars at 10 Hz):

* ``rtf_peer_mj_step`` (the peer): bare ``mujoco.mj_step`` of the same model, no driver loop,
  no sensors;
* ``rtf_step_only``: :meth:`SimWorld.step` with the driver loop at 100 Hz, the lidars at their
  rate and a :class:`JointState` per robot at 100 Hz encoded as it is for the network (not
  sent), no network;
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

The lidar resolution is part of the conditions: ``lidar_columns`` (per sweep over 360 degrees)
and ``lidar_beams`` of the world's lidars. The world's are coarser than a VLP-16 (360 columns,
1 degree), so the peer, step-only and Zenoh runs are repeated with every lidar at the VLP-16's
own horizontal resolution, 0.2 degrees (``--vlp16-columns``, 1800 at 10 Hz): the same keys with
the suffix ``_vlp16``.
"""

from __future__ import annotations

import argparse
import os
import threading
import time
from typing import Any

import mujoco
import numpy as np

from common.messages import JointState, Scan, decode, encode
from common.zenoh_config import loopback_pair
from sim.world import SimWorld
from sim.world_config import LidarConfig, WorldConfig, load_world

TARGET_STEP_ONLY = 20.0
TARGET_WITH_ZENOH = 5.0
#: The VLP-16's columns per sweep at 10 Hz: 0.2 degrees of horizontal resolution.
VLP16_COLUMNS = 1800
VLP16_RATE_HZ = 10.0
#: How long the Zenoh run waits for the receiver's subscriptions before it, and for the messages
#: in flight after it [s].
MATCH_TIMEOUT_S = 5.0
DRAIN_TIMEOUT_S = 2.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--world", default="thesis", help="world YAML or name (default thesis)")
    parser.add_argument("--seconds", type=float, default=10.0, help="sim seconds per run")
    parser.add_argument(
        "--ideal-sensors", action="store_true", help="exact sensors (no lidar or encoder noise)"
    )
    parser.add_argument(
        "--segment", type=float, default=0.5, help="sim seconds per timed segment (default 0.5)"
    )
    parser.add_argument(
        "--vlp16-columns",
        type=int,
        default=VLP16_COLUMNS,
        help=f"lidar columns of the repeat at the VLP-16's resolution (default {VLP16_COLUMNS}, "
        "0.2 deg; 0 skips it)",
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
            encode(world.joint_state(rid))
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


def _wait_matched(session: Any, keys: list[str], timeout_s: float = MATCH_TIMEOUT_S) -> None:
    """Until ``session`` knows of a subscriber to each of ``keys`` (so that the run's first
    messages are not published before the receiver's subscription has reached it)."""
    for key in keys:
        pub = session.declare_publisher(key)
        try:
            deadline = time.monotonic() + timeout_s
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.005)
        finally:
            pub.undeclare()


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
        _wait_matched(sim_session, [keys.sim_joint_state(world.robot_ids[0])])
        _wait_matched(sim_session, [keys.sim_scan(world.robot_ids[0])])
        node = SimNode(world, sim_session, keys, rate=None)
        c0 = time.process_time()
        try:
            stats = node.run(threading.Event(), duration_s=seconds)
        finally:
            node.close()
        cpu = stats.sim_s / (time.process_time() - c0)
        # What is still in flight when the loop ends arrives a moment later.
        deadline = time.monotonic() + DRAIN_TIMEOUT_S
        while time.monotonic() < deadline:
            with lock:
                if got["joint_states"] >= stats.joint_states and got["scans"] >= stats.scans:
                    break
            time.sleep(0.01)
    return (
        stats.rtf,
        cpu,
        dict(got, published_joint_states=stats.joint_states, published_scans=stats.scans),
    )


def _lidar_resolution(config: WorldConfig) -> tuple[int, int]:
    """(columns, beams) of the world's lidars (the finest, if they differ)."""
    lidars = [r.lidar for r in config.robots if r.lidar.enabled]
    return max((li.columns for li in lidars), default=0), max(
        (li.beams for li in lidars), default=0
    )


def _with_lidars(
    config: WorldConfig, update: dict[str, Any], only_arms: bool = False
) -> WorldConfig:
    """``config`` with ``update`` applied to every enabled lidar (``only_arms``: the other robots'
    lidars disabled)."""
    robots = []
    for r in config.robots:
        if only_arms and r.variant != "arm":
            lidar = LidarConfig(enabled=False)
        elif r.lidar.enabled:
            lidar = r.lidar.model_copy(update=update)
        else:
            lidar = r.lidar
        robots.append(r.model_copy(update={"lidar": lidar}))
    return config.model_copy(update={"robots": robots})


def _measure(
    config: WorldConfig, seconds: float, segment: float, suffix: str = ""
) -> dict[str, Any]:
    """The peer, step-only and Zenoh runs of one world: their figures, keys ending in
    ``suffix``."""
    world = SimWorld(config)
    world.step_for(0.5)  # settle
    runs = _interleaved(world, seconds, segment)
    peer, peer_cpu = _median(runs["peer"]), _median(runs["peer_cpu"])
    step_only, step_only_cpu = _median(runs["step"]), _median(runs["step_cpu"])
    ratios = [s / p for s, p in zip(runs["step"], runs["peer"], strict=True)]
    zenoh_rtf, zenoh_cpu, counts = _with_zenoh(world, seconds / 2)
    columns, beams = _lidar_resolution(config)
    out: dict[str, Any] = {
        "lidar_columns": columns,
        "lidar_beams": beams,
        "lidar_horizontal_resolution_deg": round(360.0 / columns, 3) if columns else None,
        "lidar_rays": world.lidar_rays,
        "rtf_peer_mj_step": round(peer, 2),
        "rtf_peer_mj_step_p99": round(_slow_tail(runs["peer"]), 2),
        "rtf_step_only": round(step_only, 2),
        "rtf_step_only_p99": round(_slow_tail(runs["step"]), 2),
        "rtf_with_zenoh": round(zenoh_rtf, 2),
        "rtf_peer_mj_step_cpu": round(peer_cpu, 2),
        "rtf_step_only_cpu": round(step_only_cpu, 2),
        "rtf_with_zenoh_cpu": round(zenoh_cpu, 2),
        "ratio_step_only_to_peer": round(_median(ratios), 3),
        "ratio_step_only_to_peer_p99": round(_slow_tail(ratios), 3),
        "ratio_with_zenoh_to_peer": round(zenoh_rtf / peer, 3),
        "meets_step_only_target": step_only >= TARGET_STEP_ONLY,
        "meets_with_zenoh_target": zenoh_rtf >= TARGET_WITH_ZENOH,
        **counts,
    }
    return {k + suffix: v for k, v in out.items()}


def run(args: argparse.Namespace) -> dict[str, Any]:
    config = load_world(args.world)
    if getattr(args, "ideal_sensors", False):
        config = config.with_ideal_sensors()
    segment = getattr(args, "segment", 0.5)
    vlp16_columns = getattr(args, "vlp16_columns", VLP16_COLUMNS)
    base = _measure(config, args.seconds, segment)
    n, seg = _segments(args.seconds, segment)
    two = SimWorld(_with_lidars(config, {}, only_arms=True))
    two.step_for(0.5)
    two_runs = [_step_only(two, seg) for _ in range(n)]
    out: dict[str, Any] = {
        "world": config.name,
        "robots": len(config.robots),
        "lidars": sum(1 for r in config.robots if r.lidar.enabled),
        "lidar_rate_hz": max((r.lidar.rate_hz for r in config.robots), default=0.0),
        "physics_hz": 1.0 / two.timestep_s,
        "sensor_noise": config.robots[0].noise.model_dump(),
        "peer": "plain mujoco.mj_step of the same model, no driver loop or sensors",
        "joint_states_in_step_only": "encoded as for the network (msgpack), not sent",
        "segments": n,
        "segment_sim_s": round(seg, 3),
        "target_rtf_step_only": TARGET_STEP_ONLY,
        "target_rtf_with_zenoh": TARGET_WITH_ZENOH,
        **base,
        "rtf_step_only_arm_lidars": round(_median([r for r, _ in two_runs]), 2),
        "rtf_step_only_arm_lidars_cpu": round(_median([c for _, c in two_runs]), 2),
        "lidar_rays_arm_lidars": two.lidar_rays,
    }
    if vlp16_columns > 0:
        vlp16 = _with_lidars(config, {"columns": vlp16_columns, "rate_hz": VLP16_RATE_HZ})
        out["lidar_rate_hz_vlp16"] = VLP16_RATE_HZ
        out.update(_measure(vlp16, args.seconds, segment, suffix="_vlp16"))
        out["ratio_step_only_vlp16_to_world"] = round(
            out["rtf_step_only_vlp16"] / out["rtf_step_only"], 3
        )
    out["load_average_1min"] = round(os.getloadavg()[0], 2)
    out["cpus"] = os.cpu_count()
    return out
