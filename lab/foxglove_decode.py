"""Decode Foxglove's protobuf messages with Google's protobuf runtime, from the schema the
message carries (a FileDescriptorSet), as Foxglove and the MCAP tools do: the tests and the
view's bench read what comanip logs through a peer decoder, not through comanip's own code."""

from __future__ import annotations

from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory


def message_class(name: str, descriptor_set: bytes) -> Any:
    fds = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def decode(name: str, descriptor_set: bytes, payload: bytes) -> dict[str, Any]:
    """The message as a dict (field names as in the .proto, defaults included)."""
    msg = message_class(name, descriptor_set).FromString(payload)
    return json_format.MessageToDict(
        msg, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
    )


def decode_sdk(obj: Any) -> dict[str, Any]:
    """A foxglove-sdk message object, encoded by the SDK and decoded here."""
    schema = obj.get_schema()
    return decode(schema.name, schema.data, obj.encode())
