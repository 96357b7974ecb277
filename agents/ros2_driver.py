"""``comanip agent --driver ros2``: a :class:`~agents.driver.Driver` for a robot whose drivers are
ROS 2 nodes (the Dingo's, ``ros2_kortex``'s), spoken to over rmw_zenoh on the agent's own Zenoh
session: no ROS installation on the agent's side.

The agent's ROS node (``<namespace>/comanip_agent``) subscribes to the robot's joint states and
odometry and publishes its base, arm and gripper commands, all in rmw_zenoh's format
(``comanip/ros2_wire.py``: keys, liveliness tokens, attachment, CDR), on the topics the fleet
file names (``agents/ros2_settings.py``). :class:`~agents.ros2_driver_core.Ros2DriverCore`
converts; this module only moves bytes. At start it waits for the robot's topics in the ROS
graph (the liveliness tokens of every node of the domain) and refuses to start, naming each
topic that has no publisher (or no subscription, for a command topic), if they do not appear.

A message that does not decode or does not fit the robot is counted, logged and dropped. The
agent's watchdog is unchanged: no fresh state for ``driver_timeout_s`` (either topic silent) and
the robot is faulted and stopped.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import zenoh

from agents.driver import Driver, DriverCommand, DriverState, StateFeedDriver
from agents.node import DriverFactory
from agents.ros2_driver_core import (
    InputRejectedError,
    Role,
    Ros2DriverCore,
    Ros2RobotTopics,
    check_graph,
    robot_topics,
    shared_inputs,
)
from agents.settings import AgentSettings
from comanip.ros2_bridge import RosGraph
from comanip.ros2_wire import ADMIN_SPACE, GraphEntity, Node, TypeStore, WireError
from common.errors import ComanipError
from common.keys import Keys
from common.messages import RejectCounter

log = logging.getLogger(__name__)


class Ros2DriverError(ComanipError):
    """The robot's ROS 2 side is not there (a topic without its publisher or subscription)."""


class GraphWatch:
    """The ROS graph of one domain, as liveliness tokens come and go."""

    def __init__(self, session: Any, domain_id: int) -> None:
        self.cond = threading.Condition()
        self.tokens: set[str] = set()
        self._sub = session.liveliness().declare_subscriber(
            f"{ADMIN_SPACE}/{int(domain_id)}/**", self._on_token, history=True
        )

    def _on_token(self, sample: Any) -> None:
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.tokens.add(str(sample.key_expr))
            else:
                self.tokens.discard(str(sample.key_expr))
            self.cond.notify_all()

    def entities(self) -> list[GraphEntity]:
        out = []
        with self.cond:
            tokens = list(self.tokens)
        for t in tokens:
            try:
                out.append(GraphEntity.parse(t))
            except WireError as exc:  # another implementation's token, or garbage
                log.debug("ignoring liveliness token %s: %s", t, exc)
        return out

    def close(self) -> None:
        self._sub.undeclare()


class Ros2Driver(StateFeedDriver):
    """The robot's ROS 2 topics over an open Zenoh session."""

    def __init__(
        self,
        session: Any,
        topics: Ros2RobotTopics,
        rejects: RejectCounter,
        types: TypeStore | None = None,
    ) -> None:
        super().__init__()
        self.topics = topics
        self.rejects = rejects
        self.types = types or TypeStore()
        self.core = Ros2DriverCore(topics, self.types)
        self.twist_dim = topics.twist_dim
        self._send_lock = threading.Lock()
        zid = str(session.info.zid())
        s = topics.settings
        self._wait_for_graph(session, zid, s.startup_timeout_s)
        node = Node(topics.domain_id, zid, 0, s.node_name, namespace=topics.namespace)
        self.graph = RosGraph(session, self.types, node)
        self._subs = []
        for t in topics.topics:
            ep = self.graph.declare(t.spec)
            if t.is_input:
                self._subs.append(
                    session.declare_subscriber(
                        ep.keyexpr, lambda sample, role=t.role: self._on_sample(role, sample)
                    )
                )
        log.info(
            "ROS 2 driver of %s: node %s in %s on domain %d, topics %s",
            topics.robot_id,
            s.node_name,
            topics.namespace,
            topics.domain_id,
            [t.topic for t in topics.topics],
        )

    def _wait_for_graph(self, session: Any, zid: str, timeout_s: float) -> None:
        """Until every topic of the robot is in the graph, or Ros2DriverError naming those
        that are not after ``timeout_s``."""
        watch = GraphWatch(session, self.topics.domain_id)
        deadline = time.monotonic() + timeout_s
        try:
            with watch.cond:
                while True:
                    graph = watch.entities()
                    missing = check_graph(self.topics, graph, self.types, zid)
                    left = deadline - time.monotonic()
                    if not missing or left <= 0:
                        break
                    watch.cond.wait(min(left, 0.5))
        finally:
            watch.close()
        for topic, nodes in shared_inputs(self.topics, graph, zid).items():
            log.warning(
                "%s is published by %d nodes, %s: the driver takes every one's samples as the "
                "robot's (a ros2-bridge belongs in another domain or namespace, docs/ros2.md)",
                topic,
                len(nodes),
                nodes,
            )
        if missing:
            raise Ros2DriverError(
                f"robot {self.topics.robot_id!r}: the ROS 2 graph (domain "
                f"{self.topics.domain_id}) lacks, after {timeout_s:g} s: "
                + "; ".join(str(m) for m in missing)
                + ". Are the robot's drivers running with RMW_IMPLEMENTATION=rmw_zenoh_cpp on "
                "this Zenoh network, and do the fleet file's ros2 topics match them?"
            )

    # --- Zenoh's threads ------------------------------------------------------------------
    def _on_sample(self, role: Role, sample: Any) -> None:
        key = str(sample.key_expr)
        try:
            if role is Role.SCAN:
                scan = self.core.on_scan(sample.payload.to_bytes())
                self._take_scan(scan)
                return
            st = self._decode(role, sample.payload.to_bytes())
        except InputRejectedError as exc:
            self.rejects.reject(key, exc.reason.value, exc.detail)
            return
        if st is not None:
            self._take(st)

    def _decode(self, role: Role, raw: bytes) -> DriverState | None:
        with self._send_lock:  # the core's latest joints are read by send() too
            return self.core.on_sample(role, raw, time.monotonic())

    def send(self, command: DriverCommand, stamp: float) -> None:
        with self._send_lock:
            for out in self.core.command(command, stamp):
                self.graph.publish(out)

    def stop(self, stamp: float) -> None:
        with self._send_lock:
            for out in self.core.stop(stamp):
                self.graph.publish(out)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.graph.close()


def ros2_driver_factory(settings: AgentSettings) -> DriverFactory:
    """What the agent builds its driver with for ``--driver ros2``; the topics are resolved
    (and a bad name refused) now, before the agent starts."""
    topics = robot_topics(settings.robot_id, settings.robot_model, settings.ros2)

    def make(
        session: Any, _keys: Keys, _robot_id: str, rejects: RejectCounter, _dim: int
    ) -> Driver:
        return Ros2Driver(session, topics, rejects)

    return make
