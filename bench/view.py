"""The Foxglove view's and the MCAP recorder's cost beside the fleet they show, in one run.

Starts the thesis fleet of the demo (simulator at ``--rate auto``, four agents, coordinator) on a
loopback router, ``comanip view`` at ``--scene-hz`` with a Foxglove-protocol WebSocket client
subscribed to every channel, and ``comanip record``; submits the default carry; and measures,
over ``--duration`` s of wall time while the carry runs:

* ``view_cpu_fraction``: the view's core-seconds per sim-second, serving one client (budget
  0.1);
* ``record_cpu_overhead``: the recorder's CPU over the CPU of the fleet's own processes
  (simulator, agents, coordinator) in the same window, what recording adds to a demo (budget
  0.05);
* ``fleet_cpu_per_sim_s``: those processes' core-seconds per sim-second, the figure the two
  above are measured against;
* ``scene_rate_hz`` (median of 1 s windows) and ``scene_rate_hz_p5``: ``/scene`` messages the
  client received per wall second;
* ``mcap_bytes_per_sim_s``: the recording's size per sim-second.

CPU is each process's user + system time from ``/proc/<pid>/stat``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.live import cpu_s, sim_time, submit_carry
from comanip.demo import ROBOTS, resolve_rate
from comanip.scenario import Scenario, world_for
from common.zenoh_config import free_tcp_port
from lab.foxglove_client import FoxgloveClient
from lab.loopback import Fleet

VIEW_CPU_BUDGET = 0.1
RECORD_OVERHEAD_BUDGET = 0.05


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=40.0, help="measured wall time [s]")
    p.add_argument("--scene-hz", type=float, default=30.0, help="the view's scene rate [Hz]")


def run(args: argparse.Namespace) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="comanip-bench-view-"))
    scenario = Scenario()
    wf = tmp / "world.yaml"
    wf.write_text(world_for(scenario).to_yaml())
    port = free_tcp_port()
    hz = ("--scene-hz", str(args.scene_hz))
    mcap = tmp / "run.mcap"
    with Fleet(tmp, observe=("sim/clock",)) as f:
        f.start_sim(wf, rate=resolve_rate("auto"))
        for rid in ROBOTS:
            f.start_agent(rid)
        f.start("coordinator", "coordinator", "--db", str(tmp / "tasks.db"))
        view = f.start("view", "view", "--port", str(port), *hz)
        record = f.start("record", "record", "--out", str(mcap), *hz)
        f.wait_alive(
            {f.keys.robot_alive(r) for r in ROBOTS}
            | {f.keys.sim_alive, f.keys.coordinator_alive}
            | {f.keys.view_alive("view"), f.keys.view_alive("record")},
            timeout_s=120,
        )
        fleet_procs = [p for n, p in f.procs.items() if n not in ("view", "record")]
        with FoxgloveClient(f"ws://127.0.0.1:{port}") as client:
            client.wait(lambda: "/robots/d4/state" in client.topics(), 60, "every robot's channel")
            client.subscribe(*sorted(client.topics()))
            submit_carry(f, scenario, len(ROBOTS))
            pids = {p.name: p.pid for p in [*fleet_procs, view, record]}
            c0 = {n: cpu_s(pid) for n, pid in pids.items()}
            s0, w0 = sim_time(f), time.monotonic()
            n0 = len(client.received("/scene"))
            size0 = mcap.stat().st_size if mcap.exists() else 0
            time.sleep(args.duration)
            c1 = {n: cpu_s(pid) for n, pid in pids.items()}
            s1, w1 = sim_time(f), time.monotonic()
            scenes = [t for t, _ in client.received("/scene")][n0:]
        size1 = mcap.stat().st_size
    sim_s = s1 - s0
    used = {n: c1[n] - c0[n] for n in pids}
    fleet_cpu = sum(v for n, v in used.items() if n not in ("view", "record"))
    # Scene messages per wall second, in 1 s windows of the client's log times (sim time, so
    # scaled back to wall by the run's rate).
    rtf = sim_s / (w1 - w0)
    per_window = np.histogram(
        (np.asarray(scenes) - scenes[0]) / 1e9 / rtf,
        bins=np.arange(0.0, (w1 - w0) + 1e-9, 1.0),
    )[0]
    return {
        "view_cpu_fraction": round(used["view"] / sim_s, 4),
        "record_cpu_overhead": round(used["record"] / fleet_cpu, 4),
        "record_cpu_per_sim_s": round(used["record"] / sim_s, 4),
        "fleet_cpu_per_sim_s": round(fleet_cpu / sim_s, 4),
        "cpu_per_sim_s": {n: round(v / sim_s, 4) for n, v in sorted(used.items())},
        "scene_rate_hz": float(np.median(per_window)),
        "scene_rate_hz_p5": float(np.percentile(per_window, 5)),
        "mcap_bytes_per_sim_s": round((size1 - size0) / sim_s),
        "sim_s": round(sim_s, 2),
        "wall_s": round(w1 - w0, 2),
        "sim_rate": round(rtf, 3),
        "scene_hz": args.scene_hz,
        "budget": {
            "view_cpu_fraction": VIEW_CPU_BUDGET,
            "record_cpu_overhead": RECORD_OVERHEAD_BUDGET,
        },
    }
