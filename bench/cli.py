"""``comanip bench <name>``: benchmarks that measure comanip against a named peer in the same run.

A benchmark is a module ``bench.<name>`` with ``add_arguments(parser)`` and
``run(args) -> dict``. The dict is printed as one JSON object on the last line of stdout (with
``--json``) or as a table. Add the module's name to :data:`BENCHMARKS`.

Every run also writes its result to ``bench/results/<name>.json`` (``--out PATH`` overrides):
under the checkout when comanip runs from one (the directory holding ``pyproject.toml`` and
``bench/``), else under the current directory. The file holds the bench's name, its options, a
UTC timestamp, the wall time, the machine (CPU count and model, platform, Python, load average,
the git commit) and the versions of comanip's stack and of the bench's peers, beside the result.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

BENCHMARKS: tuple[str, ...] = (
    "coordination",
    "sim",
    "mpc",
    "agent",
    "scenarios",
    "faults",
    "localization",
    "view",
    "ros2",
    "cpu",
    "planning",
    "fleet",
)

#: The packages a bench measures against, whose versions its result file records.
PEER_PACKAGES: dict[str, tuple[str, ...]] = {
    "mpc": ("crocoddyl", "casadi"),
    "sim": ("mujoco",),
    "agent": ("eclipse-zenoh",),
    "ros2": ("zenoh-ros2-sdk", "rosbags", "xxhash"),
    "planning": ("ompl",),
}

#: comanip's own stack, recorded in every result file.
STACK_PACKAGES: tuple[str, ...] = (
    "comanip",
    "eclipse-zenoh",
    "mujoco",
    "pin",
    "numpy",
    "numba",
    "pydantic",
    "msgpack",
)

_CHECKOUT = Path(__file__).resolve().parents[1]


def default_results_dir() -> Path:
    """``bench/results`` of the checkout comanip runs from, else of the current directory."""
    if (_CHECKOUT / "pyproject.toml").is_file() and (_CHECKOUT / "bench").is_dir():
        return _CHECKOUT / "bench" / "results"
    return Path.cwd() / "bench" / "results"


def register(sub: Any) -> None:
    p = sub.add_parser(
        "bench",
        help="run a benchmark (prints ratios against a named peer)",
        description="Benchmarks: "
        + ", ".join(BENCHMARKS)
        + ". `comanip bench NAME --help` for options. Each run writes its result to "
        "bench/results/NAME.json (NAME's --out overrides).",
    )
    p.add_argument("bench_name", metavar="NAME", choices=BENCHMARKS)
    p.add_argument("bench_args", nargs=argparse.REMAINDER, help="options of the benchmark")
    p.set_defaults(func=_run)


def _versions(names: tuple[str, ...]) -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _os_release() -> str:
    try:
        with open("/etc/os-release", encoding="utf-8") as f:
            for line in f:
                if line.startswith("PRETTY_NAME="):
                    return line.split("=", 1)[1].strip().strip('"')
    except OSError:
        pass
    return ""


def _git_commit() -> str | None:
    """The checkout's commit (``+dirty`` with uncommitted changes), or None outside one."""
    if not (_CHECKOUT / ".git").exists():
        return None
    try:
        head = subprocess.run(
            ["git", "-C", str(_CHECKOUT), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(_CHECKOUT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "")


def machine_facts(bench_name: str) -> dict[str, Any]:
    """What the figures depend on: the machine, its load, and the software measured."""
    try:
        cpus_usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus_usable = os.cpu_count() or 0
    return {
        "cpu_count": os.cpu_count(),
        "cpus_usable": cpus_usable,
        "cpu_model": _cpu_model(),
        "machine": platform.machine(),
        "platform": platform.platform(),
        "os": _os_release(),
        "python": platform.python_version(),
        "load_average_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "git_commit": _git_commit(),
        "versions": _versions(STACK_PACKAGES),
        "peer_versions": _versions(PEER_PACKAGES.get(bench_name, ())),
    }


def write_result(path: Path, record: dict[str, Any]) -> None:
    """Write ``record`` as JSON to ``path`` (directories made; replaced in one rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(record, indent=2, sort_keys=True, default=str) + "\n")
    os.replace(tmp, path)


def _run(args: argparse.Namespace) -> int:
    """Import the benchmark only when it runs (its peers may be heavy), then parse its options."""
    mod = importlib.import_module(f"bench.{args.bench_name}")
    bp = argparse.ArgumentParser(
        prog=f"comanip bench {args.bench_name}",
        description=(mod.__doc__ or "").strip().splitlines()[0],
    )
    bp.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    bp.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"result file (default: bench/results/{args.bench_name}.json under the checkout, "
        "else under the current directory; scenarios on a site: scenarios_<site>.json, with "
        "--base B: scenarios[_<site>]_<B>.json, --strategy two-finger: ..._two_finger.json)",
    )
    mod.add_arguments(bp)
    bargs = bp.parse_args(args.bench_args)
    # Taken before the run: the bench's own processes would raise the load average.
    machine = machine_facts(args.bench_name)
    started = dt.datetime.now(dt.UTC)
    t0 = time.monotonic()
    result: dict[str, Any] = mod.run(bargs)
    # A bench whose options pick another world names its own result file (scenarios_lab).
    name = getattr(mod, "result_name", lambda _a: args.bench_name)(bargs)
    out = bargs.out or default_results_dir() / f"{name}.json"
    write_result(
        out,
        {
            "bench": args.bench_name,
            "argv": list(args.bench_args),
            "started_utc": started.isoformat(timespec="seconds"),
            "timestamp_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "wall_s": round(time.monotonic() - t0, 3),
            "machine": machine,
            "result": result,
        },
    )
    if bargs.json:
        print(json.dumps(result, sort_keys=True))
    else:
        width = max((len(k) for k in result), default=0)
        for k, v in result.items():
            print(f"{k:<{width}}  {v}")
    print(f"result written to {out}", file=sys.stderr)
    return 0
