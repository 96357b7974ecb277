"""``comanip ros2-bridge``: the fleet on ROS 2 topics, in rmw_zenoh's format (ROS 2 Jazzy), so
that ``ros2 topic echo``, RViz and any ROS 2 node with ``RMW_IMPLEMENTATION=rmw_zenoh_cpp`` see
it, and RViz's "2D Goal Pose" starts a carry.

A Zenoh session like the view's: it reads the robots' states (each one, as it arrives), asks the
agents for their plans (at most every :data:`comanip.ros2_bridge_core.PLAN_PERIOD_S`), reads
detections, task events and, with
``--scan``, the lidar sweeps; :class:`comanip.ros2_bridge_core.BridgeCore` turns them into ROS
messages, which go out as CDR on rmw_zenoh keys with its attachment, under a ROS node whose
publishers and subscriptions are liveliness tokens of the ROS graph. A goal pose on
``/comanip/<object>/goal_pose`` is submitted to the coordinator as a carry of that object.

Threads: Zenoh's callbacks only queue what arrives; one worker converts and publishes, so the
core needs no lock; a submitter asks the coordinator (a query may take seconds).
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import logging
import math
import queue
import re
import threading
import time
from dataclasses import dataclass
from enum import Enum
from typing import Any

from comanip.ros2_bridge_core import (
    OBJECTS_PERIOD_S,
    PLAN_PERIOD_S,
    Actions,
    BridgeCore,
    GoalReject,
    GoalRejectedError,
    Outgoing,
    Source,
    TopicSpec,
)
from comanip.ros2_wire import (
    RMW_ZENOH_VERSION,
    ROS_DISTRO,
    Attachment,
    Durability,
    Endpoint,
    EntityKind,
    Node,
    Reliability,
    TypeStore,
    dds_type_name,
)
from common.errors import ComanipError, InvalidInputError
from common.keys import Keys, check_name
from common.messages import (
    Clock,
    ObjectDetection,
    Plan,
    RejectCounter,
    RobotState,
    Scan,
    TaskEvent,
    TaskRequest,
)
from common.zenoh_config import add_zenoh_args, downsampling, settings_from_args

log = logging.getLogger("comanip.ros2_bridge")

DEFAULT_NODE = "comanip_ros2_bridge"
DEFAULT_NAME = "ros2-bridge"
# Each robot's states mirrored per second of wall time: within 0.1 core-second per sim-second
# for the thesis fleet on 2 cores (each mirrored state is three messages, 0.5 to 1 ms of CPU;
# docs/ros2.md, `comanip bench ros2`). 0 mirrors every state.
DEFAULT_STATE_HZ = 10.0
# The sim clock mirrored on /clock per second of wall time (the simulator sends 100 per second
# of sim time); 0 mirrors every one.
DEFAULT_CLOCK_HZ = 50.0
MAX_DOMAIN_ID = 232  # ROS 2's domain ids are 0..232 (REP-2005's DDS port range)
# The worker's longest sleep [s]: plans and the objects' markers wait at most this long.
IDLE_WAIT_S = 0.02
# An agent that has not answered a plan query by then is asked again when the next is due [s].
PLAN_QUERY_TIMEOUT_S = 1.0
TIMESTAMPING = {"router": True, "peer": True, "client": True}
_NODE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class Inbound(Enum):
    """What the worker's queue carries."""

    STATE = "state"
    DETECTION = "detection"
    EVENT = "event"
    SCAN = "scan"
    CLOCK = "clock"
    GOAL = "goal"
    GOAL_DONE = "goal_done"
    MATCHING = "matching"  # a publisher's subscribers came or went
    PLAN = "plan"  # an agent's answer to a plan query


@dataclass
class _Publisher:
    endpoint: Endpoint
    publisher: Any
    seq: int = 1  # rmw_zenoh's sequence numbers start at 1
    matching: bool = True  # reports whether it has subscribers (an advanced publisher does not)


class RosGraph:
    """The bridge's ROS node on one Zenoh session: its liveliness tokens, publishers and their
    sequence numbers."""

    def __init__(
        self,
        session: Any,
        types: TypeStore,
        node: Node,
        on_matching: Any = None,
    ) -> None:
        """``on_matching(topic)``: called (on a Zenoh thread) when a publisher's subscribers
        come or go."""
        self.session, self.types, self.node = session, types, node
        self._next_id = node.node_id + 1
        self.tokens = [session.liveliness().declare_token(node.token)]
        self.publishers: dict[str, _Publisher] = {}
        self.subscriptions: dict[str, Endpoint] = {}
        self.on_matching = on_matching
        self._listeners: list[Any] = []

    def declare(self, spec: TopicSpec) -> Endpoint:
        ep = Endpoint(
            self.node,
            self._next_id,
            spec.kind,
            spec.topic,
            spec.ros_type,
            self.types.type_hash(spec.ros_type),
            spec.qos,
        )
        self._next_id += 1
        if spec.kind == EntityKind.PUBLISHER and spec.qos.durability is Durability.TRANSIENT_LOCAL:
            # rmw_zenoh's transient local: zenoh-ext's advanced publisher, its cache of the last
            # `depth` samples answering each late subscriber's history query, and detectable.
            import zenoh.ext

            pub = zenoh.ext.declare_advanced_publisher(
                self.session,
                ep.keyexpr,
                cache=zenoh.ext.CacheConfig(max_samples=spec.qos.depth),
                publisher_detection=True,
            )
            self.publishers[spec.topic] = _Publisher(ep, pub, matching=False)
        elif spec.kind == EntityKind.PUBLISHER:
            # A best-effort topic drops a sample rather than block (rmw_zenoh's mapping).
            import zenoh

            opts: dict[str, Any] = (
                {"congestion_control": zenoh.CongestionControl.DROP}
                if spec.qos.reliability is Reliability.BEST_EFFORT
                else {}
            )
            pub = self.session.declare_publisher(ep.keyexpr, **opts)
            self.publishers[spec.topic] = _Publisher(ep, pub)
            if self.on_matching is not None:
                self._listeners.append(
                    pub.declare_matching_listener(lambda _s, t=spec.topic: self.on_matching(t))
                )
        else:
            self.subscriptions[spec.topic] = ep
        self.tokens.append(self.session.liveliness().declare_token(ep.token))
        return ep

    def publish(self, out: Outgoing) -> None:
        pub = self.publishers.get(out.topic)
        if pub is None:
            return
        payload = self.types.serialize(out.message, out.ros_type)
        att = Attachment(pub.seq, time.time_ns(), pub.endpoint.gid).encode()
        pub.seq += 1
        pub.publisher.put(payload, attachment=att)

    def subscribed(self) -> set[str]:
        """The topics whose publisher has a subscriber now (of those that can tell)."""
        return {
            t
            for t, p in self.publishers.items()
            if p.matching and p.publisher.matching_status.matching
        }

    def close(self) -> None:
        for listener in self._listeners:
            listener.undeclare()
        for t in reversed(self.tokens):
            t.undeclare()
        for p in self.publishers.values():
            p.publisher.undeclare()


class Bridge:
    """The node: Zenoh in, the core in the middle, the ROS graph out."""

    def __init__(
        self,
        session: Any,
        keys: Keys,
        core: BridgeCore,
        graph: RosGraph,
        inbox: queue.SimpleQueue[tuple[Inbound, str, Any]] | None = None,
    ) -> None:
        """``inbox``: the worker's queue (the one ``graph`` reports matching changes to)."""
        self.session, self.keys, self.core, self.graph = session, keys, core, graph
        self.rejects = RejectCounter(log)
        self.inbox: queue.SimpleQueue[tuple[Inbound, str, Any]] = inbox or queue.SimpleQueue()
        self.goals: queue.SimpleQueue[tuple[str, TaskRequest] | None] = queue.SimpleQueue()
        self.stop_event = threading.Event()
        self.stamp = 0.0  # the fleet's latest time (sim time when a simulator runs)
        self.published = 0
        self.submitted = 0
        for spec in core.endpoints():
            graph.declare(spec)
        # The stamps of what is mirrored come with it (a state, a detection, an event); the sim
        # clock is taken only while /clock has a subscriber (see _follow_demand).
        subs: list[tuple[str, Inbound]] = []
        if core.fleet:
            subs += [
                (keys.all_robots("detections"), Inbound.DETECTION),
                (keys.all_task_events, Inbound.EVENT),
            ]
        self.subs = [
            session.declare_subscriber(k, lambda s, kind=kind: self._queue(kind, s))
            for k, kind in subs
        ]
        # A robot's states, plans and scans are taken only while a ROS subscriber wants what is
        # made of them (Source -> its Zenoh subscriber): an unwatched topic costs nothing.
        self.upstream: dict[tuple[Source, str], Any] = {}
        # Plans are asked of their agents when one is due (an agent answers a get on its plan
        # key with its latest), not taken in at the MPC's 50 a second.
        self.plan_robots: set[str] = set()
        self.plan_asked: dict[str, float] = {}
        if core.fleet:
            d = graph.node.domain_id
            pose = "geometry_msgs/msg/PoseStamped"
            goal_keys = (
                f"{d}/comanip/*/goal_pose/{dds_type_name(pose)}/{graph.types.type_hash(pose)}"
            )
            self.subs.append(session.declare_subscriber(goal_keys, self._on_goal))
        self.worker = threading.Thread(target=self._work, name="ros2-bridge", daemon=True)
        self.submitter = threading.Thread(target=self._submit, name="ros2-goals", daemon=True)

    def start(self) -> None:
        # The fixed frames, once: the publisher's cache gives them to each later subscriber.
        self.dispatch(self.core.static_transforms())
        self.worker.start()
        self.submitter.start()

    def close(self) -> None:
        self.stop_event.set()
        self.goals.put(None)
        self.worker.join(timeout=5.0)
        self.submitter.join(timeout=5.0)
        for s in [*self.subs, *self.upstream.values()]:
            s.undeclare()
        self.upstream.clear()
        self.graph.close()

    def _follow_demand(self) -> None:
        """Take exactly the robots' inputs that the topics with subscribers need."""

        want = self.core.demand(self.graph.subscribed())
        self.plan_robots = {rid for kind, rid in want if kind == Source.PLAN}
        want = {src for src in want if src[0] != Source.PLAN}
        for src in [s for s in self.upstream if s not in want]:
            self.upstream.pop(src).undeclare()
        for src in sorted(want - set(self.upstream)):
            kind, rid = src
            if kind == Source.STATE:
                key, inbound = self.keys.robot_state(rid), Inbound.STATE
            elif kind == Source.SCAN:
                key, inbound = self.keys.sim_scan(rid), Inbound.SCAN
            else:
                key, inbound = self.keys.sim_clock, Inbound.CLOCK
            self.upstream[src] = self.session.declare_subscriber(
                key, lambda s, inbound=inbound: self._queue(inbound, s)
            )
        log.debug("taking %s", sorted(f"{k}/{r}" for k, r in self.upstream))

    # --- Zenoh's threads: queue only ------------------------------------------------------
    def _queue(self, kind: Inbound, sample: Any) -> None:
        self.inbox.put((kind, str(sample.key_expr), sample.payload.to_bytes()))

    def _on_plan(self, reply: Any) -> None:
        if reply.ok is not None:  # an error reply has nothing to mirror
            self._queue(Inbound.PLAN, reply.ok)

    def _on_goal(self, sample: Any) -> None:
        key = str(sample.key_expr)
        # <domain>/<topic...>/<type>/<hash>: the topic is what lies between.
        topic = "/" + "/".join(key.split("/")[1:-2])
        self.inbox.put((Inbound.GOAL, topic, sample.payload.to_bytes()))

    # --- the worker -----------------------------------------------------------------------
    def _work(self) -> None:
        self._follow_demand()
        polled = -math.inf  # when the plans and the markers were last looked at
        while not self.stop_event.is_set():
            try:
                item: tuple[Inbound, str, Any] | None = self.inbox.get(timeout=IDLE_WAIT_S)
            except queue.Empty:
                item = None
            try:
                if item is not None:
                    self._handle(*item)
                now = time.monotonic()
                if now - polled >= IDLE_WAIT_S:
                    polled = now
                    self._plans(now)
                    self.dispatch(self.core.tick(now, self.stamp))
            except (ComanipError, ValueError, IndexError, TypeError) as exc:
                # Valid on the wire but not mirrorable (e.g. a state of another model's size).
                self.rejects.reject(item[1] if item else "tick", "unusable", str(exc))

    def _handle(self, kind: Inbound, key: str, raw: Any) -> None:
        if kind == Inbound.STATE:
            st = self.rejects.decode(RobotState, key, raw)
            if st is not None:
                self.stamp = max(self.stamp, st.stamp)
                self.dispatch(self.core.on_state(st))
        elif kind == Inbound.DETECTION:
            d = self.rejects.decode(ObjectDetection, key, raw)
            if d is not None:
                self.stamp = max(self.stamp, d.stamp)
                self.dispatch(self.core.on_detection(d))
        elif kind == Inbound.EVENT:
            ev = self.rejects.decode(TaskEvent, key, raw)
            if ev is not None:
                self.stamp = max(self.stamp, ev.stamp)
                self.dispatch(self.core.on_event(ev))
        elif kind == Inbound.PLAN:
            plan = self.rejects.decode(Plan, key, raw)
            if plan is not None:
                self.dispatch(self.core.on_plan(plan, time.monotonic()))
        elif kind == Inbound.CLOCK:
            clock = self.rejects.decode(Clock, key, raw)
            if clock is not None:
                self.stamp = max(self.stamp, clock.stamp)
                self.dispatch(self.core.on_clock(clock))
        elif kind == Inbound.SCAN:
            sc = self.rejects.decode(Scan, key, raw)
            if sc is not None:
                self.dispatch(self.core.on_scan(sc))
        elif kind == Inbound.GOAL:
            try:
                req = self.core.goal_request(key, raw)
            except GoalRejectedError as exc:
                self.rejects.reject(key, exc.reason.value, exc.detail)
                self.dispatch(self.core.goal_outcome(self.stamp, key, False, exc.detail))
                return
            self.goals.put((key, req))
        elif kind == Inbound.MATCHING:
            self._follow_demand()
        elif kind == Inbound.GOAL_DONE:
            ok, detail = raw
            if not ok:
                self.rejects.reject(key, GoalReject.REFUSED.value, detail)
            self.dispatch(self.core.goal_outcome(self.stamp, key, ok, detail))

    def _plans(self, now: float) -> None:
        """Ask each watched robot's agent for its latest plan when one is due."""
        for rid in sorted(self.plan_robots):
            asked = self.plan_asked.get(rid, -math.inf)
            if self.core.plan_due(rid, now) and now - asked >= PLAN_PERIOD_S:
                self.plan_asked[rid] = now
                self.session.get(
                    self.keys.robot_plan(rid), handler=self._on_plan, timeout=PLAN_QUERY_TIMEOUT_S
                )

    def dispatch(self, actions: Actions) -> None:
        for out in actions.publish:
            self.graph.publish(out)
            self.published += 1

    # --- the submitter --------------------------------------------------------------------
    def _submit(self) -> None:
        from coordinator.task_cli import query_tasks

        while (item := self.goals.get()) is not None:
            topic, req = item
            try:
                reply = query_tasks(self.session, self.keys, req)
                ok = reply.ok
                detail = f"task {reply.tasks[0].task_id}" if ok and reply.tasks else reply.reason
            except ComanipError as exc:
                ok, detail = False, str(exc)
            if ok:
                self.submitted += 1
                log.info("goal_pose on %s: submitted %s", topic, detail)
            self.inbox.put((Inbound.GOAL_DONE, topic, (ok, detail)))


def _fleet_models(fleet: str, robots: list[str] | None) -> tuple[dict[str, Any], list[str]]:
    from agents.settings import load_fleet
    from comanip.view import fleet_models

    models = fleet_models(fleet)
    known = sorted(load_fleet(fleet).robots)
    if not robots:
        return models, known
    for r in robots:
        if r not in known:
            raise InvalidInputError(f"--robot {r!r} is not in the fleet file: give one of {known}")
    return models, robots


def ingress_rates(keys: Keys, robots: list[str], args: argparse.Namespace) -> dict[str, float]:
    """What the bridge takes of each key [Hz of wall time], dropped beyond that in Zenoh (no
    Python runs for a sample dropped there): the detections at twice the markers' rate, each
    robot's states at ``--state-hz`` and the sim clock at ``--clock-hz`` (0: all). Plans are
    asked for, not subscribed to."""
    rates = {keys.all_robots("detections"): 2.0 / OBJECTS_PERIOD_S}
    if args.clock_hz > 0:
        rates[keys.sim_clock] = args.clock_hz
    if args.state_hz > 0:
        rates.update({keys.robot_state(r): args.state_hz for r in robots})
    return rates


def run(args: argparse.Namespace) -> int:
    import zenoh

    if not 0 <= args.domain_id <= MAX_DOMAIN_ID:
        raise InvalidInputError(
            f"--domain-id {args.domain_id} is not valid: give 0..{MAX_DOMAIN_ID}"
        )
    robots = [check_name(r) for r in (args.robot or [])]
    node_name = args.node_name or (
        DEFAULT_NODE if not robots else f"{DEFAULT_NODE}_{'_'.join(robots)}".replace("-", "_")
    )
    if not _NODE_NAME.match(node_name):
        raise InvalidInputError(
            f"--node-name {node_name!r} is not valid: give letters, digits and '_', not starting "
            "with a digit"
        )
    name = args.name or (DEFAULT_NAME if not robots else f"{DEFAULT_NAME}-{'-'.join(robots)}")
    if not (args.state_hz >= 0 and math.isfinite(args.state_hz)):
        raise InvalidInputError(
            f"--state-hz {args.state_hz} is not valid: give Hz >= 0 (0: every state)"
        )
    if not (args.clock_hz >= 0 and math.isfinite(args.clock_hz)):
        raise InvalidInputError(
            f"--clock-hz {args.clock_hz} is not valid: give Hz >= 0 (0: every sim clock)"
        )
    zs = settings_from_args(args)
    alive_key = zs.keys.ros2_bridge_alive(name)
    models, robots = _fleet_models(args.fleet, robots)
    zs = dataclasses.replace(
        zs,
        extra={
            **zs.extra,
            "downsampling": downsampling(ingress_rates(zs.keys, robots, args)),
            # The advanced publisher of /tf_static (transient local) orders its cache by
            # timestamps, as rmw_zenoh's session config has them.
            "timestamping/enabled": TIMESTAMPING,
        },
    )
    types = TypeStore()
    objects = tuple(check_name(o, "object id") for o in args.object or ["box1"])
    core = BridgeCore(types, models, robots, scan=args.scan, fleet=not args.robot, objects=objects)
    try:
        session = zenoh.open(zs.to_config())
    except zenoh.ZError as exc:
        raise ComanipError(f"cannot open a Zenoh session with {zs.to_args()}: {exc}") from None
    bridge = token = None
    try:
        node = Node(args.domain_id, str(session.info.zid()), 0, node_name)
        inbox: queue.SimpleQueue[tuple[Inbound, str, Any]] = queue.SimpleQueue()
        graph = RosGraph(
            session, types, node, on_matching=lambda t: inbox.put((Inbound.MATCHING, t, None))
        )
        bridge = Bridge(session, zs.keys, core, graph, inbox)
        # What is built by now (models, type store, messages) lives as long as the process:
        # out of the cyclic collector's sight, whose full passes over it otherwise cost more
        # than the conversions that trigger them.
        gc.freeze()
        bridge.start()
        token = session.liveliness().declare_token(alive_key)
        print(
            f"comanip ros2-bridge: node /{node_name} on ROS 2 {ROS_DISTRO} domain {args.domain_id} "
            f"(rmw_zenoh {RMW_ZENOH_VERSION} format), {len(bridge.graph.publishers)} topics of "
            f"{', '.join(robots)}",
            flush=True,
        )
        deadline = time.monotonic() + args.duration if args.duration else math.inf
        while time.monotonic() < deadline and bridge.worker.is_alive():
            time.sleep(min(0.5, max(0.0, deadline - time.monotonic())))
        if not bridge.worker.is_alive():
            raise ComanipError("the bridge's worker stopped (see the log above)")
    except KeyboardInterrupt:
        pass
    finally:
        if token is not None:
            token.undeclare()
        if bridge is not None:
            bridge.close()
            log.info(
                "published %d messages, submitted %d carries", bridge.published, bridge.submitted
            )
            if bridge.rejects.total:
                log.warning(
                    "dropped %d malformed or refused inputs: %s",
                    bridge.rejects.total,
                    bridge.rejects.by_reason(),
                )
        session.close()
    return 0


def register(sub: Any) -> None:
    from agents.cli import DEFAULT_FLEET_FILE

    p = sub.add_parser(
        "ros2-bridge",
        help="mirror the fleet onto ROS 2 topics (rmw_zenoh, Jazzy)",
        description="Join the fleet over Zenoh and publish it as ROS 2 Jazzy topics in "
        f"rmw_zenoh's format ({RMW_ZENOH_VERSION}): /<id>/joint_states, /<id>/odom, /<id>/plan, "
        "/<id>/tool_plan, /tf, /tf_static, /<id>/scan (--scan), /comanip/objects, /comanip/events, /clock (the "
        "sim clock); a "
        "geometry_msgs/PoseStamped on /comanip/<object>/goal_pose submits a carry of that object. "
        "Use with RMW_IMPLEMENTATION=rmw_zenoh_cpp (see docs/ros2.md).",
    )
    p.add_argument(
        "--domain-id", type=int, default=0, help="ROS_DOMAIN_ID of the topics (default 0)"
    )
    p.add_argument(
        "--robot",
        action="append",
        default=None,
        metavar="ID",
        help="mirror only this robot (repeatable; default: every robot of the fleet file, and the "
        "fleet's objects, events and goal input)",
    )
    p.add_argument("--scan", action="store_true", help="also publish each robot's lidar sweeps")
    p.add_argument(
        "--state-hz",
        type=float,
        default=DEFAULT_STATE_HZ,
        help="mirror at most this many states of each robot per second of wall time (joint "
        f"states, odometry, /tf; default {DEFAULT_STATE_HZ:g}; 0: every state, 100 Hz of sim time)",
    )
    p.add_argument(
        "--clock-hz",
        type=float,
        default=DEFAULT_CLOCK_HZ,
        help="mirror at most this many sim clocks on /clock per second of wall time (default "
        f"{DEFAULT_CLOCK_HZ:g}; 0: every one, 100 Hz of sim time), while /clock has a subscriber",
    )
    p.add_argument(
        "--object",
        action="append",
        default=None,
        metavar="NAME",
        help="an object whose /comanip/NAME/goal_pose it takes (repeatable; default box1, the "
        "coordinator's name of the first box it perceives)",
    )
    p.add_argument(
        "--fleet",
        default=str(DEFAULT_FLEET_FILE),
        help="fleet file with the robots' models (default: the packaged thesis fleet)",
    )
    p.add_argument(
        "--node-name", default=None, help=f"the ROS node's name (default {DEFAULT_NODE})"
    )
    p.add_argument(
        "--name",
        default=None,
        help=f"this process's name in the fleet (its token ros2/<name>/alive; default {DEFAULT_NAME})",
    )
    p.add_argument(
        "--duration", type=float, default=0.0, help="stop after this many seconds (default: never)"
    )
    add_zenoh_args(p)
    p.set_defaults(func=run)
