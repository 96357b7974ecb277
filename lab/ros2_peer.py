"""A ROS 2 peer for tests and benchmarks: zenoh-ros2-sdk, an rmw_zenoh implementation of its own
(its keys, tokens, type hashes and CDR types are its code, not comanip's), connected to a
loopback router as a Zenoh peer.

zenoh-ros2-sdk reads ``.msg`` definitions from a local directory (and otherwise clones them
from git, which these machines cannot reach): :func:`write_definitions` writes them there from
rosbags' Jazzy type store, the types as text, from which the SDK builds its own classes and
computes its own RIHS01 hashes.
"""

from __future__ import annotations

import os
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from comanip.ros2_wire import TypeStore


def write_definitions(types: TypeStore, ros_types: list[str], root: Path) -> Path:
    """``<root>/<pkg>/msg/<Name>.msg`` for each type and every type it uses."""
    for name, text in types.definitions(ros_types).items():
        pkg, _, msg = name.split("/")
        path = root / pkg / "msg" / f"{msg}.msg"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


class Ros2Peer:
    """zenoh-ros2-sdk's session (one per process) on ``tcp/127.0.0.1:<port>``, its subscribers
    and publishers, and what they received."""

    def __init__(
        self, port: int, messages_dir: Path, config_file: Path | None = None, endpoint: str = ""
    ) -> None:
        """``config_file``: a Zenoh config for the SDK's session (an identity's of a secure
        fleet, ``comanip security init``), connected to ``endpoint`` (e.g. ``tls/127.0.0.1:N``)
        instead of ``tcp/127.0.0.1:<port>``."""
        from zenoh_ros2_sdk import message_registry
        from zenoh_ros2_sdk.session import (
            ZENOH_SESSION_CONFIG_URI_ENV,
            ZenohSession,
        )

        # The SDK keeps one registry and one session per process: point both at ours.
        message_registry._registry = None
        message_registry.get_registry(str(messages_dir))
        if ZenohSession._instance is not None:
            ZenohSession._instance.close()
            ZenohSession._instance = None
        self.port = port
        # The SDK reads its config file and overrides from the environment, once, here.
        env = {}
        if config_file is not None:
            env[ZENOH_SESSION_CONFIG_URI_ENV] = str(config_file)
        if endpoint:
            env["ZENOH_CONFIG_OVERRIDE"] = f'connect/endpoints=["{endpoint}"]'
        saved = {k: os.environ.get(k) for k in env}
        os.environ.update(env)
        try:
            self.sdk = ZenohSession.get_instance("127.0.0.1", port)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        self.received: dict[str, list[tuple[float, Any]]] = defaultdict(list)
        self.cond = threading.Condition()
        self._endpoints: list[Any] = []

    def subscribe(
        self,
        topic: str,
        ros_type: str,
        on_message: Callable[[Any], None] | None = None,
        qos: str | None = None,
    ) -> None:
        """``qos``: the subscription's QoS chunk (e.g. ``:1:,1:,:,:,,``, transient local: the SDK
        then asks the publishers' caches for their history, as rmw_zenoh does)."""
        from zenoh_ros2_sdk import ROS2Subscriber

        def callback(msg: Any) -> None:
            t = time.monotonic()
            if on_message is not None:
                on_message(msg)
            with self.cond:
                lst = self.received[topic]
                lst.append((t, msg))
                if len(lst) > 2000:
                    del lst[:500]
                self.cond.notify_all()

        self._endpoints.append(
            ROS2Subscriber(
                topic=topic,
                msg_type=ros_type,
                callback=callback,
                router_port=self.port,
                node_name=f"peer_sub_{len(self._endpoints)}",
                qos=qos,
            )
        )

    def publisher(self, topic: str, ros_type: str) -> Any:
        from zenoh_ros2_sdk import ROS2Publisher

        pub = ROS2Publisher(
            topic=topic,
            msg_type=ros_type,
            router_port=self.port,
            node_name=f"peer_pub_{len(self._endpoints)}",
        )
        self._endpoints.append(pub)
        return pub

    def message_class(self, ros_type: str) -> Any:
        """The SDK's own class of ``ros_type`` (built from the ``.msg`` text)."""
        from zenoh_ros2_sdk.message_registry import get_registry

        return get_registry().get_message_class(ros_type)

    def wait(self, topic: str, n: int, timeout_s: float) -> list[tuple[float, Any]]:
        """At least ``n`` messages on ``topic`` (AssertionError after ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while len(self.received[topic]) < n:
                left = deadline - time.monotonic()
                assert left > 0, (
                    f"{len(self.received[topic])} of {n} messages on {topic} in {timeout_s} s"
                )
                self.cond.wait(min(left, 0.2))
            return list(self.received[topic])

    def topics(self, domain_id: int = 0) -> dict[str, list[str]]:
        """``ros2 topic list -t`` as the SDK's discovery sees it."""
        from zenoh_ros2_sdk.discovery import get_topic_names_and_types

        return dict(get_topic_names_and_types(domain_id, router_port=self.port, timeout=1.0))

    def topic_info(self, topic: str, domain_id: int = 0) -> Any:
        """``ros2 topic info -v``: publishers and subscriptions with their QoS."""
        from zenoh_ros2_sdk.discovery import get_topic_info

        return get_topic_info(topic, domain_id, router_port=self.port, timeout=1.0, verbose=True)

    def tokens(self, domain_id: int = 0) -> list[str]:
        """Every liveliness token of the ROS graph (what ``ros2 node list`` reads)."""
        return sorted(
            str(r.ok.key_expr)
            for r in self.sdk.liveliness.get(f"@ros2_lv/{domain_id}/**", timeout=1.0)
            if r.ok is not None
        )

    def close(self) -> None:
        for ep in self._endpoints:
            ep.close()
        self._endpoints.clear()
        self.sdk.close()
