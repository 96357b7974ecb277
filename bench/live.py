"""What the live benches (``view``, ``ros2``, ``cpu``) share: a process's CPU time, the fleet's
sim time, and the default carry submitted once the coordinator sees every robot."""

from __future__ import annotations

import os
import time

import numpy as np

from comanip.scenario import OBJECT_ID, Scenario
from common.messages import Clock, TaskOp, TaskReply, TaskRequest, TaskSpec
from lab.loopback import Fleet

TICKS_PER_S = os.sysconf("SC_CLK_TCK")
# How long the coordinator is given to see every robot alive and out of fault [s].
FLEET_READY_S = 60.0
# The carry under way before a measurement starts [s of wall time].
SETTLE_S = 2.0


def cpu_s(pid: int) -> float:
    """User + system CPU of a process so far [s]."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_PER_S


def rss_mb(pid: int) -> tuple[float, float]:
    """A process's resident memory now and at its peak [MB] (VmRSS, VmHWM)."""
    got: dict[str, float] = {}
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            key, _, rest = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                got[key] = int(rest.split()[0]) / 1024.0  # kB
    return got.get("VmRSS", 0.0), got.get("VmHWM", 0.0)


def sim_clock(f: Fleet) -> Clock | None:
    """The latest sim clock ``f`` observed (it must observe ``sim/clock``)."""
    clock = f.latest(f.keys.sim_clock)
    return clock if isinstance(clock, Clock) else None


def sim_time(f: Fleet) -> float:
    clock = sim_clock(f)
    return clock.stamp if clock is not None else float("nan")


def submit_carry(f: Fleet, scenario: Scenario, robots: int) -> None:
    """The scenario's carry, once the coordinator sees ``robots`` robots alive and out of fault
    (or after :data:`FLEET_READY_S`), then :data:`SETTLE_S` for it to get under way."""
    deadline = time.monotonic() + FLEET_READY_S
    while time.monotonic() < deadline:
        r = f.query(f.keys.coordinator_tasks, TaskRequest(op=TaskOp.FLEET), TaskReply)
        if (
            isinstance(r, TaskReply)
            and sum(1 for e in r.fleet if e.alive and e.variant and e.mode != "fault") >= robots
        ):
            break
        time.sleep(0.5)
    spec = TaskSpec(object_id=OBJECT_ID, goal=np.array(scenario.goal))
    f.query(f.keys.coordinator_tasks, TaskRequest(op=TaskOp.SUBMIT, task=spec), TaskReply)
    time.sleep(SETTLE_S)
