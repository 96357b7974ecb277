"""``comanip schema``: the JSON Schema of every wire message, from the pydantic models.

``comanip schema --json`` prints one JSON object, ``{type tag: JSON Schema}``, for every entry
of :data:`common.messages.MESSAGE_TYPES`; without ``--json`` it prints a readable summary. The
schemas describe the wire form a receiver accepts (``docs/wire.md`` is the prose beside them):

* every message map carries ``type`` (its tag, a constant) and ``schema``
  (:data:`common.messages.SCHEMA_VERSION`, a constant); both are required;
* an array field is a map ``{dtype, shape, data}``: ``dtype`` the field's dtype string, ``shape``
  a list of ``ndim`` non-negative ints, ``data`` the raw little-endian bytes (msgpack bin); the
  keyword ``x-comanip-array`` gives dtype, ndim (null: any) and the element limit;
* enums (robot mode, goal kind, task op, ...) are string enums;
* ``format: binary`` marks a msgpack bin field. No number may be NaN or inf, which JSON Schema
  cannot say; ``docs/wire.md`` lists that and the other checks the models make.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import typing
from typing import Any

import numpy as np
from pydantic import BaseModel, BeforeValidator

from common.messages import MESSAGE_TYPES, SCHEMA_VERSION, Message

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

#: dtype strings on the wire, by numpy dtype.
_WIRE_DTYPES = {
    np.dtype(np.float64): "<f8",
    np.dtype(np.float32): "<f4",
    np.dtype(np.int32): "<i4",
    np.dtype(np.int64): "<i8",
    np.dtype(np.bool_): "|b1",
}


def _array_spec(field: Any) -> dict[str, Any] | None:
    """dtype, ndim and element limit of an array field (from its validator), or None."""
    for meta in field.metadata:
        if isinstance(meta, BeforeValidator):
            nonlocals = inspect.getclosurevars(meta.func).nonlocals
            target = nonlocals.get("target")
            if isinstance(target, np.dtype) and target in _WIRE_DTYPES:
                return {
                    "dtype": _WIRE_DTYPES[target],
                    "ndim": nonlocals.get("ndim"),
                    "max_elements": nonlocals.get("max_elements"),
                }
    return None


def _array_schema(spec: dict[str, Any], old: dict[str, Any]) -> dict[str, Any]:
    ndim = spec["ndim"]
    rank = "any rank" if ndim is None else f"{ndim}-D"
    shape: dict[str, Any] = {"type": "array", "items": {"type": "integer", "minimum": 0}}
    if ndim is not None:
        shape["minItems"] = shape["maxItems"] = ndim
    out: dict[str, Any] = {
        "title": old.get("title", ""),
        "description": f"array {spec['dtype']}, {rank}, at most {spec['max_elements']} elements: "
        "raw little-endian bytes in C order",
        "type": "object",
        "properties": {
            "dtype": {"const": spec["dtype"], "type": "string"},
            "shape": shape,
            "data": {
                "type": "string",
                "format": "binary",
                "description": "prod(shape) * itemsize bytes (msgpack bin)",
            },
        },
        "required": ["dtype", "shape", "data"],
        "additionalProperties": False,
        "x-comanip-array": spec,
    }
    return out


def _models(cls: type[BaseModel]) -> list[type[BaseModel]]:
    """``cls`` and every model nested in its fields, each once."""
    seen: list[type[BaseModel]] = []

    def visit(tp: Any) -> None:
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            if tp in seen:
                return
            seen.append(tp)
            for f in tp.model_fields.values():
                visit(f.annotation)
            return
        for arg in typing.get_args(tp):
            visit(arg)

    visit(cls)
    return seen


def wire_schema(cls: type[Message]) -> dict[str, Any]:
    """The JSON Schema of ``cls`` as it travels: its fields, ``type`` and ``schema``."""
    schema = cls.model_json_schema(by_alias=True, mode="validation")
    defs = schema.get("$defs", {})
    for model in _models(cls):
        node = schema if model is cls else defs.get(model.__name__)
        if node is None:
            continue
        props = node.get("properties", {})
        for name, field in model.model_fields.items():
            key = field.alias or name
            spec = _array_spec(field)
            if spec is not None and key in props:
                props[key] = _array_schema(spec, props[key])
    tag_and_version = {
        "type": {
            "const": cls.TYPE,
            "type": "string",
            "title": "Type",
            "description": "message type tag",
        },
        "schema": {
            "const": SCHEMA_VERSION,
            "type": "integer",
            "title": "Schema",
            "description": "schema version; a receiver rejects any other",
        },
    }
    schema["properties"] = {**tag_and_version, **schema["properties"], **tag_and_version}
    schema["required"] = ["type", "schema", *schema.get("required", [])]
    return {"$schema": JSON_SCHEMA_DIALECT, **schema}


def all_schemas() -> dict[str, dict[str, Any]]:
    """``{type tag: JSON Schema}`` for every registered message type."""
    return {tag: wire_schema(cls) for tag, cls in MESSAGE_TYPES.items()}


def _describe(prop: dict[str, Any], defs: dict[str, Any]) -> str:
    """A one-line type of a property schema: ``number >= 0``, ``array <f8 2-D``, ``RobotMode``."""
    if not isinstance(prop, dict) or not prop:
        return "any"
    if "$ref" in prop:
        name = prop["$ref"].rsplit("/", 1)[-1]
        target = defs.get(name, {})
        if "enum" in target:
            return f"{name} ({'|'.join(str(v) for v in target['enum'])})"
        return name
    if "x-comanip-array" in prop:
        spec = prop["x-comanip-array"]
        rank = "any rank" if spec["ndim"] is None else f"{spec['ndim']}-D"
        return f"array {spec['dtype']} {rank}"
    if "anyOf" in prop:
        return " | ".join(_describe(p, defs) for p in prop["anyOf"])
    if "const" in prop:
        return f"= {json.dumps(prop['const'])}"
    if "enum" in prop:
        return "|".join(str(v) for v in prop["enum"])
    kind = str(prop.get("type", "any"))
    if kind == "array":
        kind = f"list[{_describe(prop.get('items', {}), defs)}]"
    elif kind == "object" and "additionalProperties" in prop:
        kind = f"map[str, {_describe(prop['additionalProperties'], defs)}]"
    elif kind == "object" and "patternProperties" in prop:
        (value,) = prop["patternProperties"].values()
        kind = f"map[id, {_describe(value, defs)}]"
    elif kind == "string" and prop.get("format") == "binary":
        kind = "bytes"
    bounds = [
        f"{op} {prop[k]}"
        for k, op in (
            ("minimum", ">="),
            ("exclusiveMinimum", ">"),
            ("maximum", "<="),
            ("exclusiveMaximum", "<"),
        )
        if k in prop
    ]
    for k, what in (("maxLength", "chars"), ("maxItems", "items"), ("maxProperties", "entries")):
        if k in prop:
            bounds.append(f"<= {prop[k]} {what}")
    if "pattern" in prop:
        bounds.append("id")
    return " ".join([kind, *bounds])


def _summary_lines(node: dict[str, Any], defs: dict[str, Any], indent: str) -> list[str]:
    required = set(node.get("required", []))
    props = node.get("properties", {})
    width = max((len(k) for k in props), default=0)
    lines = []
    for key, prop in props.items():
        if key in required:
            note = "required"
        elif "default" in prop:
            note = f"default {json.dumps(prop['default'])}"
        else:
            note = "optional"
        lines.append(f"{indent}{key:<{width}}  {_describe(prop, defs)}  [{note}]")
    return lines


def summary(schemas: dict[str, dict[str, Any]]) -> str:
    """The schemas as text: per message its tag, model, fields, types and defaults."""
    out = [
        f"comanip wire messages, schema {SCHEMA_VERSION} (msgpack maps; `--json` for JSON Schema;"
        " docs/wire.md for units and keys)",
    ]
    for tag, schema in schemas.items():
        defs = schema.get("$defs", {})
        out.append("")
        out.append(f"{tag}  ({schema.get('title', '')})")
        out.extend(_summary_lines(schema, defs, "  "))
        for name, sub in defs.items():
            if "properties" in sub:
                out.append(f"  {name}:")
                out.extend(_summary_lines(sub, defs, "    "))
    return "\n".join(out)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "schema",
        help="print the wire messages' schemas (JSON Schema with --json)",
        description="Print every wire message's schema, from the pydantic models in "
        "common/messages.py: {type tag: JSON Schema} with --json, else a summary.",
    )
    p.add_argument("--json", action="store_true", help="print {type tag: JSON Schema} as JSON")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    schemas = all_schemas()
    if args.json:
        json.dump(schemas, sys.stdout, indent=2, sort_keys=False)
        sys.stdout.write("\n")
    else:
        print(summary(schemas))
    return 0
