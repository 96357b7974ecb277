"""The ROS 2 side of a secure fleet's ACL (comanip/ros2_acl.py, common/security.py): each
identity's keys follow the topics the bridge, the driver and the simulator's view declare, and
include exactly the keys and tokens those processes use (checked with Zenoh's own key
expressions, no session)."""

from __future__ import annotations

from pathlib import Path

import pytest
import zenoh

from agents.cli import DEFAULT_FLEET_FILE
from agents.ros2_driver_core import Ros2DriverCore
from comanip.ros2_acl import bridge_driver_overlap, fleet_robot_topics, ros2_grants
from comanip.ros2_bridge_core import bridge_endpoints
from comanip.ros2_wire import Endpoint, EntityKind, Node, TypeStore
from common.errors import InvalidInputError
from common.security import ROS2_BRIDGE, ROS2_USER, SIM, Ros2Grant, build_acl, fleet_identities

ROBOTS = ["d1", "d2", "d3", "d4"]
ZID = "1f2e3d4c5b6a79880011223344556677"


@pytest.fixture(scope="module")
def types() -> TypeStore:
    return TypeStore()


@pytest.fixture(scope="module")
def grants(types) -> dict[str, Ros2Grant]:
    return {g.identity: g for g in ros2_grants(ROBOTS, DEFAULT_FLEET_FILE, 1, types)}


def allowed(patterns: tuple[str, ...], key: str) -> bool:
    return any(zenoh.KeyExpr(p).includes(zenoh.KeyExpr(key)) for p in patterns)


def endpoint(types, node: Node, eid: int, spec) -> Endpoint:
    return Endpoint(
        node, eid, spec.kind, spec.topic, spec.ros_type, types.type_hash(spec.ros_type), spec.qos
    )


def test_every_key_expression_is_canonical(grants):
    for g in grants.values():
        for k in (*g.publish, *g.subscribe, *g.tokens):
            assert str(zenoh.KeyExpr(k)) == k, (g.identity, k)


def test_the_bridge_may_publish_what_it_mirrors_and_take_goal_poses(types, grants):
    g = grants[ROS2_BRIDGE]
    assert g.domains == (1,)
    node = Node(1, ZID, 0, "comanip_ros2_bridge")
    assert allowed(g.tokens, node.token)
    specs = bridge_endpoints(ROBOTS, scan=True, fleet=True, objects=("box1", "crate_7"))
    assert {"/clock", "/tf", "/d4/scan", "/comanip/events"} <= {s.topic for s in specs}
    for eid, spec in enumerate(specs, 1):
        ep = endpoint(types, node, eid, spec)
        mine = g.publish if spec.kind is EntityKind.PUBLISHER else g.subscribe
        other = g.subscribe if spec.kind is EntityKind.PUBLISHER else g.publish
        assert allowed(mine, ep.keyexpr) and not allowed(other, ep.keyexpr), spec.topic
        assert allowed(g.tokens, ep.token), spec.topic
    # Nothing of the robots' domain (0), no command topic, no other node kind.
    assert not allowed(g.publish, "1/d1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_x")
    assert not any(k.startswith("0/") or k.startswith("@ros2_lv/0/") for k in g.publish + g.tokens)
    other_ns = Node(1, ZID, 0, "comanip_ros2_bridge", namespace="/d1")
    assert not allowed(g.tokens, other_ns.token)


def test_a_ros_user_subscribes_to_the_bridge_and_sends_goal_poses_only(types, grants):
    user, bridge = grants[ROS2_USER], grants[ROS2_BRIDGE]
    assert set(user.subscribe) == set(bridge.publish)
    # /tf_static is transient local: the bridge serves its cache, the user queries it.
    (static,) = bridge.caches
    assert static.startswith("1/tf_static/") and user.histories == bridge.caches
    assert not any(g.caches for g in grants.values() if g.identity != ROS2_BRIDGE)
    assert len(user.publish) == 1 and "/comanip/*/goal_pose/" in user.publish[0]
    node = Node(1, ZID, 3, "rviz2", namespace="/ops")
    assert allowed(user.tokens, node.token)
    for spec in bridge_endpoints(ROBOTS, scan=True, fleet=True, objects=("box1",)):
        kind = (
            EntityKind.SUBSCRIPTION if spec.kind is EntityKind.PUBLISHER else EntityKind.PUBLISHER
        )
        theirs = endpoint(types, node, 4, spec.__class__(spec.topic, spec.ros_type, spec.qos, kind))
        assert allowed(user.tokens, theirs.token), spec.topic
    # A user's publisher of anything but a goal pose is no token of theirs.
    js = next(s for s in bridge_endpoints(["d1"]) if s.topic == "/d1/joint_states")
    assert not allowed(user.tokens, endpoint(types, node, 5, js).token)


def test_an_agent_commands_only_its_robot_and_the_sim_view_is_the_converse(types, grants):
    topics = {t.robot_id: t for t in fleet_robot_topics(DEFAULT_FLEET_FILE, ROBOTS)}
    sim = grants[SIM]
    for rid, t in topics.items():
        g = grants[f"agent-{rid}"]
        assert g.domains == (0,)
        node = Node(0, ZID, 0, t.settings.node_name, namespace=t.namespace)
        assert allowed(g.tokens, node.token)
        for eid, dt in enumerate(t.topics, 1):
            ep = endpoint(types, node, eid, dt.spec)
            mine, theirs = (g.subscribe, sim.publish) if dt.is_input else (g.publish, sim.subscribe)
            assert allowed(mine, ep.keyexpr) and allowed(theirs, ep.keyexpr), dt.topic
            assert allowed(g.tokens, ep.token), dt.topic
        for other, g2 in grants.items():
            if other.startswith("agent-") and other != f"agent-{rid}":
                assert not any(allowed(g2.publish + g2.subscribe, k) for k in g.publish)
    # A base without an arm has no arm or gripper topics.
    d3 = grants["agent-d3"]
    assert [k.split("/")[2] for k in d3.publish] == ["cmd_vel"]
    assert set(sim.publish) == {k for r in ROBOTS for k in grants[f"agent-{r}"].subscribe}
    assert set(sim.subscribe) == {k for r in ROBOTS for k in grants[f"agent-{r}"].publish}
    # What the driver publishes goes to keys the agent may put on.
    out = Ros2DriverCore(topics["d1"], types).stop(1.0)
    assert {o.topic for o in out} >= {"/d1/cmd_vel"}


def test_the_fleet_files_domains_and_namespaces_are_followed(tmp_path: Path, types):
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text(
        "agent:\n  ros2: {namespace: '/{robot}'}\n"
        "robots:\n"
        "  d1: {model: dingo_gen3lite}\n"
        "  d2: {model: dingo_sensors, agent: {ros2: {domain_id: 3, namespace: '', cmd_vel: base/cmd}}}\n"
    )
    g = {x.identity: x for x in ros2_grants(["d1", "d2", "d7"], fleet, 0, types)}
    assert g["agent-d2"].domains == (3,)
    assert any(k.startswith("3/base/cmd/") for k in g["agent-d2"].publish)
    assert any(
        k.startswith("0/d7/joint_velocity_controller/commands/") for k in g["agent-d7"].publish
    )
    assert g[SIM].domains == (0, 3)


def test_bad_input_is_refused_naming_it(tmp_path: Path, types):
    with pytest.raises(InvalidInputError, match="domain 300"):
        ros2_grants(["d1"], DEFAULT_FLEET_FILE, 300, types)
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text("agent:\n  ros2: {domain_id: 999}\nrobots:\n  d1: {}\n")
    with pytest.raises(InvalidInputError, match="domain_id"):
        ros2_grants(["d9"], fleet, 0, types)
    with pytest.raises(InvalidInputError, match="'agent-d9'"):
        build_acl(["d1"], ros2=[Ros2Grant("agent-d9", (0,), ("0/x",))])


def test_the_acl_gives_each_identity_its_grant_and_ros_users_nothing_of_the_fleet(grants):
    acl = build_acl(ROBOTS, ros2=list(grants.values()))
    rules = {r["id"]: r for r in acl["rules"]}
    policies = {p["id"]: p for p in acl["policies"]}
    assert ROS2_USER not in policies["everyone"]["subjects"]
    assert policies["everyone"]["subjects"] == fleet_identities(ROBOTS)
    assert {s["id"] for s in acl["subjects"]} >= {ROS2_BRIDGE, ROS2_USER}
    assert "tasks-client" in policies[ROS2_BRIDGE]["rules"]
    for ident, g in grants.items():
        p = policies[f"{ident}-ros2"]
        assert p["subjects"] == [ident]
        pub = rules[f"{ident}-ros2-publish"]
        assert pub["flows"] == ["ingress"] and pub["key_exprs"] == list(g.publish)
        assert rules[f"{ident}-ros2-receive"]["flows"] == ["egress"]
        assert rules[f"{ident}-ros2-graph"]["key_exprs"] == [f"@ros2_lv/{d}/**" for d in g.domains]
        assert all(r in rules for r in p["rules"])
    cache = rules[f"{ROS2_BRIDGE}-ros2-cache"]["key_exprs"]
    (static,) = grants[ROS2_BRIDGE].caches
    assert cache == [f"{static}/@adv/pub/**", static]
    assert rules[f"{ROS2_USER}-ros2-history"]["key_exprs"] == [f"{static}/@adv/pub/**"]
    assert f"{ROS2_BRIDGE}-ros2-history" not in rules


def test_the_bridge_on_the_robots_domain_overlaps_their_driver_inputs(types, grants):
    assert bridge_driver_overlap(list(grants.values())) == []  # the bridge in domain 1
    same = ros2_grants(ROBOTS, DEFAULT_FLEET_FILE, 0, types)
    shared = bridge_driver_overlap(same)
    assert "/d1/joint_states/" in shared[0] and all(k.startswith("0/") for k in shared)
    topics = {k.split("/")[1] + "/" + k.split("/")[2] for k in shared}
    assert topics == {f"{r}/{t}" for r in ROBOTS for t in ("odom", "scan")} | {
        "d1/joint_states",
        "d2/joint_states",
    }
