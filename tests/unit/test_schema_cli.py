"""``comanip schema``: the JSON Schema of every message, and docs/wire.md listing every field."""

from __future__ import annotations

import inspect
import json
import re
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from comanip.cli import main
from comanip.schema import all_schemas, summary
from common.keys import Keys
from common.messages import MESSAGE_TYPES, SCHEMA_VERSION, Plan, decode_any, encode

WIRE_MD = Path(__file__).resolve().parents[2] / "docs" / "wire.md"


def _schema_json(capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    assert main(["schema", "--json"]) == 0
    out: dict[str, Any] = json.loads(capsys.readouterr().out)
    return out


def test_schema_json_is_valid_json_and_covers_every_message_type(
    capsys: pytest.CaptureFixture[str],
) -> None:
    schemas = _schema_json(capsys)
    assert set(schemas) == set(MESSAGE_TYPES)
    for tag, cls in MESSAGE_TYPES.items():
        s = schemas[tag]
        assert s["title"] == cls.__name__
        assert s["properties"]["type"]["const"] == tag
        assert s["properties"]["schema"]["const"] == SCHEMA_VERSION
        assert {"type", "schema"} <= set(s["required"])
        wire_keys = {f.alias or name for name, f in cls.model_fields.items()} | {"type"}
        assert set(s["properties"]) == wire_keys, tag
        assert s["additionalProperties"] is False


def test_arrays_render_as_dtype_shape_data_maps(capsys: pytest.CaptureFixture[str]) -> None:
    plan = _schema_json(capsys)["plan"]["properties"]
    centres = plan["sphere_centres"]
    assert centres["x-comanip-array"] == {"dtype": "<f8", "ndim": 3, "max_elements": 200_000}
    assert centres["required"] == ["dtype", "shape", "data"]
    assert centres["properties"]["shape"]["minItems"] == 3
    assert centres["properties"]["data"]["format"] == "binary"
    scan = all_schemas()["scan"]["properties"]["points"]
    assert scan["properties"]["dtype"]["const"] == "<f4"
    bid = all_schemas()["bid_reply"]["properties"]["feasible"]
    assert bid["properties"]["dtype"]["const"] == "|b1"


def test_enums_render_as_string_enums() -> None:
    state = all_schemas()["robot_state"]
    assert state["$defs"]["RobotMode"]["enum"] == ["idle", "moving", "holding", "stopped", "fault"]
    assert state["$defs"]["Variant"]["type"] == "string"
    assert "GoalKind" in all_schemas()["goal"]["$defs"]
    assert "EventKind" in all_schemas()["task_event"]["$defs"]
    assert "TaskStatus" in all_schemas()["task_reply"]["$defs"]


def test_an_encoded_message_has_exactly_the_schema_keys() -> None:
    """What ``encode`` writes is what the schema lists (the array map included)."""
    plan = Plan(
        robot_id="d1",
        plan_id=3,
        times=np.array([0.0, 0.1]),
        base=np.zeros((2, 3)),
        ee=np.zeros((2, 7)),
        sphere_centres=np.zeros((2, 1, 3)),
        sphere_radii=np.array([0.1]),
    )
    body = msgpack.unpackb(encode(plan), raw=False)
    props = all_schemas()["plan"]["properties"]
    assert set(body) == set(props)
    assert set(body["sphere_centres"]) == set(props["sphere_centres"]["properties"])
    back = decode_any(encode(plan))
    assert isinstance(back, Plan)
    assert back.plan_id == 3


def test_summary_names_every_message_type() -> None:
    text = summary(all_schemas())
    for tag in MESSAGE_TYPES:
        assert re.search(rf"^{tag}  \(", text, re.MULTILINE), tag


def _sections(text: str) -> dict[str, str]:
    """Heading line -> body, for every ``###`` heading of docs/wire.md."""
    parts = re.split(r"^### (.*)$", text, flags=re.MULTILINE)
    return {parts[i]: parts[i + 1] for i in range(1, len(parts) - 1, 2)}


def _section_for(sections: dict[str, str], name: str) -> str:
    found = [body for heading, body in sections.items() if heading.startswith(f"`{name}`")]
    assert found, f"docs/wire.md has no '### `{name}` ...' section"
    return found[0]


def test_wire_md_lists_every_message_type_and_every_field() -> None:
    sections = _sections(WIRE_MD.read_text())
    missing: list[str] = []
    nested: dict[str, dict[str, Any]] = {}
    for tag, schema in all_schemas().items():
        body = _section_for(sections, tag)
        for key in schema["properties"]:
            if key not in ("type", "schema", "stamp") and f"`{key}`" not in body:
                missing.append(f"{tag}.{key}")
        for name, sub in schema.get("$defs", {}).items():
            if "properties" in sub:
                nested[name] = sub
    for name, sub in nested.items():
        body = _section_for(sections, name)
        missing.extend(f"{name}.{key}" for key in sub["properties"] if f"`{key}`" not in body)
    assert not missing, f"docs/wire.md does not list these fields: {missing}"


def test_wire_md_lists_the_envelope_and_every_enum_value() -> None:
    text = WIRE_MD.read_text()
    for key in ("type", "schema", "stamp"):
        assert f"`{key}`" in text
    missing: list[str] = []
    for schema in all_schemas().values():
        for name, sub in schema.get("$defs", {}).items():
            missing.extend(f"{name}.{v}" for v in sub.get("enum", []) if f"`{v}`" not in text)
    assert not missing, f"docs/wire.md does not list these enum values: {missing}"


def test_wire_md_lists_every_key() -> None:
    """Every key ``common.keys.Keys`` builds (wildcards and helpers aside) is in docs/wire.md."""
    text = WIRE_MD.read_text()
    keys = Keys("default")
    helpers = {"fleet", "root", "robot", "sim_robot", "all_robots", "all_task_events"}
    missing: list[str] = []
    for name, member in inspect.getmembers(Keys):
        if name.startswith("_") or name in helpers or name == "robot_id_of":
            continue
        if isinstance(member, property):
            key = getattr(keys, name)
        elif name.startswith("task_"):
            key = getattr(keys, name)("TASKID")
        else:
            key = getattr(keys, name)("ROBOTID")
        rel = key.removeprefix(f"{keys.root}/").replace("ROBOTID", "<id>")
        rel = rel.replace("TASKID", "<task_id>")
        if f"`{rel}`" not in text:
            missing.append(f"{name}: {rel}")
    assert not missing, f"docs/wire.md does not list these keys: {missing}"
