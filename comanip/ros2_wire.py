"""rmw_zenoh's wire format for ROS 2 Jazzy: data key expressions, liveliness tokens (the ROS
graph), QoS strings, entity GIDs, the sample attachment, and CDR through rosbags' type store.

A pure module: strings and bytes in and out, no transport. ``comanip ros2-bridge`` uses it to
speak to ROS 2 nodes that run ``rmw_zenoh_cpp``; a ``--driver ros2`` or a ROS 2 input of the
coordinator can use the same pieces.

The format followed is rmw_zenoh_cpp 0.2.5 on the ``jazzy`` branch (its design.md and
``liveliness_utils.cpp``, ``attachment_helpers.cpp``, ``qos.cpp``); the attachment's layout is
the one since 0.2.4. docs/ros2.md says what was checked against what.

* data: ``<domain_id>/<topic without its leading and trailing '/'>/<DDS type name>/<RIHS01
  hash>``, e.g. ``0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66…``;
* graph: ``@ros2_lv/<domain_id>/<zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/
  <node>[/<topic>/<type>/<hash>/<qos>]``, every ``/`` inside a name mangled to ``%``;
* attachment of every sample: sequence number (int64 LE, from 1 per publisher), source
  timestamp (int64 LE, ns since the UNIX epoch), the GID's length (LEB128: one byte, 16) and the
  GID (16 bytes: XXH3-128 of the entity's liveliness token, low then high 64 bits, LE).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from functools import cached_property
from typing import Any

import xxhash

from common.errors import ComanipError

ROS_DISTRO = "jazzy"
RMW_ZENOH_VERSION = "0.2.5"
ADMIN_SPACE = "@ros2_lv"
GID_SIZE = 16
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE
_MANGLE = "%"


class WireError(ComanipError):
    """Bytes or a name that are not valid in rmw_zenoh's format. ``reason`` is a short kind."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class EntityKind(StrEnum):
    """The kind chunk of a liveliness token."""

    NODE = "NN"
    PUBLISHER = "MP"
    SUBSCRIPTION = "MS"
    SERVICE = "SS"
    CLIENT = "SC"


# rmw/types.h enum values: they are what the QoS string carries.
class Reliability(IntEnum):
    RELIABLE = 1
    BEST_EFFORT = 2


class Durability(IntEnum):
    TRANSIENT_LOCAL = 1
    VOLATILE = 2


class History(IntEnum):
    KEEP_LAST = 1
    KEEP_ALL = 2


class Liveliness(IntEnum):
    AUTOMATIC = 1
    MANUAL_BY_TOPIC = 3


@dataclass(frozen=True)
class Duration:
    sec: int
    nsec: int


#: RMW_DURATION_INFINITE.
DURATION_INFINITE = Duration(9_223_372_036, 854_775_807)


@dataclass(frozen=True)
class QosProfile:
    """A ROS 2 QoS profile. Defaults are rmw_zenoh_cpp's (``qos.cpp``): reliable, volatile, keep
    last 42, infinite deadline, lifespan and lease, automatic liveliness."""

    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    history: History = History.KEEP_LAST
    depth: int = 42
    deadline: Duration = DURATION_INFINITE
    lifespan: Duration = DURATION_INFINITE
    liveliness: Liveliness = Liveliness.AUTOMATIC
    lease: Duration = DURATION_INFINITE

    def keyexpr(self) -> str:
        """rmw_zenoh's ``qos_to_keyexpr``: ``<rel>:<dur>:<hist>,<depth>:<deadline s>,<ns>:
        <lifespan s>,<ns>:<liveliness>,<lease s>,<ns>``, each value empty where it equals the
        default (a keep-last-10 reliable volatile profile is ``::,10:,:,:,,``)."""
        d = RMW_ZENOH_DEFAULT_QOS

        def v(value: int, default: int) -> str:
            return "" if value == default else str(int(value))

        def dur(x: Duration, default: Duration) -> str:
            return f"{v(x.sec, default.sec)},{v(x.nsec, default.nsec)}"

        return ":".join(
            [
                v(self.reliability, d.reliability),
                v(self.durability, d.durability),
                f"{v(self.history, d.history)},{v(self.depth, d.depth)}",
                dur(self.deadline, d.deadline),
                dur(self.lifespan, d.lifespan),
                f"{v(self.liveliness, d.liveliness)},{dur(self.lease, d.lease)}",
            ]
        )

    @classmethod
    def parse(cls, text: str) -> QosProfile:
        """The profile of a token's QoS chunk (rmw_zenoh's ``keyexpr_to_qos``)."""
        parts = text.split(":")
        fields = [p.split(",") for p in parts]
        if len(parts) != 6 or [len(f) for f in fields[2:]] != [2, 2, 2, 3]:
            raise WireError(
                "bad_qos", f"QoS chunk {text!r} is not <r>:<d>:<h>,<n>:<s>,<ns>x2:<l>,<s>,<ns>"
            )
        d = RMW_ZENOH_DEFAULT_QOS

        def num(s: str, default: int) -> int:
            if s == "":
                return default
            if not s.isdigit():
                raise WireError("bad_qos", f"QoS chunk {text!r} has {s!r} where a number goes")
            return int(s)

        try:
            return cls(
                reliability=Reliability(num(parts[0], d.reliability)),
                durability=Durability(num(parts[1], d.durability)),
                history=History(num(fields[2][0], d.history)),
                depth=num(fields[2][1], d.depth),
                deadline=Duration(
                    num(fields[3][0], d.deadline.sec), num(fields[3][1], d.deadline.nsec)
                ),
                lifespan=Duration(
                    num(fields[4][0], d.lifespan.sec), num(fields[4][1], d.lifespan.nsec)
                ),
                liveliness=Liveliness(num(fields[5][0], d.liveliness)),
                lease=Duration(num(fields[5][1], d.lease.sec), num(fields[5][2], d.lease.nsec)),
            )
        except ValueError as exc:
            raise WireError("bad_qos", f"QoS chunk {text!r}: {exc}") from None


RMW_ZENOH_DEFAULT_QOS = QosProfile()


def mangle(name: str) -> str:
    """A name as one key chunk: every ``/`` becomes ``%`` (rmw_zenoh's ``mangle_name``)."""
    return name.replace("/", _MANGLE)


def demangle(chunk: str) -> str:
    return chunk.replace(_MANGLE, "/")


def check_topic(name: str) -> str:
    """A fully qualified ROS 2 topic name: ``/`` then ``/``-separated tokens of letters, digits
    and ``_``, none starting with a digit."""
    tokens = name[1:].split("/") if name.startswith("/") else []
    ok = bool(tokens) and all(
        t and (t[0].isalpha() or t[0] == "_") and all(c.isalnum() or c == "_" for c in t)
        for t in tokens
    )
    if not ok:
        raise WireError(
            "bad_name",
            f"topic {name!r} is not valid: give /token[/token...], tokens of [A-Za-z0-9_]",
        )
    return name


def dds_type_name(ros_type: str) -> str:
    """``pkg/msg/Name`` as rmw_zenoh names it on the wire: ``pkg::msg::dds_::Name_``."""
    parts = ros_type.split("/")
    if len(parts) != 3 or not all(parts):
        raise WireError("bad_type", f"type {ros_type!r} is not valid: give pkg/msg/Name")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


def topic_keyexpr(domain_id: int, topic: str, ros_type: str, type_hash: str) -> str:
    """The key expression a topic's samples travel on."""
    return f"{int(domain_id)}/{check_topic(topic).strip('/')}/{dds_type_name(ros_type)}/{type_hash}"


def split_time(t: float) -> tuple[int, int]:
    """A time or duration [s] >= 0 as ROS 2 carries it: whole seconds and nanoseconds."""
    t = max(0.0, float(t))
    sec = int(t // 1.0)
    return sec, min(999_999_999, round((t - sec) * 1e9))


def gid_of(token: str) -> bytes:
    """An entity's GID: XXH3-128 (seed 0) of its liveliness token, its low 64 bits then its high
    64 bits, each little-endian (rmw_zenoh's ``Entity`` constructor)."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(GID_SIZE, "little")


@dataclass(frozen=True)
class Node:
    """A ROS 2 node in the graph of one Zenoh session (``zid``)."""

    domain_id: int
    zid: str
    node_id: int
    name: str
    namespace: str = "/"
    enclave: str = "/"

    def _prefix(self, entity_id: int, kind: EntityKind) -> str:
        return "/".join(
            [
                ADMIN_SPACE,
                str(int(self.domain_id)),
                self.zid,
                str(self.node_id),
                str(entity_id),
                kind.value,
                mangle(self.enclave),
                mangle(self.namespace),
                mangle(self.name),
            ]
        )

    @property
    def token(self) -> str:
        """The node's liveliness token (its own id twice, kind ``NN``)."""
        return self._prefix(self.node_id, EntityKind.NODE)


@dataclass(frozen=True)
class Endpoint:
    """A publisher or subscription of a node: what its token, key and GID are."""

    node: Node
    entity_id: int
    kind: EntityKind
    topic: str
    ros_type: str
    type_hash: str
    qos: QosProfile = RMW_ZENOH_DEFAULT_QOS

    @cached_property
    def token(self) -> str:
        return "/".join(
            [
                self.node._prefix(self.entity_id, self.kind),
                mangle(check_topic(self.topic)),
                mangle(dds_type_name(self.ros_type)),
                mangle(self.type_hash),
                self.qos.keyexpr(),
            ]
        )

    @cached_property
    def keyexpr(self) -> str:
        return topic_keyexpr(self.node.domain_id, self.topic, self.ros_type, self.type_hash)

    @cached_property
    def gid(self) -> bytes:
        return gid_of(self.token)


@dataclass(frozen=True)
class GraphEntity:
    """What a liveliness token says (a peer's view of the graph: ``ros2 node/topic list``)."""

    domain_id: int
    zid: str
    node_id: int
    entity_id: int
    kind: EntityKind
    enclave: str
    namespace: str
    node_name: str
    topic: str = ""
    dds_type: str = ""
    type_hash: str = ""
    qos: QosProfile | None = None

    @classmethod
    def parse(cls, token: str) -> GraphEntity:
        parts = token.split("/")
        if len(parts) < 9 or parts[0] != ADMIN_SPACE or not all(parts):
            raise WireError("bad_token", f"{token!r} is not an rmw_zenoh liveliness token")
        try:
            kind = EntityKind(parts[5])
            ids = int(parts[1]), int(parts[3]), int(parts[4])
        except ValueError:
            raise WireError("bad_token", f"{token!r} has a bad kind or id") from None
        base = dict(
            domain_id=ids[0],
            zid=parts[2],
            node_id=ids[1],
            entity_id=ids[2],
            kind=kind,
            enclave=demangle(parts[6]),
            namespace=demangle(parts[7]),
            node_name=demangle(parts[8]),
        )
        if kind == EntityKind.NODE:
            if len(parts) != 9:
                raise WireError("bad_token", f"node token {token!r} has {len(parts)} chunks, not 9")
            return cls(**base)  # type: ignore[arg-type]
        if len(parts) != 13:
            raise WireError(
                "bad_token", f"endpoint token {token!r} has {len(parts)} chunks, not 13"
            )
        return cls(
            **base,  # type: ignore[arg-type]
            topic=demangle(parts[9]),
            dds_type=demangle(parts[10]),
            type_hash=demangle(parts[11]),
            qos=QosProfile.parse(parts[12]),
        )


@dataclass(frozen=True)
class Attachment:
    """The attachment of every sample rmw_zenoh publishes."""

    sequence_number: int
    source_timestamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        """zenoh-ext's serialization of (int64, int64, uint8[16]): two LE int64, the array's
        length as LEB128 (one byte, 16) and its bytes."""
        if len(self.gid) != GID_SIZE:
            raise WireError("bad_gid", f"GID has {len(self.gid)} bytes; give {GID_SIZE}")
        return struct.pack(
            "<qqB", self.sequence_number, self.source_timestamp_ns, GID_SIZE
        ) + bytes(self.gid)

    @classmethod
    def decode(cls, raw: bytes | bytearray | memoryview) -> Attachment:
        raw = bytes(raw)
        if len(raw) != ATTACHMENT_SIZE or raw[16] != GID_SIZE:
            raise WireError(
                "bad_attachment",
                f"{len(raw)} bytes (GID length byte {raw[16] if len(raw) > 16 else None}); "
                f"expected {ATTACHMENT_SIZE} with length byte {GID_SIZE}",
            )
        seq, ts, _ = struct.unpack_from("<qqB", raw)
        return cls(seq, ts, raw[17:])


class TypeStore:
    """ROS 2 Jazzy's message types from rosbags: their classes, RIHS01 hashes and CDR."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore

        self._store = get_typestore(Stores.ROS2_JAZZY)
        self._hashes: dict[str, str] = {}

    def message(self, ros_type: str) -> Any:
        """The class of ``ros_type`` (a dataclass whose fields are the message's)."""
        try:
            return self._store.types[ros_type]
        except KeyError:
            raise WireError("bad_type", f"{ros_type!r} is not a ROS 2 {ROS_DISTRO} type") from None

    def type_hash(self, ros_type: str) -> str:
        """``RIHS01_<sha256 hex>`` of the type's description (REP-2016)."""
        h = self._hashes.get(ros_type)
        if h is None:
            self.message(ros_type)
            h = self._hashes[ros_type] = self._store.hash_rihs01(ros_type)
        return h

    def serialize(self, message: Any, ros_type: str) -> bytes:
        """CDR, little-endian, with its 4-byte encapsulation header."""
        return bytes(self._store.serialize_cdr(message, ros_type))

    def deserialize(self, raw: bytes | bytearray | memoryview, ros_type: str) -> Any:
        try:
            return self._store.deserialize_cdr(bytes(raw), ros_type)
        except Exception as exc:  # rosbags raises struct, index, value and its own errors
            raise WireError(
                "bad_cdr", f"not a {ros_type} in CDR: {type(exc).__name__}: {exc}"
            ) from None

    def definitions(self, ros_types: list[str]) -> dict[str, str]:
        """The ``.msg`` text of each type and of every type it uses, by ``pkg/msg/Name``: what a
        ROS 2 peer without the ROS packages needs to build the same types."""
        out: dict[str, str] = {}
        todo = list(ros_types)
        while todo:
            t = todo.pop()
            if t in out:
                continue
            self.message(t)
            text = self._store.generate_msgdef(t, ros_version=2)[0]
            own = text.split("\n" + "=" * 80 + "\n", 1)[0]
            out[t] = own + "\n"
            for line in own.splitlines():
                words = line.split()
                if len(words) >= 2 and "/" in words[0] and "=" not in line:
                    base = words[0].split("[", 1)[0].split("/")
                    todo.append(f"{base[0]}/msg/{base[-1]}")
        return out
