"""``comanip demo --world fleet``: a fleet at work. The simulator runs the fleet world
(sim/worlds/fleet.yaml: six arm robots, two sensor robots, three boxes for two robots each and
two small parts for one), every robot's agent, the coordinator and the recorder start as separate
processes on a loopback router (multicast off), and the demo submits a carry for every object at
once. The coordinator perceives the objects, sizes each task's team, assigns the teams jointly and
runs them side by side; the demo watches the network and the simulator's ground truth and reports
the fleet's figures (metrics.json in ``runs/<timestamp>/``, and the JSON line):

* ``tasks_submitted``, ``tasks_done``, ``tasks_failed`` (failed, cancelled or unfinished) and
  ``success`` (every task done, and each object lifted and at its goal by the ground truth);
* ``makespan_s``: sim time from the submission to the last task's end;
* ``makespan_lower_bound_s``: the largest of each task's own best time with its best team, alone
  (its perception, the approach of its best team from where the robots stood, as the
  coordinator's first round for it estimated, and its grasp-to-done as it went): no schedule
  beats it;
* ``min_clearance_m``: the smallest footprint gap between any two robots, across teams, over the
  run (ground truth); ``box_final_error_m_max``: the largest distance of an object from its goal
  at the end (ground truth); ``repartitions``: the teams changed while the fleet worked (robots
  preempted by a more urgent task, a lost robot's place taken by a spare).

The same runner serves ``comanip bench fleet --live`` with a carrier killed during its approach,
or a more urgent task submitted mid-run (:class:`Disturbance`).
"""

from __future__ import annotations

import argparse
import enum
import itertools
import json
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from bench.live import cpu_s
from comanip.demo import _query_tasks, wait_for_fleet
from common.errors import ComanipError
from common.footprint import footprint_gap_m
from common.keys import Keys
from common.messages import (
    Clock,
    EventKind,
    Goal,
    RejectCounter,
    TaskEvent,
    TaskOp,
    TaskRequest,
    TaskSpec,
    Truth,
)
from common.process import ManagedProcess, comanip_command, stop_all
from common.zenoh_config import ZenohSettings, free_tcp_port
from coordinator.phases import PhaseConfig
from sim.cli import FLEET_CORES
from sim.site_map import agent_world_args
from sim.world_config import WorldConfig, load_world

log = logging.getLogger("comanip.fleet_demo")

WORLD = "fleet"
# Where each object of the fleet world goes (x, y, yaw) [m, rad]: the boxes 2.5 m east in their
# own lanes, the parts along the east wall towards the hall's corners.
GOALS: dict[str, tuple[float, float, float]] = {
    "box1": (0.0, -2.4, 0.0),
    "box2": (0.0, 0.0, 0.0),
    "box3": (0.0, 2.4, 0.0),
    "part1": (2.4, -3.2, 0.0),
    "part2": (2.4, 3.2, 0.0),
}
# What the sim clock may take for the whole fleet's work [s]: the tasks that wait for robots go
# after the first teams are done.
FLEET_SIM_S = 500.0
# A task's object must rise this much off the floor [m] (as the single demo's report asks).
MIN_LIFT_M = 0.05
# Wall time the run goes on after the last task ended, for the recording to have the end [s].
RECORD_TAIL_S = 1.0


def fleet_rate(n_robots: int, cores: int | None = None) -> float:
    """The real-time factor ``--rate auto`` gives a fleet of ``n_robots``: the simulator's
    :func:`sim.cli.auto_rate` is for the four robots of the thesis fleet; more share the same
    cores in proportion (0.25 for eight on two cores)."""
    import os

    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    per_robot = FLEET_CORES / 4.0
    return round(min(1.0, cores / (per_robot * max(n_robots, 4))), 2)


class DisturbanceKind(enum.Enum):
    NONE = "none"
    KILL_CARRIER = "kill-carrier"  # one carrier's agent is killed during its team's approach
    URGENT_TASK = "urgent-task"  # a more urgent task arrives while the others run


@dataclass(frozen=True)
class Disturbance:
    kind: DisturbanceKind = DisturbanceKind.NONE
    #: For URGENT_TASK: the object (kept out of the first submission) and its priority.
    urgent_object: str = "box3"
    urgent_priority: int = 5
    #: Sim time after the first team's assignment at which it strikes [s].
    after_s: float = 4.0
    #: The tasks' priorities (object -> priority; 0 for the others).
    priorities: tuple[tuple[str, int], ...] = ()


#: The bench's disturbances. A killed carrier's team is repaired from a less urgent task that
#: has not grasped (box1 and box2 go first; box3 gives a robot up); the urgent task is box3's,
#: held back and submitted mid-run over the others' priority 0.
KILL_CARRIER = Disturbance(DisturbanceKind.KILL_CARRIER, priorities=(("box1", 1), ("box2", 1)))
URGENT_TASK = Disturbance(DisturbanceKind.URGENT_TASK)


@dataclass
class FleetRecord:
    """What the fleet demo's figures need, recorded from the network."""

    sim_time: float = 0.0
    events: dict[str, list[TaskEvent]] = field(default_factory=dict)
    min_gap_m: float = math.inf
    min_gap_pair: tuple[str, str] = ("", "")
    start_z: dict[str, float] = field(default_factory=dict)
    max_z: dict[str, float] = field(default_factory=dict)
    final: dict[str, list[float]] = field(default_factory=dict)
    static_contacts: list[dict[str, Any]] = field(default_factory=list)
    # Wall time a robot's liveliness went, and when each robot was next sent a goal.
    lost_wall: dict[str, float] = field(default_factory=dict)
    goal_wall: dict[str, list[tuple[float, str]]] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)
    changed: threading.Condition = field(default_factory=threading.Condition)


class FleetObserver:
    def __init__(self, session: Any, keys: Keys, rec: FleetRecord, robots: list[str]) -> None:
        self.keys, self.rec = keys, rec
        self.rejects = RejectCounter(log)
        self.subs = [
            session.declare_subscriber(keys.sim_truth, self._on_truth),
            session.declare_subscriber(keys.sim_clock, self._on_clock),
            session.declare_subscriber(keys.all_task_events, self._on_event),
        ]
        # Goals are only timed (the repartition figure): decoded to be counted as valid.
        for rid in robots:
            self.subs.append(
                session.declare_subscriber(
                    keys.robot_goal(rid), lambda s, rid=rid: self._on_goal(rid, s)
                )
            )

    def _on_clock(self, sample: Any) -> None:
        msg = self.rejects.decode(Clock, str(sample.key_expr), sample.payload.to_bytes())
        if msg is not None:
            self.rec.sim_time = msg.stamp

    def _on_goal(self, rid: str, sample: Any) -> None:
        goal = self.rejects.decode(Goal, str(sample.key_expr), sample.payload.to_bytes())
        if goal is None:
            return
        with self.rec.lock:
            self.rec.goal_wall.setdefault(rid, []).append((time.monotonic(), goal.goal_id))

    def _on_truth(self, sample: Any) -> None:
        msg = self.rejects.decode(Truth, str(sample.key_expr), sample.payload.to_bytes())
        if msg is None:
            return
        rec = self.rec
        with rec.lock:
            for a, b in itertools.combinations(sorted(msg.robots), 2):
                gap = footprint_gap_m(msg.robots[a], msg.robots[b])
                if gap < rec.min_gap_m:
                    rec.min_gap_m, rec.min_gap_pair = gap, (a, b)
            for obj in msg.objects:
                z = float(obj.pose[2])
                rec.start_z.setdefault(obj.object_id, z)
                rec.max_z[obj.object_id] = max(rec.max_z.get(obj.object_id, z), z)
                rec.final[obj.object_id] = [float(v) for v in obj.pose]
            if msg.static_contacts:
                rec.static_contacts = [c.model_dump() for c in msg.static_contacts]

    def _on_event(self, sample: Any) -> None:
        msg = self.rejects.decode(TaskEvent, str(sample.key_expr), sample.payload.to_bytes())
        if msg is None or msg.kind == EventKind.PROGRESS:
            return
        with self.rec.changed:
            with self.rec.lock:
                self.rec.events.setdefault(msg.task_id, []).append(msg)
            self.rec.changed.notify_all()


ENDED = (EventKind.DONE, EventKind.FAILED, EventKind.CANCELLED)


def _end(evs: list[TaskEvent]) -> TaskEvent | None:
    return next((e for e in evs if e.kind in ENDED), None)


def task_bound_s(evs: list[TaskEvent], submitted_at: float) -> float | None:
    """A done task's own best time alone [s]: from its submission to the first round it was in,
    the approach of its best team then (the round's estimate), and from its team's arrival at
    the pre-grasps (the pre-grasp phase's last start) to its end as it went. None when it did
    not finish or the coordinator did not say."""
    end = _end(evs)
    first = next((e for e in evs if "alone_makespan_s" in e.data), None)
    arrivals = [e for e in evs if e.kind == EventKind.PHASE and e.phase == "pre_grasp"]
    if end is None or end.kind != EventKind.DONE or first is None or not arrivals:
        return None
    return (
        (first.stamp - submitted_at)
        + float(first.data["alone_makespan_s"])
        + (end.stamp - arrivals[-1].stamp)
    )


def fleet_figures(
    rec: FleetRecord,
    tasks: dict[str, str],
    submitted_at: dict[str, float],
    goals: dict[str, tuple[float, float, float]],
) -> dict[str, Any]:
    """The fleet's figures from what was recorded; ``tasks``: object -> task id."""
    with rec.lock:
        events = {t: list(v) for t, v in rec.events.items()}
        final = dict(rec.final)
        start_z, max_z = dict(rec.start_z), dict(rec.max_z)
        min_gap = rec.min_gap_m
        pair = rec.min_gap_pair
        contacts = list(rec.static_contacts)
    t0 = min(submitted_at.values()) if submitted_at else 0.0
    per_task: dict[str, dict[str, Any]] = {}
    ends, bounds = [], []
    tol = PhaseConfig().goal_tolerance_m
    for obj, tid in tasks.items():
        evs = events.get(tid, [])
        end = _end(evs)
        goal = goals[obj]
        pose = final.get(obj)
        err = None if pose is None else float(math.hypot(pose[0] - goal[0], pose[1] - goal[1]))
        lift = None if obj not in max_z else max_z[obj] - start_z[obj]
        team = next((e for e in evs if e.kind == EventKind.ASSIGNED), None)
        entry: dict[str, Any] = {
            "task_id": tid,
            "status": end.kind.value if end is not None else "unfinished",
            "reason": end.detail if end is not None and end.kind != EventKind.DONE else "",
            "final_error_m": None if err is None else round(err, 4),
            "max_lift_m": None if lift is None else round(lift, 4),
            "assigned": team.detail if team is not None else "",
        }
        ok = end is not None and end.kind == EventKind.DONE
        if ok and (lift is None or lift < MIN_LIFT_M):
            ok = False
            entry["reason"] = f"done but never lifted (at most {100 * (lift or 0.0):.1f} cm; truth)"
        elif ok and (err is None or err > tol):
            ok = False
            entry["reason"] = f"done but {err} m from its goal (truth; tolerance {tol} m)"
        entry["success"] = ok
        if end is not None:
            ends.append(end.stamp)
        bound = task_bound_s(evs, submitted_at.get(obj, t0))
        if bound is not None:
            bounds.append(bound + submitted_at.get(obj, t0) - t0)
            entry["bound_s"] = round(bound, 2)
        per_task[obj] = entry
    done = sum(1 for e in per_task.values() if e["status"] == EventKind.DONE.value)
    repartitions = sum(
        1 for evs in events.values() for e in evs if e.data.get("repartition", 0.0) > 0.0
    )
    makespan = (max(ends) - t0) if ends and len(ends) == len(tasks) else None
    errors = [e["final_error_m"] for e in per_task.values() if e["final_error_m"] is not None]
    return {
        "tasks_submitted": len(tasks),
        "tasks_done": done,
        "tasks_failed": len(tasks) - done,
        "success": all(e["success"] for e in per_task.values()) and bool(per_task),
        "makespan_s": None if makespan is None else round(makespan, 2),
        "makespan_lower_bound_s": round(max(bounds), 2) if bounds else None,
        "makespan_ratio": (
            round(makespan / max(bounds), 3) if makespan is not None and bounds else None
        ),
        "min_clearance_m": None if not math.isfinite(min_gap) else round(min_gap, 4),
        "min_clearance_pair": list(pair),
        "box_final_error_m_max": round(max(errors), 4) if errors else None,
        "repartitions": repartitions,
        "static_contacts": contacts,
        "tasks": per_task,
    }


def run_fleet(args: argparse.Namespace, disturbance: Disturbance | None = None) -> dict[str, Any]:
    """Run the fleet world with every task at once (and ``disturbance``); the figures."""
    dist = disturbance or Disturbance()
    world: WorldConfig = load_world(WORLD)
    if getattr(args, "ideal_sensors", False):
        world = world.with_ideal_sensors()
    run_dir = Path(args.runs_dir) / (time.strftime("%Y%m%d-%H%M%S") + "-fleet")
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    world_file = run_dir / "world.yaml"
    world_file.write_text(world.to_yaml())
    map_args = agent_world_args(world, run_dir / "site")
    robots = [r.id for r in world.robots]
    arms = [r.id for r in world.robots if r.variant == "arm"]
    rate = str(args.rate)
    sim_rate = f"{fleet_rate(len(robots)):.2f}" if rate == "auto" else rate
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = ZenohSettings(mode="router", listen=[endpoint], multicast_scouting=False)
    client = ZenohSettings(mode="client", connect=[endpoint], multicast_scouting=False)
    keys, zargs = client.keys, client.to_args()
    rec = FleetRecord()
    procs: dict[str, ManagedProcess] = {}
    wall0 = time.monotonic()
    result: dict[str, Any] = {
        "world": WORLD,
        "robots": len(robots),
        "arm_robots": len(arms),
        "disturbance": dist.kind.value,
        "report_dir": str(run_dir),
        "sim_rate": sim_rate,
        "failure_reason": "",
    }
    tasks: dict[str, str] = {}
    submitted_at: dict[str, float] = {}
    masses = {b.name: b.mass_kg for b in world.boxes}
    at = {b.name: (b.pose.x, b.pose.y) for b in world.boxes}

    def submit(session: Any, obj: str, priority: int = 0) -> None:
        # Each task names its object by where it stands (perception names what it finds) and
        # declares its mass, as the world file does.
        spec = TaskSpec(
            object_at=at[obj], goal=np.array(GOALS[obj]), mass_kg=masses[obj], priority=priority
        )
        reply = _query_tasks(session, keys, TaskRequest(op=TaskOp.SUBMIT, task=spec))
        if not reply.ok or not reply.tasks:
            raise ComanipError(f"the coordinator refused the task for {obj}: {reply.reason}")
        tasks[obj] = reply.tasks[0].task_id
        submitted_at[obj] = rec.sim_time

    with zenoh.open(router.to_config()) as session:
        observer = FleetObserver(session, keys, rec, robots)
        alive: set[str] = set()
        cond = threading.Condition()

        def on_alive(sample: Any) -> None:
            k = str(sample.key_expr)
            with cond:
                if sample.kind == zenoh.SampleKind.PUT:
                    alive.add(k)
                else:
                    alive.discard(k)
                    for rid in robots:
                        if k == keys.robot_alive(rid):
                            with rec.lock:
                                rec.lost_wall.setdefault(rid, time.monotonic())
                cond.notify_all()

        liv = session.liveliness().declare_subscriber(f"{keys.root}/**", on_alive, history=True)
        try:
            logs = run_dir / "logs"
            procs["sim"] = ManagedProcess(
                "sim",
                comanip_command("sim", "--world", str(world_file), "--rate", sim_rate, *zargs),
                logs / "sim.log",
            ).start()
            for rid in robots:
                procs[rid] = ManagedProcess(
                    f"agent-{rid}",
                    comanip_command("agent", "--robot", rid, *map_args, *zargs),
                    logs / f"agent-{rid}.log",
                ).start()
            procs["coordinator"] = ManagedProcess(
                "coordinator",
                comanip_command(
                    "coordinator", "--db", str(run_dir / "tasks.db"), *map_args, *zargs
                ),
                logs / "coordinator.log",
            ).start()
            procs["record"] = ManagedProcess(
                "record",
                comanip_command("record", "--out", str(run_dir / "run.mcap"), *map_args, *zargs),
                logs / "record.log",
            ).start()
            want = {keys.robot_alive(r) for r in robots} | {
                keys.coordinator_alive,
                keys.sim_alive,
                keys.view_alive("record"),
            }
            deadline = time.monotonic() + 180.0
            wait_for_fleet(
                session, keys, procs.values(), want, alive, cond, len(robots), deadline, logs
            )
            result["startup_wall_s"] = round(time.monotonic() - wall0, 1)
            if not args.json:
                print(f"comanip demo: fleet of {len(robots)} up; report in {run_dir}", flush=True)
            held_back = dist.urgent_object if dist.kind == DisturbanceKind.URGENT_TASK else None
            # The coordinator's CPU over the work (core-seconds per sim-second).
            cpu0, sim0 = cpu_s(procs["coordinator"].pid), rec.sim_time
            priority = dict(dist.priorities)
            for obj in GOALS:
                if obj != held_back:
                    submit(session, obj, priority.get(obj, 0))
            budget = FLEET_SIM_S
            try:
                r = float(sim_rate)
            except ValueError:
                r = 1.0
            timeout = args.timeout or (60.0 + budget / min(max(r, 0.01), 1.0))
            deadline = time.monotonic() + timeout
            struck = dist.kind == DisturbanceKind.NONE
            last_line = 0.0
            while True:
                with rec.changed:
                    rec.changed.wait(0.5)
                with rec.lock:
                    evs = {t: list(v) for t, v in rec.events.items()}
                if not struck:
                    struck = _strike(dist, session, keys, evs, tasks, rec, procs, submit, result)
                if len(tasks) == len(GOALS) and all(_end(evs.get(t, [])) for t in tasks.values()):
                    break
                dead = [
                    p.name for n, p in procs.items() if not p.alive() and n != result.get("killed")
                ]
                if dead:
                    raise ComanipError(f"{', '.join(dead)} exited during the run; see {logs}")
                if time.monotonic() > deadline:
                    raise ComanipError(
                        f"the tasks did not all end within {timeout:.0f} s of wall time"
                    )
                if not args.json and time.monotonic() - last_line >= 10.0:
                    last_line = time.monotonic()
                    print(_status(rec.sim_time, wall0, tasks, evs), flush=True)
            work_s = rec.sim_time - sim0
            if work_s > 0:
                used = cpu_s(procs["coordinator"].pid) - cpu0
                result["coordinator_cpu_fraction"] = round(used / work_s, 4)
            time.sleep(RECORD_TAIL_S)
        except ComanipError as exc:
            result["failure_reason"] = str(exc)
        except KeyboardInterrupt:
            result["failure_reason"] = "interrupted"
        finally:
            liv.undeclare()
            for p in procs.values():
                p.signal(signal.SIGINT)
            for p in reversed(list(procs.values())):
                p.stop(timeout_s=8.0)
            stop_all()
            observer.subs.clear()
    result["wall_s"] = round(time.monotonic() - wall0, 2)
    result["sim_s"] = round(rec.sim_time, 2)
    figures = fleet_figures(rec, tasks, submitted_at, GOALS)
    if len(tasks) < len(GOALS):
        figures["success"] = False
    result.update(figures)
    if result["failure_reason"]:
        result["success"] = False
    elif not result["success"]:
        bad = [f"{o}: {e['status']} {e['reason']}".strip() for o, e in figures["tasks"].items()]
        result["failure_reason"] = "; ".join(b for b in bad if not b.endswith("done"))
    repart = repartition_ms(
        rec, result.get("killed"), result.get("killed_task"), tuple(result.get("killed_team", ()))
    )
    if repart is not None:
        result["repartition_ms"] = repart
    result["rejected_messages"] = observer.rejects.total
    with rec.lock:
        events = {t: [e.model_dump(mode="json") for e in v] for t, v in rec.events.items()}
    (run_dir / "events.json").write_text(json.dumps(events, indent=1, default=str))
    (run_dir / "metrics.json").write_text(json.dumps(result, indent=2, sort_keys=True, default=str))
    return result


def _strike(
    dist: Disturbance,
    session: Any,
    keys: Keys,
    evs: dict[str, list[TaskEvent]],
    tasks: dict[str, str],
    rec: FleetRecord,
    procs: dict[str, ManagedProcess],
    submit: Any,
    result: dict[str, Any],
) -> bool:
    """Strike the disturbance once its time has come (``after_s`` of sim time after the first
    team was assigned); True once it has."""
    assigned = [e for v in evs.values() for e in v if e.kind == EventKind.ASSIGNED]
    if not assigned or rec.sim_time < min(e.stamp for e in assigned) + dist.after_s:
        return False
    if dist.kind == DisturbanceKind.URGENT_TASK:
        submit(session, dist.urgent_object, dist.urgent_priority)
        result["urgent_task"] = tasks[dist.urgent_object]
        return True
    # A carrier of a two-robot team still on its way: its agent is killed outright.
    for e in sorted(assigned, key=lambda e: e.stamp):
        ev = evs.get(e.task_id, [])
        if any(x.kind == EventKind.PHASE and x.phase == "pre_grasp" for x in ev):
            continue
        team = [k[: -len("_transit_m")] for k in e.data if k.endswith("_transit_m")]
        if len(team) == 2:
            victim = sorted(team)[0]
            procs[victim].signal(signal.SIGKILL)
            result["killed"] = victim
            result["killed_task"] = e.task_id
            result["killed_team"] = sorted(team)
            result["killed_at_sim_s"] = round(rec.sim_time, 2)
            return True
    return False


def repartition_ms(
    rec: FleetRecord, lost: str | None, task_id: str | None, team: tuple[str, ...] = ()
) -> float | None:
    """From the lost robot's liveliness going (seen at the demo's session) to the first goal of
    its task sent to a robot not in its team before: the new member's [ms]. None without a
    loss or a repair."""
    if lost is None or task_id is None:
        return None
    with rec.lock:
        t_lost = rec.lost_wall.get(lost)
        goals = {r: list(v) for r, v in rec.goal_wall.items() if r not in team}
    if t_lost is None:
        return None
    firsts = [
        wall
        for walls in goals.values()
        for wall, goal_id in walls
        if wall >= t_lost and goal_id.startswith(task_id)
    ]
    return round(1000.0 * (min(firsts) - t_lost), 1) if firsts else None


def _status(
    sim_t: float, wall0: float, tasks: dict[str, str], evs: dict[str, list[TaskEvent]]
) -> str:
    parts = []
    for obj, tid in tasks.items():
        ev = [e for e in evs.get(tid, []) if e.phase]
        parts.append(f"{obj}:{ev[-1].phase if ev else 'pending'}")
    return f"[sim {sim_t:6.1f} s | wall {time.monotonic() - wall0:5.0f} s] " + " ".join(parts)


def _run(args: argparse.Namespace) -> int:
    import yaml

    result = run_fleet(args)
    if args.json:
        print(json.dumps(result, sort_keys=True, default=str))
    else:
        print(yaml.safe_dump(result, sort_keys=True))
    return 0 if result["success"] else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_run(argparse.ArgumentParser().parse_args()))
