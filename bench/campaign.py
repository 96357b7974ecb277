"""Scenario campaigns on Ray: each demo of ``comanip bench scenarios`` as a Ray task, with its
own fleet on the node that runs it.

A demo is a set of processes on that node's loopback (its own router on a free port, its own
report folder), so scenarios on one node never share a port or a folder and nothing crosses
between nodes but the task and its JSON result. Each task asks for ``cpus`` CPUs of Ray's
scheduler (a fleet's worth; 2 by default, what the thesis fleet needs to run), so a node runs
as many scenarios at once as it has CPUs for.

``address``: ``auto`` joins the Ray cluster this machine belongs to (``ray start``, or
``RAY_ADDRESS``), else starts a local instance; anything else is a cluster's address
(``ray://head:10001`` or ``head:6379``), given to :func:`ray.init` as it is.
"""

from __future__ import annotations

import socket
import statistics
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

RAY_AUTO = "auto"
CANCEL_WAIT_S = 60.0


@dataclass(frozen=True)
class DemoJob:
    """One demo of a campaign (the arguments of :func:`bench.scenarios._demo`)."""

    seed: int
    strategy: str
    rate: str
    oracle: bool
    timeout_s: float
    ideal: bool
    runs_dir: str
    site: str = "thesis"
    base: str = "omni"

    @property
    def name(self) -> str:
        return (
            ("" if self.site == "thesis" else f"{self.site}-")
            + f"seed{self.seed}"
            + ("-oracle" if self.oracle else "")
            + ("-ideal" if self.ideal else "")
            + ("" if self.base == "omni" else f"-{self.base}")
        )


def _node() -> dict[str, str]:
    import ray

    ctx = ray.get_runtime_context()
    return {"node_id": ctx.get_node_id(), "hostname": socket.gethostname()}


def _run_job(job: DemoJob) -> dict[str, Any]:
    """A demo on this node (a Ray worker's call), its result with the node that ran it."""
    from bench.scenarios import _demo

    t0 = time.time()
    runs = Path(job.runs_dir) / job.name
    out = _demo(job, runs)
    return {**out, "node": {**_node(), "started": t0, "finished": time.time()}}


def run_campaign(jobs: list[DemoJob], address: str, cpus: float) -> list[dict[str, Any]]:
    """Every job as a Ray task; the results in the order of ``jobs``."""
    if not cpus > 0:
        raise ValueError(f"--cpus-per-scenario {cpus} is not valid: give a positive number")
    import ray

    started_here = not ray.is_initialized()
    if started_here:
        # auto: join the cluster this machine belongs to, else start a local instance.
        kwargs: dict[str, Any] = {"address": None if address == RAY_AUTO else address}
        ray.init(**kwargs, include_dashboard=False, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=cpus, max_retries=0)(_run_job)
        refs = [task.remote(j) for j in jobs]
        try:
            return list(ray.get(refs))
        except BaseException:
            # Stopped: a running task gets a KeyboardInterrupt, on which its demo stops its
            # processes (bench.scenarios._run_demo); give them that time before Ray goes.
            for r in refs:
                ray.cancel(r)
            ray.wait(refs, num_returns=len(refs), timeout=CANCEL_WAIT_S)
            raise
    finally:
        if started_here:
            ray.shutdown()


def node_throughput(results: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per node (pure): scenarios run, the span from its first start to its last finish [s],
    scenarios per hour over that span, and the median wall time of one."""
    by_node: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in results:
        node = r.get("node")
        if node:
            by_node[str(node["node_id"])].append(r)
    out: dict[str, dict[str, Any]] = {}
    for nid, rs in sorted(by_node.items()):
        span = max(r["node"]["finished"] for r in rs) - min(r["node"]["started"] for r in rs)
        walls = [float(r.get("wall_s") or 0.0) for r in rs]
        out[nid] = {
            "hostname": rs[0]["node"]["hostname"],
            "scenarios": len(rs),
            "span_s": round(span, 1),
            "scenarios_per_hour": round(3600.0 * len(rs) / span, 2) if span > 0 else None,
            "median_wall_s": round(statistics.median(walls), 1),
        }
    return out
