"""Hypothesis strategies for malformed network payloads, per message class (reusable by tests).

Every payload from :func:`malformed_payloads` is invalid for the class it was made for, and
:func:`common.messages.decode` must reject it with ``MessageError``. Each strategy yields a
:class:`FuzzCase` (``kind`` names the mutation, so a test can count them):

* ``random_bytes``, ``random_msgpack`` (valid msgpack that is no message: scalars, lists, maps
  without a type tag), ``truncated`` (a valid message cut short), ``trailing`` (bytes after it);
* ``wrong_type`` (one field of a type that no lax conversion accepts), ``missing_field``,
  ``extra_field``;
* ``wrong_schema`` and ``wrong_type_tag`` (other versions, other tags, other types, absent);
* ``non_finite`` (NaN or ±inf in a float anywhere, or inside a float array's raw bytes);
* ``huge_array`` (a declared shape of 10**8 elements, data too long or too short, a negative
  size) and ``oversized`` (a payload over the size limit).

Stale and future stamps are valid messages: :func:`stamped_payloads` returns the payload with
its stamp, and the caller decides (e.g. with ``common.messages.check_stamp``).

:func:`valid_message` gives one valid instance per message type (with non-empty float arrays,
so that ``non_finite`` can reach them); a new message type needs an entry in ``_EXAMPLES``.
"""

from __future__ import annotations

import math
import struct
import types
import typing
from collections.abc import Callable
from typing import Any, NamedTuple

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common import messages as m
from common.messages import MAX_ARRAY_ELEMENTS, MAX_PAYLOAD_BYTES, SCHEMA_VERSION, Message

HUGE_ELEMENTS = 10**8


class FuzzCase(NamedTuple):
    kind: str
    payload: bytes


# --- valid examples ---------------------------------------------------------------------------


def _z(*shape: int, value: float = 0.1) -> np.ndarray:
    return np.full(shape, value)


_EXAMPLES: dict[str, Callable[[], Message]] = {
    "clock": lambda: m.Clock(stamp=1.5, rate=0.98),
    "joint_state": lambda: m.JointState(
        stamp=2.0,
        robot_id="d1",
        q=_z(9),
        dq=_z(9),
        base_twist=_z(3),
        wheel_speeds=_z(4),
        arm_effort=_z(6),
        gripper_position_rad=0.2,
        gripper_effort=0.1,
    ),
    "command": lambda: m.Command(
        stamp=2.0,
        robot_id="d1",
        seq=3,
        base_twist=_z(3),
        arm=_z(6),
        gripper=m.GripperCommand(mode="force", value=0.5),
    ),
    "scan": lambda: m.Scan(stamp=2.0, robot_id="d1", points=np.ones((5, 3), np.float32)),
    "snapshot_request": lambda: m.SnapshotRequest(stamp=1.0, width=320, height=240),
    "snapshot_reply": lambda: m.SnapshotReply(stamp=1.0, ok=True, png=b"\x89PNG\r\n"),
    "truth": lambda: m.Truth(
        stamp=1.0,
        objects=[
            m.ObjectTruth(
                object_id="box", pose=np.array([0.0, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0]), size=_z(3)
            )
        ],
        robots={"d1": [0.0, 1.0, 0.5]},
    ),
    "robot_state": lambda: m.RobotState(
        stamp=3.0,
        robot_id="d1",
        variant=m.Variant.ARM,
        mode=m.RobotMode.MOVING,
        q=_z(9),
        dq=_z(9),
        base_twist=_z(3),
        gripper_position_rad=0.1,
        goal_id="g1",
        mpc_rate_hz=50.0,
    ),
    "plan": lambda: m.Plan(
        stamp=3.0,
        robot_id="d1",
        plan_id=7,
        goal_id="g1",
        times=np.array([3.0, 3.1, 3.2]),
        base=_z(3, 3),
        ee=_z(3, 7),
        sphere_centres=_z(3, 2, 3),
        sphere_radii=_z(2),
        eta_s=1.5,
        progress=0.4,
        peer_plans={"d2": 4},
    ),
    "object_detection": lambda: m.ObjectDetection(
        stamp=3.0,
        robot_id="d1",
        position=_z(3),
        yaw=0.3,
        size=_z(3),
        covariance=_z(4),
        quality=0.8,
        n_points=120,
    ),
    "goal": lambda: m.Goal(
        stamp=3.0,
        goal_id="g1",
        kind=m.GoalKind.TRAJECTORY,
        base_pose=_z(3),
        ee_pose=_z(7),
        traj_times=np.array([4.0, 5.0]),
        traj_poses=_z(2, 7),
        arrive_at=5.0,
    ),
    "goal_reply": lambda: m.GoalReply(stamp=3.0, goal_id="g1", accepted=False, reason="busy"),
    "bid_request": lambda: m.BidRequest(
        stamp=3.0,
        request_id="r1",
        poses=_z(2, 7),
        object_position=_z(3),
        object_yaw=0.2,
        object_size=_z(3),
    ),
    "bid_reply": lambda: m.BidReply(
        stamp=3.0,
        request_id="r1",
        robot_id="d1",
        feasible=np.array([True, False]),
        eta_s=np.array([1.5, -1.0]),
        q=_z(2, 9),
        reasons=["", "unreachable"],
    ),
    "task_request": lambda: m.TaskRequest(
        stamp=1.0,
        op=m.TaskOp.SUBMIT,
        task=m.TaskSpec(goal=np.array([1.0, 2.0, 0.5]), robots=["d1"]),
    ),
    "task_reply": lambda: m.TaskReply(
        stamp=1.0,
        ok=True,
        tasks=[
            m.TaskInfo(
                task_id="t1",
                spec=m.TaskSpec(goal=_z(3)),
                status=m.TaskStatus.ACTIVE,
                phase="lift",
                robots=["d1", "d2"],
                created=1.0,
                updated=2.0,
                history=[{"t": 1.0, "phase": "approach"}],
            )
        ],
        fleet=[m.FleetEntry(robot_id="d1", alive=True, base_pose=[0.0, 0.0, 0.1], stamp=2.0)],
    ),
    "task_event": lambda: m.TaskEvent(
        stamp=2.0, task_id="t1", kind=m.EventKind.PROGRESS, phase="carry", data={"progress": 0.5}
    ),
}


def valid_message(cls: type[Message]) -> Message:
    """A valid instance of ``cls`` (every float array non-empty where the type allows it)."""
    make = _EXAMPLES.get(cls.TYPE)
    if make is None:
        raise KeyError(
            f"no valid example of message type {cls.TYPE!r}; add one to _EXAMPLES in "
            "bench/fuzz_payloads.py"
        )
    msg = make()
    if not isinstance(msg, cls):
        raise TypeError(
            f"_EXAMPLES[{cls.TYPE!r}] builds a {type(msg).__name__}, not {cls.__name__}"
        )
    return msg


def valid_body(cls: type[Message], base: Message | None = None) -> dict[str, Any]:
    """The msgpack map of a valid ``cls`` message (``base``, else :func:`valid_message`), as it
    travels (with its ``type`` tag)."""
    out = msgpack.unpackb(m.encode(_base(cls, base)), raw=False)
    assert isinstance(out, dict)
    return out


def _base(cls: type[Message], base: Message | None) -> Message:
    if base is None:
        return valid_message(cls)
    if not isinstance(base, cls):
        raise TypeError(f"base is a {type(base).__name__}, not the {cls.__name__} to mutate")
    return base


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


# --- where things are in a body ---------------------------------------------------------------

Path = tuple[Any, ...]


def _is_array(v: Any) -> bool:
    return isinstance(v, dict) and {"dtype", "shape", "data"} <= set(v)


def _walk(obj: Any, path: Path = ()) -> typing.Iterator[tuple[Path, Any]]:
    yield path, obj
    if _is_array(obj):
        return
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _walk(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _walk(v, (*path, i))


def _set(body: dict[str, Any], path: Path, value: Any) -> dict[str, Any]:
    out = msgpack.unpackb(_pack(body), raw=False)  # a deep copy
    node = out
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return out


def _float_paths(body: dict[str, Any]) -> list[Path]:
    return [p for p, v in _walk(body) if isinstance(v, float) and p]


def _array_paths(body: dict[str, Any], float_only: bool = False) -> list[Path]:
    out = []
    for p, v in _walk(body):
        if _is_array(v) and (not float_only or (v["dtype"] in ("<f8", "<f4") and v["data"])):
            out.append(p)
    return out


def _allows_none(cls: type[Message], name: str) -> bool:
    for fname, info in cls.model_fields.items():
        if (info.alias or fname) == name:
            ann = info.annotation
            return ann is type(None) or (
                typing.get_origin(ann) in (typing.Union, types.UnionType)
                and type(None) in typing.get_args(ann)
            )
    return False


# --- strategies ---------------------------------------------------------------------------------


def random_bytes() -> st.SearchStrategy[FuzzCase]:
    return st.binary(max_size=512).map(lambda b: FuzzCase("random_bytes", b))


_scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=20)
    | st.binary(max_size=20)
)
_msgpack_values = st.recursive(
    _scalars,
    lambda inner: (
        st.lists(inner, max_size=5)
        | st.dictionaries(st.text(max_size=10).filter(lambda k: k != "type"), inner, max_size=5)
    ),
    max_leaves=20,
)


def random_msgpack() -> st.SearchStrategy[FuzzCase]:
    """Valid msgpack that is no message: no ``type`` tag at the top (or not a map at all)."""
    return _msgpack_values.map(lambda v: FuzzCase("random_msgpack", _pack(v)))


def truncated(cls: type[Message], base: Message | None = None) -> st.SearchStrategy[FuzzCase]:
    data = m.encode(_base(cls, base))
    return st.integers(0, len(data) - 1).map(lambda n: FuzzCase("truncated", data[:n]))


def trailing(cls: type[Message], base: Message | None = None) -> st.SearchStrategy[FuzzCase]:
    data = m.encode(_base(cls, base))
    return st.binary(min_size=1, max_size=32).map(lambda b: FuzzCase("trailing", data + b))


_BAD_ARRAYS = [
    [0.1, 0.2, 0.3],
    "array",
    3,
    b"\x00" * 24,
    {"dtype": "<f8", "shape": [3]},
    {"dtype": "<c16", "shape": [1], "data": b"\x00" * 16},
    {"dtype": None, "shape": [1], "data": b"\x00" * 8},
    {"dtype": "<f8", "shape": "3", "data": b"\x00" * 24},
    {"dtype": "<f8", "shape": [1.5], "data": b"\x00" * 8},
    {"dtype": "<f8", "shape": [True, True, True], "data": b"\x00" * 8},
    {"dtype": "<f8", "shape": [3], "data": "not bytes"},
    {"dtype": "<f8", "shape": {"a": 1}, "data": b"\x00" * 8},
]


def _wrong_values(value: Any, none_ok: bool) -> st.SearchStrategy[Any]:
    """Values of another type than ``value``'s that pydantic's lax mode does not convert."""
    nested = [[1, 2], {"a": 1}]
    if _is_array(value):
        pool: list[Any] = list(_BAD_ARRAYS)
    elif isinstance(value, bool):
        pool = ["maybe", 0.5, 2, -1, *nested]
    elif isinstance(value, int):
        pool = ["abc", 1.5, float("nan"), *nested]
    elif isinstance(value, float):
        pool = ["abc", "", *nested]
    elif isinstance(value, str | bytes):
        pool = [123, 1.5, True, *nested]
    elif isinstance(value, list):
        pool = ["abc", 5, 1.5, True, {"a": 1}]
    elif isinstance(value, dict):
        pool = ["abc", 5, 1.5, True, [[1, 2]]]
    else:  # None: an absent optional submodel
        pool = ["abc", 5, 1.5, [1, 2]]
    if not none_ok and value is not None:
        pool.append(None)
    return st.sampled_from(pool)


def wrong_types(cls: type[Message], base: Message | None = None) -> st.SearchStrategy[FuzzCase]:
    body = valid_body(cls, base)
    names = sorted(k for k in body if k not in ("type", "schema"))

    @st.composite
    def build(draw: st.DrawFn) -> FuzzCase:
        name = draw(st.sampled_from(names))
        bad = draw(_wrong_values(body[name], _allows_none(cls, name)))
        return FuzzCase("wrong_type", _pack(_set(body, (name,), bad)))

    return build()


def missing_fields(
    cls: type[Message], base: Message | None = None
) -> st.SearchStrategy[FuzzCase] | None:
    body = valid_body(cls, base)
    required = [info.alias or name for name, info in cls.model_fields.items() if info.is_required()]
    if not required:
        return None

    def drop(name: str) -> FuzzCase:
        out = dict(body)
        del out[name]
        return FuzzCase("missing_field", _pack(out))

    return st.sampled_from(required).map(drop)


def extra_fields(cls: type[Message], base: Message | None = None) -> st.SearchStrategy[FuzzCase]:
    body = valid_body(cls, base)
    known = (
        set(body)
        | {info.alias or n for n, info in cls.model_fields.items()}
        | set(cls.model_fields)
    )
    keys = st.text(min_size=1, max_size=16).filter(lambda k: k not in known) | st.binary(
        min_size=1, max_size=8
    )
    return st.tuples(keys, _msgpack_values).map(
        lambda kv: FuzzCase("extra_field", _pack({**body, kv[0]: kv[1]}))
    )


def wrong_schemas(cls: type[Message], base: Message | None = None) -> st.SearchStrategy[FuzzCase]:
    body = valid_body(cls, base)
    absent = object()
    values = st.integers(-(2**63), 2**64 - 1).filter(
        lambda v: v != SCHEMA_VERSION
    ) | st.sampled_from(
        [str(SCHEMA_VERSION), float(SCHEMA_VERSION), True, None, [SCHEMA_VERSION], absent]
    )

    def build(v: Any) -> FuzzCase:
        out = dict(body)
        if v is absent:
            del out["schema"]
        else:
            out["schema"] = v
        return FuzzCase("wrong_schema", _pack(out))

    return values.map(build)


def wrong_type_tags(cls: type[Message], base: Message | None = None) -> st.SearchStrategy[FuzzCase]:
    body = valid_body(cls, base)
    absent = object()
    others = sorted(t for t in m.MESSAGE_TYPES if t != cls.TYPE)
    values = st.sampled_from(
        [*others, cls.TYPE.upper(), cls.TYPE.encode(), None, 1, [cls.TYPE], absent]
    ) | st.text(max_size=20).filter(lambda t: t != cls.TYPE)

    def build(v: Any) -> FuzzCase:
        out = dict(body)
        if v is absent:
            del out["type"]
        else:
            out["type"] = v
        return FuzzCase("wrong_type_tag", _pack(out))

    return values.map(build)


_NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf, -math.nan])


def non_finite(cls: type[Message], base: Message | None = None) -> st.SearchStrategy[FuzzCase]:
    """NaN or ±inf in one float of the body (anywhere), or in one element of a float array."""
    body = valid_body(cls, base)
    floats, arrays = _float_paths(body), _array_paths(body, float_only=True)

    @st.composite
    def build(draw: st.DrawFn) -> FuzzCase:
        bad = draw(_NON_FINITE)
        in_array = draw(st.booleans()) if arrays else False
        if in_array:
            path = draw(st.sampled_from(arrays))
            node: Any = body
            for p in path:
                node = node[p]
            size = 8 if node["dtype"] == "<f8" else 4
            n = len(node["data"]) // size
            i = draw(st.integers(0, n - 1))
            raw = struct.pack("<d" if size == 8 else "<f", bad)
            data = node["data"][: i * size] + raw + node["data"][(i + 1) * size :]
            return FuzzCase("non_finite", _pack(_set(body, (*path, "data"), data)))
        path = draw(st.sampled_from(floats))
        return FuzzCase("non_finite", _pack(_set(body, path, bad)))

    return build()


def huge_arrays(
    cls: type[Message], base: Message | None = None
) -> st.SearchStrategy[FuzzCase] | None:
    """An array that declares far more elements than allowed, or whose data does not fit its
    shape (too long, too short), or has a negative size."""
    body = valid_body(cls, base)
    arrays = _array_paths(body)
    if not arrays:
        return None

    @st.composite
    def build(draw: st.DrawFn) -> FuzzCase:
        path = draw(st.sampled_from(arrays))
        node: Any = body
        for p in path:
            node = node[p]
        shape, data = list(node["shape"]), node["data"]
        how = draw(st.sampled_from(["declared", "too_long", "too_short", "negative", "over"]))
        if how == "declared":  # 10**8 elements declared, a few bytes sent
            new = {**node, "shape": [HUGE_ELEMENTS, *shape[1:]] if shape else [HUGE_ELEMENTS]}
        elif how == "too_long":
            new = {**node, "data": data + draw(st.binary(min_size=1, max_size=64))}
        elif how == "too_short" and data:
            new = {**node, "data": data[: draw(st.integers(0, len(data) - 1))]}
        elif how == "negative":
            new = {**node, "shape": [-1, *shape[1:]] if shape else [-1]}
        else:  # just over the element limit, with all the data it claims
            n = MAX_ARRAY_ELEMENTS + 1
            new = {"dtype": "|b1", "shape": [n], "data": b"\x00" * n}
        return FuzzCase("huge_array", _pack(_set(body, path, new)))

    return build()


def oversized(cls: type[Message], base: Message | None = None) -> st.SearchStrategy[FuzzCase]:
    """A payload just over the size limit (its content is otherwise valid)."""
    data = _pack(valid_body(cls, base))
    pad = MAX_PAYLOAD_BYTES - len(data)
    # A few prebuilt ones: building 4 MiB for every example would dominate the run time.
    cases = [FuzzCase("oversized", data + b"\x00" * (pad + extra)) for extra in (1, 1000)]
    return st.sampled_from(cases)


def strategies_by_kind(
    cls: type[Message], base: Message | None = None
) -> dict[str, st.SearchStrategy[FuzzCase]]:
    """One strategy per mutation kind for ``cls``, each mutating ``base`` (a valid message of
    ``cls``; :func:`valid_message` without it) where the kind starts from a valid message."""
    out: dict[str, st.SearchStrategy[FuzzCase] | None] = {
        "random_bytes": random_bytes(),
        "random_msgpack": random_msgpack(),
        "truncated": truncated(cls, base),
        "trailing": trailing(cls, base),
        "wrong_type": wrong_types(cls, base),
        "missing_field": missing_fields(cls, base),
        "extra_field": extra_fields(cls, base),
        "wrong_schema": wrong_schemas(cls, base),
        "wrong_type_tag": wrong_type_tags(cls, base),
        "non_finite": non_finite(cls, base),
        "huge_array": huge_arrays(cls, base),
        "oversized": oversized(cls, base),
    }
    return {k: v for k, v in out.items() if v is not None}


def malformed_payloads(
    cls: type[Message], base: Message | None = None
) -> st.SearchStrategy[FuzzCase]:
    """Every kind of malformed payload for ``cls`` (mutations of ``base`` where a kind starts
    from a valid message); each must be rejected by ``decode``."""
    return st.one_of(*strategies_by_kind(cls, base).values())


def kinds(cls: type[Message], base: Message | None = None) -> set[str]:
    """The mutation kinds :func:`malformed_payloads` can produce for ``cls``."""
    return set(strategies_by_kind(cls, base))


def stamped_payloads(
    cls: type[Message], now: float, max_age_s: float, max_future_s: float = 0.5
) -> st.SearchStrategy[tuple[bytes, float]]:
    """Valid ``cls`` payloads with a stale (older than ``max_age_s``) or future (ahead by more
    than ``max_future_s``) stamp, as ``(payload, stamp)``: decoding accepts them, the caller
    rejects them by age (e.g. ``check_stamp(msg, now, max_age_s, max_future_s)``)."""
    body = valid_body(cls)
    stale = st.floats(0.0, max(0.0, now - max_age_s - 1e-3), allow_nan=False)
    future = st.floats(now + max_future_s + 1e-3, now + 1e9, allow_nan=False)
    stamps = future if now - max_age_s - 1e-3 < 0 else stale | future
    return stamps.map(lambda s: (_pack({**body, "stamp": s}), s))


def draw_payloads(strategy: st.SearchStrategy[Any], n: int) -> list[bytes]:
    """``n`` payloads drawn from ``strategy`` (of :class:`FuzzCase` or ``(payload, stamp)``), outside a test."""
    out: list[bytes] = []

    @settings(max_examples=n, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(case=strategy)
    def draw(case: Any) -> None:
        out.append(case.payload if hasattr(case, "payload") else case[0])

    draw()
    return out
