"""``comanip sim --ros2``: the simulator's robots as ROS 2 drivers over rmw_zenoh, on the topics
the fleet file names for ``--driver ros2``, beside the simulator's own robot interface.

Each robot is a ROS node ``<namespace>/sim_driver`` on the simulator's Zenoh session: it
publishes joint states and odometry with each joint state the simulator reports (100 Hz of sim
time, stamped with sim time), its lidar sweeps as point clouds, and subscribes to the base, arm and gripper commands, which become
the simulator's commands for that robot (:class:`sim.ros2_view_core.SimRobotRos2Core`). A command
that does not decode or does not fit the robot is counted, logged and dropped (the simulator's
reject counter).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from pydantic import ValidationError

from agents.ros2_driver_core import InputRejectedError, Role, Ros2RobotTopics, robot_topics
from agents.ros2_settings import Ros2DriverSettings
from agents.settings import load_fleet
from comanip.ros2_bridge import RosGraph
from comanip.ros2_wire import EntityKind, Node, TypeStore
from common.errors import InvalidInputError
from common.messages import JointState, Scan
from sim.node import SimNode
from sim.ros2_view_core import SimRobotRos2Core

log = logging.getLogger(__name__)

NODE_NAME = "sim_driver"
# Node ids of one session are apart by this much: each node's entities take the ids after its own.
NODE_ID_STRIDE = 100


def view_topics(
    fleet_file: str, models: dict[str, str], robots: list[str]
) -> list[Ros2RobotTopics]:
    """Each robot's topics from the fleet file's ros2 settings (its defaults for a robot the
    file does not name). ``models``: the world's robots and their description names."""
    unknown = [r for r in robots if r not in models]
    if unknown:
        raise InvalidInputError(
            f"--ros2-robot {unknown} not in the world: its robots are {sorted(models)}"
        )
    fleet = load_fleet(fleet_file)
    try:
        fleet_wide = Ros2DriverSettings(**fleet.agent.get("ros2", {}))
    except ValidationError as exc:
        raise InvalidInputError(f"ros2 settings of {fleet_file!r} are not valid: {exc}") from None
    return [
        robot_topics(
            rid, models[rid], fleet.settings_for(rid).ros2 if rid in fleet.robots else fleet_wide
        )
        for rid in robots or sorted(models)
    ]


class SimRos2View:
    """The ROS 2 nodes of a :class:`~sim.node.SimNode`'s robots."""

    def __init__(
        self, node: SimNode, topics: list[Ros2RobotTopics], types: TypeStore | None = None
    ) -> None:
        self.node = node
        self.types = types or TypeStore()
        session = node.session
        zid = str(session.info.zid())
        self.cores: dict[str, SimRobotRos2Core] = {}
        self.graphs: dict[str, RosGraph] = {}
        self._locks: dict[str, threading.Lock] = {}
        self._subs: list[Any] = []
        self.published = 0
        for i, t in enumerate(topics):
            core = SimRobotRos2Core(t, self.types)
            ros_node = Node(t.domain_id, zid, i * NODE_ID_STRIDE, NODE_NAME, namespace=t.namespace)
            graph = RosGraph(session, self.types, ros_node)
            self.cores[t.robot_id], self.graphs[t.robot_id] = core, graph
            self._locks[t.robot_id] = threading.Lock()
            roles = {x.topic: x.role for x in t.topics}
            for spec in core.endpoints():
                ep = graph.declare(spec)
                if spec.kind is EntityKind.SUBSCRIPTION:
                    self._subs.append(
                        session.declare_subscriber(
                            ep.keyexpr,
                            lambda s, rid=t.robot_id, role=roles[spec.topic]: self._on_command(
                                rid, role, s
                            ),
                        )
                    )
        node.sensor_listeners.append(self._on_sensor)
        log.warning(
            "sim: ROS 2 view of %s (%s)",
            sorted(self.cores),
            ", ".join(x.topic for t in topics for x in t.topics),
        )

    def _on_sensor(self, msg: JointState | Scan) -> None:
        """The loop's thread: the robot's joint states and odometry, or its sweep, out."""
        core = self.cores.get(msg.robot_id)
        if core is None:
            return
        graph = self.graphs[msg.robot_id]
        outs = core.on_joint_state(msg) if isinstance(msg, JointState) else core.on_scan(msg)
        for out in outs:
            graph.publish(out)
            self.published += 1

    def _on_command(self, robot_id: str, role: Role, sample: Any) -> None:
        """Zenoh's threads: a command topic's sample into the simulator's command."""
        key = str(sample.key_expr)
        try:
            with self._locks[robot_id]:
                cmd = self.cores[robot_id].on_command(
                    role, sample.payload.to_bytes(), time.monotonic()
                )
        except InputRejectedError as exc:
            self.node.rejects.reject(key, exc.reason.value, exc.detail)
            return
        self.node.submit(key, robot_id, cmd)

    def close(self) -> None:
        if self._on_sensor in self.node.sensor_listeners:
            self.node.sensor_listeners.remove(self._on_sensor)
        for s in self._subs:
            s.undeclare()
        for g in self.graphs.values():
            g.close()
