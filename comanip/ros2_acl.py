"""The ROS 2 side of a secure fleet: what each identity may do on rmw_zenoh's keys, for the
router's access-control list (``comanip security init``, ``common/security.py``).

A pure module: the fleet file's ``ros2`` settings and the bridge's topics in, one
:class:`~common.security.Ros2Grant` per identity out (key expressions), no transport.

* ``ros2-bridge`` (``comanip ros2-bridge``, in ``bridge_domain``): publishes what it mirrors
  (``/tf``, ``/tf_static`` and its cache, ``/clock``, each robot's joint states, odometry, plans and scan, the fleet's
  markers and events) and subscribes to ``/comanip/<object>/goal_pose``;
* ``agent-<id>`` (``comanip agent --driver ros2``, in its robot's domain and namespace):
  subscribes to its robot's inputs (joint states, odometry, scan) and publishes its commands
  (``cmd_vel``, the arm's and the gripper's);
* ``sim`` (``comanip sim --ros2``): the converse for every robot, as the robots' drivers;
* ``ros2-user`` (RViz, ``ros2 topic``, rosbag, or the ``rmw_zenohd`` they share): subscribes
  to what the bridge publishes (and queries ``/tf_static``'s cache) and publishes goal poses, in ``bridge_domain`` only.

Each may declare the liveliness tokens of its endpoints only (``@ros2_lv/<domain>/<zid>/<node
id>/<entity id>/MP|MS/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>``, with ``*``
for the session, ids, enclave, node name and QoS, which are known only at run time) and of its
nodes (``.../NN/<enclave>/<namespace>/<node>``), and reads its domains' graph. Topics, types
and RIHS01 hashes are exact: another type on the same topic is denied.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import ValidationError

from agents.ros2_driver_core import Ros2RobotTopics, robot_topics
from agents.ros2_settings import MAX_DOMAIN_ID, Ros2DriverSettings
from agents.settings import load_fleet
from comanip.ros2_bridge_core import (
    POSE_STAMPED,
    TopicSpec,
    bridge_endpoints,
)
from comanip.ros2_wire import (
    ADMIN_SPACE,
    Durability,
    EntityKind,
    TypeStore,
    dds_type_name,
    mangle,
    topic_keyexpr,
)
from common.errors import InvalidInputError
from common.security import ROS2_BRIDGE, ROS2_USER, SIM, Ros2Grant, agent_identity

# The model a robot gets when the fleet file does not name it: the one with the most topics
# (arm and gripper as well as base and lidar).
DEFAULT_MODEL = "dingo_gen3lite"
# Every object's goal-pose topic: any object id, as the topic's data key has it (a chunk) and
# as an endpoint token has it (within the topic's one mangled chunk: $*).
GOAL_KEY_TOPIC = "comanip/*/goal_pose"
GOAL_TOPIC_PATTERN = "/comanip/$*/goal_pose"


@dataclass
class _Grant:
    """A grant being built: data keys and tokens, in order, without repeats."""

    domains: set[int] = field(default_factory=set)
    publish: list[str] = field(default_factory=list)
    subscribe: list[str] = field(default_factory=list)
    tokens: list[str] = field(default_factory=list)
    caches: list[str] = field(default_factory=list)
    histories: list[str] = field(default_factory=list)

    @staticmethod
    def _add(into: list[str], key: str) -> None:
        if key not in into:
            into.append(key)

    def node(self, domain_id: int, namespace: str) -> None:
        self.domains.add(domain_id)
        self._add(self.tokens, node_token_pattern(domain_id, namespace))

    def endpoint(
        self, domain_id: int, namespace: str, kind: EntityKind, topic: str, key: str, type_: str
    ) -> None:
        self.node(domain_id, namespace)
        self._add(self.publish if kind is EntityKind.PUBLISHER else self.subscribe, key)
        self._add(self.tokens, endpoint_token_pattern(domain_id, namespace, kind, topic, type_))

    def grant(self, identity: str) -> Ros2Grant:
        return Ros2Grant(
            identity,
            tuple(sorted(self.domains)),
            tuple(self.publish),
            tuple(self.subscribe),
            tuple(self.tokens),
            tuple(self.caches),
            tuple(self.histories),
        )


def node_token_pattern(domain_id: int, namespace: str) -> str:
    """Every node token of ``namespace`` in the domain: any session, id, enclave and name."""
    return f"{ADMIN_SPACE}/{int(domain_id)}/*/*/*/{EntityKind.NODE.value}/*/{mangle(namespace)}/*"


def endpoint_token_pattern(
    domain_id: int, namespace: str, kind: EntityKind, topic: str, type_and_hash: str
) -> str:
    """Every token of a ``kind`` endpoint on ``topic`` (already checked or a pattern) of the
    type ``<dds type>/<hash>``, in a node of ``namespace``: any session, ids, enclave, node name
    and QoS."""
    dds, hash_ = type_and_hash.split("/")
    return (
        f"{ADMIN_SPACE}/{int(domain_id)}/*/*/*/{kind.value}/*/{mangle(namespace)}/*/"
        f"{mangle(topic)}/{mangle(dds)}/{hash_}/*"
    )


def _type_and_hash(types: TypeStore, ros_type: str) -> str:
    return f"{dds_type_name(ros_type)}/{types.type_hash(ros_type)}"


def _goal_key(domain_id: int, types: TypeStore) -> str:
    return f"{int(domain_id)}/{GOAL_KEY_TOPIC}/{_type_and_hash(types, POSE_STAMPED)}"


def _check_domain(domain_id: int) -> int:
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise InvalidInputError(
            f"ROS 2 bridge domain {domain_id} is not valid: give 0..{MAX_DOMAIN_ID}"
        )
    return domain_id


def fleet_robot_topics(fleet_file: str | Path, robots: Sequence[str]) -> list[Ros2RobotTopics]:
    """Each robot's ROS 2 topics as ``comanip agent --driver ros2`` and ``comanip sim --ros2``
    resolve them from the fleet file; a robot the file does not name gets the fleet-wide
    settings and :data:`DEFAULT_MODEL`."""
    fleet = load_fleet(fleet_file)
    try:
        fleet_wide = Ros2DriverSettings(**fleet.agent.get("ros2", {}))
    except ValidationError as exc:
        raise InvalidInputError(
            f"ros2 settings of {str(fleet_file)!r} are not valid: {exc}"
        ) from None
    out = []
    for rid in robots:
        if rid in fleet.robots:
            out.append(robot_topics(rid, fleet.robots[rid].model, fleet.settings_for(rid).ros2))
        else:
            out.append(robot_topics(rid, DEFAULT_MODEL, fleet_wide))
    return out


def bridge_grant(robots: Sequence[str], domain_id: int, types: TypeStore) -> Ros2Grant:
    """``comanip ros2-bridge``'s (a fleet's bridge, ``--scan`` or not, any ``--object``)."""
    g = _Grant()
    specs: list[TopicSpec] = bridge_endpoints(list(robots), scan=True, fleet=True)
    for s in specs:
        key = topic_keyexpr(domain_id, s.topic, s.ros_type, types.type_hash(s.ros_type))
        g.endpoint(domain_id, "/", s.kind, s.topic, key, _type_and_hash(types, s.ros_type))
        if s.kind is EntityKind.PUBLISHER and s.qos.durability is Durability.TRANSIENT_LOCAL:
            g.caches.append(key)
    pose = _type_and_hash(types, POSE_STAMPED)
    g.endpoint(
        domain_id,
        "/",
        EntityKind.SUBSCRIPTION,
        GOAL_TOPIC_PATTERN,
        _goal_key(domain_id, types),
        pose,
    )
    return g.grant(ROS2_BRIDGE)


def user_grant(bridge: Ros2Grant, domain_id: int, types: TypeStore) -> Ros2Grant:
    """``ros2-user``'s: subscriptions of what the bridge publishes, goal poses to it."""
    g = _Grant()
    g.node(domain_id, "*")
    for key in bridge.publish:
        # <domain>/<topic...>/<dds type>/<hash>
        parts = key.split("/")
        topic = "/" + "/".join(parts[1:-2])
        g.endpoint(domain_id, "*", EntityKind.SUBSCRIPTION, topic, key, "/".join(parts[-2:]))
    g.histories += bridge.caches
    g.endpoint(
        domain_id,
        "*",
        EntityKind.PUBLISHER,
        GOAL_TOPIC_PATTERN,
        _goal_key(domain_id, types),
        _type_and_hash(types, POSE_STAMPED),
    )
    return g.grant(ROS2_USER)


def driver_grants(
    topics: Sequence[Ros2RobotTopics], types: TypeStore
) -> tuple[list[Ros2Grant], Ros2Grant]:
    """Each ``agent-<id>``'s (its robot's inputs in, its commands out) and the simulator's
    (the converse, for every robot)."""
    agents, sim = [], _Grant()
    for t in topics:
        a = _Grant()
        for d in t.topics:
            key = topic_keyexpr(t.domain_id, d.topic, d.ros_type, types.type_hash(d.ros_type))
            th = _type_and_hash(types, d.ros_type)
            mine, theirs = (
                (EntityKind.SUBSCRIPTION, EntityKind.PUBLISHER)
                if d.is_input
                else (EntityKind.PUBLISHER, EntityKind.SUBSCRIPTION)
            )
            a.endpoint(t.domain_id, t.namespace, mine, d.topic, key, th)
            sim.endpoint(t.domain_id, t.namespace, theirs, d.topic, key, th)
        agents.append(a.grant(agent_identity(t.robot_id)))
    return agents, sim.grant(SIM)


def ros2_grants(
    robots: Sequence[str],
    fleet_file: str | Path,
    bridge_domain: int = 0,
    types: TypeStore | None = None,
) -> list[Ros2Grant]:
    """Every identity's grant on the ROS 2 wire for ``robots`` of ``fleet_file``, with the
    bridge (and the ROS 2 users) in ``bridge_domain``."""
    types = types or TypeStore()
    _check_domain(bridge_domain)
    agents, sim = driver_grants(fleet_robot_topics(fleet_file, robots), types)
    bridge = bridge_grant(robots, bridge_domain, types)
    return [bridge, user_grant(bridge, bridge_domain, types), sim, *agents]


def bridge_driver_overlap(grants: Sequence[Ros2Grant]) -> list[str]:
    """The data keys that the bridge may put and an agent takes as its robot's input: the same
    topic in the same domain (the defaults put both in domain 0). The driver would take the
    bridge's mirror of its own state as the robot's, so with ``--driver ros2`` the bridge
    belongs in another domain."""
    bridge = next((g for g in grants if g.identity == ROS2_BRIDGE), None)
    if bridge is None:
        return []
    inputs = {k for g in grants if g.identity.startswith("agent-") for k in g.subscribe}
    return [k for k in bridge.publish if k in inputs]
