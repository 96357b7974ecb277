"""``comanip coordinator [--db PATH] [--oracle] [--fleet FILE] [--map FILE|none]``."""

from __future__ import annotations

import argparse
import faulthandler
import signal
import threading
from pathlib import Path
from typing import Any

from common.errors import InvalidInputError
from common.messages import MAX_EE_FORCE_N
from common.zenoh_config import add_zenoh_args, settings_from_args

#: Seconds after SIGINT / SIGTERM before the threads' stacks are written to stderr.
STOP_TRACE_AFTER_S = 8.0


def _run(args: argparse.Namespace) -> int:
    from agents.cli import DEFAULT_FLEET_FILE
    from agents.settings import load_fleet
    from coordinator.node import CoordinatorSettings, main

    fleet = load_fleet(args.fleet_file or DEFAULT_FLEET_FILE)
    mounts = {rid: r.mount.model_dump() for rid, r in fleet.robots.items() if r.mount is not None}
    kwargs: dict[str, Any] = {
        "oracle": args.oracle,
        "mounts": mounts,
        "fleet_robots": tuple(sorted(fleet.robots)),
        "site_map": fleet.site_map,
    }
    if args.site_map is not None:
        kwargs["site_map"] = None if args.site_map == "none" else str(Path(args.site_map).resolve())
    if args.db:
        kwargs["db_path"] = args.db
    if args.squeeze_n is not None:
        if not 0.0 < args.squeeze_n <= MAX_EE_FORCE_N:
            raise InvalidInputError(
                f"--squeeze-n {args.squeeze_n:g} is not valid: give a force in "
                f"(0, {MAX_EE_FORCE_N:g}] N"
            )
        kwargs["squeeze_force_n"] = args.squeeze_n
    settings = CoordinatorSettings(**kwargs)
    if args.fleet_name is None:
        args.fleet_name = fleet.fleet
    stop = threading.Event()

    def _stop(*_: Any) -> None:
        stop.set()
        # A stop that takes longer than this has hung somewhere (a container's stop grace is
        # 15 s): every thread's stack goes to the log before the process is killed.
        faulthandler.dump_traceback_later(STOP_TRACE_AFTER_S, exit=False)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _stop)
    return main(settings, settings_from_args(args), stop)


def register(sub: Any) -> None:
    p = sub.add_parser("coordinator", help="run the coordinator (fleet, perception, tasks)")
    p.add_argument("--db", help="SQLite task store (default: $XDG_DATA_HOME/comanip/tasks.db)")
    p.add_argument(
        "--oracle",
        action="store_true",
        help="use the simulator's ground truth of objects instead of perception",
    )
    p.add_argument(
        "--fleet",
        dest="fleet_file",
        default=None,
        metavar="FILE",
        help="fleet YAML (robot models and mounts)",
    )
    p.add_argument(
        "--map",
        dest="site_map",
        default=None,
        metavar="FILE",
        help="the site map (map_server YAML) whose obstacles a carry must pass, instead of the "
        "fleet file's; 'none': no map (goals are not checked against static obstacles)",
    )
    p.add_argument(
        "--squeeze-n",
        type=float,
        default=None,
        metavar="N",
        help=f"a flat grasp's squeeze [N], in (0, {MAX_EE_FORCE_N:g}] (default 20): less for a "
        "fragile box; two pads of friction 1.5 squeezing N hold up to 3 N / 9.81 kg",
    )
    add_zenoh_args(p)
    p.set_defaults(func=_run)
