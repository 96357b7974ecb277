"""A client of the Foxglove WebSocket protocol (foxglove/ws-protocol, docs/spec.md) for the tests
and ``comanip bench view``: it subscribes by channel id, decodes the binary message frames
(protobuf with Google's runtime, JSON with the standard library) and calls services."""

from __future__ import annotations

import base64
import json
import struct
import threading
import time
from collections import defaultdict
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from lab.foxglove_decode import message_class

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
OP_MESSAGE_DATA, OP_TIME, OP_SERVICE_RESPONSE = 0x01, 0x02, 0x03
OP_CLIENT_SERVICE_CALL = 0x02


class FoxgloveClient:
    def __init__(self, url: str, timeout_s: float = 10.0) -> None:
        # Straight to the server (never an environment's proxy); entered as its context manager.
        self.ws = connect(
            url,
            subprotocols=SUBPROTOCOLS,  # type: ignore[arg-type]
            open_timeout=timeout_s,
            proxy=None,
        ).__enter__()
        self.cond = threading.Condition()
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, dict[str, Any]] = {}  # channel id -> advertisement
        self.services: dict[str, dict[str, Any]] = {}  # name -> advertisement
        self.messages: dict[str, list[tuple[int, Any]]] = defaultdict(list)  # topic -> (ns, msg)
        self.time_ns: int | None = None
        self.replies: dict[int, tuple[bool, Any]] = {}  # call id -> (ok, payload or message)
        self._subs: dict[int, int] = {}  # subscription id -> channel id
        self._decoders: dict[int, Any] = {}
        self._next = 1
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def close(self) -> None:
        self.ws.close()
        self._reader.join(5.0)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- reading ------------------------------------------------------------------------
    def _read(self) -> None:
        try:
            for frame in self.ws:
                if isinstance(frame, str):
                    self._on_json(json.loads(frame))
                else:
                    self._on_binary(frame)
        except ConnectionClosed:
            pass

    def _on_json(self, msg: dict[str, Any]) -> None:
        with self.cond:
            op = msg["op"]
            if op == "serverInfo":
                self.server_info = msg
            elif op == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
            elif op == "unadvertise":
                for cid in msg["channelIds"]:
                    self.channels.pop(cid, None)
            elif op == "advertiseServices":
                for s in msg["services"]:
                    self.services[s["name"]] = s
            elif op == "serviceCallFailure":
                self.replies[msg["callId"]] = (False, msg["message"])
            self.cond.notify_all()

    def _decode(self, channel_id: int, payload: bytes) -> Any:
        ch = self.channels[channel_id]
        if ch["encoding"] == "json":
            return json.loads(payload)
        if ch["encoding"] == "protobuf":
            cls = self._decoders.get(channel_id)
            if cls is None:
                schema = base64.b64decode(ch["schema"])
                cls = self._decoders[channel_id] = message_class(ch["schemaName"], schema)
            from google.protobuf import json_format

            return json_format.MessageToDict(
                cls.FromString(payload), preserving_proto_field_name=True
            )
        raise AssertionError(f"channel {ch['topic']}: unexpected encoding {ch['encoding']}")

    def _on_binary(self, frame: bytes) -> None:
        op = frame[0]
        with self.cond:
            if op == OP_MESSAGE_DATA:
                sub_id, log_ns = struct.unpack_from("<IQ", frame, 1)
                cid = self._subs.get(sub_id)
                if cid is not None and cid in self.channels:
                    topic = self.channels[cid]["topic"]
                    self.messages[topic].append((log_ns, self._decode(cid, frame[13:])))
            elif op == OP_TIME:
                (self.time_ns,) = struct.unpack_from("<Q", frame, 1)
            elif op == OP_SERVICE_RESPONSE:
                _sid, call_id, n = struct.unpack_from("<III", frame, 1)
                self.replies[call_id] = (True, frame[13 + n :])
            self.cond.notify_all()

    # --- asking -------------------------------------------------------------------------
    def wait(self, pred: Any, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not pred():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"{what} within {timeout_s} s")
                self.cond.wait(min(left, 0.2))

    def topics(self) -> dict[str, int]:
        with self.cond:
            return {ch["topic"]: cid for cid, ch in self.channels.items()}

    def subscribe(self, *topics: str, timeout_s: float = 10.0) -> None:
        self.wait(lambda: set(topics) <= set(self.topics()), timeout_s, f"channels {topics}")
        subs = []
        with self.cond:
            for topic in topics:
                cid = self.topics()[topic]
                sid = self._next
                self._next += 1
                self._subs[sid] = cid
                subs.append({"id": sid, "channelId": cid})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def received(self, topic: str) -> list[tuple[int, Any]]:
        with self.cond:
            return list(self.messages.get(topic, []))

    def call(
        self, service: str, request: dict[str, Any], timeout_s: float = 30.0
    ) -> tuple[bool, Any]:
        """(True, the JSON reply) or (False, the failure's message)."""
        self.wait(lambda: service in self.services, 10.0, f"service {service}")
        with self.cond:
            call_id = self._next
            self._next += 1
            sid = self.services[service]["id"]
        enc = b"json"
        frame = struct.pack("<BIII", OP_CLIENT_SERVICE_CALL, sid, call_id, len(enc))
        self.ws.send(frame + enc + json.dumps(request).encode())
        self.wait(lambda: call_id in self.replies, timeout_s, f"a reply to {service}")
        ok, body = self.replies[call_id]
        return (ok, json.loads(body)) if ok else (ok, body)
