"""The fleet's CPU per process kind per sim-second, at the sim rate users run, beside the physical
floor measured in the same run.

Starts the demo's thesis fleet (simulator, four agents, coordinator) on a loopback router with
the simulator at ``--rate`` (1.0 by default: real time, the issue's target; ``auto`` is the
demo's), submits the default carry, and over ``--sim-s`` seconds of sim time (60) measures:

* ``cpu_arm_agent``, ``cpu_sensor_agent`` (the mean over the agents of each kind), ``cpu_sim``,
  ``cpu_coordinator``: core-seconds per sim-second of each process (user + system time from
  ``/proc/<pid>/stat``), and ``cpu_total``, their sum (the router is this process, as a site's
  router is a machine's own, and not counted);
* ``mpc_rate_hz_wall`` and ``state_rate_hz_wall``: d1's plans and states per wall second, as
  this process receives them (counted, not decoded);
* ``sim_rate_achieved`` and ``sim_time_dropped_s``: the sim clock's advance per wall second and
  the sim time the paced simulator dropped (it could not keep ``--rate`` when that is not 0);
* ``rss_mb_arm_agent``, ``rss_mb_sensor_agent``, ``rss_mb_sim``, ``rss_mb_coordinator``: the
  peak resident memory of each process kind (the largest of its processes' VmHWM at the end)
  [MB], against at most ``RSS_BUDGET_MB`` per agent;
* ``mpc_solve_s_per_sim_s``: the floor, the CPU time of the arm agents' own MPC solves per
  second of their driver clock (``comanip agent --stats-out``), mean over d1 and d2: what an
  agent would cost with no overhead at all (its wall time, GIL waits and preemption included,
  is ``mpc_solve_wall_s_per_sim_s``); ``mpc_solve_cpu_ms``, the CPU of one solve, which does
  not grow with the rate the loop reached.

The budgets of issue 22 are reported beside them.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from bench.live import cpu_s, rss_mb, sim_clock, submit_carry
from comanip.demo import ROBOTS, resolve_rate
from comanip.scenario import Scenario, world_for
from lab.loopback import Fleet

BUDGET = {
    "cpu_arm_agent": 0.15,
    "cpu_sensor_agent": 0.05,
    "cpu_sim": 0.15,
    "cpu_coordinator": 0.05,
    "cpu_total": 0.6,
}
RSS_BUDGET_MB = 300.0  # per agent
ARM_AGENTS = ("d1", "d2")
SENSOR_AGENTS = ("d3", "d4")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sim-s", type=float, default=60.0, help="measured sim time [s]")
    p.add_argument(
        "--rate", default="1.0", help="the simulator's --rate (default 1.0; 'auto' as the demo)"
    )


class _Counter:
    """Samples per key, counted in Zenoh's callback (no decoding)."""

    def __init__(self, session: Any, keys: list[str]) -> None:
        self.counts: Counter[str] = Counter()
        self.lock = threading.Lock()
        self.subs = [session.declare_subscriber(k, self._on) for k in keys]

    def _on(self, sample: Any) -> None:
        with self.lock:
            self.counts[str(sample.key_expr)] += 1

    def snapshot(self) -> Counter[str]:
        with self.lock:
            return Counter(self.counts)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def run(args: argparse.Namespace) -> dict[str, Any]:
    if args.sim_s <= 0:
        raise ValueError(f"--sim-s {args.sim_s} is not valid: give a positive sim time [s]")
    tmp = Path(tempfile.mkdtemp(prefix="comanip-bench-cpu-"))
    scenario = Scenario()
    wf = tmp / "world.yaml"
    wf.write_text(world_for(scenario).to_yaml())
    rate = resolve_rate(args.rate)
    try:
        if float(rate) <= 0:
            raise ValueError
    except ValueError:
        raise ValueError(
            f"--rate {args.rate} is not valid: give a positive factor or auto"
        ) from None
    stats = {r: tmp / f"stats-{r}.json" for r in ROBOTS}
    with Fleet(tmp, observe=("sim/clock",)) as f:
        f.start_sim(wf, rate=rate)
        for rid in ROBOTS:
            f.start_agent(rid, "--stats-out", str(stats[rid]))
        f.start("coordinator", "coordinator", "--db", str(tmp / "tasks.db"))
        f.wait_alive(
            {f.keys.robot_alive(r) for r in ROBOTS} | {f.keys.sim_alive, f.keys.coordinator_alive},
            timeout_s=120,
        )
        d1_state, d1_plan = f.keys.robot_state("d1"), f.keys.robot_plan("d1")
        counter = _Counter(f.session, [d1_state, d1_plan])
        submit_carry(f, scenario, len(ROBOTS))
        pids = {p.name: p.pid for p in f.procs.values()}
        c0 = {n: cpu_s(pid) for n, pid in pids.items()}
        k0, w0, n0 = sim_clock(f), time.monotonic(), counter.snapshot()
        assert k0 is not None, "no sim clock"
        # Until --sim-s of sim time, or three times its wall time at the rate asked.
        limit = w0 + 3.0 * args.sim_s / max(float(rate), 0.1)
        while time.monotonic() < limit:
            k = sim_clock(f)
            if k is not None and k.stamp - k0.stamp >= args.sim_s:
                break
            time.sleep(0.2)
        c1 = {n: cpu_s(pid) for n, pid in pids.items()}
        rss = {n: rss_mb(pid)[1] for n, pid in pids.items()}
        k1, w1, n1 = sim_clock(f), time.monotonic(), counter.snapshot()
        assert k1 is not None
        counter.close()
    sim_s, wall_s = k1.stamp - k0.stamp, w1 - w0
    per_sim = {n: (c1[n] - c0[n]) / sim_s for n in pids}

    def mean(names: tuple[str, ...]) -> float:
        return float(np.mean([per_sim[f"agent-{r}"] for r in names]))

    def peak(names: list[str]) -> float:
        return round(max(rss[n] for n in names), 1)

    floors, walls, per_solve = [], [], []
    for rid in ARM_AGENTS:
        st = json.loads(stats[rid].read_text())
        span = st["driver_time_s"]
        floors.append(st["mpc_solve_cpu_s"] / span if span else 0.0)
        walls.append(st["mpc_solve_s"] / span if span else 0.0)
        if st["mpc_solves"]:
            per_solve.append(1e3 * st["mpc_solve_cpu_s"] / st["mpc_solves"])
    out: dict[str, Any] = {
        "cpu_arm_agent": round(mean(ARM_AGENTS), 4),
        "cpu_sensor_agent": round(mean(SENSOR_AGENTS), 4),
        "cpu_sim": round(per_sim["sim"], 4),
        "cpu_coordinator": round(per_sim["coordinator"], 4),
        "cpu_total": round(sum(per_sim.values()), 4),
        "cpu_per_process": {n: round(v, 4) for n, v in sorted(per_sim.items())},
        "mpc_solve_s_per_sim_s": round(float(np.mean(floors)), 4),
        "mpc_solve_wall_s_per_sim_s": round(float(np.mean(walls)), 4),
        "mpc_solve_cpu_ms": round(float(np.mean(per_solve)), 3) if per_solve else None,
        "rss_mb_arm_agent": peak([f"agent-{r}" for r in ARM_AGENTS]),
        "rss_mb_sensor_agent": peak([f"agent-{r}" for r in SENSOR_AGENTS]),
        "rss_mb_sim": peak(["sim"]),
        "rss_mb_coordinator": peak(["coordinator"]),
        "rss_mb_per_process": {n: round(v, 1) for n, v in sorted(rss.items())},
        "rss_budget_mb_per_agent": RSS_BUDGET_MB,
        "mpc_rate_hz_wall": round((n1[d1_plan] - n0[d1_plan]) / wall_s, 1),
        "state_rate_hz_wall": round((n1[d1_state] - n0[d1_state]) / wall_s, 1),
        "sim_rate_asked": float(rate),
        "sim_rate_achieved": round(sim_s / wall_s, 3),
        "sim_time_dropped_s": round(k1.dropped_s - k0.dropped_s, 3),
        "sim_s": round(sim_s, 2),
        "wall_s": round(wall_s, 2),
        "budget": BUDGET,
    }
    out["within_budget"] = {k: bool(out[k] <= v) for k, v in BUDGET.items()}
    out["within_budget"]["rss_mb_agent"] = bool(
        max(out["rss_mb_arm_agent"], out["rss_mb_sensor_agent"]) <= RSS_BUDGET_MB
    )
    return out
