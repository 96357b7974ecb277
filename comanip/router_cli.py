"""``comanip router`` and ``comanip health``: the Zenoh router service and its probe.

``comanip router`` opens one Zenoh session in router mode (listening on ``tcp/0.0.0.0:7447``
unless ``-l`` or ``-c`` says otherwise) and keeps it open until SIGINT or SIGTERM. Agents, the
simulator and the coordinator connect to it where multicast scouting cannot reach: Docker
networks, and fleets that span several networks.

``comanip health`` is the probe for health checks and scripts. It opens a short-lived session
(client mode unless ``-m`` or a ``-c`` file says otherwise) and exits 0 when everything asked
for is present within ``--timeout-s``: liveliness tokens (``--key``, ``--robot``, ``--sim``,
``--coordinator``) and, with ``--router``, a router that answers on the ``-e`` endpoint::

    comanip health --router -e tcp/router:7447
    comanip health --robot d1 -e tcp/router:7447
    comanip health --key comanip/default/robot/d1/alive -e tcp/router:7447

It exits 1 and names what is missing otherwise, and 2 when it cannot open a session at all.

``python -m comanip.router_cli health ...`` runs the same probe without importing the rest of
comanip (no Pinocchio, no MuJoCo): cheap enough for a container health check every few seconds.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from common.errors import ComanipError, InvalidInputError
from common.zenoh_config import ZenohSettings, add_zenoh_args, settings_from_args

log = logging.getLogger("comanip.router")

DEFAULT_ROUTER_LISTEN = "tcp/0.0.0.0:7447"
# One liveliness query waits at most this long for replies [s]; the probe repeats it until its
# own timeout, so a token that appears while it runs is still seen.
QUERY_TIMEOUT_S = 1.0
POLL_PERIOD_S = 0.2


class SessionOpenError(ComanipError):
    """Zenoh could not open a session with the given settings (e.g. no router on ``-e``)."""


# --- router ---------------------------------------------------------------------------------
def router_settings(settings: ZenohSettings) -> ZenohSettings:
    """``settings`` checked for router mode, with the default listen endpoint filled in."""
    if settings.mode != "router":
        raise InvalidInputError(
            f"comanip router runs a Zenoh router; mode {settings.mode!r} is not valid here "
            "(drop -m, or use -m router)"
        )
    if not settings.listen and not settings.config_file:
        settings.listen = [DEFAULT_ROUTER_LISTEN]
    return settings


def run_router(
    settings: ZenohSettings,
    stop: threading.Event,
    ready: threading.Event | None = None,
) -> int:
    """Serve as a Zenoh router until ``stop`` is set. ``ready`` is set once the session is open
    (its listeners are bound). Returns the exit code."""
    import zenoh

    settings = router_settings(settings)
    try:
        session = zenoh.open(settings.to_config())
    except zenoh.ZError as exc:
        raise SessionOpenError(
            f"cannot start the router listening on {settings.listen or 'the -c config'}: {exc}"
        ) from exc
    with session:
        log.info(
            "router %s up for fleet %s, listening on %s",
            session.info.zid(),
            settings.fleet,
            ", ".join(settings.listen) or "(from the config file)",
        )
        if ready is not None:
            ready.set()
        stop.wait()
        log.info("router %s stopping", session.info.zid())
    return 0


# --- health probe ---------------------------------------------------------------------------
@dataclass
class HealthReport:
    """What the probe found: each liveliness key asked for, present or not, and the routers."""

    present: dict[str, bool] = field(default_factory=dict)
    router_required: bool = False
    routers: list[str] = field(default_factory=list)

    @property
    def missing(self) -> list[str]:
        out = [k for k, ok in self.present.items() if not ok]
        if self.router_required and not self.routers:
            out.append("router")
        return out

    @property
    def healthy(self) -> bool:
        return not self.missing

    def to_dict(self) -> dict[str, Any]:
        return {
            "healthy": self.healthy,
            "present": self.present,
            "routers": self.routers,
            "missing": self.missing,
        }


def _token_present(session: Any, key: str, timeout_s: float) -> bool:
    replies = session.liveliness().get(key, timeout=timeout_s)
    return any(reply.ok is not None for reply in replies)


def _open_until(settings: ZenohSettings, deadline: float) -> Any:
    """A session opened with ``settings``, retried until ``deadline`` (``time.monotonic``), so
    a probe started before its router still succeeds once the router is up."""
    import zenoh

    while True:
        try:
            return zenoh.open(settings.to_config())
        except zenoh.ZError as exc:
            if time.monotonic() + POLL_PERIOD_S >= deadline:
                where = ", ".join(settings.connect) or "the scouted network"
                raise SessionOpenError(
                    f"cannot open a {settings.mode} session to {where}: {exc}"
                ) from exc
        time.sleep(POLL_PERIOD_S)


def check_health(
    settings: ZenohSettings,
    keys: list[str],
    require_router: bool = False,
    timeout_s: float = 5.0,
) -> HealthReport:
    """Poll until every liveliness key in ``keys`` is present (and a router is connected, if
    ``require_router``) or ``timeout_s`` [s] has passed; return what was found last."""
    if not keys and not require_router:
        raise InvalidInputError(
            "health has nothing to check: give --router, --key KEY, --robot ID, --sim or "
            "--coordinator"
        )
    if timeout_s <= 0:
        raise InvalidInputError(f"--timeout-s {timeout_s} is not valid; give a positive time")
    deadline = time.monotonic() + timeout_s
    report = HealthReport(present=dict.fromkeys(keys, False), router_required=require_router)
    session = _open_until(settings, deadline)
    with session:
        while True:
            report.routers = [str(z) for z in session.info.routers_zid()]
            for key in keys:
                if not report.present[key]:
                    left = max(0.05, min(QUERY_TIMEOUT_S, deadline - time.monotonic()))
                    report.present[key] = _token_present(session, key, left)
            if report.healthy or time.monotonic() >= deadline:
                return report
            time.sleep(min(POLL_PERIOD_S, max(0.0, deadline - time.monotonic())))


def health_keys(args: argparse.Namespace, settings: ZenohSettings) -> list[str]:
    """The liveliness keys that ``args`` asks for, in order, without repeats."""
    k = settings.keys
    keys = list(args.key)
    keys += [k.robot_alive(rid) for rid in args.robot]
    if args.sim:
        keys.append(k.sim_alive)
    if args.coordinator:
        keys.append(k.coordinator_alive)
    return list(dict.fromkeys(keys))


# --- CLI ------------------------------------------------------------------------------------
def _cmd_router(args: argparse.Namespace) -> int:
    settings = settings_from_args(args)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return run_router(settings, stop)


def _cmd_health(args: argparse.Namespace) -> int:
    settings = settings_from_args(args)
    if settings.mode is None and not settings.config_file:
        settings.mode = "client"  # a probe neither listens nor routes; a -c file's mode wins
    keys = health_keys(args, settings)
    try:
        report = check_health(settings, keys, args.router, args.timeout_s)
    except SessionOpenError as exc:
        if args.json:
            print(json.dumps({"healthy": False, "error": str(exc)}))
        else:
            print(f"unhealthy: {exc}")
        return 2
    if args.json:
        print(json.dumps(report.to_dict()))
    elif report.healthy:
        what = [*keys, *(["router " + ", ".join(report.routers)] if args.router else [])]
        print("healthy: " + "; ".join(what))
    else:
        print(f"unhealthy after {args.timeout_s:g} s: missing " + ", ".join(report.missing))
    return 0 if report.healthy else 1


def register(sub: Any) -> None:
    r = sub.add_parser(
        "router",
        help="run a Zenoh router (for Docker networks and multi-host fleets)",
        description="Run a Zenoh session in router mode until SIGINT/SIGTERM. Listens on "
        f"{DEFAULT_ROUTER_LISTEN} unless -l or -c is given. Probe it with "
        "`comanip health --router -e tcp/HOST:7447`.",
    )
    add_zenoh_args(r)
    r.set_defaults(func=_cmd_router, mode="router")

    h = sub.add_parser(
        "health",
        help="probe liveliness tokens and the router (exit 0 when all are present)",
        description="Open a short-lived Zenoh session (client mode unless -m or a -c file "
        "says otherwise) and "
        "exit 0 when every token asked for is present and, with --router, a router answers; "
        "exit 1 naming what is missing after --timeout-s; exit 2 if no session can be opened.",
    )
    h.add_argument(
        "--key",
        action="append",
        default=[],
        metavar="KEY",
        help="a liveliness key that must be present (repeatable)",
    )
    h.add_argument(
        "--robot",
        action="append",
        default=[],
        metavar="ID",
        help="robot whose agent token must be present (repeatable)",
    )
    h.add_argument("--sim", action="store_true", help="the simulator's token must be present")
    h.add_argument(
        "--coordinator", action="store_true", help="the coordinator's token must be present"
    )
    h.add_argument(
        "--router", action="store_true", help="a Zenoh router must answer on the connect endpoint"
    )
    h.add_argument(
        "--timeout-s",
        type=float,
        default=5.0,
        help="keep polling this long before giving up [s] (default 5)",
    )
    h.add_argument("--json", action="store_true", help="print one JSON object")
    add_zenoh_args(h)
    h.set_defaults(func=_cmd_health)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m comanip.router_cli router|health ...``: these two commands alone."""
    parser = argparse.ArgumentParser(prog="python -m comanip.router_cli")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    register(sub)
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return int(args.func(args))
    except ComanipError as exc:
        print(f"comanip {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
