"""``comanip demo``: the main job. A simulator, a coordinator and the four agents of the thesis
fleet (d1, d2 with arms; d3, d4 sensors only) start as separate processes on loopback endpoints
with multicast scouting off; the coordinator perceives the box, plans the grasp, negotiates and
runs the carry to the goal; then everything shuts down. A report folder ``runs/<timestamp>/``
holds metrics.json, plots and key frames.

The demo process itself is the Zenoh router the others connect to (as clients, on
127.0.0.1), and the observer that records what the report needs.
"""

from __future__ import annotations

import argparse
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
import yaml
import zenoh

from comanip.scenario import (
    BASE_CHOICES,
    OBJECT_ID,
    SITES,
    Scenario,
    random_scenario,
    site_scenario,
    world_for,
)
from common.errors import ComanipError, InvalidInputError
from common.keys import Keys
from common.messages import (
    Clock,
    RejectCounter,
    RobotState,
    TaskEvent,
    TaskOp,
    TaskReply,
    TaskRequest,
    TaskSpec,
    Truth,
    decode,
    encode,
)
from common.process import ManagedProcess, comanip_command, stop_all
from common.zenoh_config import ZenohSettings, free_tcp_port
from sim.cli import auto_rate
from sim.site_map import agent_world_args

log = logging.getLogger("comanip.demo")
ROBOTS = ("d1", "d2", "d3", "d4")
# Wall time the run goes on after its task ended, for the recording to have the end [s].
RECORD_TAIL_S = 1.0
# The sim time a task may take [s]: 150 s in the open arena; a site's ways are two or three
# times as long (transits round obstacles, carries of up to 4.5 m along a planned path).
TASK_SIM_S = 150.0
SITE_TASK_SIM_S = 300.0


def task_timeout_s(rate: str, given: float | None, site: str = "thesis") -> float:
    if given is not None:
        return given
    budget = TASK_SIM_S if site == "thesis" else SITE_TASK_SIM_S
    try:
        r = float(rate)
    except ValueError:  # 'max'
        return 20.0 + budget
    return 20.0 + budget / min(max(r, 0.01), 1.0)


def resolve_rate(text: str) -> str:
    """``auto``: the simulator's :func:`sim.cli.auto_rate` (real time with 4 cores or more, else
    slowed in proportion: 0.5 on two), as the text given to ``comanip sim --rate``; any other
    value goes to the simulator as given (it checks it)."""
    return f"{auto_rate():.2f}" if text == "auto" else text


@dataclass
class Recorder:
    """Everything the report needs, recorded from the network."""

    t0_wall: float = field(default_factory=time.monotonic)
    sim_time: float = 0.0
    states: dict[str, list[tuple[float, list[float], str]]] = field(default_factory=dict)
    box: list[tuple[float, list[float]]] = field(default_factory=list)
    # Each robot's true base pose (the simulator's ground truth, x y yaw), per truth message.
    robot_truth: dict[str, list[tuple[float, list[float]]]] = field(default_factory=dict)
    # Every robot or box that touched a static obstacle (the simulator's latest, cumulative).
    static_contacts: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    progress: list[dict[str, float]] = field(default_factory=list)
    mpc_rates: dict[str, list[float]] = field(default_factory=dict)
    mode: dict[str, str] = field(default_factory=dict)
    phase: str = "starting"
    status: str = "starting"
    failure_reason: str = ""
    task_id: str = ""
    done: threading.Event = field(default_factory=threading.Event)
    lock: threading.Lock = field(default_factory=threading.Lock)
    last_state_t: dict[str, float] = field(default_factory=dict)


class DemoObserver:
    def __init__(
        self, session: Any, keys: Keys, rec: Recorder, state_period_s: float = 0.0
    ) -> None:
        """``state_period_s``: wall time between the robot states decoded per robot (the report
        keeps them at 20 Hz of sim time; decoding all four robots' 100 Hz took a tenth of a
        core from the processes the demo runs)."""
        self.session, self.keys, self.rec = session, keys, rec
        self.state_period_s = state_period_s
        self._state_wall: dict[str, float] = {}
        self.rejects = RejectCounter(log)
        self.subs = [
            session.declare_subscriber(keys.all_robots("state"), self._on_state),
            session.declare_subscriber(keys.sim_truth, self._on_truth),
            session.declare_subscriber(keys.sim_clock, self._on_clock),
            session.declare_subscriber(keys.all_task_events, self._on_event),
        ]

    def _on_clock(self, sample: Any) -> None:
        msg = self.rejects.decode(Clock, str(sample.key_expr), sample.payload.to_bytes())
        if msg is not None:
            self.rec.sim_time = msg.stamp

    def _on_state(self, sample: Any) -> None:
        key = str(sample.key_expr)
        if self.state_period_s > 0.0:
            now = time.monotonic()
            if now - self._state_wall.get(key, -math.inf) < self.state_period_s:
                return
            self._state_wall[key] = now
        msg = self.rejects.decode(RobotState, key, sample.payload.to_bytes())
        if msg is None:
            return
        with self.rec.lock:
            self.rec.mode[msg.robot_id] = msg.mode + (
                f" ({msg.fault_reason})" if msg.fault_reason else ""
            )
            last = self.rec.last_state_t.get(msg.robot_id, -1.0)
            if msg.stamp - last >= 0.05 or msg.stamp < last:
                self.rec.last_state_t[msg.robot_id] = msg.stamp
                self.rec.states.setdefault(msg.robot_id, []).append(
                    (msg.stamp, msg.q.tolist(), msg.mode)
                )
                if msg.variant == "arm" and msg.mode in ("moving", "holding"):
                    self.rec.mpc_rates.setdefault(msg.robot_id, []).append(msg.mpc_rate_hz)

    def _on_truth(self, sample: Any) -> None:
        msg = self.rejects.decode(Truth, str(sample.key_expr), sample.payload.to_bytes())
        if msg is None:
            return
        with self.rec.lock:
            for rid, pose in msg.robots.items():
                self.rec.robot_truth.setdefault(rid, []).append((msg.stamp, list(pose)))
            if msg.static_contacts:
                self.rec.static_contacts = [c.model_dump() for c in msg.static_contacts]
        for obj in msg.objects:
            if obj.object_id == OBJECT_ID:
                with self.rec.lock:
                    self.rec.box.append((msg.stamp, obj.pose.tolist()))

    def _on_event(self, sample: Any) -> None:
        msg = self.rejects.decode(TaskEvent, str(sample.key_expr), sample.payload.to_bytes())
        if msg is None:
            return
        rec = self.rec
        with rec.lock:
            if msg.kind == "progress":
                rec.progress.append({"t": msg.stamp, **msg.data})
                return
            rec.events.append(
                {
                    "t": msg.stamp,
                    "kind": msg.kind,
                    "phase": msg.phase,
                    "detail": msg.detail,
                    **msg.data,
                }
            )
            if msg.phase:
                rec.phase = msg.phase
            if msg.kind in ("done", "failed", "cancelled"):
                rec.status = msg.kind
                rec.failure_reason = msg.detail if msg.kind != "done" else ""
                rec.done.set()


def _parse_triple(text: str | None, what: str) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise InvalidInputError(
            f"{what} {text!r} is not valid: give three comma-separated numbers"
        ) from None
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise InvalidInputError(f"{what} {text!r} is not valid: give three finite numbers")
    return (vals[0], vals[1], vals[2])


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    site = getattr(args, "site", "thesis")
    if args.seed is None:
        base = site_scenario(site, args.strategy)
    elif site == "thesis":
        base = random_scenario(args.seed, args.strategy)
    else:
        from comanip.site_scenario import random_site_scenario

        base = random_site_scenario(site, args.seed, args.strategy)
    size = _parse_triple(args.box_size, "--box-size")
    pose = _parse_triple(args.box_pose, "--box-pose")
    goal = _parse_triple(args.goal, "--goal")
    changed = any(v is not None for v in (size, pose, goal, args.box_mass))
    s = Scenario(
        box_size=size or base.box_size,
        box_mass_kg=args.box_mass if args.box_mass is not None else base.box_mass_kg,
        box_pose=pose or base.box_pose,
        goal=goal or base.goal,
        strategy=args.strategy,
        seed=args.seed or 0,
        # On the open arena a moved box or goal moves the robots' default starts with it; a
        # site keeps its robots where they were.
        starts={} if (changed and (pose or goal) and site == "thesis") else base.starts,
        site=site,
        base=getattr(args, "base", "omni"),
    )
    return s.check()


def _status_line(rec: Recorder) -> str:
    with rec.lock:
        robots = " ".join(f"{r}:{rec.mode.get(r, '-')}" for r in ROBOTS)
        return f"[sim {rec.sim_time:6.1f} s | wall {time.monotonic() - rec.t0_wall:5.0f} s] phase {rec.phase:<10} {robots}"


def run_demo(args: argparse.Namespace) -> dict[str, Any]:
    scenario = scenario_from_args(args)
    run_dir = Path(args.runs_dir) / time.strftime("%Y%m%d-%H%M%S")
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "logs").mkdir(exist_ok=True)
    world = world_for(scenario)
    if args.ideal_sensors:
        world = world.with_ideal_sensors()
    world_file = run_dir / "world.yaml"
    world_file.write_text(world.to_yaml())
    # The site map the agents localize on: the survey of this world's walls and fixed objects.
    map_args = agent_world_args(world, run_dir / "site")
    (run_dir / "scenario.json").write_text(json.dumps(scenario.__dict__, default=list, indent=2))
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = ZenohSettings(mode="router", listen=[endpoint], multicast_scouting=False)
    client = ZenohSettings(mode="client", connect=[endpoint], multicast_scouting=False)
    keys = client.keys
    zargs = client.to_args()
    rec = Recorder()
    procs: list[ManagedProcess] = []
    wall0 = time.monotonic()
    sim_rate = resolve_rate(str(args.rate))
    result: dict[str, Any] = {
        "success": False,
        "refused": False,
        "failure_reason": "",
        "report_dir": str(run_dir),
    }
    with zenoh.open(router.to_config()) as session:
        # Robot states at 25 Hz of sim time (none skipped at --rate max).
        try:
            period = 0.04 / float(sim_rate) if float(sim_rate) > 0 else 0.0
        except ValueError:  # 'max' (or a value the simulator will refuse with its reason)
            period = 0.0
        observer = DemoObserver(session, keys, rec, state_period_s=period)
        alive: set[str] = set()
        alive_ev = threading.Condition()

        def on_alive(sample: Any) -> None:
            with alive_ev:
                k = str(sample.key_expr)
                (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(k)
                alive_ev.notify_all()

        liv = session.liveliness().declare_subscriber(f"{keys.root}/**", on_alive, history=True)
        try:
            rate = ["--rate", sim_rate]
            sim_cmd = comanip_command("sim", "--world", str(world_file), *rate, *zargs)
            if args.viewer:
                sim_cmd.append("--viewer")
            procs.append(ManagedProcess("sim", sim_cmd, run_dir / "logs" / "sim.log").start())
            for rid in ROBOTS:
                procs.append(
                    ManagedProcess(
                        f"agent-{rid}",
                        comanip_command("agent", "--robot", rid, *map_args, *zargs),
                        run_dir / "logs" / f"agent-{rid}.log",
                    ).start()
                )
            coord_cmd = comanip_command(
                "coordinator", "--db", str(run_dir / "tasks.db"), *map_args, *zargs
            )
            if args.oracle:
                coord_cmd.append("--oracle")
            procs.append(
                ManagedProcess(
                    "coordinator", coord_cmd, run_dir / "logs" / "coordinator.log"
                ).start()
            )
            # The run's complete record, in the channels `comanip view` serves (Foxglove opens it).
            procs.append(
                ManagedProcess(
                    "record",
                    comanip_command(
                        "record", "--out", str(run_dir / "run.mcap"), *map_args, *zargs
                    ),
                    run_dir / "logs" / "record.log",
                ).start()
            )
            want = {keys.robot_alive(r) for r in ROBOTS} | {
                keys.coordinator_alive,
                keys.sim_alive,
                keys.view_alive("record"),
            }
            deadline = time.monotonic() + 60.0
            wait_for_fleet(
                session, keys, procs, want, alive, alive_ev, len(ROBOTS), deadline, run_dir / "logs"
            )
            if not args.json:
                print(
                    f"comanip demo: fleet up in {time.monotonic() - wall0:.1f} s; report in {run_dir}",
                    flush=True,
                )
            # The world file declares the box's mass, and so does the demo's task.
            spec = TaskSpec(
                object_id=OBJECT_ID,
                goal=np.array(scenario.goal),
                strategy=scenario.strategy,
                mass_kg=scenario.box_mass_kg,
            )
            reply = _query_tasks(session, keys, TaskRequest(op=TaskOp.SUBMIT, task=spec))
            if not reply.ok or not reply.tasks:
                result["refused"] = True
                raise ComanipError(f"the coordinator refused the task: {reply.reason}")
            rec.task_id = reply.tasks[0].task_id
            timeout = task_timeout_s(sim_rate, args.timeout, scenario.site)
            deadline = time.monotonic() + timeout
            tty = sys.stdout.isatty()
            last_line = 0.0
            while not rec.done.wait(0.5):
                if not args.json and (tty or time.monotonic() - last_line >= 5.0):
                    last_line = time.monotonic()
                    print(
                        ("\r" if tty else "") + _status_line(rec),
                        end="" if tty else "\n",
                        flush=True,
                    )
                dead = [p.name for p in procs if not p.alive()]
                if dead:
                    raise ComanipError(
                        f"{', '.join(dead)} exited during the task; see {run_dir / 'logs'}"
                    )
                if time.monotonic() > deadline:
                    raise ComanipError(
                        f"the task did not finish within {timeout:.0f} s of wall time"
                    )
            # The recorder takes the task's end in with its own session, in a later tick: the
            # recording has the end and a second of what follows.
            time.sleep(RECORD_TAIL_S)
            if not args.json:
                print(("\r" if tty else "") + _status_line(rec), flush=True)
            result["success"] = rec.status == "done"
            result["failure_reason"] = rec.failure_reason
        except ComanipError as exc:
            result["failure_reason"] = str(exc)
        except KeyboardInterrupt:
            result["failure_reason"] = "interrupted"
        finally:
            liv.undeclare()
            # Every process told at once, then each waited for: they stop side by side.
            for p in procs:
                p.signal(signal.SIGINT)
            for p in reversed(procs):
                p.stop(timeout_s=8.0)
            stop_all()
            observer.subs.clear()
    result["wall_s"] = round(time.monotonic() - wall0, 2)
    result["sim_rate"] = sim_rate
    from comanip.report import write_report

    result.update(write_report(run_dir, scenario, rec, result))
    return result


def wait_for_fleet(
    session: Any,
    keys: Keys,
    procs: Any,
    want: set[str],
    alive: set[str],
    cond: threading.Condition,
    n_robots: int,
    deadline: float,
    logs: Path,
) -> None:
    """Wait until every liveliness token in ``want`` is in ``alive`` (kept under ``cond``) and
    the coordinator sees ``n_robots`` robots up (it needs their states before it can judge a
    task feasible); a process of ``procs`` that exits, or ``deadline`` [monotonic s], ends it."""
    with cond:
        while not want <= alive:
            dead = [p.name for p in procs if not p.alive()]
            if dead:
                raise ComanipError(f"{', '.join(dead)} exited during start-up; see {logs}")
            if time.monotonic() > deadline:
                raise ComanipError(f"start-up timed out; missing {sorted(want - alive)}")
            cond.wait(0.5)
    while True:
        fleet = _query_tasks(session, keys, TaskRequest(op=TaskOp.FLEET)).fleet
        if sum(1 for f in fleet if f.alive and f.variant and f.mode != "fault") >= n_robots:
            return
        if time.monotonic() > deadline:
            raise ComanipError(
                f"the coordinator does not see the fleet: {[(f.robot_id, f.mode) for f in fleet]}"
            )
        time.sleep(0.2)


def _query_tasks(session: Any, keys: Keys, req: TaskRequest, timeout_s: float = 30.0) -> TaskReply:
    replies = session.get(keys.coordinator_tasks, payload=encode(req), timeout=timeout_s)
    for r in replies:
        if r.ok is not None:
            return decode(TaskReply, r.ok.payload.to_bytes())
    raise ComanipError("no reply from the coordinator's task queryable")


def _run(args: argparse.Namespace) -> int:
    if args.world == "fleet":
        from comanip.fleet_demo import run_fleet

        result = run_fleet(args)
    else:
        result = run_demo(args)
    if args.json:
        print(json.dumps(result, sort_keys=True))
    else:
        print(yaml.safe_dump(result, sort_keys=True))
    return 0 if result["success"] else 1


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--box-size", help="L,W,H [m] (L 0.30-0.70, W 0.25-0.50, H 0.15-0.40)")
    p.add_argument("--box-mass", type=float, help="[kg], 0.6-2.0")
    p.add_argument("--box-pose", help="X,Y,YAW of the box [m, m, rad]")
    p.add_argument("--goal", help="X,Y,YAW where the box goes [m, m, rad]")
    p.add_argument(
        "--site",
        choices=SITES,
        default="thesis",
        help="the world: the open thesis arena, or a cluttered site (lab: 8 x 6 m, a partition "
        "with a 1.2 m opening; warehouse: 12 x 10 m, shelf rows with 1.6 m aisles) whose map the "
        "agents and the coordinator load",
    )
    p.add_argument(
        "--world",
        choices=("fleet",),
        default=None,
        help="a fleet at work instead of one carry: the fleet world (six arm robots, two sensor "
        "robots, three boxes and two small parts; sim/worlds/fleet.yaml), every task submitted "
        "at once; heavy on two cores (the sim clock at a quarter of real time, about 20 min)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="draw the box, its goal and the start poses at random (on a site: anywhere free, "
        "with obstacles between the box and its goal)",
    )
    p.add_argument("--strategy", choices=("flat", "two-finger"), default="flat")
    p.add_argument(
        "--base",
        choices=BASE_CHOICES,
        default="omni",
        help="the carriers' bases: omnidirectional (Dingo-O), differential (Dingo-D: no sideways "
        "motion), or mixed (d1 omni, d2 differential)",
    )
    p.add_argument(
        "--rate",
        default="auto",
        help="sim pacing: a real-time factor, 'max', or 'auto' (real time with 4 cores or more, "
        "else slowed to cores / 4: the fleet shares this machine)",
    )
    p.add_argument("--viewer", action="store_true", help="open the MuJoCo viewer (needs a display)")
    p.add_argument(
        "--ideal-sensors",
        action="store_true",
        help="exact sensors: no lidar, encoder, effort or odometry noise (for comparison)",
    )
    p.add_argument(
        "--oracle", action="store_true", help="coordinator uses sim ground truth, not perception"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.add_argument("--runs-dir", default="runs", help="where report folders go")
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="wall-time limit of the task [s] (default: 20 s + 150 s of sim time at the rate; on "
        "a site 300 s of sim time)",
    )


def register(sub: Any) -> None:
    p = sub.add_parser("demo", help="run the cooperative carry end to end and write a report")
    add_demo_arguments(p)
    p.set_defaults(func=_run)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_run(argparse.ArgumentParser().parse_args()))
