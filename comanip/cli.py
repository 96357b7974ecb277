"""``comanip`` console script.

Each subcommand lives next to the code it runs, in a module with
``register(subparsers) -> None`` that adds its parser and sets ``func`` (a callable taking the
parsed ``argparse.Namespace`` and returning an exit code). Add a module to
:data:`COMMAND_MODULES` to add a subcommand; modules are imported only when the CLI starts.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Sequence

from common.errors import ComanipError

COMMAND_MODULES: tuple[str, ...] = (
    "comanip.model_cli",
    "comanip.map_cli",
    "comanip.router_cli",
    "comanip.security_cli",
    "agents.cli",
    "coordinator.cli",
    "coordinator.task_cli",
    "comanip.demo",
    "comanip.view",
    "comanip.ros2_bridge",
    "bench.cli",
    "sim.cli",
    "comanip.schema",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="comanip",
        description="Distributed coordination of mobile manipulators: agents, coordinator, "
        "simulator, tools.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # COMANIP_LOG (e.g. INFO) sets the default level, for processes started by the demo and tests.
    base = getattr(logging, os.environ.get("COMANIP_LOG", "WARNING").upper(), logging.WARNING)
    level = base - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if os.environ.get("RUST_LOG"):
        # Zenoh's own log (links opened and closed, scouting), e.g. RUST_LOG=zenoh=info, on stderr.
        import zenoh

        zenoh.try_init_log_from_env()
    # SIGTERM (kill, a supervisor, docker stop) stops a command as Ctrl-C does, and SIGINT does
    # even when it was ignored at start (a shell's background job): its clean-up runs, so a
    # demo or a benchmark stopped that way leaves none of its processes behind.
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return int(args.func(args) or 0)
    except ComanipError as exc:
        print(f"comanip {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
