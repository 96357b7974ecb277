"""``comanip security``: generate Zenoh TLS certificates, passwords, ACL and configs.

    comanip security init [--out deploy/config/secure] [--robots d1,d2,d3,d4] [--force]
    comanip security examples [--out deploy/config/secure]

``init`` writes a test CA, one certificate and one password per process identity, the router's
user/password dictionary and access-control list (with the ROS 2 processes' rules on rmw_zenoh's
keys, from ``--fleet``'s ``ros2:`` settings and the bridge's ``--ros2-domain``), and one Zenoh
JSON5 config per process.
Run the router with ``comanip router -c <out>/router.json5`` and every other process as a
client of it, e.g. ``comanip agent --robot d1 -c <out>/agent-d1.json5`` (the mode comes from
the file). See ``deploy/config/secure/README.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from common.keys import DEFAULT_FLEET
from common.security import (
    CERT_DAYS,
    DEFAULT_OUT,
    DEFAULT_ROBOTS,
    DEFAULT_ROS2_DOMAIN,
    TRANSPORTS,
    Ros2Grant,
    identities,
    init_security,
    parse_robots,
    write_examples,
)


def _default_fleet_file() -> str:
    from agents.cli import DEFAULT_FLEET_FILE

    return str(DEFAULT_FLEET_FILE)


def _grants(robots: list[str], fleet_file: str, domain_id: int) -> list[Ros2Grant]:
    from comanip.ros2_acl import ros2_grants

    return ros2_grants(robots, fleet_file, domain_id)


def _note_overlap(grants: list[Ros2Grant], domain_id: int) -> None:
    from comanip.ros2_acl import bridge_driver_overlap

    shared = bridge_driver_overlap(grants)
    if shared:
        topics = sorted({"/" + "/".join(k.split("/")[1:-2]) for k in shared})
        other = 1 if domain_id == 0 else 0
        print(
            f"note: in ROS 2 domain {domain_id} the bridge's {', '.join(topics[:4])}"
            f"{' ...' if len(topics) > 4 else ''} are also the robots' driver inputs; with "
            "`comanip agent --driver ros2` give the bridge a domain of its own (e.g. "
            f"--ros2-domain {other} and `comanip ros2-bridge --domain-id {other}`)",
            file=sys.stderr,
        )


def _cmd_init(args: argparse.Namespace) -> int:
    robots = parse_robots(args.robots)
    grants = _grants(robots, args.fleet or _default_fleet_file(), args.ros2_domain)
    bundle = init_security(
        args.out,
        robots,
        fleet=args.fleet_name,
        transport=args.transport,
        router_listen=args.router_listen,
        router_connect=args.router_connect,
        router_hosts=args.router_host,
        config_dir=args.config_dir,
        force=args.force,
        days=args.days,
        ros2=grants,
    )
    _note_overlap(grants, args.ros2_domain)
    names = identities(bundle.robots)
    if args.json:
        print(
            json.dumps(
                {
                    "out": str(args.out),
                    "transport": bundle.transport,
                    "fleet": bundle.fleet,
                    "router_connect": bundle.router_connect,
                    "configs": {n: str(bundle.config(n)) for n in names},
                }
            )
        )
    else:
        print(f"wrote {bundle.transport} configs for {', '.join(names)} to {args.out}")
        print(f"  router: comanip router -c {bundle.config('router')}")
        print(
            f"  agent:  comanip agent --robot {bundle.robots[0]} "
            f"-c {bundle.agent_config(bundle.robots[0])}"
        )
    return 0


def _cmd_examples(args: argparse.Namespace) -> int:
    grants = _grants(list(DEFAULT_ROBOTS), _default_fleet_file(), DEFAULT_ROS2_DOMAIN)
    for p in write_examples(args.out, grants):
        print(f"wrote {p}")
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("security", help="TLS certificates, passwords and ACL for Zenoh")
    ssub = p.add_subparsers(dest="security_command", metavar="ACTION")
    ssub.required = True
    init = ssub.add_parser("init", help="generate a test CA, certificates, passwords, configs")
    init.add_argument(
        "--out", default=DEFAULT_OUT, help=f"output directory (default {DEFAULT_OUT})"
    )
    init.add_argument(
        "--robots",
        default=",".join(DEFAULT_ROBOTS),
        help="comma-separated robot ids, one agent identity each",
    )
    init.add_argument("--force", action="store_true", help="overwrite existing secrets")
    init.add_argument("--fleet-name", default=DEFAULT_FLEET, help="fleet (key-space prefix)")
    init.add_argument(
        "--transport",
        choices=TRANSPORTS,
        default="tls",
        help="tls (default): TLS + user/password + ACL; tcp: user/password + ACL",
    )
    init.add_argument(
        "--router-listen",
        default=None,
        metavar="ENDPOINT",
        help="the router's listen endpoint (default <transport>/0.0.0.0:7447)",
    )
    init.add_argument(
        "--router-connect",
        default=None,
        metavar="ENDPOINT",
        help="where the clients reach the router (default <transport>/localhost:7447)",
    )
    init.add_argument(
        "--router-host",
        action="append",
        default=[],
        metavar="NAME",
        help="extra DNS name or IP for the router's certificate (repeatable)",
    )
    init.add_argument(
        "--config-dir",
        default=None,
        metavar="DIR",
        help="where the processes see --out (e.g. a container mount); paths in "
        "the configs point there",
    )
    init.add_argument("--days", type=int, default=CERT_DAYS, help="certificate lifetime [days]")
    init.add_argument(
        "--fleet",
        default=None,
        metavar="FILE",
        help="fleet file whose ros2 settings (topics, namespaces, domains) the agents' and the "
        "simulator's ROS 2 rules follow (default: the packaged thesis fleet)",
    )
    init.add_argument(
        "--ros2-domain",
        type=int,
        default=DEFAULT_ROS2_DOMAIN,
        metavar="ID",
        help="ROS_DOMAIN_ID of `comanip ros2-bridge` and the ROS 2 users (default "
        f"{DEFAULT_ROS2_DOMAIN}; the bridge's --domain-id)",
    )
    init.add_argument("--json", action="store_true", help="print JSON")
    init.set_defaults(func=_cmd_init)
    ex = ssub.add_parser("examples", help="write the committed example configs (no secrets)")
    ex.add_argument("--out", default=DEFAULT_OUT, help=f"output directory (default {DEFAULT_OUT})")
    ex.set_defaults(func=_cmd_examples)
