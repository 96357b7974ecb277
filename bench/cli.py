"""``comanip bench <name>``: benchmarks that measure comanip against a named peer in the same run.

A benchmark is a module ``bench.<name>`` with ``add_arguments(parser)`` and
``run(args) -> dict``. The dict is printed as one JSON object on the last line of stdout (with
``--json``) or as a table. Add the module's name to :data:`BENCHMARKS`.
"""

from __future__ import annotations

import argparse
import importlib
import json
from typing import Any

BENCHMARKS: tuple[str, ...] = ("coordination",)


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="run a benchmark (prints ratios against a named peer)")
    bsub = p.add_subparsers(dest="bench_name", metavar="NAME")
    bsub.required = True
    for name in BENCHMARKS:
        mod = importlib.import_module(f"bench.{name}")
        bp = bsub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0])
        bp.add_argument(
            "--json", action="store_true", help="print one JSON object as the last line"
        )
        mod.add_arguments(bp)
        bp.set_defaults(func=_runner(mod))


def _runner(mod: Any) -> Any:
    def run(args: argparse.Namespace) -> int:
        result: dict[str, Any] = mod.run(args)
        if args.json:
            print(json.dumps(result, sort_keys=True))
        else:
            width = max((len(k) for k in result), default=0)
            for k, v in result.items():
                print(f"{k:<{width}}  {v}")
        return 0

    return run
