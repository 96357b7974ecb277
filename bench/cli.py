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

BENCHMARKS: tuple[str, ...] = ("coordination", "sim", "mpc", "agent", "scenarios", "faults")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "bench",
        help="run a benchmark (prints ratios against a named peer)",
        description="Benchmarks: "
        + ", ".join(BENCHMARKS)
        + ". `comanip bench NAME --help` for options.",
    )
    p.add_argument("bench_name", metavar="NAME", choices=BENCHMARKS)
    p.add_argument("bench_args", nargs=argparse.REMAINDER, help="options of the benchmark")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    """Import the benchmark only when it runs (its peers may be heavy), then parse its options."""
    mod = importlib.import_module(f"bench.{args.bench_name}")
    bp = argparse.ArgumentParser(
        prog=f"comanip bench {args.bench_name}",
        description=(mod.__doc__ or "").strip().splitlines()[0],
    )
    bp.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    mod.add_arguments(bp)
    bargs = bp.parse_args(args.bench_args)
    result: dict[str, Any] = mod.run(bargs)
    if bargs.json:
        print(json.dumps(result, sort_keys=True))
    else:
        width = max((len(k) for k in result), default=0)
        for k, v in result.items():
            print(f"{k:<{width}}  {v}")
    return 0
