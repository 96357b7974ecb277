"""rmw_zenoh's wire format (comanip/ros2_wire.py) against the examples of rmw_zenoh's design.md
and the source it quotes, rosbags' types and hashes, and xxhash's XXH3-128."""

from __future__ import annotations

import struct

import pytest
import xxhash
from rosbags.typesys import Stores, get_typestore

from comanip.ros2_wire import (
    ATTACHMENT_SIZE,
    Attachment,
    Durability,
    Endpoint,
    EntityKind,
    GraphEntity,
    History,
    Node,
    QosProfile,
    Reliability,
    TypeStore,
    WireError,
    dds_type_name,
    gid_of,
    mangle,
    split_time,
    topic_keyexpr,
)

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
ADD_TWO_INTS_HASH = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"
BRIDGED = [
    "sensor_msgs/msg/JointState",
    "nav_msgs/msg/Odometry",
    "nav_msgs/msg/Path",
    "tf2_msgs/msg/TFMessage",
    "sensor_msgs/msg/PointCloud2",
    "visualization_msgs/msg/MarkerArray",
    "rcl_interfaces/msg/Log",
    "geometry_msgs/msg/PoseStamped",
]


@pytest.fixture(scope="module")
def types() -> TypeStore:
    return TypeStore()


def test_type_hashes_are_rosbags_rihs01_and_match_design_md(types):
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    assert types.type_hash("std_msgs/msg/String") == STRING_HASH  # design.md's chatter
    for t in BRIDGED:
        h = types.type_hash(t)
        assert h == jazzy.hash_rihs01(t)
        assert h.startswith("RIHS01_") and len(h) == 71


def test_data_keyexprs_are_design_md_examples(types):
    assert (
        topic_keyexpr(0, "/chatter", "std_msgs/msg/String", STRING_HASH)
        == f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    assert (
        topic_keyexpr(0, "/robot1/chatter", "std_msgs/msg/String", STRING_HASH)
        == f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    assert (
        topic_keyexpr(2, "/add_two_ints", "example_interfaces/srv/AddTwoInts", ADD_TWO_INTS_HASH)
        == f"2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/{ADD_TWO_INTS_HASH}"
    )
    with pytest.raises(WireError, match="bad_name"):
        topic_keyexpr(0, "relative/name", "std_msgs/msg/String", STRING_HASH)
    with pytest.raises(WireError, match="bad_type"):
        dds_type_name("String")


def test_liveliness_tokens_are_design_md_examples():
    zid = "aac3178e146ba6f1fc6e6a4085e77f21"
    listener = Node(2, zid, 0, "listener")
    assert listener.token == f"@ros2_lv/2/{zid}/0/0/NN/%/%/listener"
    sub = Endpoint(
        listener,
        10,
        EntityKind.SUBSCRIPTION,
        "/chatter",
        "std_msgs/msg/String",
        STRING_HASH,
        QosProfile(depth=10),
    )
    assert sub.token == (
        f"@ros2_lv/2/{zid}/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
        f"{STRING_HASH}/::,10:,:,:,,"
    )
    talker = Node(2, "8b20917502ee955ac4476e0266340d5c", 0, "talker")
    pub = Endpoint(
        talker,
        10,
        EntityKind.PUBLISHER,
        "/chatter",
        "std_msgs/msg/String",
        STRING_HASH,
        QosProfile(depth=7),
    )
    assert pub.token.endswith(
        f"/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
    )
    assert pub.keyexpr == f"2/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    # A namespaced node: every '/' of a name mangled, the empty namespace '%'.
    ns = Node(0, zid, 3, "bridge", namespace="/fleet/a")
    assert ns.token == f"@ros2_lv/0/{zid}/3/3/NN/%/%fleet%a/bridge"
    assert mangle("/d1/joint_states") == "%d1%joint_states"


def test_tokens_parse_back():
    node = Node(0, "abc123", 0, "comanip_ros2_bridge")
    ep = Endpoint(
        node,
        4,
        EntityKind.PUBLISHER,
        "/d1/odom",
        "nav_msgs/msg/Odometry",
        "RIHS01_00",
        QosProfile(depth=10),
    )
    g = GraphEntity.parse(ep.token)
    assert (g.kind, g.topic, g.node_name, g.dds_type, g.entity_id) == (
        EntityKind.PUBLISHER,
        "/d1/odom",
        "comanip_ros2_bridge",
        "nav_msgs::msg::dds_::Odometry_",
        4,
    )
    assert g.qos == QosProfile(depth=10)
    assert GraphEntity.parse(node.token).kind == EntityKind.NODE
    for bad in ("@ros2_lv/0/x", "other/0/z/0/0/NN/%/%/n", "@ros2_lv/0/z/0/0/XX/%/%/n"):
        with pytest.raises(WireError, match="bad_token"):
            GraphEntity.parse(bad)


def test_qos_strings_omit_rmw_zenoh_defaults():
    assert QosProfile().keyexpr() == "::,:,:,:,,"
    assert QosProfile(depth=10).keyexpr() == "::,10:,:,:,,"
    best_effort = QosProfile(
        reliability=Reliability.BEST_EFFORT,
        durability=Durability.TRANSIENT_LOCAL,
        history=History.KEEP_ALL,
        depth=5,
    )
    assert best_effort.keyexpr() == "2:1:2,5:,:,:,,"
    for q in (QosProfile(), QosProfile(depth=100), best_effort):
        assert QosProfile.parse(q.keyexpr()) == q
    for bad in ("", "1:2", "x::,10:,:,:,,", "::,10:,:,:,", "9::,:,:,:,,"):
        with pytest.raises(WireError, match="bad_qos"):
            QosProfile.parse(bad)


def test_gid_is_xxh3_128_of_the_token_low_half_first():
    token = "@ros2_lv/0/abc/0/1/MP/%/%/n/%t/std_msgs::msg::dds_::String_/RIHS01_x/::,10:,:,:,,"
    h = xxhash.xxh3_128_intdigest(token.encode())
    low, high = h & (2**64 - 1), h >> 64
    assert gid_of(token) == struct.pack("<QQ", low, high)
    assert len(gid_of(token)) == 16


def test_attachment_bytes():
    gid = bytes(range(16))
    att = Attachment(7, 1_700_000_000_123_456_789, gid)
    raw = att.encode()
    assert len(raw) == ATTACHMENT_SIZE == 33
    assert raw[:8] == (7).to_bytes(8, "little")
    assert raw[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert raw[16] == 16 and raw[17:] == gid
    assert Attachment.decode(raw) == att
    for bad in (b"", raw[:-1], raw[:16] + b"\x0f" + gid, raw + b"\x00"):
        with pytest.raises(WireError, match="bad_attachment"):
            Attachment.decode(bad)
    with pytest.raises(WireError, match="bad_gid"):
        Attachment(1, 0, b"short").encode()


def test_cdr_round_trip_through_rosbags(types):
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    m = jazzy.types
    msg = m["geometry_msgs/msg/PoseStamped"](
        header=m["std_msgs/msg/Header"](
            stamp=m["builtin_interfaces/msg/Time"](sec=3, nanosec=5), frame_id="map"
        ),
        pose=m["geometry_msgs/msg/Pose"](
            position=m["geometry_msgs/msg/Point"](x=1.0, y=-2.0, z=0.0),
            orientation=m["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    raw = types.serialize(msg, "geometry_msgs/msg/PoseStamped")
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR, little-endian
    assert jazzy.deserialize_cdr(raw, "geometry_msgs/msg/PoseStamped") == msg
    assert types.deserialize(raw, "geometry_msgs/msg/PoseStamped") == msg
    for bad in (b"", b"\x00\x01\x00\x00garbage", raw[:-9]):
        with pytest.raises(WireError, match="bad_cdr"):
            types.deserialize(bad, "geometry_msgs/msg/PoseStamped")


def test_definitions_cover_every_used_type(types):
    defs = types.definitions(["nav_msgs/msg/Odometry"])
    assert {
        "nav_msgs/msg/Odometry",
        "std_msgs/msg/Header",
        "builtin_interfaces/msg/Time",
        "geometry_msgs/msg/PoseWithCovariance",
        "geometry_msgs/msg/TwistWithCovariance",
        "geometry_msgs/msg/Quaternion",
    } <= set(defs)
    assert "float64[36] covariance" in defs["geometry_msgs/msg/PoseWithCovariance"]
    with pytest.raises(WireError, match="bad_type"):
        types.definitions(["nope_msgs/msg/Nothing"])


def test_an_independent_implementation_hashes_the_definitions_alike(types, tmp_path):
    """zenoh-ros2-sdk computes RIHS01 itself, from the ``.msg`` text: the same hashes."""
    from zenoh_ros2_sdk import message_registry
    from zenoh_ros2_sdk.utils import get_type_hash, load_dependencies_recursive

    from lab.ros2_peer import write_definitions

    write_definitions(types, BRIDGED, tmp_path)
    saved = message_registry._registry
    message_registry._registry = None
    try:
        reg = message_registry.get_registry(str(tmp_path))
        for t in BRIDGED:
            pkg, _, name = t.split("/")
            text = (tmp_path / pkg / "msg" / f"{name}.msg").read_text()
            deps = load_dependencies_recursive(t, text, reg)
            assert get_type_hash(t, msg_definition=text, dependencies=deps) == types.type_hash(t)
    finally:
        message_registry._registry = saved


def test_split_time_gives_whole_seconds_and_nanoseconds():
    assert split_time(12.5) == (12, 500_000_000)
    assert split_time(0.1) == (0, 100_000_000)
    assert split_time(-3.0) == (0, 0)
    assert split_time(1.9999999999) == (1, 999_999_999)
