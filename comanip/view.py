"""``comanip view`` (the fleet live in Foxglove, over its WebSocket protocol) and ``comanip
record`` (the same channels into an MCAP file).

A Zenoh client like the CLI: it reads the robots' states, plans and detections, the task events
and, when a simulator publishes it, the ground truth, and logs what :class:`comanip.scene.
FleetScene` builds of them to a ``foxglove.Context`` whose sinks are a WebSocket server, an MCAP
writer or both. Zenoh's callbacks only keep the latest payload of each key; decoding happens at
the scene rate, so a robot's 100 Hz state costs what the view shows of it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import signal
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args

import foxglove
import numpy as np
from foxglove import Channel, Context, Service, ServiceRequest, ServiceSchema
from foxglove.channels import (
    FrameTransformsChannel,
    GridChannel,
    LogChannel,
    SceneUpdateChannel,
)
from foxglove.websocket import Capability

from comanip.scene import FleetScene
from common.errors import ComanipError, InvalidInputError
from common.keys import Keys
from common.messages import (
    Clock,
    GraspStrategy,
    ObjectDetection,
    Plan,
    RejectCounter,
    RobotState,
    TaskEvent,
    TaskOp,
    TaskRequest,
    TaskSpec,
    Truth,
)
from common.robot import RobotModel, load_robot
from common.site_map import SiteMap, load_site_map
from common.zenoh_config import add_zenoh_args, settings_from_args

log = logging.getLogger("comanip.view")

DEFAULT_PORT = 8765
DEFAULT_SCENE_HZ = 30.0
STRATEGIES: tuple[str, ...] = get_args(GraspStrategy)
# The static map goes out again this often [s of wall time]: a client that joins later gets it.
MAP_PERIOD_S = 2.0
# Plans and detections are drawn this often [s of the fleet's clock]: a plan changes little
# between the MPC's 50 replans a second, and taking in each would be most of the view's work.
SLOW_PERIOD_S = 0.2
# What the rings hold that is taken only every SLOW_PERIOD_S (plans are asked for then too).
SLOW_KINDS = (ObjectDetection,)
# An agent that has not answered by then is asked again at the next period [s].
PLAN_QUERY_TIMEOUT_S = 1.0
# The rate of the numeric series (/robots/<id>/state, /truth) [Hz of the fleet's clock].
SERIES_HZ = 10.0
# Detections each robot's key keeps between two ticks (the newest; older ones go): one per
# object it sees.
RING_CAPACITY = 64
# How long a stopped view or recorder still takes in what arrives [s of wall time].
STOP_LINGER_S = 0.5
# The ticker's fastest rate [Hz of wall time], whatever the sim clock's rate.
MAX_TICK_HZ = 100.0

ROBOT_SERIES_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "stamp": {"type": "number"},
        "mode": {"type": "string"},
        "fault_reason": {"type": "string"},
        "goal_id": {"type": "string"},
        "goal_reached": {"type": "boolean"},
        "x": {"type": "number"},
        "y": {"type": "number"},
        "yaw": {"type": "number"},
        "press_force_n": {"type": "number"},
        "measured_push_n": {"type": "number"},
        "measured_lift_n": {"type": "number"},
        "inter_grasp_m": {"type": "number"},
        "mpc_rate_hz": {"type": "number"},
        "gripper_position_rad": {"type": "number"},
        "position_sigma_m": {"type": "number"},
        "localization_error_m": {"type": "number"},
    },
}
TRUTH_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "stamp": {"type": "number"},
        "objects": {"type": "array", "items": {"type": "object"}},
        "robots": {"type": "object"},
    },
}
TASKS_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {"tasks": {"type": "array", "items": {"type": "object"}}},
}
CARRY_REQUEST_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "object": {"type": "string"},
        "x": {"type": "number"},
        "y": {"type": "number"},
        "yaw": {"type": "number"},
        "strategy": {"type": "string", "enum": list(STRATEGIES)},
        "priority": {"type": "integer", "minimum": -1000, "maximum": 1000},
        "deadline_s": {"type": "number", "exclusiveMinimum": 0, "maximum": 86400},
    },
    "required": ["object", "x", "y", "yaw"],
}
CANCEL_REQUEST_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {"task_id": {"type": "string"}},
    "required": ["task_id"],
}
REPLY_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "ok": {"type": "boolean"},
        "reason": {"type": "string"},
        "task_id": {"type": "string"},
        "status": {"type": "string"},
    },
}


@dataclass
class Inbox:
    """What arrived since the last tick: the latest payload of each key and every task event."""

    latest: dict[str, tuple[type[Any], bytes]] = field(default_factory=dict)
    events: list[tuple[str, bytes]] = field(default_factory=list)
    clock: bytes | None = None


class FleetTap:
    """The view's Zenoh inputs for the fleet's ``robots``. The frequent keys (each robot's
    100 Hz states, the sim clock) keep their newest sample in a ring buffer of one on Zenoh's
    side, taken once a tick, so no Python runs per sample. Plans, 50 a second per robot, are
    asked of the agents (each answers a get on its plan key with its latest) and detections
    taken from their ring only every ``SLOW_PERIOD_S``; task events, each of which counts, go
    to a callback."""

    def __init__(self, session: Any, keys: Keys, robots: Iterable[str], truth: bool = True) -> None:
        import zenoh

        self.session, self.plan_key = session, keys.all_robots("plan")
        kinds: list[tuple[str, type[Any], int]] = [
            *((keys.robot_state(r), RobotState, 1) for r in robots),
            (keys.all_robots("detections"), ObjectDetection, RING_CAPACITY),
            (keys.sim_clock, Clock, 1),
        ]
        if truth:
            kinds.append((keys.sim_truth, Truth, 1))
        self.rings = [
            (session.declare_subscriber(k, zenoh.handlers.RingChannel(n)), cls)
            for k, cls, n in kinds
        ]
        self._events: list[tuple[str, bytes]] = []
        self._plans: dict[str, bytes] = {}
        self._lock = threading.Lock()
        self._slow_at = -math.inf  # wall time plans and detections were last taken
        self.events_sub = session.declare_subscriber(keys.all_task_events, self._on_event)

    def _on_event(self, sample: Any) -> None:
        raw = sample.payload.to_bytes()
        with self._lock:
            self._events.append((str(sample.key_expr), raw))

    def _on_plan(self, reply: Any) -> None:
        sample = reply.ok
        if sample is None:  # an error reply: nothing to draw
            return
        raw = sample.payload.to_bytes()
        with self._lock:
            self._plans[str(sample.key_expr)] = raw

    def _ask_plans(self) -> None:
        import zenoh

        self.session.get(
            self.plan_key,
            handler=self._on_plan,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=PLAN_QUERY_TIMEOUT_S,
        )

    def take(self, slow_period_s: float = 0.0) -> Inbox:
        """What arrived since the last take; plans (asked for now, to arrive by a later take)
        and detections only when ``slow_period_s`` [s of wall time] has passed since they were
        last taken."""
        now = time.monotonic()
        slow = now - self._slow_at >= slow_period_s
        if slow:
            self._slow_at = now
            self._ask_plans()
        latest: dict[str, tuple[type[Any], Any]] = {}
        for sub, cls in self.rings:
            if cls in SLOW_KINDS and not slow:
                continue
            while (sample := sub.try_recv()) is not None:
                latest[str(sample.key_expr)] = (cls, sample)
        with self._lock:
            events, self._events = self._events, []
            plans, self._plans = self._plans, {}
        clock = None
        out: dict[str, tuple[type[Any], bytes]] = {k: (Plan, raw) for k, raw in plans.items()}
        for key, (cls, sample) in latest.items():
            if cls is Clock:
                clock = sample.payload.to_bytes()
            else:
                out[key] = (cls, sample.payload.to_bytes())
        return Inbox(out, events, clock)

    def close(self) -> None:
        for sub, _ in self.rings:
            sub.undeclare()
        self.rings.clear()
        self.events_sub.undeclare()


class SceneLogger:
    """Decodes what the tap holds into the scene and logs the scene's messages on the context's
    channels, one set per tick."""

    def __init__(self, context: Context, scene: FleetScene) -> None:
        self.context, self.scene = context, scene
        self.rejects = RejectCounter(log)
        self.tf = FrameTransformsChannel("/tf", context=context)
        self.scene_ch = SceneUpdateChannel("/scene", context=context)
        self.events = LogChannel("/events", context=context)
        self.tasks = Channel("/tasks", schema=TASKS_SCHEMA, context=context)
        self.truth_ch: Channel | None = None
        self.robot_ch: dict[str, Channel] = {}
        # /map and /map/obstacles, when the scene has a site map.
        self.map_channels = (
            (
                GridChannel("/map", context=context),
                SceneUpdateChannel("/map/obstacles", context=context),
            )
            if scene.site_map is not None
            else None
        )
        self.map_logged = -math.inf  # wall time of the last /map
        self.sim_time: float | None = None
        self.sim_rate = 1.0  # the sim clock's achieved real-time factor (1 without a simulator)
        self.series_t = -math.inf  # fleet time of the last series rows
        # A truth taken in since the last /truth row: the simulator's 10 Hz and the series'
        # ticks need not fall on the same tick.
        self.truth_new = False

    def now(self) -> float:
        """The fleet's time: the sim clock when a simulator publishes one, else the robots'
        stamps (wall time, ARCHITECTURE: Time), else this machine's wall time."""
        return self.sim_time if self.sim_time is not None else time.time()

    def tick(self, inbox: Inbox) -> bool:
        """One scene update from what arrived since the last; False when nothing did."""
        latest, events, clock = inbox.latest, inbox.events, inbox.clock
        # The newest stamp of this tick: the sim clock's (10 Hz) or a robot state's (100 Hz,
        # stamped on the same clock), so that scenes a tick apart are a tick apart in time.
        stamps = []
        if clock is not None:
            c = self.rejects.decode(Clock, "sim/clock", clock)
            if c is not None:
                stamps.append(c.stamp)
                self.sim_rate = c.rate if c.rate > 0 else self.sim_rate
        if not latest and not events:
            if stamps:
                self.sim_time = stamps[0]
            return False
        for key, (cls, raw) in latest.items():
            msg = self.rejects.decode(cls, key, raw)
            if msg is None:
                continue
            try:
                if isinstance(msg, RobotState):
                    self.scene.on_state(msg)
                    stamps.append(msg.stamp)
                elif isinstance(msg, Plan):
                    self.scene.on_plan(msg)
                elif isinstance(msg, ObjectDetection):
                    self.scene.on_detection(msg)
                elif isinstance(msg, Truth):
                    self.scene.on_truth(msg)
                    self.truth_new = True
            except (ComanipError, ValueError, IndexError) as exc:
                # Valid on the wire but not drawable (e.g. a state of another model's size).
                self.rejects.reject(key, "unusable", str(exc))
        if stamps:
            self.sim_time = max(stamps)
        t = self.now()
        log_ns = int(t * 1e9)
        for key, raw in events:
            ev = self.rejects.decode(TaskEvent, key, raw)
            if ev is None:
                continue
            line = self.scene.on_event(ev)
            if line is not None:
                self.events.log(line, log_time=log_ns)
        if events:
            self.tasks.log(self.scene.task_table(), log_time=log_ns)
        if self.map_channels is not None and time.monotonic() - self.map_logged >= MAP_PERIOD_S:
            grid_ch, obstacles_ch = self.map_channels
            grid, obstacles = self.scene.map_grid(t), self.scene.map_obstacles(t)
            assert grid is not None and obstacles is not None  # the scene has a site map
            grid_ch.log(grid, log_time=log_ns)
            obstacles_ch.log(obstacles, log_time=log_ns)
            self.map_logged = time.monotonic()
        self.tf.log(self.scene.transforms(t), log_time=log_ns)
        self.scene_ch.log(self.scene.scene(t), log_time=log_ns)
        # The numeric series at SERIES_HZ of the fleet's clock: a plot needs no more.
        series_due = t - self.series_t >= 1.0 / SERIES_HZ or t < self.series_t
        if series_due:
            self.series_t = t
        for rid in sorted(self.scene.states) if series_due else ():
            ch = self.robot_ch.get(rid)
            if ch is None:
                ch = self.robot_ch[rid] = Channel(
                    f"/robots/{rid}/state", schema=ROBOT_SERIES_SCHEMA, context=self.context
                )
            ch.log(self.scene.robot_series(rid), log_time=log_ns)
        if self.truth_new and series_due:
            self.truth_new = False
            if self.truth_ch is None:
                self.truth_ch = Channel("/truth", schema=TRUTH_SCHEMA, context=self.context)
            self.truth_ch.log(self.scene.truth_series(), log_time=log_ns)
        return True


def fleet_models(fleet_file: str | Path) -> dict[str, RobotModel]:
    from agents.settings import load_fleet

    cache: dict[tuple[str, str], RobotModel] = {}
    out = {}
    for rid, r in load_fleet(fleet_file).robots.items():
        key = (r.model, r.mount.model_dump_json() if r.mount is not None else "")
        if key not in cache:
            cache[key] = load_robot(r.model, mount=r.mount)
        out[rid] = cache[key]
    return out


def _site_map(args: argparse.Namespace) -> SiteMap | None:
    """``--map`` (``none``: no map), else the fleet file's ``site_map``."""
    from agents.settings import load_fleet

    path = args.map if args.map is not None else load_fleet(args.fleet).site_map
    if path is None or path == "none":
        return None
    return load_site_map(path)


def _field(req: dict[str, Any], name: str, kind: type, what: str) -> Any:
    if name not in req:
        raise InvalidInputError(f"field {name!r} is missing: give {what}")
    value = req[name]
    if kind is float:
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise InvalidInputError(f"field {name!r} is {value!r}: give {what}")
        return float(value)
    if not isinstance(value, kind) or not value:
        raise InvalidInputError(f"field {name!r} is {value!r}: give {what}")
    return value


def _request(call: ServiceRequest) -> dict[str, Any]:
    if call.encoding != "json":
        raise InvalidInputError(f"request encoding {call.encoding!r} is not valid: give 'json'")
    try:
        req = json.loads(call.payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InvalidInputError(f"the request is not valid JSON: {exc}") from None
    if not isinstance(req, dict):
        raise InvalidInputError("the request is not valid: give a JSON object")
    return req


def carry_request(req: dict[str, Any]) -> TaskRequest:
    """The coordinator's submit request of a ``carry`` service call (errors name the field)."""
    unknown = sorted(set(req) - set(CARRY_REQUEST_SCHEMA["properties"]))
    if unknown:
        raise InvalidInputError(
            f"fields {unknown} are not valid: give object, x, y, yaw and optionally strategy, "
            "priority, deadline_s"
        )
    obj = _field(req, "object", str, "the object's name, e.g. 'box1'")
    goal = [_field(req, k, float, f"a finite number, the goal's {k}") for k in ("x", "y", "yaw")]
    strategy = req.get("strategy", "auto")
    if strategy not in STRATEGIES:
        raise InvalidInputError(f"field 'strategy' is {strategy!r}: give one of {list(STRATEGIES)}")
    priority = req.get("priority", 0)
    if isinstance(priority, bool) or not isinstance(priority, int) or abs(priority) > 1000:
        raise InvalidInputError(
            f"field 'priority' is {priority!r}: give an integer from -1000 to 1000"
        )
    deadline = None
    if "deadline_s" in req:
        deadline = _field(req, "deadline_s", float, "seconds after submission, above 0")
        if not 0.0 < deadline <= 86400.0:
            raise InvalidInputError(
                f"field 'deadline_s' is {deadline!r}: give seconds after submission, above 0, "
                "at most 86400"
            )
    try:
        spec = TaskSpec(
            object_id=obj,
            goal=np.array(goal),
            strategy=strategy,
            priority=priority,
            deadline_s=deadline,
        )
    except ValueError as exc:
        raise InvalidInputError(f"the carry is not valid: {exc}") from None
    return TaskRequest(op=TaskOp.SUBMIT, task=spec)


def cancel_request(req: dict[str, Any]) -> TaskRequest:
    unknown = sorted(set(req) - {"task_id"})
    if unknown:
        raise InvalidInputError(f"fields {unknown} are not valid: give task_id")
    return TaskRequest(
        op=TaskOp.CANCEL, task_id=_field(req, "task_id", str, "the task's id, e.g. 't1'")
    )


def _schema(name: str, request: dict[str, Any]) -> ServiceSchema:
    return ServiceSchema(
        name,
        request=foxglove.MessageSchema(
            encoding="json",
            schema=foxglove.Schema(
                name=f"{name}Request", encoding="jsonschema", data=json.dumps(request).encode()
            ),
        ),
        response=foxglove.MessageSchema(
            encoding="json",
            schema=foxglove.Schema(
                name=f"{name}Reply", encoding="jsonschema", data=json.dumps(REPLY_SCHEMA).encode()
            ),
        ),
    )


def operator_services(session: Any, keys: Keys) -> list[Service]:
    """``carry`` and ``cancel``, through the coordinator's task queryable with this process's
    Zenoh identity (its ACL applies as to the CLI). A bad request fails the call with a reason
    that names the field."""
    from coordinator.task_cli import query_tasks

    def call(make: Any) -> Any:
        def handler(call: ServiceRequest) -> bytes:
            reply = query_tasks(session, keys, make(_request(call)))
            if not reply.ok:
                raise ComanipError(f"the coordinator refused: {reply.reason}")
            out: dict[str, Any] = {"ok": True, "reason": reply.reason}
            if reply.tasks:
                out.update(task_id=reply.tasks[0].task_id, status=str(reply.tasks[0].status))
            return json.dumps(out).encode()

        return handler

    return [
        Service(
            "carry", schema=_schema("carry", CARRY_REQUEST_SCHEMA), handler=call(carry_request)
        ),
        Service(
            "cancel", schema=_schema("cancel", CANCEL_REQUEST_SCHEMA), handler=call(cancel_request)
        ),
    ]


def run(args: argparse.Namespace, serve: bool) -> int:
    import zenoh

    if args.scene_hz <= 0 or not math.isfinite(args.scene_hz) or args.scene_hz > 100:
        raise InvalidInputError(f"--scene-hz {args.scene_hz} is not valid: give 0 < Hz <= 100")
    if serve and not 0 <= args.port <= 65535:
        raise InvalidInputError(f"--port {args.port} is not valid: give 0..65535 (0: any free)")
    out = Path(args.out) if args.out else None
    if out is not None and out.exists():
        raise InvalidInputError(f"{out} exists: give a new file (a recording is never overwritten)")
    if serve and args.write_layout:
        from agents.settings import load_fleet
        from comanip.layout import layout_json

        robots = sorted(load_fleet(args.fleet).robots)
        Path(args.write_layout).write_text(layout_json(robots))
        print(f"comanip view: wrote the layout for {', '.join(robots)} to {args.write_layout}")
        return 0
    args.name = args.name or args.default_name
    models = fleet_models(args.fleet)
    site_map = _site_map(args)
    zs = settings_from_args(args)
    alive_key = zs.keys.view_alive(args.name)
    try:
        session = zenoh.open(zs.to_config())
    except zenoh.ZError as exc:
        raise ComanipError(f"cannot open a Zenoh session with {zs.to_args()}: {exc}") from None
    # SIGINT and SIGTERM end the loop between two ticks: a tick cut short would lose the task
    # events it had taken.
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    context = Context()
    scene_logger = SceneLogger(context, FleetScene(models, site_map))
    tap = FleetTap(session, zs.keys, sorted(models), truth=not args.no_truth)
    server = writer = token = None
    try:
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
            writer = foxglove.open_mcap(out, context=context)
        if serve:
            try:
                server = foxglove.start_server(
                    name=f"comanip {zs.keys.root}",
                    host=args.host,
                    port=args.port,
                    capabilities=[Capability.Time, Capability.Services],
                    supported_encodings=["json"],
                    services=operator_services(session, zs.keys),
                    context=context,
                )
            except (RuntimeError, OSError, ValueError) as exc:
                raise ComanipError(
                    f"cannot serve on {args.host}:{args.port} (--host/--port): {exc}"
                ) from None
            print(
                f"comanip view: serving {zs.keys.root} on ws://{args.host}:{server.port}"
                + (f", recording to {out}" if out else ""),
                flush=True,
            )
        elif out is not None:
            print(f"comanip record: recording {zs.keys.root} to {out}", flush=True)
        # Present once it serves or records (a compose health check waits for it).
        token = session.liveliness().declare_token(alive_key)
        deadline = time.monotonic() + args.duration if args.duration else math.inf
        next_tick = time.monotonic()
        while not stop.is_set() and time.monotonic() < deadline:
            # --scene-hz scenes per second of the fleet's clock: a sim at half speed is shown
            # at half the wall rate, and a recording has the same scenes per sim second.
            next_tick += 1.0 / min(MAX_TICK_HZ, args.scene_hz * scene_logger.sim_rate)
            inbox = tap.take(SLOW_PERIOD_S / scene_logger.sim_rate)
            if scene_logger.tick(inbox) and server is not None:
                server.broadcast_time(int(scene_logger.now() * 1e9))
            delay = next_tick - time.monotonic()
            if delay > 0:
                stop.wait(delay)
            else:  # behind: skip the ticks missed rather than bunch them
                next_tick = time.monotonic()
    except KeyboardInterrupt:
        pass
    finally:
        # What is still on its way, then one last tick: a demo stops every process as soon as
        # its own session has the task's end, which may not have reached this one yet.
        with contextlib.suppress(KeyboardInterrupt):
            time.sleep(STOP_LINGER_S)
            scene_logger.tick(tap.take())
        if token is not None:
            token.undeclare()
        tap.close()
        if server is not None:
            server.stop()
        if writer is not None:
            writer.close()
        session.close()
        if scene_logger.rejects.total:
            log.warning("dropped %d malformed messages", scene_logger.rejects.total)
    return 0


def _common_args(p: argparse.ArgumentParser) -> None:
    from agents.cli import DEFAULT_FLEET_FILE

    p.add_argument(
        "--fleet",
        default=str(DEFAULT_FLEET_FILE),
        help="fleet file with the robots' models (default: the packaged thesis fleet)",
    )
    p.add_argument(
        "--map",
        default=None,
        metavar="MAP.yaml|none",
        help="the site map to show (nav2 map.yaml; default: the fleet file's site_map)",
    )
    p.add_argument(
        "--scene-hz",
        type=float,
        default=DEFAULT_SCENE_HZ,
        help="scene and transform updates per second of the fleet's clock (sim time when a "
        f"simulator runs; default {DEFAULT_SCENE_HZ:g})",
    )
    p.add_argument(
        "--duration", type=float, default=0.0, help="stop after this many seconds (default: never)"
    )
    p.add_argument(
        "--name",
        default=None,
        help="this process's name in the fleet (its liveliness token view/<name>/alive; "
        "default: the command's name)",
    )
    p.add_argument(
        "--no-truth",
        action="store_true",
        help="do not show the simulator's ground truth (it is shown when a simulator sends it)",
    )
    add_zenoh_args(p)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "view",
        help="serve the fleet live to Foxglove (WebSocket protocol)",
        description="Join the fleet over Zenoh and serve it to Foxglove over its WebSocket "
        "protocol: /tf, /scene, /events, /tasks and /robots/<id>/state, and the services carry "
        "and cancel. Open ws://HOST:PORT in Foxglove (layout in deploy/foxglove/).",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"default {DEFAULT_PORT}")
    p.add_argument("--out", default=None, help="also record the channels to this MCAP file")
    p.add_argument(
        "--write-layout",
        default=None,
        metavar="FILE",
        help="write the Foxglove layout for the --fleet's robots to FILE and exit",
    )
    _common_args(p)
    p.set_defaults(func=lambda a: run(a, serve=True), default_name="view")
    r = sub.add_parser(
        "record",
        help="record the fleet to an MCAP file (the channels of `comanip view`)",
        description="Join the fleet over Zenoh and record the channels `comanip view` serves "
        "into an MCAP file Foxglove opens. Stops on Ctrl-C or after --duration.",
    )
    r.add_argument("--out", required=True, help="the MCAP file to write (must not exist)")
    _common_args(r)
    r.set_defaults(func=lambda a: run(a, serve=False), default_name="record")
