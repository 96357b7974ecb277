"""The ROS 2 bridge's cost and latency beside the fleet it mirrors, in one run.

Starts the thesis fleet of the demo (simulator at ``--rate auto``, four agents, coordinator) on a
loopback router; subscribes, as ROS 2 peers, to every state topic the bridge publishes (plain
Zenoh subscribers on rmw_zenoh keys, counting) and to ``/d1/joint_states`` with zenoh-ros2-sdk
(an rmw_zenoh implementation of its own, which decodes each message into its own ROS types);
submits the default carry; and runs ``comanip ros2-bridge`` twice, ``--duration`` s of wall time
each while the carry runs: with its defaults (``--state-hz`` 10 per robot) and mirroring every
state (``--state-hz 0``). Of each (the top-level figures are the default's):

* ``bridge_cpu_fraction``: the bridge's core-seconds per sim-second (budget 0.1);
* ``latency_ms_p50`` / ``latency_ms_p99``: from the arrival of a comanip RobotState of d1 at
  this process to the arrival, at the zenoh-ros2-sdk subscriber in this process, of the
  JointState with its stamp (budgets 5 and 20 ms): the bridge's work plus one more hop through
  the router;
* ``bridge_cpu_overhead``: the bridge's CPU over the fleet's own processes' (simulator, agents,
  coordinator) in the same window, the peer it is measured against;
* ``rates_hz``: messages per wall second on each kind of topic at the peers.

CPU is each process's user + system time from ``/proc/<pid>/stat``.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from bench.live import cpu_s, sim_time, submit_carry
from comanip.demo import ROBOTS, resolve_rate
from comanip.ros2_bridge import DEFAULT_STATE_HZ
from comanip.ros2_bridge_core import JOINT_STATE, ODOMETRY, TF_MESSAGE
from comanip.ros2_wire import TypeStore, topic_keyexpr
from comanip.scenario import Scenario, world_for
from lab.loopback import Fleet
from lab.ros2_peer import Ros2Peer, write_definitions

CPU_BUDGET = 0.1
LATENCY_P50_BUDGET_MS = 5.0
LATENCY_P99_BUDGET_MS = 20.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--duration", type=float, default=25.0, help="measured wall time of each phase [s]"
    )


class LatencyProbe:
    """Arrival times of d1's comanip states (by stamp) and of its ROS joint states."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.comanip: dict[float, float] = {}
        self.latencies_s: list[float] = []
        self.on = False

    def on_state(self, sample: Any) -> None:
        t = time.monotonic()
        stamp = msgpack.unpackb(sample.payload.to_bytes(), raw=False).get("stamp")
        if self.on and isinstance(stamp, float):
            with self.lock:
                self.comanip[round(stamp, 6)] = t

    def on_joint_state(self, msg: Any) -> None:
        t = time.monotonic()
        stamp = round(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, 6)
        with self.lock:
            t0 = self.comanip.pop(stamp, None)
            if t0 is not None:
                self.latencies_s.append(t - t0)


def _phase(
    f: Fleet, probe: LatencyProbe, counts: Counter[str], argv: list[str], duration_s: float
) -> dict[str, Any]:
    """The bridge with ``argv`` for ``duration_s`` of wall time, after it mirrors d1."""
    name = "bridge" + "".join(argv).replace("-", "_")
    bridge = f.start(name, "ros2-bridge", *argv)
    f.wait_alive({f.keys.ros2_bridge_alive("ros2-bridge")}, timeout_s=60)
    fleet_procs = [p for n, p in f.procs.items() if not n.startswith("bridge")]
    n_lat = len(probe.latencies_s)
    deadline = time.monotonic() + 30
    while len(probe.latencies_s) == n_lat and time.monotonic() < deadline:
        probe.on = True
        time.sleep(0.2)
    time.sleep(1.0)
    pids = {p.name: p.pid for p in [*fleet_procs, bridge]}
    c0 = {n: cpu_s(pid) for n, pid in pids.items()}
    s0, w0 = sim_time(f), time.monotonic()
    n0, i0 = Counter(counts), len(probe.latencies_s)
    time.sleep(duration_s)
    c1 = {n: cpu_s(pid) for n, pid in pids.items()}
    s1, w1 = sim_time(f), time.monotonic()
    n1, lat = Counter(counts), probe.latencies_s[i0:]
    probe.on = False
    bridge.stop(timeout_s=10.0)
    del f.procs[name]  # stopped on purpose: not a process that died
    f.wait_gone({f.keys.ros2_bridge_alive("ros2-bridge")}, timeout_s=10)
    sim_s, wall_s = s1 - s0, w1 - w0
    used = {n: c1[n] - c0[n] for n in pids}
    fleet_cpu = sum(v for n, v in used.items() if n != name)
    lat_ms = np.asarray(lat) * 1e3
    return {
        "bridge_cpu_fraction": round(used[name] / sim_s, 4),
        "latency_ms_p50": round(float(np.percentile(lat_ms, 50)), 2),
        "latency_ms_p99": round(float(np.percentile(lat_ms, 99)), 2),
        "latency_samples": int(lat_ms.size),
        "bridge_cpu_overhead": round(used[name] / fleet_cpu, 4),
        "fleet_cpu_per_sim_s": round(fleet_cpu / sim_s, 4),
        "rates_hz": {k: round((n1[k] - n0[k]) / wall_s, 1) for k in sorted(n1)},
        "sim_s": round(sim_s, 2),
        "wall_s": round(wall_s, 2),
        "sim_rate": round(sim_s / wall_s, 3),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="comanip-bench-ros2-"))
    scenario = Scenario()
    wf = tmp / "world.yaml"
    wf.write_text(world_for(scenario).to_yaml())
    types = TypeStore()
    msgs = write_definitions(types, [JOINT_STATE, ODOMETRY, TF_MESSAGE], tmp / "msgs")
    probe = LatencyProbe()
    counts: Counter[str] = Counter()
    with Fleet(tmp, observe=("sim/clock",)) as f:
        f.start_sim(wf, rate=resolve_rate("auto"))
        for rid in ROBOTS:
            f.start_agent(rid)
        f.start("coordinator", "coordinator", "--db", str(tmp / "tasks.db"))
        f.wait_alive(
            {f.keys.robot_alive(r) for r in ROBOTS} | {f.keys.sim_alive, f.keys.coordinator_alive},
            timeout_s=120,
        )
        subs = [f.session.declare_subscriber(f.keys.robot_state("d1"), probe.on_state)]
        topics = [("/tf", TF_MESSAGE)] + [
            (f"/{r}/{leaf}", t)
            for r in ROBOTS
            for leaf, t in (("joint_states", JOINT_STATE), ("odom", ODOMETRY))
        ]
        for topic, ros_type in topics:
            key = topic_keyexpr(0, topic, ros_type, types.type_hash(ros_type))
            kind = topic.rsplit("/", 1)[1]
            subs.append(f.session.declare_subscriber(key, lambda _s, k=kind: counts.update([k])))
        peer = Ros2Peer(int(f.endpoint.rsplit(":", 1)[1]), msgs)
        try:
            peer.subscribe("/d1/joint_states", JOINT_STATE, probe.on_joint_state)
            submit_carry(f, scenario, len(ROBOTS))
            default = _phase(f, probe, counts, [], args.duration)
            every = _phase(f, probe, counts, ["--state-hz", "0"], args.duration)
        finally:
            for s in subs:
                s.undeclare()
            peer.close()
    return {
        **{k: default[k] for k in ("bridge_cpu_fraction", "latency_ms_p50", "latency_ms_p99")},
        "state_hz": DEFAULT_STATE_HZ,
        "default": default,
        "every_state": every,
        "budget": {
            "bridge_cpu_fraction": CPU_BUDGET,
            "latency_ms_p50": LATENCY_P50_BUDGET_MS,
            "latency_ms_p99": LATENCY_P99_BUDGET_MS,
        },
    }
