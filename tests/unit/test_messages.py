"""Message codec: round trips, raw-byte arrays, and rejection of bad payloads."""

from __future__ import annotations

import logging

import msgpack
import numpy as np
import pytest

from bench.fuzz_payloads import valid_body, valid_message
from common.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    Command,
    GripperCommand,
    JointState,
    MessageError,
    Plan,
    RejectCounter,
    RobotState,
    Scan,
    TaskOp,
    TaskRequest,
    TaskSpec,
    _validate_fast,
    check_stamp,
    decode,
    decode_any,
    encode,
)


def make_plan(k: int = 4, s: int = 2) -> Plan:
    return Plan(
        robot_id="d1",
        plan_id=3,
        stamp=1.5,
        times=np.linspace(1.5, 3.5, k),
        base=np.ones((k, 3)),
        ee=np.zeros((k, 7)),
        sphere_centres=np.zeros((k, s, 3)),
        sphere_radii=np.full(s, 0.2),
        eta_s=2.0,
        progress=0.5,
    )


def test_round_trip_and_raw_arrays():
    plan = make_plan()
    payload = encode(plan)
    raw = msgpack.unpackb(payload)
    assert raw["type"] == "plan" and raw["schema"] == SCHEMA_VERSION
    assert isinstance(raw["times"]["data"], bytes) and raw["times"]["dtype"] == "<f8"
    back = decode(Plan, payload)
    np.testing.assert_array_equal(back.times, plan.times)
    assert back.sphere_centres.shape == (4, 2, 3)
    assert isinstance(decode_any(payload), Plan)


def test_scan_points_are_float32():
    scan = Scan(robot_id="d3", stamp=2.0, points=np.random.default_rng(0).normal(size=(100, 3)))
    back = decode(Scan, encode(scan))
    assert back.points.dtype == np.float32 and back.points.shape == (100, 3)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xc1garbage", "not_msgpack"),
        (msgpack.packb([1, 2, 3]), "not_a_map"),
        (msgpack.packb({"type": "plan", "schema": SCHEMA_VERSION}), "wrong_type"),
        (msgpack.packb({"type": "command", "schema": 99, "robot_id": "d1"}), "wrong_schema"),
        (
            msgpack.packb(
                {
                    "type": "command",
                    "schema": SCHEMA_VERSION,
                    "robot_id": "d1",
                    "base_twist": [1, 2, 3],
                }
            ),
            "invalid",
        ),
        (
            msgpack.packb(
                {
                    "type": "command",
                    "schema": SCHEMA_VERSION,
                    "robot_id": "../x",
                    "base_twist": {"dtype": "<f8", "shape": [3], "data": bytes(24)},
                }
            ),
            "invalid",
        ),
        (
            msgpack.packb(
                {
                    "type": "command",
                    "schema": SCHEMA_VERSION,
                    "robot_id": "d1",
                    "base_twist": {
                        "dtype": "<f8",
                        "shape": [3],
                        "data": np.array([0, np.inf, 0]).tobytes(),
                    },
                }
            ),
            "invalid",
        ),
        (
            msgpack.packb(
                {
                    "type": "command",
                    "schema": SCHEMA_VERSION,
                    "robot_id": "d1",
                    "stamp": float("nan"),
                    "base_twist": {"dtype": "<f8", "shape": [3], "data": bytes(24)},
                }
            ),
            "invalid",
        ),
        (
            msgpack.packb(
                {
                    "type": "command",
                    "schema": SCHEMA_VERSION,
                    "robot_id": "d1",
                    "base_twist": {"dtype": "<f8", "shape": [10**9], "data": b""},
                }
            ),
            "invalid",
        ),
        (
            msgpack.packb(
                {
                    "type": "command",
                    "schema": SCHEMA_VERSION,
                    "robot_id": "d1",
                    "base_twist": {"dtype": "<f8", "shape": [5], "data": bytes(40)},
                }
            ),
            "invalid",
        ),
    ],
)
def test_bad_payloads_are_rejected_with_a_reason(payload, reason):
    with pytest.raises(MessageError) as info:
        decode(Command, payload)
    assert info.value.reason == reason


def test_truncated_and_oversized():
    payload = encode(make_plan(50, 10))
    for cut in (1, len(payload) // 3, len(payload) - 1):
        with pytest.raises(MessageError):
            decode(Plan, payload[:cut])
    with pytest.raises(MessageError) as info:
        decode(Plan, payload, max_bytes=100)
    assert info.value.reason == "too_large"


def test_inconsistent_plan_shapes():
    with pytest.raises(ValueError, match="sphere_centres"):
        Plan(
            robot_id="d1",
            plan_id=0,
            times=np.arange(3.0),
            base=np.zeros((3, 3)),
            ee=np.zeros((0, 7)),
            sphere_centres=np.zeros((2, 1, 3)),
            sphere_radii=np.ones(1),
        )


def test_stamps():
    cmd = Command(robot_id="d1", stamp=10.0, base_twist=np.zeros(3), gripper=GripperCommand())
    check_stamp(cmd, now=10.1, max_age_s=0.25)
    with pytest.raises(MessageError, match="older"):
        check_stamp(cmd, now=11.0, max_age_s=0.25)
    with pytest.raises(MessageError, match="ahead"):
        check_stamp(cmd, now=5.0, max_age_s=0.25)


def _idle_arm_state(**fields: object) -> RobotState:
    body: dict[str, object] = dict(
        robot_id="d1", variant="arm", mode="idle", q=np.zeros(9), dq=np.zeros(9)
    )
    body["base_twist"] = np.zeros(3)
    return RobotState(**{**body, **fields})


def test_reject_counter_counts_and_logs(caplog):
    counter = RejectCounter(logging.getLogger("test"), log_first=2, log_every=10)
    with caplog.at_level(logging.WARNING):
        for _ in range(12):
            assert counter.decode(RobotState, "k/state", b"junk") is None
    assert counter.total == 12 and counter.by_reason() == {"not_msgpack": 12}
    assert len([r for r in caplog.records if "k/state" in r.getMessage()]) == 3  # 1st, 2nd, 10th
    good = _idle_arm_state()
    assert counter.decode(RobotState, "k/state", encode(good)) is not None
    assert counter.accepted == 1


@pytest.mark.parametrize("cls", [Plan, RobotState, JointState, Command], ids=lambda c: c.TYPE)
def test_fast_path_builds_what_the_full_validation_builds(cls) -> None:
    body = valid_body(cls)
    body.pop("type")
    fast = _validate_fast(cls, dict(body))
    assert fast is not None, "the canonical wire form takes the fast path"
    full = cls.model_validate(body, context={"wire": True})
    assert type(fast) is cls and encode(fast) == encode(full)
    for name, value in full.__dict__.items():
        if isinstance(value, np.ndarray):
            got = getattr(fast, name)
            assert got.dtype == value.dtype and got.flags.writeable and got.flags.c_contiguous
            np.testing.assert_array_equal(got, value)


def test_non_canonical_forms_leave_the_fast_path_and_decide_as_before() -> None:
    body = valid_body(Plan)
    body["stamp"] = 2  # an int where a float belongs: pydantic accepts it
    back = decode(Plan, msgpack.packb(body, use_bin_type=True))
    assert back.stamp == 2.0
    body = valid_body(Plan)
    body["eta_s"] = float("nan")
    with pytest.raises(MessageError):
        decode(Plan, msgpack.packb(body, use_bin_type=True))
    body = valid_body(Plan)
    body["times"] = dict(body["times"], shape=[body["times"]["shape"][0], 1])
    with pytest.raises(MessageError):
        decode(Plan, msgpack.packb(body, use_bin_type=True))


@pytest.mark.parametrize(
    "cls", sorted(MESSAGE_TYPES.values(), key=lambda c: c.TYPE), ids=lambda c: c.TYPE
)
def test_encode_writes_what_model_dump_writes(cls) -> None:
    msg = valid_message(cls)
    body = msg.model_dump(by_alias=True)
    body["type"] = msg.TYPE
    assert encode(msg) == msgpack.packb(body, use_bin_type=True)


def test_construct_trusted_builds_what_model_construct_builds() -> None:
    from common.messages import construct_trusted

    msg = valid_message(JointState)
    values = dict(msg.__dict__)
    fast = construct_trusted(JointState, **values)
    assert type(fast) is JointState and encode(fast) == encode(msg)
    assert fast.model_fields_set == JointState.model_construct(**values).model_fields_set
    partial = {k: v for k, v in values.items() if k != "gripper_effort"}
    assert (
        construct_trusted(JointState, **partial).gripper_effort == 0.0
    )  # model_construct's default


def test_fast_path_knows_every_field_of_its_types() -> None:
    from common.messages import _FAST_FIELDS

    for cls, (fields, required) in _FAST_FIELDS.items():
        wire = {info.alias or name: name for name, info in cls.model_fields.items()}
        assert {k: v[0] for k, v in fields.items()} == wire, f"{cls.__name__}: add new fields"
        assert required == {k for k, info in cls.model_fields.items() if info.is_required()}


def test_a_robot_state_load_of_the_wrong_shape_is_refused() -> None:
    assert _idle_arm_state(ee_load_n=np.array([0.0, 1.0, -5.0])).ee_load_n.shape == (3,)
    assert _idle_arm_state().ee_load_n.shape == (0,)
    with pytest.raises(ValueError, match=r"ee_load_n has shape \(2,\)"):
        _idle_arm_state(ee_load_n=np.zeros(2))
    # On the wire too: a four-vector (taken from a q of four) is refused by name.
    four = msgpack.unpackb(encode(_idle_arm_state(q=np.zeros(4))))["q"]
    wire = msgpack.unpackb(encode(_idle_arm_state()))
    wire["ee_load_n"] = four
    with pytest.raises(MessageError, match="ee_load_n"):
        decode(RobotState, msgpack.packb(wire, use_bin_type=True))


def test_a_command_decodes_alike_on_either_path_with_or_without_a_gripper() -> None:
    from common.messages import _FAST_FIELDS

    for gripper in (None, GripperCommand(mode="position", value=0.3)):
        cmd = Command(robot_id="d1", stamp=1.0, base_twist=np.zeros(3), gripper=gripper)
        body = msgpack.unpackb(encode(cmd))
        body.pop("type")
        fast = _validate_fast(Command, dict(body))
        assert fast is not None and encode(fast) == encode(cmd)
        assert encode(Command.model_validate(body, context={"wire": True})) == encode(cmd)
    assert Command in _FAST_FIELDS
    wire = msgpack.unpackb(encode(valid_message(Command)))
    for bad in ({"mode": "squeeze", "value": 0.5}, {"mode": "force", "value": float("inf")}):
        with pytest.raises(MessageError, match="gripper"):
            decode(Command, msgpack.packb({**wire, "gripper": bad}, use_bin_type=True))
    with pytest.raises(MessageError, match="arm_mode"):
        decode(Command, msgpack.packb({**wire, "arm_mode": "torque"}, use_bin_type=True))


def test_a_task_carries_its_declared_mass_and_refuses_an_impossible_one() -> None:
    spec = TaskSpec(goal=np.array([1.0, 0.5, 0.0]), strategy="two-finger", mass_kg=1.3)
    got = decode(TaskRequest, encode(TaskRequest(op=TaskOp.SUBMIT, task=spec, stamp=1.0)))
    assert got.task is not None and got.task.mass_kg == 1.3
    assert spec.as_json()["mass_kg"] == 1.3
    assert "mass_kg" not in TaskSpec(goal=np.zeros(3)).as_json()  # unknown: not stored
    for bad in (0.0, -1.0, 250.0):
        body = valid_body(TaskRequest, TaskRequest(op=TaskOp.SUBMIT, task=spec))
        body["task"]["mass_kg"] = bad
        with pytest.raises(MessageError, match="mass_kg"):
            decode(TaskRequest, msgpack.packb(body))
