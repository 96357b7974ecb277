"""Zenoh's own security for a comanip fleet: TLS, user/password authentication, access control.

No cryptography of our own: this module only *generates* what Zenoh's mechanisms consume and
writes one Zenoh JSON5 config per process, loaded with ``-c FILE``:

* a test CA and one certificate per process identity (CN = the identity), made with the
  ``openssl`` command-line tool (ECDSA P-256);
* a random password per identity, and the router's user/password dictionary
  (``transport/auth/usrpwd``);
* an access-control list (``access_control``) with ``default_permission: "deny"``, enforced by
  the router, which every process reaches as a Zenoh *client* (a star: processes never link to
  each other directly, so no message can go around the router's ACL).

Identities: ``router``, ``sim``, ``coordinator``, ``operator`` (the user CLI: ``comanip task``,
``comanip fleet``), ``ros2-bridge`` (``comanip ros2-bridge``), ``ros2-user`` (ROS 2 nodes, or the
``rmw_zenohd`` they use) and ``agent-<robot id>`` per robot. In the ACL a subject is a username; in
the TLS setup it is the username *and* the certificate's common name, so a process needs both
its password and its private key.

What the ACL allows (F = ``comanip/<fleet>``; everything else is denied):

* every identity: declare subscribers, liveliness subscribers and liveliness queries on
  ``F/**``, query the robots' latest plans ``F/robot/*/plan``, and receive (egress) data,
  replies, queries and tokens on ``F/**``;
* ``agent-<id>``: put ``F/robot/<id>/{state,plan,detections,cmd}`` and the driver command
  ``F/sim/robot/<id>/cmd``; serve (queryable + reply) ``F/robot/<id>/{goal,bid,plan}``; the
  liveliness token ``F/robot/<id>/alive``;
* ``coordinator``: query ``F/robot/*/{goal,bid}`` (the only one that may send goals and ask for
  bids); serve ``F/coordinator/tasks``; put ``F/coordinator/**`` and ``F/task/**``; the token
  ``F/coordinator/alive``; query ``F/sim/snapshot``;
* ``operator``: query ``F/coordinator/tasks`` (submit, list, cancel, status) and
  ``F/sim/snapshot``; the coordinator may query ``F/coordinator/tasks`` too; nobody else;
* ``sim``: put, serve and declare tokens on ``F/sim/**``, except ``F/sim/robot/*/cmd`` (an
  explicit deny: only the robot's own agent commands its driver);
* ``ros2-bridge``: query ``F/coordinator/tasks`` (a goal pose's carry), the token
  ``F/ros2/*/alive``; ``ros2-user``: nothing on ``F/**``, not even reading;
* on the ROS 2 wire, each identity's :class:`Ros2Grant` (``comanip/ros2_acl.py``): the data keys
  it puts and subscribes to, its endpoints' and nodes' liveliness tokens, its domains' graph.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from common.errors import ComanipError, InvalidInputError
from common.keys import DEFAULT_FLEET, Keys, check_name

Transport = Literal["tls", "tcp"]
TRANSPORTS: tuple[str, ...] = ("tls", "tcp")
DEFAULT_OUT = "deploy/config/secure"
DEFAULT_ROBOTS: tuple[str, ...] = ("d1", "d2", "d3", "d4")
DEFAULT_PORT = 7447
DEFAULT_ROS2_DOMAIN = 0  # the bridge's and the ROS 2 users' ROS_DOMAIN_ID
CERT_DAYS = 365
ROUTER = "router"
SIM = "sim"
COORDINATOR = "coordinator"
OPERATOR = "operator"
ROS2_BRIDGE = "ros2-bridge"
ROS2_USER = "ros2-user"
AGENT_PREFIX = "agent-"
ROS2_ADMIN_SPACE = "@ros2_lv"  # rmw_zenoh's liveliness tokens (comanip.ros2_wire.ADMIN_SPACE)

# Every message kind Zenoh 1.x's ACL knows.
ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
READ_MESSAGES = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
PUBLISH_MESSAGES = ("put", "delete")
SERVE_MESSAGES = ("declare_queryable", "reply")


class SecurityError(ComanipError):
    """Generating the security material failed (openssl missing or failing, files in the way)."""


def agent_identity(robot_id: str) -> str:
    return AGENT_PREFIX + check_name(robot_id)


def identities(robots: Sequence[str]) -> list[str]:
    """Every process identity of a fleet, the router first."""
    return [
        ROUTER,
        SIM,
        COORDINATOR,
        OPERATOR,
        ROS2_BRIDGE,
        ROS2_USER,
        *(agent_identity(r) for r in robots),
    ]


def fleet_identities(robots: Sequence[str]) -> list[str]:
    """The identities that read the fleet's keys: all but the ROS 2 users, who see only what
    the bridge publishes."""
    return [i for i in identities(robots) if i != ROS2_USER]


@dataclass(frozen=True)
class Ros2Grant:
    """What one identity may do on the ROS 2 wire (rmw_zenoh's keys, ``comanip/ros2_acl.py``
    builds them): key expressions of the data it puts and subscribes to, of the liveliness
    tokens it declares, and the domains whose graph (``@ros2_lv/<domain>/**``) it reads;
    ``caches``: the data keys of its transient-local publishers, whose caches (zenoh-ext's
    advanced publisher under ``<key>/@adv/pub/**``) it serves; ``histories``: those of its
    transient-local subscriptions, whose publishers' caches it queries."""

    identity: str
    domains: tuple[int, ...]
    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    caches: tuple[str, ...] = ()
    histories: tuple[str, ...] = ()


def advanced_keys(data_key: str) -> str:
    """What zenoh-ext's advanced publisher of ``data_key`` declares its cache's queryable and
    its detection token on (``@adv`` is a verbatim chunk: ``<key>/**`` does not include it)."""
    return f"{data_key}/@adv/pub/**"


def parse_robots(text: str) -> list[str]:
    """``"d1,d2"`` -> ``["d1", "d2"]``, each a valid robot id, no duplicates, at least one."""
    robots = [r.strip() for r in text.split(",") if r.strip()]
    if not robots:
        raise InvalidInputError(f"robot list {text!r} is empty; give ids like d1,d2")
    for r in robots:
        check_name(r)
    if len(set(robots)) != len(robots):
        raise InvalidInputError(f"robot list {text!r} repeats an id; give each robot once")
    return robots


# --- access control --------------------------------------------------------------------------


def _rule(
    rule_id: str,
    messages: Iterable[str],
    key_exprs: Iterable[str],
    flows: Sequence[str] = ("ingress",),
    permission: str = "allow",
) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": permission,
        "flows": list(flows),
        "messages": list(messages),
        "key_exprs": list(key_exprs),
    }


def _ros2_rules(grant: Ros2Grant) -> list[dict[str, Any]]:
    """One identity's rules on the ROS 2 wire: its puts, subscriptions and tokens (ingress);
    reading its domains' graph; and what the router delivers to it (egress): samples of what
    it subscribes to, the subscriptions of what it publishes (a publisher's matching status)
    and its domains' tokens."""
    a = grant.identity
    graph = [f"{ROS2_ADMIN_SPACE}/{int(d)}/**" for d in sorted(set(grant.domains))]
    caches = [advanced_keys(k) for k in grant.caches]
    histories = [advanced_keys(k) for k in grant.histories]
    rules = [
        _rule(f"{a}-ros2-publish", PUBLISH_MESSAGES, grant.publish),
        _rule(f"{a}-ros2-subscribe", ["declare_subscriber"], grant.subscribe),
        _rule(f"{a}-ros2-tokens", ["liveliness_token"], grant.tokens),
        _rule(f"{a}-ros2-graph", READ_MESSAGES[1:], graph),
        _rule(f"{a}-ros2-receive", PUBLISH_MESSAGES, grant.subscribe, flows=("egress",)),
        _rule(f"{a}-ros2-matching", ["declare_subscriber"], grant.publish, flows=("egress",)),
        _rule(f"{a}-ros2-graph-receive", ["liveliness_token"], graph, flows=("egress",)),
        # A cache replies on the data key itself (the query asks for any key: _anyke).
        _rule(
            f"{a}-ros2-cache",
            [*SERVE_MESSAGES, "liveliness_token"],
            [*caches, *grant.caches],
        ),
        _rule(f"{a}-ros2-cache-queries", ["query"], caches, flows=("egress",)),
        _rule(
            f"{a}-ros2-history",
            ["query", "declare_liveliness_subscriber", "liveliness_query"],
            histories,
        ),
        _rule(
            f"{a}-ros2-history-receive",
            ["reply", "liveliness_token", "declare_queryable"],
            [*histories, *grant.histories],
            flows=("egress",),
        ),
    ]
    return [r for r in rules if r["key_exprs"]]


def build_acl(
    robots: Sequence[str],
    fleet: str = DEFAULT_FLEET,
    transport: Transport = "tls",
    ros2: Sequence[Ros2Grant] = (),
) -> dict[str, Any]:
    """The router's ``access_control`` section (default deny) for ``robots`` of ``fleet``, with
    the ROS 2 grants ``ros2`` (``comanip.ros2_acl.ros2_grants``; none: no ROS 2 keys at all).

    Subjects are usernames; with ``transport="tls"`` also the certificate common name (both must
    match) and the link protocol ``tls``."""
    known = set(identities(robots))
    for g in ros2:
        if g.identity not in known:
            raise InvalidInputError(
                f"ROS 2 grant for {g.identity!r} is not valid: give one of {sorted(known)}"
            )
    k = Keys(fleet)
    f = k.root
    rules: list[dict[str, Any]] = [
        _rule("fleet-read", READ_MESSAGES, [f"{f}/**"]),
        _rule("fleet-receive", ALL_MESSAGES, [f"{f}/**"], flows=("egress",)),
        _rule("fleet-latest-plans", ["query"], [k.all_robots("plan")]),
        _rule("coordinator-goals", ["query"], [k.all_robots("goal"), k.all_robots("bid")]),
        _rule("coordinator-serve", SERVE_MESSAGES, [k.coordinator_tasks]),
        _rule("coordinator-publish", PUBLISH_MESSAGES, [f"{f}/coordinator/**", f"{f}/task/**"]),
        _rule("coordinator-alive", ["liveliness_token"], [k.coordinator_alive]),
        _rule("tasks-client", ["query"], [k.coordinator_tasks]),
        _rule("sim-query", ["query"], [k.sim_snapshot]),
        _rule("view-alive", ["liveliness_token"], [f"{f}/view/*/alive"]),
        _rule("ros2-bridge-alive", ["liveliness_token"], [f"{f}/ros2/*/alive"]),
        _rule(
            "sim-publish", [*PUBLISH_MESSAGES, *SERVE_MESSAGES, "liveliness_token"], [f"{f}/sim/**"]
        ),
        _rule("sim-no-driver-cmd", ALL_MESSAGES[:2], [f"{f}/sim/robot/*/cmd"], permission="deny"),
    ]
    policies: list[dict[str, Any]] = [
        {
            "id": "everyone",
            "rules": ["fleet-read", "fleet-receive", "fleet-latest-plans"],
            "subjects": fleet_identities(robots),
        },
        {
            "id": "coordinator",
            "subjects": [COORDINATOR],
            "rules": [
                "coordinator-goals",
                "coordinator-serve",
                "coordinator-publish",
                "coordinator-alive",
                "tasks-client",
                "sim-query",
            ],
        },
        # The operator's tools: the CLI, and `comanip view` / `record` (their tokens).
        {
            "id": "operator",
            "subjects": [OPERATOR],
            "rules": ["tasks-client", "sim-query", "view-alive"],
        },
        {"id": "sim", "subjects": [SIM], "rules": ["sim-publish", "sim-no-driver-cmd"]},
        # The bridge submits a goal pose's carry and declares its token ros2/<name>/alive.
        {
            "id": ROS2_BRIDGE,
            "subjects": [ROS2_BRIDGE],
            "rules": ["tasks-client", "ros2-bridge-alive"],
        },
    ]
    for r in robots:
        a = agent_identity(r)
        rules += [
            _rule(
                f"{a}-publish",
                PUBLISH_MESSAGES,
                [
                    k.robot_state(r),
                    k.robot_plan(r),
                    k.robot_detections(r),
                    k.robot_cmd(r),
                    k.sim_cmd(r),
                ],
            ),
            _rule(f"{a}-serve", SERVE_MESSAGES, [k.robot_goal(r), k.robot_bid(r), k.robot_plan(r)]),
            _rule(f"{a}-alive", ["liveliness_token"], [k.robot_alive(r)]),
        ]
        policies.append(
            {"id": a, "subjects": [a], "rules": [f"{a}-publish", f"{a}-serve", f"{a}-alive"]}
        )
    for g in ros2:
        ros_rules = _ros2_rules(g)
        rules += ros_rules
        policies.append(
            {
                "id": f"{g.identity}-ros2",
                "subjects": [g.identity],
                "rules": [r["id"] for r in ros_rules],
            }
        )
    subjects = []
    for name in identities(robots):
        s: dict[str, Any] = {"id": name, "usernames": [name]}
        if transport == "tls":
            s["cert_common_names"] = [name]
            s["link_protocols"] = ["tls"]
        subjects.append(s)
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# --- certificates (openssl CLI) --------------------------------------------------------------


def _openssl() -> str:
    exe = shutil.which("openssl")
    if exe is None:
        raise SecurityError("the openssl command is not on PATH; install it (Debian: openssl)")
    return exe


def _run_openssl(args: Sequence[str]) -> None:
    proc = subprocess.run([_openssl(), *args], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SecurityError(
            f"openssl {args[0]} failed (exit {proc.returncode}): {proc.stderr.strip()[:400]}"
        )


def _ec_key_args() -> list[str]:
    return ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]


def make_ca(cert: Path, key: Path, days: int = CERT_DAYS, cn: str = "comanip test CA") -> None:
    """A self-signed test CA (not for production: its key sits next to the certificates)."""
    _run_openssl(
        [
            "req",
            "-x509",
            *_ec_key_args(),
            "-keyout",
            str(key),
            "-out",
            str(cert),
            "-days",
            str(days),
            "-subj",
            f"/CN={cn}",
            "-addext",
            "basicConstraints=critical,CA:TRUE",
            "-addext",
            "keyUsage=critical,keyCertSign,cRLSign",
        ]
    )
    key.chmod(0o600)


def make_cert(
    name: str,
    cert: Path,
    key: Path,
    ca_cert: Path,
    ca_key: Path,
    sans: Sequence[str] = (),
    days: int = CERT_DAYS,
) -> None:
    """A certificate for identity ``name`` (CN = name), signed by the CA, usable as TLS server
    and client. ``sans`` are extra ``DNS:...`` / ``IP:...`` subject alternative names."""
    alt = ",".join([f"DNS:{name}", *sans])
    with tempfile.TemporaryDirectory() as tmp:
        csr, ext = Path(tmp) / "req.csr", Path(tmp) / "ext.cnf"
        ext.write_text(
            "basicConstraints=critical,CA:FALSE\n"
            "keyUsage=critical,digitalSignature,keyEncipherment\n"
            "extendedKeyUsage=serverAuth,clientAuth\n"
            f"subjectAltName={alt}\n"
        )
        _run_openssl(
            [
                "req",
                "-new",
                *_ec_key_args(),
                "-keyout",
                str(key),
                "-out",
                str(csr),
                "-subj",
                f"/CN={name}",
            ]
        )
        _run_openssl(
            [
                "x509",
                "-req",
                "-in",
                str(csr),
                "-CA",
                str(ca_cert),
                "-CAkey",
                str(ca_key),
                "-set_serial",
                "0x" + secrets.token_hex(16),
                "-days",
                str(days),
                "-sha256",
                "-extfile",
                str(ext),
                "-out",
                str(cert),
            ]
        )
    key.chmod(0o600)


# --- layout and configs ----------------------------------------------------------------------


@dataclass(frozen=True)
class SecurityLayout:
    """Where ``comanip security init`` puts things, under ``root``.

    ``config_dir`` is where the processes will see ``root`` (paths written into the configs);
    by default ``root`` itself, resolved."""

    root: Path
    config_dir: Path | None = None

    @property
    def base(self) -> Path:
        return self.config_dir or self.root.resolve()

    def config(self, identity: str) -> Path:
        return self.root / f"{identity}.json5"

    @property
    def ca_cert(self) -> Path:
        return self.root / "ca" / "ca.pem"

    @property
    def ca_key(self) -> Path:
        return self.root / "ca" / "ca.key"

    def cert(self, identity: str) -> Path:
        return self.root / "certs" / f"{identity}.pem"

    def key(self, identity: str) -> Path:
        return self.root / "keys" / f"{identity}.key"

    @property
    def dictionary(self) -> Path:
        return self.root / "passwords" / "usrpwd.txt"

    @property
    def acl(self) -> Path:
        return self.root / "acl.json5"

    def seen(self, path: Path) -> str:
        """``path`` as the processes see it (under ``config_dir``)."""
        return str(self.base / path.relative_to(self.root))


@dataclass
class SecurityBundle:
    """What :func:`init_security` generated."""

    layout: SecurityLayout
    transport: Transport
    fleet: str
    robots: list[str]
    router_listen: str
    router_connect: str
    passwords: dict[str, str] = field(repr=False, default_factory=dict)
    ros2: tuple[Ros2Grant, ...] = ()

    def config(self, identity: str) -> Path:
        return self.layout.config(identity)

    def agent_config(self, robot_id: str) -> Path:
        return self.layout.config(agent_identity(robot_id))


def _tls_section(layout: SecurityLayout, identity: str, listener: bool) -> dict[str, Any]:
    cert, key = layout.seen(layout.cert(identity)), layout.seen(layout.key(identity))
    tls: dict[str, Any] = {
        "root_ca_certificate": layout.seen(layout.ca_cert),
        "enable_mtls": True,
        "verify_name_on_connect": True,
        "close_link_on_expiration": True,
    }
    if listener:
        tls |= {"listen_certificate": cert, "listen_private_key": key}
    tls |= {"connect_certificate": cert, "connect_private_key": key}
    return tls


def process_config(bundle: SecurityBundle, identity: str) -> dict[str, Any]:
    """The Zenoh config of one process: the router listens, every other process is a client of
    it with scouting off (no direct links that would go around the ACL)."""
    layout, is_router = bundle.layout, identity == ROUTER
    usrpwd: dict[str, Any] = {"user": identity, "password": bundle.passwords[identity]}
    conf: dict[str, Any] = {
        "mode": "router" if is_router else "client",
        "connect": {"endpoints": [] if is_router else [bundle.router_connect]},
        "listen": {"endpoints": [bundle.router_listen] if is_router else []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": usrpwd}, "link": {"protocols": [bundle.transport]}},
    }
    if is_router:
        usrpwd["dictionary_file"] = layout.seen(layout.dictionary)
        conf["access_control"] = build_acl(
            bundle.robots, bundle.fleet, bundle.transport, bundle.ros2
        )
    if bundle.transport == "tls":
        conf["transport"]["link"]["tls"] = _tls_section(layout, identity, listener=is_router)
    return conf


def _json5(obj: dict[str, Any], title: str) -> str:
    head = f"// {title}\n// Generated by `comanip security init`; regenerate rather than edit.\n"
    return head + json.dumps(obj, indent=2) + "\n"


def _write_secret(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    path.chmod(0o600)


def _check_endpoint(ep: str, transport: Transport, what: str) -> None:
    if not ep.startswith(f"{transport}/"):
        raise InvalidInputError(
            f"{what} {ep!r} is not valid for transport {transport!r}; write {transport}/host:port"
        )


def init_security(
    out: str | Path = DEFAULT_OUT,
    robots: Sequence[str] = DEFAULT_ROBOTS,
    *,
    fleet: str = DEFAULT_FLEET,
    transport: Transport = "tls",
    router_listen: str | None = None,
    router_connect: str | None = None,
    router_hosts: Sequence[str] = (),
    config_dir: str | Path | None = None,
    force: bool = False,
    days: int = CERT_DAYS,
    ros2: Sequence[Ros2Grant] = (),
) -> SecurityBundle:
    """Generate the CA, certificates, passwords, ACL and per-process configs into ``out``;
    ``ros2``: the identities' rules on the ROS 2 wire (``comanip.ros2_acl.ros2_grants``).

    ``router_listen`` defaults to ``<transport>/0.0.0.0:7447`` and ``router_connect`` to
    ``<transport>/localhost:7447``; ``router_hosts`` are extra names (or IPs) for the router's
    certificate, besides ``router``, ``localhost`` and ``127.0.0.1``. Refuses to overwrite
    existing material unless ``force``."""
    if transport not in TRANSPORTS:
        raise InvalidInputError(f"transport {transport!r} is not valid; use one of {TRANSPORTS}")
    check_name(fleet, "fleet name")
    robots = list(robots)
    if not robots:
        raise InvalidInputError("the robot list is empty; give at least one robot id")
    for r in robots:
        check_name(r)
    if not 1 <= days <= 3650:
        raise InvalidInputError(f"certificate lifetime {days} days is not valid; use 1-3650")
    router_listen = router_listen or f"{transport}/0.0.0.0:{DEFAULT_PORT}"
    router_connect = router_connect or f"{transport}/localhost:{DEFAULT_PORT}"
    _check_endpoint(router_listen, transport, "router listen endpoint")
    _check_endpoint(router_connect, transport, "router connect endpoint")
    root = Path(out)
    layout = SecurityLayout(root, Path(config_dir) if config_dir else None)
    names = identities(robots)
    existing = [p for p in (layout.dictionary, layout.ca_key, layout.config(ROUTER)) if p.exists()]
    if existing and not force:
        raise SecurityError(
            f"{existing[0]} already exists; pass --force to regenerate every secret in {root}"
        )
    root.mkdir(parents=True, exist_ok=True)
    bundle = SecurityBundle(
        layout,
        transport,
        fleet,
        robots,
        router_listen,
        router_connect,
        {n: secrets.token_urlsafe(24) for n in names},
        tuple(ros2),
    )
    if transport == "tls":
        for d in ("ca", "certs", "keys"):
            (root / d).mkdir(exist_ok=True)
        make_ca(layout.ca_cert, layout.ca_key, days)
        for n in names:
            sans: list[str] = []
            if n == ROUTER:
                hosts = ["localhost", "127.0.0.1", *router_hosts]
                sans = [f"IP:{h}" if _is_ip(h) else f"DNS:{h}" for h in hosts]
            make_cert(n, layout.cert(n), layout.key(n), layout.ca_cert, layout.ca_key, sans, days)
    _write_secret(layout.dictionary, "".join(f"{n}:{p}\n" for n, p in bundle.passwords.items()))
    layout.acl.write_text(
        _json5(
            build_acl(robots, fleet, transport, bundle.ros2),
            f"access_control of fleet {fleet!r} (a copy of the router's; for review)",
        )
    )
    for n in names:
        _write_secret(layout.config(n), _json5(process_config(bundle, n), f"Zenoh config of {n}"))
    return bundle


def _is_ip(host: str) -> bool:
    import ipaddress

    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def read_config(path: str | Path) -> dict[str, Any]:
    """A config written by :func:`init_security` back as a dict (its ``//`` header dropped)."""
    p = Path(path)
    try:
        body = "\n".join(
            ln for ln in p.read_text().splitlines() if not ln.lstrip().startswith("//")
        )
        obj = json.loads(body)
    except (OSError, ValueError) as exc:
        raise InvalidInputError(
            f"{p} is not a config written by `comanip security init`: {exc}"
        ) from None
    if not isinstance(obj, dict):
        raise InvalidInputError(f"{p} holds a {type(obj).__name__}, not a Zenoh config object")
    return obj


# --- committed examples ----------------------------------------------------------------------

EXAMPLE_DIR = Path("/etc/comanip/secure")
EXAMPLE_PASSWORD = "<generated by comanip security init>"


def example_configs(
    robots: Sequence[str] = DEFAULT_ROBOTS, ros2: Sequence[Ros2Grant] = ()
) -> dict[str, str]:
    """File name -> text of the committed examples (secrets replaced by a placeholder): the ACL,
    the router's config and one agent's, as generated for ``robots`` of the default fleet (and
    their ROS 2 grants ``ros2``) with the files mounted at ``/etc/comanip/secure`` and the
    router reachable as ``router``."""
    layout = SecurityLayout(EXAMPLE_DIR, EXAMPLE_DIR)
    bundle = SecurityBundle(
        layout,
        "tls",
        DEFAULT_FLEET,
        list(robots),
        f"tls/0.0.0.0:{DEFAULT_PORT}",
        f"tls/router:{DEFAULT_PORT}",
        dict.fromkeys(identities(robots), EXAMPLE_PASSWORD),
        tuple(ros2),
    )
    agent = agent_identity(robots[0])
    return {
        "acl.example.json5": _json5(
            build_acl(robots, DEFAULT_FLEET, "tls", ros2),
            "access_control of the default fleet (example)",
        ),
        "router.example.json5": _json5(
            process_config(bundle, ROUTER), "Zenoh config of router (example)"
        ),
        f"{agent}.example.json5": _json5(
            process_config(bundle, agent), f"Zenoh config of {agent} (example)"
        ),
    }


def write_examples(out: str | Path = DEFAULT_OUT, ros2: Sequence[Ros2Grant] = ()) -> list[Path]:
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in example_configs(DEFAULT_ROBOTS, ros2).items():
        (root / name).write_text(text)
        written.append(root / name)
    return written
