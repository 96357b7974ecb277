"""Fault scenarios across hosts in network namespaces: partitions, crashes, restarts and a lossy link.

:class:`FaultLab` runs the fleet as it would on several hosts: the simulator, the coordinator,
every agent and an observer (:mod:`lab.probe`) each in a network namespace of its own on a
private bridge (:class:`lab.netns.NetLab`), all Zenoh peers with multicast scouting on among
them (only on that bridge) and a 1 s lease. :func:`inject` injects one fault when the task
reaches the named phase (``approach``: approach or pre-grasp; ``carry``: lift or carry, the box
held):

* ``partition-3s`` / ``partition-15s``: one robot's link down, then up;
* ``kill-agent``: SIGKILL one agent, restarted 3 s later (as a supervisor would);
* ``restart-coordinator``: SIGKILL the coordinator, restarted 2 s later on the same store;
* ``restart-sim``: SIGKILL the simulator, restarted 2 s later;
* ``netem``: 100 ms ± 50 ms delay and 10 % loss on one robot's link for 20 s (``tc netem``, or
  the NFQUEUE delay line on a kernel without ``sch_netem``).

What is measured (nothing is assumed), in a :class:`FaultResult`:

* stop latency: from the fault to the cut-off robot's driver stopping it (its command timeout,
  seen in the driver's joint state): the age of the last command that reached the driver when
  it stopped the robot, in sim time (an upper bound: the fault came after that command);
* watchdog latency (simulator crash, no driver left): from the crash until every agent has
  reported ``fault``, in wall time as the observer receives it;
* detect latency: from the fault to the coordinator's ``held`` (or ``failed``) event naming the
  robot; the partner's hold: to its agent taking the coordinator's hold goal;
* recovery: after healing, the robot's liveliness back, its agent out of fault, and the task
  resumed, re-planned, finished, or ended with a reason (a fault is ``unrecovered`` otherwise);
  with ``until_end_s`` (``comanip bench faults``), only a task that then completes: ``done`` with
  the box at its goal by the simulator's ground truth (within the coordinator's place
  tolerances), or, on a degraded link, failed with a reason while every robot stands still;
* the store: every submitted task is still in SQLite; crashes: a process that exited without
  being told to.

The fault tests (``tests/faults``) and ``comanip bench faults`` (:mod:`bench.faults`) both run
these scenarios.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from comanip.scenario import OBJECT_ID, Scenario, world_for
from common.errors import ComanipError
from common.keys import Keys
from common.process import ManagedProcess, comanip_command
from coordinator.phases import PhaseConfig
from lab.netns import NetLab
from sim.site_map import agent_world_args

log = logging.getLogger("comanip.lab.faults")

FAULTS = (
    "partition-3s",
    "partition-15s",
    "kill-agent",
    "restart-coordinator",
    "restart-sim",
    "netem",
)
PHASE_GROUPS: dict[str, tuple[str, ...]] = {
    "approach": ("approach", "pre_grasp"),
    "carry": ("lift", "carry"),
    # The box in the robots' hands, squeezed or lifted (reached sooner and more reliably than carry).
    "held": ("grasp", "lift", "carry", "place"),
}
ZENOH_PORT = 7447
LEASE_MS = 1000
SCENARIO = Scenario(
    box_size=(0.5, 0.35, 0.25), box_mass_kg=1.2, box_pose=(0.0, 0.0, 0.0), goal=(1.2, 0.6, 0.5)
)
END_KINDS = ("done", "failed", "cancelled")
ZENOH_LOG = "zenoh=warn,zenoh::net::runtime=info,zenoh_transport::unicast::universal=debug,zenoh_transport::unicast::manager=debug"
BURST_S = 0.2  # lines the observer receives this close together came in one burst
SUBMIT_ATTEMPTS = 3  # tasks tried per fault when one ends before the phase is reached


@dataclass
class FaultResult:
    fault: str
    phase_wanted: str
    robot: str = ""
    injected: bool = False
    phase_at_injection: str = ""
    task_id: str = ""
    stop_latency_s: float | None = None  # the cut-off robot's driver stop, sim time
    watchdog_s: float | None = None  # simulator crash: until every agent reported fault, wall time
    standstill_s: float | None = None  # until the robot stood still (base and arm), sim time
    detect_latency_s: float | None = None
    partner_hold_s: float | None = None
    rejoin_s: float | None = None  # from healing to the robot being back and out of fault
    outcome: str = ""  # resumed | replanned | running | done | failed: <reason> | ...
    recovered: bool = False
    # With ``inject(..., until_end_s=...)``: ``resumed`` keeps the judgement above (the task went
    # on after healing), and ``recovered`` becomes whether the task then completed: ``end`` is
    # what it came to (``done``, ``failed: <reason>``, or ``not ended``), ``box_error_m`` the
    # box's distance from its goal by ground truth, ``robots_stopped`` whether every robot stood
    # still after a failure.
    resumed: bool | None = None
    end: str = ""
    end_s: float | None = None  # from healing to the end, wall time
    box_error_m: float | None = None
    box_yaw_error_rad: float | None = None
    robots_stopped: bool | None = None
    crashed: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


class Line(dict[str, Any]):
    pass


class FaultLab:
    """The fleet in namespaces, the observer and the injection primitives. A context manager:
    every process and namespace is gone after it, whatever happened."""

    def __init__(
        self,
        workdir: Path,
        robots: Sequence[str] = ("d1", "d2", "d3", "d4"),
        oracle: bool = False,
        netem: str = "auto",
        fleet: str | None = None,
        scenario: Scenario = SCENARIO,
    ) -> None:
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.robots = tuple(robots)
        self.arms = tuple(r for r in self.robots if r in ("d1", "d2"))
        self.oracle = oracle
        self.fleet = fleet or f"f{os.getpid()}x{int(time.time() * 1000) % 10**6}"
        self.keys = Keys(self.fleet)
        self.scenario = scenario
        self.net = NetLab(netem=netem)
        self.procs: dict[str, ManagedProcess] = {}
        self.expected_down: set[str] = set()
        self.crashes: list[str] = []
        self.unclean: list[str] = []  # processes that did not exit 0 when stopped with SIGINT
        self.lines: list[Line] = []
        self.cond = threading.Condition()
        self.probe: subprocess.Popen[str] | None = None
        self._req_id = 0
        self.submitted: list[str] = []
        self.db = self.workdir / "tasks.db"
        self.world = self.workdir / "world.yaml"
        self.map_args: list[str] = []

    # --- lifecycle ----------------------------------------------------------------------
    def __enter__(self) -> FaultLab:
        self.net.__enter__()
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _start(self) -> None:
        world = world_for(self.scenario)
        self.world.write_text(world.to_yaml())
        self.map_args = agent_world_args(world, self.workdir / "site")
        for name in ("obs", "sim", "coord", *self.robots):
            self.net.add_host(name)
        self._start_probe()
        self.start_process("sim")
        for r in self.robots:
            self.start_process(r)
        self.start_process("coord")
        want = {self.keys.sim_alive, self.keys.coordinator_alive} | {
            self.keys.robot_alive(r) for r in self.robots
        }
        self.wait_alive(want, 150.0)
        if not self.wait_fleet_ready(90.0):
            raise AssertionError(f"the coordinator does not see the fleet; logs in {self.workdir}")

    def close(self) -> None:
        for name, p in list(self.procs.items()):
            running = p.alive()
            rc = p.stop(timeout_s=8.0)
            if running and rc != 0:
                self.unclean.append(f"{name} (exit {rc})")
        if self.probe is not None and self.probe.poll() is None:
            try:
                assert self.probe.stdin is not None
                self.probe.stdin.write('{"op": "quit"}\n')
                self.probe.stdin.flush()
                self.probe.wait(timeout=5)
            except Exception:
                self.probe.kill()
                self.probe.wait(timeout=5)
            self._probe_err.close()
        self.net.close()

    def zenoh_args(self, host: str) -> list[str]:
        """Peers with multicast scouting, each listening on its lab address. An agent also
        names its driver's endpoint (the simulator's), as a robot's agent knows its own driver:
        Zenoh redials a named endpoint after a partition, where a peer mesh found by scouting
        alone can take tens of seconds to re-form every pair. Agents do not name the
        coordinator: a named endpoint is redialled the moment a link expires, while the session
        with that peer can still be open, and the new link can then merge into the old session
        (eclipse-zenoh/zenoh#2806)."""
        ip = self.net.hosts[host].ip
        args = [
            "--fleet-name",
            self.fleet,
            "--lease-ms",
            str(LEASE_MS),
            # The namespaces stand for separate machines, which share no memory. Zenoh's
            # shared-memory transport between them stalled a peer's reception for about 10 s
            # each time another peer was cut off.
            "--no-shared-memory",
            "-l",
            f"tcp/{ip}:{ZENOH_PORT}",
        ]
        if host in self.robots:
            args += ["-e", f"tcp/{self.net.hosts['sim'].ip}:{ZENOH_PORT}"]
        elif host == "obs":
            # The observer is the measuring instrument: it names every host, so that what it
            # records after a partition heals is when the robot is reachable again, not when
            # scouting happens to re-form the observer's own pair, which can lag the
            # coordinator's by tens of seconds.
            args += [
                a
                for h, spec in self.net.hosts.items()
                if h != "obs"
                for a in ("-e", f"tcp/{spec.ip}:{ZENOH_PORT}")
            ]
        return args

    def start_process(self, name: str) -> ManagedProcess:
        """(Re)start ``sim``, ``coord`` or an agent ``dN`` in its namespace."""
        if name == "sim":
            args = ["sim", "--world", str(self.world), "--rate", "1.0"]
        elif name == "coord":
            args = ["coordinator", "--db", str(self.db), *(["--oracle"] if self.oracle else [])]
        else:
            args = ["agent", "--robot", name, *self.map_args]
        argv = self.net.hosts[name].exec_argv(comanip_command(*args, *self.zenoh_args(name)))
        p = ManagedProcess(
            name,
            argv,
            self.workdir / f"{name}.log",
            env={
                "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa"),
                # Zenoh's record of every link and session opened, expired and closed, in each
                # process's log: what a partition did to the mesh (a few hundred kB a test).
                "RUST_LOG": os.environ.get("RUST_LOG", ZENOH_LOG),
                "NO_COLOR": "1",
            },
        )
        self.procs[name] = p.start()
        self.expected_down.discard(name)
        return p

    def kill(self, name: str) -> None:
        self.expected_down.add(name)
        self.procs[name].kill()

    def check_crashes(self) -> list[str]:
        """Processes that exited without being killed or stopped (each reported once)."""
        new = []
        for name, p in self.procs.items():
            if name not in self.expected_down and not p.alive() and name not in self.crashes:
                self.crashes.append(name)
                new.append(name)
                log.error(
                    "%s exited on its own (rc %s):\n%s", name, p.returncode, p.output()[-2000:]
                )
        return new

    # --- the observer -------------------------------------------------------------------
    def _start_probe(self) -> None:
        argv = self.net.hosts["obs"].exec_argv(
            [sys.executable, "-m", "lab.probe", *self.zenoh_args("obs")]
        )
        self._probe_err = (self.workdir / "probe.err").open("w")
        self.probe = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._probe_err,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        threading.Thread(target=self._read_probe, daemon=True).start()
        self.wait_line(lambda ln: ln["k"] == "ready", 30.0)

    def _read_probe(self) -> None:
        assert self.probe is not None and self.probe.stdout is not None
        with (self.workdir / "probe.jsonl").open("w") as f:
            for raw in self.probe.stdout:
                f.write(raw)
                try:
                    obj = Line(json.loads(raw))
                except json.JSONDecodeError:
                    continue
                with self.cond:
                    self.lines.append(obj)
                    self.cond.notify_all()

    def _send(self, req: dict[str, Any]) -> int:
        assert self.probe is not None and self.probe.stdin is not None
        with self.cond:
            self._req_id += 1
            req["id"] = self._req_id
        self.probe.stdin.write(json.dumps(req) + "\n")
        self.probe.stdin.flush()
        return req["id"]

    def request(self, op: str, timeout_s: float = 15.0, **kw: Any) -> Line:
        rid = self._send({"op": op, "timeout": timeout_s, **kw})
        return self.wait_line(lambda ln: ln["k"] == "reply" and ln["id"] == rid, timeout_s + 5.0)

    def mark(self, label: str) -> Line:
        rid = self._send({"op": "mark", "label": label})
        return self.wait_line(lambda ln: ln["k"] == "mark" and ln["id"] == rid, 10.0)

    def wait_line(self, pred: Callable[[Line], bool], timeout_s: float, after: float = 0.0) -> Line:
        found = self.find_line(pred, timeout_s, after)
        if found is None:
            raise AssertionError(f"observer: no matching line within {timeout_s:.0f} s")
        return found

    def find_line(
        self, pred: Callable[[Line], bool], timeout_s: float, after: float = 0.0
    ) -> Line | None:
        """The first observer line at or after monotonic ``after`` with ``pred``, waiting up to
        ``timeout_s``; None if there is none by then."""
        deadline = time.monotonic() + timeout_s
        start = 0
        with self.cond:
            while True:
                for i in range(start, len(self.lines)):
                    ln = self.lines[i]
                    if ln["t"] >= after and pred(ln):
                        return ln
                start = len(self.lines)
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(min(left, 0.2))

    def wait_alive(self, keys: set[str], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            with self.cond:
                up: set[str] = set()
                for ln in self.lines:
                    if ln["k"] == "alive":
                        (up.add if ln["up"] else up.discard)(ln["key"])
            if keys <= up:
                return
            if self.check_crashes():
                raise AssertionError(
                    f"process exited during start-up: {self.crashes}; logs in {self.workdir}"
                )
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"not alive after {timeout_s:.0f} s: {sorted(keys - up)}; logs in {self.workdir}"
                )
            time.sleep(0.3)

    # --- tasks --------------------------------------------------------------------------
    def wait_fleet_ready(self, timeout_s: float = 60.0) -> bool:
        """Until the coordinator sees every robot alive and out of fault (after a fault healed)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            rep = self.request("fleet")
            ready = {
                f["robot_id"]
                for f in rep.get("fleet", [])
                if f["alive"] and f["variant"] and f["mode"] != "fault"
            }
            if set(self.robots) <= ready:
                return True
            if self.check_crashes():
                return False
            time.sleep(0.5)
        return False

    def submit(self) -> str:
        """Submit the scenario's carry; raises ComanipError with the coordinator's reason."""
        if not self.wait_fleet_ready():
            log.warning("submitting with part of the fleet not ready")
        robots = list(self.arms) if self.oracle else []
        rep = self.request(
            "submit", object=OBJECT_ID, goal=list(self.scenario.goal), robots=robots, timeout_s=30.0
        )
        if not rep.get("ok") or not rep.get("tasks"):
            raise ComanipError(f"the coordinator rejected the task: {rep.get('reason')}")
        tid = rep["tasks"][0]["task_id"]
        self.submitted.append(tid)
        return tid

    def task_phase(self, tid: str) -> tuple[str, str]:
        """(kind, phase) of the task's latest non-progress event seen by the observer."""
        with self.cond:
            for ln in reversed(self.lines):
                if ln["k"] == "event" and ln["task"] == tid and ln["kind"] != "progress":
                    return ln["kind"], ln["phase"]
        return "", ""

    def stored_tasks(self) -> dict[str, str]:
        """task id -> status, read from the coordinator's SQLite store."""
        if not self.db.exists():
            return {}
        con = sqlite3.connect(f"file:{self.db}?mode=ro", uri=True, timeout=10)
        try:
            return {tid: status for tid, status in con.execute("SELECT task_id, status FROM tasks")}
        finally:
            con.close()

    def tasks_lost(self) -> int:
        stored = self.stored_tasks()
        return sum(1 for t in self.submitted if t not in stored)


# --- the matrix ---------------------------------------------------------------------------
def _wait_phase(lab: FaultLab, tid: str, group: str, timeout_s: float) -> tuple[str, str]:
    """Wait until the task is in one of the group's phases; returns (state, phase): state is
    ``ok``, ``ended`` (the task finished first) or ``timeout``."""
    want = PHASE_GROUPS[group]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        kind, phase = lab.task_phase(tid)
        if kind in END_KINDS:
            return "ended", phase or kind
        if phase in want and kind != "held":
            return "ok", phase
        time.sleep(0.1)
    return "timeout", lab.task_phase(tid)[1]


def _stop_latency(lab: FaultLab, robot: str, mark: Line, res: FaultResult) -> None:
    """The cut-off robot's driver stop (its command timeout), in sim time: the age of the last
    command that reached the driver when the driver stopped the robot. The fault came at or after
    that command, so this bounds the time from the fault to the stop from above."""
    sim0 = mark["js"].get(robot)
    with lab.cond:
        before = [
            ln for ln in lab.lines if ln["k"] == "js" and ln["r"] == robot and ln["t"] < mark["t"]
        ]
    if before and not before[-1]["fresh"]:
        # No command was driving it when the fault came (an idle or starved agent): the driver
        # had stopped it already.
        res.stop_latency_s = 0.0
        res.notes.append(f"{robot} was already stopped by its driver at the fault")
        return
    stop = lab.find_line(
        lambda ln: ln["k"] == "js" and ln["r"] == robot and not ln["fresh"], 5.0, after=mark["t"]
    )
    if stop is None or sim0 is None:
        res.notes.append(f"{robot}: no driver stop seen within 5 s of the fault")
        return
    res.stop_latency_s = round(stop["age"], 4)
    res.notes.append(
        f"driver stop {stop['s'] - sim0:.3f} s of sim time after the observer's view at the fault"
    )
    still = lab.find_line(
        lambda ln: ln["k"] == "js" and ln["r"] == robot and ln["still"], 5.0, after=mark["t"]
    )
    if still is not None:
        res.standstill_s = round(max(still["s"] - sim0, 0.0), 4)


def _earliest_stamped(lab: FaultLab, first: Line, pred: Callable[[Line], bool]) -> Line:
    """Of the lines with ``pred`` received with ``first`` (within BURST_S of it), the one with
    the earliest sender stamp: after a stall the observer gets what a sender's old and new Zenoh
    sessions sent in one burst, in no particular order, and latencies are judged on stamps."""
    # The rest of the burst may still be on its way from the observer's pipe.
    time.sleep(max(0.0, float(first["t"]) + BURST_S - time.monotonic()))
    with lab.cond:
        burst = [
            ln
            for ln in lab.lines
            if first["t"] <= ln["t"] <= first["t"] + BURST_S and pred(ln) and "s" in ln
        ]
    return min(burst, key=lambda ln: float(ln["s"]), default=first)


def _detect(
    lab: FaultLab, tid: str, robot: str, partners: Sequence[str], mark: Line, res: FaultResult
) -> None:
    def names_robot(ln: Line) -> bool:
        return (
            ln["k"] == "event"
            and ln["task"] == tid
            and ln["kind"] in ("held", "failed")
            and robot in ln["detail"]
        )

    ev = lab.find_line(names_robot, 10.0, after=mark["t"])
    if ev is not None:
        ev = _earliest_stamped(lab, ev, names_robot)
    first = lab.find_line(
        lambda ln: ln["k"] == "event" and ln["task"] == tid and ln["kind"] in ("held", "failed"),
        0.0,
        after=mark["t"],
    )
    if first is not None and (ev is None or first["t"] < ev["t"]) and robot not in first["detail"]:
        # The task was held already, for another reason (a partner's fault), before the lost
        # robot was named: the partners were in their hold from then on.
        res.notes.append(f"held first for another reason: {first['detail']}")
        ev = first
    if ev is None:
        res.notes.append(
            f"the coordinator did not hold or fail the task within 10 s of losing {robot}"
        )
        return
    # On the sim clock: when the coordinator held (its event's stamp) and when the partner took
    # its hold (its state's stamp), against the sim time at the fault. The observer's receive
    # times can lag by the whole fault: its link to the coordinator may run through the peer
    # that was cut off, and what it gets then arrives when the link heals.
    res.detect_latency_s = round(_since_fault(ev, mark), 3)
    if ev["kind"] == "held":
        for p in partners:

            def took_hold(ln: Line, p: str = p) -> bool:
                return ln["k"] == "state" and ln["r"] == p and "-held-" in ln["goal"]

            h = lab.find_line(took_hold, 5.0, after=mark["t"])
            if h is None:
                res.notes.append(f"partner {p} did not take a hold goal")
            else:
                res.partner_hold_s = max(res.partner_hold_s or 0.0, round(_since_fault(h, mark), 3))


def _rejoin(
    lab: FaultLab, robot: str, t_heal: float, res: FaultResult, timeout_s: float = 30.0
) -> bool:
    key = lab.keys.robot_alive(robot)
    up = lab.find_line(
        lambda ln: ln["k"] == "alive" and ln["key"] == key and ln["up"], timeout_s, after=t_heal
    )
    if up is None:
        res.notes.append(f"{robot} did not rejoin (liveliness) within {timeout_s:.0f} s of healing")
        return False
    ok = lab.find_line(
        lambda ln: ln["k"] == "state" and ln["r"] == robot and ln["mode"] != "fault",
        timeout_s,
        after=t_heal,
    )
    if ok is None:
        res.notes.append(f"{robot} stayed in fault after rejoining")
        return False
    res.rejoin_s = round(max(up["t"], ok["t"]) - t_heal, 3)
    return True


def _outcome(
    lab: FaultLab,
    tid: str,
    t_heal: float,
    res: FaultResult,
    timeout_s: float = 40.0,
    fail_ok: bool = False,
) -> None:
    """What the task did after the fault healed. It recovered if it resumed, was re-planned or
    finished; with ``fail_ok`` (a degraded link) also if it stopped with a reason."""
    ev = lab.find_line(
        lambda ln: (
            ln["k"] == "event"
            and ln["task"] == tid
            and ln["kind"] in ("resumed", "replan", "assigned", "phase", *END_KINDS)
        ),
        timeout_s,
        after=t_heal,
    )
    if ev is None:
        # No event since healing reached the observer (a peer mesh that re-forms after a
        # partition can drop a few): ask the coordinator, whose answer comes from its store.
        shown = lab.request("show", task_id=tid)
        tasks = shown.get("tasks") or [{}]
        status, phase, reason = (
            tasks[0].get("status", ""),
            tasks[0].get("phase", ""),
            tasks[0].get("failure_reason", ""),
        )
        res.notes.append(
            f"the coordinator reports the task {status or 'unknown'} at {phase!r} {reason}".rstrip()
        )
        progressing = lab.find_line(
            lambda ln: (
                ln["k"] == "event"
                and ln["task"] == tid
                and ln["kind"] == "progress"
                and ln["phase"] != "held"
            ),
            0.0,
            after=t_heal,
        )
        if status == "done":
            res.outcome, res.recovered = "done", True
        elif status in ("failed", "cancelled"):
            res.outcome = f"failed: {reason}"
            res.recovered = fail_ok and bool(reason)
        elif status == "active" and phase not in ("held", "") and progressing:
            # Stepped on since healing (its progress reports): resumed, or never held.
            res.outcome, res.recovered = f"running ({phase})", True
        else:
            res.outcome = (
                f"still {status or 'unknown'} at {phase!r} {timeout_s:.0f} s after healing"
            )
        return
    kind = ev["kind"]
    if kind in ("failed", "cancelled"):
        res.outcome = f"failed: {ev['detail']}"
        res.recovered = fail_ok and bool(ev["detail"])
    elif kind == "done":
        res.outcome, res.recovered = "done", True
    elif kind in ("replan", "assigned"):
        res.outcome, res.recovered = "replanned", True
    else:
        res.outcome, res.recovered = (
            ("resumed" if kind == "resumed" else f"running ({ev['phase']})"),
            True,
        )


def inject(
    lab: FaultLab,
    fault: str,
    group: str,
    robot: str = "d1",
    phase_timeout_s: float = 240.0,
    until_end_s: float | None = None,
) -> FaultResult:
    """Wait for the task to reach ``group`` (submitting one if none is running), inject
    ``fault``, measure, heal, and judge recovery. With ``until_end_s``, wait that long after
    healing for the task to end, and judge recovery by its completion (:func:`_completion`)."""
    res = FaultResult(fault, group, robot)
    partners = [r for r in lab.arms if r != robot]
    tid = lab.submitted[-1] if lab.submitted else ""
    deadline = time.monotonic() + phase_timeout_s
    state, phase = "timeout", ""
    for _attempt in range(SUBMIT_ATTEMPTS):
        if not tid or lab.task_phase(tid)[0] in END_KINDS:
            try:
                tid = lab.submit()
            except ComanipError as exc:
                res.notes.append(f"{exc}")
                tid = ""
                continue
        res.task_id = tid
        state, phase = _wait_phase(lab, tid, group, max(0.0, deadline - time.monotonic()))
        if state != "ended":
            break
        # The task ended before the phase came, without any fault of ours: try a new one.
        res.notes.append(f"task {tid} ended at {phase!r} before {group}")
    res.phase_at_injection = phase
    if state != "ok":
        res.notes.append(f"phase {group} not reached ({state}; task at {phase!r}): not injected")
        return res
    res.injected = True
    t0 = time.monotonic()
    if fault.startswith("partition"):
        hold_s = float(fault.split("-")[1].rstrip("s"))
        lab.net.link_down(robot)
        mark = _mark(lab, f"{fault} {robot}", t0)
        time.sleep(max(0.0, t0 + hold_s - time.monotonic()))
        lab.net.link_up(robot)
        t_heal = time.monotonic()
        # What happened during the fault is in the observer's record already.
        _stop_latency(lab, robot, mark, res)
        _detect(lab, tid, robot, partners, mark, res)
        rejoined = _rejoin(lab, robot, t_heal, res)
        _outcome(lab, tid, t_heal, res)
        res.recovered = res.recovered and rejoined
    elif fault == "kill-agent":
        lab.kill(robot)
        mark = _mark(lab, f"{fault} {robot}", t0)
        time.sleep(max(0.0, t0 + 3.0 - time.monotonic()))
        lab.start_process(robot)
        t_heal = time.monotonic()
        _stop_latency(lab, robot, mark, res)
        _detect(lab, tid, robot, partners, mark, res)
        rejoined = _rejoin(lab, robot, t_heal, res, timeout_s=90.0)
        _outcome(lab, tid, t_heal, res, timeout_s=60.0)
        res.recovered = res.recovered and rejoined
    elif fault == "restart-coordinator":
        res.robot = "coord"
        lab.kill("coord")
        mark = _mark(lab, fault, t0)
        time.sleep(2.0)
        lab.start_process("coord")
        t_heal = time.monotonic()
        back = lab.find_line(
            lambda ln: ln["k"] == "alive" and ln["key"] == lab.keys.coordinator_alive and ln["up"],
            60.0,
            after=t_heal,
        )
        if back is None:
            res.notes.append("the coordinator did not come back within 60 s")
        else:
            res.rejoin_s = round(back["t"] - t_heal, 3)
            shown = lab.request("show", task_id=tid)
            if not shown.get("ok"):
                res.notes.append(
                    f"the restarted coordinator does not know task {tid}: {shown.get('reason')}"
                )
            _outcome(lab, tid, t_heal, res, timeout_s=60.0)
            res.recovered = res.recovered and bool(shown.get("ok"))
    elif fault == "restart-sim":
        res.robot = "sim"
        lab.kill("sim")
        mark = _mark(lab, fault, t0)
        lat = []
        for r in lab.robots:

            def reports_fault(ln: Line, r: str = r) -> bool:
                return ln["k"] == "state" and ln["r"] == r and ln["mode"] == "fault"

            f = lab.find_line(reports_fault, 5.0, after=mark["t"])
            if f is None:
                res.notes.append(
                    f"agent {r} did not report fault within 5 s of the simulator's crash"
                )
            else:
                lat.append(f["t"] - mark["t"])
        if lat:
            res.watchdog_s = round(max(lat), 4)
        ev = lab.find_line(
            lambda ln: (
                ln["k"] == "event" and ln["task"] == tid and ln["kind"] in ("held", "failed")
            ),
            10.0,
            after=mark["t"],
        )
        if ev is not None:
            res.detect_latency_s = round(ev["t"] - mark["t"], 3)
        else:
            res.notes.append("the coordinator did not hold the task when every robot faulted")
        time.sleep(max(0.0, mark["t"] + 2.0 - time.monotonic()))
        lab.start_process("sim")
        t_heal = time.monotonic()
        ok = all(_rejoin_mode(lab, r, t_heal, res) for r in lab.robots)
        _outcome(lab, tid, t_heal, res, timeout_s=60.0)
        res.recovered = res.recovered and ok
    elif fault == "netem":
        imp = lab.net.impair(robot, 100.0, 50.0, 0.10)
        mark = _mark(lab, f"{fault} {robot}", t0)
        res.notes.append(f"netem backend: {imp.backend}")
        end = mark["t"] + 20.0
        stop = lab.find_line(
            lambda ln: ln["k"] == "js" and ln["r"] == robot and not ln["fresh"],
            20.0,
            after=mark["t"],
        )
        if stop is not None:
            res.notes.append(
                f"{robot}'s driver stopped it under netem at +{stop['t'] - mark['t']:.2f} s (stale commands)"
            )
        time.sleep(max(0.0, end - time.monotonic()))
        imp.clear()
        lab.net.impairments.remove(imp)
        t_heal = time.monotonic()
        ev = lab.find_line(
            lambda ln: (
                ln["k"] == "event" and ln["task"] == tid and ln["kind"] in ("held", *END_KINDS)
            ),
            0.0,
            after=mark["t"],
        )
        if ev is not None:
            res.notes.append(f"under netem: {ev['kind']} {ev['detail']}")
        _outcome(lab, tid, t_heal, res, timeout_s=30.0, fail_ok=True)
    else:
        raise ValueError(f"fault {fault!r} is not valid: use one of {FAULTS}")
    if until_end_s is not None:
        _completion(lab, tid, t0, t_heal, res, until_end_s, fail_ok=fault == "netem")
    res.crashed = lab.check_crashes()
    if res.crashed:
        res.recovered = False
    return res


def _completion(
    lab: FaultLab,
    tid: str,
    t_fault: float,
    t_heal: float,
    res: FaultResult,
    timeout_s: float,
    fail_ok: bool,
) -> None:
    """Recovery as completion: ``resumed`` keeps the judgement after healing, ``recovered``
    becomes whether the task then ended ``done`` with the box at its goal by the simulator's
    ground truth (within the coordinator's place tolerances, the box at rest a second after the
    end), or, with ``fail_ok``, failed with a reason while every robot stands still. A task that
    resumed but has not ended ``timeout_s`` after healing is not recovered. An end during the
    fault (a failure under a degraded link) counts as well."""
    res.resumed = res.recovered
    res.recovered = False
    ev = lab.find_line(
        lambda ln: ln["k"] == "event" and ln["task"] == tid and ln["kind"] in END_KINDS,
        max(0.0, t_heal + timeout_s - time.monotonic()),
        after=t_fault,
    )
    if ev is None:
        # Ended but the event was lost on a re-forming mesh: the coordinator's store has it.
        tasks = lab.request("show", task_id=tid).get("tasks") or [{}]
        status, reason = tasks[0].get("status", ""), tasks[0].get("failure_reason", "")
        if status not in END_KINDS:
            res.end = f"not ended {timeout_s:.0f} s after healing (status {status or 'unknown'})"
            return
        kind, detail, t_end = status, reason or "", time.monotonic()
    else:
        kind, detail, t_end = ev["kind"], ev["detail"], ev["t"]
    res.end_s = round(t_end - t_heal, 3)  # negative: it ended during the fault
    if kind == "done":
        res.end = "done"
        truth = lab.find_line(
            lambda ln: ln["k"] == "truth" and OBJECT_ID in ln["objects"], 10.0, after=t_end + 1.0
        )
        if truth is None:
            res.notes.append("no ground truth of the box after the task was done")
            return
        x, y, _z, yaw = truth["objects"][OBJECT_ID]
        gx, gy, gyaw = lab.scenario.goal
        res.box_error_m = round(math.hypot(x - gx, y - gy), 4)
        # The box is symmetric under a half turn: the yaw error is taken modulo pi.
        dyaw = (yaw - gyaw + math.pi / 2) % math.pi - math.pi / 2
        res.box_yaw_error_rad = round(abs(dyaw), 4)
        tol = PhaseConfig()
        res.recovered = (
            res.box_error_m <= tol.goal_tolerance_m
            and res.box_yaw_error_rad <= tol.goal_tolerance_rad
        )
        if not res.recovered:
            res.notes.append(
                f"done, but the box is {res.box_error_m:.3f} m / {res.box_yaw_error_rad:.3f} rad "
                f"from its goal by ground truth (tolerance {tol.goal_tolerance_m} m / "
                f"{tol.goal_tolerance_rad} rad)"
            )
        return
    res.end = f"{kind}: {detail}"
    # Every robot stands still: each one's last driver state, 2 s after the end, says so.
    stopped = True
    for r in lab.robots:

        def stands(ln: Line, r: str = r) -> bool:
            return ln["k"] == "js" and ln["r"] == r and bool(ln["still"])

        still = lab.find_line(stands, 10.0, after=t_end)
        time.sleep(max(0.0, t_end + 2.0 - time.monotonic()))
        with lab.cond:
            last = [ln for ln in lab.lines if ln["k"] == "js" and ln["r"] == r]
        if still is None or not last or not last[-1]["still"]:
            stopped = False
            res.notes.append(f"{r} was still moving after the task {kind}")
    res.robots_stopped = stopped
    res.recovered = fail_ok and bool(detail) and stopped


def _since_fault(line: Line, mark: Line) -> float:
    """Time from the fault to ``line`` [s]: on the sim clock when both carry it (``s``: the
    sender's stamp; ``sim``: the observer's sim time at the fault, which lags, so the figure is
    conservative), else by the observer's receive times."""
    if isinstance(line.get("s"), (int, float)) and isinstance(mark.get("sim"), (int, float)):
        return max(0.0, float(line["s"]) - float(mark["sim"]))
    return float(line["t"]) - float(mark["t"])


def _mark(lab: FaultLab, label: str, t_fault: float) -> Line:
    """The observer's view right after the fault was injected (its latest sim time and driver
    stamps: a conservative reference, as they lag the true sim time); ``t`` is when the
    injection started, on the monotonic clock."""
    m = lab.mark(label)
    m["t_mark"], m["t"] = m["t"], t_fault
    return m


def _rejoin_mode(lab: FaultLab, robot: str, t_heal: float, res: FaultResult) -> bool:
    ok = lab.find_line(
        lambda ln: ln["k"] == "state" and ln["r"] == robot and ln["mode"] != "fault",
        60.0,
        after=t_heal,
    )
    if ok is None:
        res.notes.append(f"{robot} stayed in fault after the simulator came back")
        return False
    res.rejoin_s = max(res.rejoin_s or 0.0, round(ok["t"] - t_heal, 3))
    return True
