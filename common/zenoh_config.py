"""The one helper that adds Zenoh's flags to a command and builds the ``zenoh.Config``.

Flags as in zenoh-python's examples: ``-m/--mode``, ``-e/--connect``, ``-l/--listen``,
``-c/--config`` (a Zenoh JSON5 file), ``--no-multicast-scouting``; plus comanip's
``--fleet-name`` (the key-space prefix), ``--lease-ms`` (how fast a silent link loss is
noticed: Zenoh's default is 10 s) and ``--no-shared-memory`` (Zenoh's shared-memory transport
between processes of one machine off). Tests and the demo run on loopback endpoints with multicast scouting off.
"""

from __future__ import annotations

import argparse
import json
import socket
from dataclasses import dataclass, field
from typing import Any

from common.errors import InvalidInputError
from common.keys import DEFAULT_FLEET, Keys, check_name

MODES = ("peer", "client", "router")
DEFAULT_LEASE_MS = 1000
MULTICAST_OPEN_TIMEOUT_MS = 2000


@dataclass
class ZenohSettings:
    """What the Zenoh flags say. ``to_config()`` builds the zenoh.Config."""

    # None: the config file's mode if there is a file, else peer. An explicit -m always wins.
    mode: str | None = None
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    config_file: str | None = None
    multicast_scouting: bool = True
    # Zenoh's shared-memory transport between sessions on one machine (its default: on).
    shared_memory: bool = True
    lease_ms: int = DEFAULT_LEASE_MS
    fleet: str = DEFAULT_FLEET
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mode is not None and self.mode not in MODES:
            raise InvalidInputError(
                f"zenoh mode {self.mode!r} is not valid; use one of {list(MODES)}"
            )
        if not (100 <= int(self.lease_ms) <= 60_000):
            raise InvalidInputError(f"lease {self.lease_ms} ms is not valid; use 100-60000 ms")
        check_name(self.fleet, "fleet name")
        for ep in [*self.connect, *self.listen]:
            if "/" not in ep:
                raise InvalidInputError(
                    f"zenoh endpoint {ep!r} is not valid; write it as proto/address, e.g. "
                    "tcp/127.0.0.1:7447"
                )

    @property
    def keys(self) -> Keys:
        return Keys(self.fleet)

    def to_config(self) -> Any:
        import zenoh  # transport only: imported here so pure modules can use ZenohSettings

        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        if self.mode is not None or not self.config_file:
            conf.insert_json5("mode", json.dumps(self.mode or "peer"))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        if not self.multicast_scouting:
            conf.insert_json5("scouting/multicast/enabled", "false")
        elif not self.config_file:
            # Peers that find each other by multicast connect as soon as either hears the other
            # (Zenoh's default lets only the greater id connect, on its own scouting period of up
            # to 8 s), and give up on an unreachable locator in 2 s rather than 10: a robot back
            # from a partition rejoins the whole mesh in a second or two.
            conf.insert_json5(
                "scouting/multicast/autoconnect_strategy",
                json.dumps({"peer": {"to_peer": "always", "to_router": "always"}}),
            )
            conf.insert_json5("transport/unicast/open_timeout", str(MULTICAST_OPEN_TIMEOUT_MS))
        conf.insert_json5("transport/link/tx/lease", str(int(self.lease_ms)))
        if not self.shared_memory:
            conf.insert_json5("transport/shared_memory/enabled", "false")
        for path, value in self.extra.items():
            conf.insert_json5(path, json.dumps(value))
        return conf

    def to_args(self) -> list[str]:
        """The same settings as command-line flags, for starting a child process."""
        out = ["--fleet-name", self.fleet, "--lease-ms", str(self.lease_ms)]
        if self.mode is not None:
            out += ["-m", self.mode]
        for ep in self.connect:
            out += ["-e", ep]
        for ep in self.listen:
            out += ["-l", ep]
        if self.config_file:
            out += ["-c", self.config_file]
        if not self.multicast_scouting:
            out.append("--no-multicast-scouting")
        if not self.shared_memory:
            out.append("--no-shared-memory")
        return out


def downsampling(rates_hz: dict[str, float]) -> list[dict[str, Any]]:
    """Zenoh ingress downsampling of puts, one rule (and one rate limiter) per key expression."""
    if not rates_hz:
        return []
    return [
        {
            "messages": ["put"],
            "flows": ["ingress"],
            "rules": [{"key_expr": k, "freq": float(f)} for k, f in sorted(rates_hz.items())],
        }
    ]


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument(
        "-m",
        "--mode",
        choices=MODES,
        default=None,
        help="zenoh session mode (default: the -c file's, else peer)",
    )
    g.add_argument(
        "-e",
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument(
        "-l",
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable)",
    )
    g.add_argument("-c", "--config", default=None, metavar="FILE", help="a Zenoh JSON5 config file")
    g.add_argument(
        "--no-multicast-scouting",
        action="store_true",
        help="disable multicast scouting (loopback and tests)",
    )
    g.add_argument(
        "--fleet-name",
        default=None,
        help=f"fleet name: the key-space prefix (default {DEFAULT_FLEET!r})",
    )
    g.add_argument(
        "--lease-ms",
        type=int,
        default=DEFAULT_LEASE_MS,
        help="zenoh link lease [ms]: how fast a silent link loss is detected",
    )
    g.add_argument(
        "--no-shared-memory",
        action="store_true",
        help="disable zenoh's shared-memory transport between processes of one machine (for "
        "processes that stand for separate machines, as in network namespaces)",
    )


def settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    return ZenohSettings(
        mode=args.mode,
        connect=list(args.connect),
        listen=list(args.listen),
        config_file=args.config,
        multicast_scouting=not args.no_multicast_scouting,
        shared_memory=not args.no_shared_memory,
        lease_ms=args.lease_ms,
        fleet=args.fleet_name or DEFAULT_FLEET,
    )


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for tests and the demo)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_pair(
    port: int | None = None, fleet: str = DEFAULT_FLEET
) -> tuple[ZenohSettings, ZenohSettings]:
    """(listener, connector) settings on 127.0.0.1 with multicast off."""
    port = port or free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    return (
        ZenohSettings(listen=[ep], multicast_scouting=False, fleet=fleet),
        ZenohSettings(connect=[ep], multicast_scouting=False, fleet=fleet),
    )
