"""bench.faults' summary: recovery counted by completion, the former criterion beside it, and
the faults that were not reached named."""

from __future__ import annotations

from bench.faults import summarize
from lab.faults import FaultResult


def _res(fault: str, **kw: object) -> FaultResult:
    r = FaultResult(fault, "approach", "d1")
    for k, v in kw.items():
        setattr(r, k, v)
    return r


def test_summary_counts_completion_and_names_the_faults_not_reached() -> None:
    results = [
        _res("partition-3s", injected=True, resumed=True, recovered=True, end="done"),
        # Resumed after healing, but the task then failed: not recovered.
        _res("kill-agent", injected=True, resumed=True, recovered=False, end="failed: grasp lost"),
        _res("netem", injected=True, resumed=False, recovered=False, end="not ended"),
        _res("restart-sim"),
    ]
    counts = {"tasks_lost": 0, "process_crashes": 0, "tasks_submitted": 4, "unclean_exits": 0}
    out = summarize(results, counts, {"malformed_sent": 0})
    assert out["faults_injected"] == 3
    assert out["faults_not_reached"] == 1
    assert out["faults_not_reached_which"] == ["restart-sim at approach"]
    assert out["unrecovered"] == 2
    assert out["unresumed"] == 1
    assert out["resumed_not_completed"] == 1
    assert out["tasks_done_box_at_goal"] == 1
    assert out["malformed_sent"] == 0
    assert [r["end"] for r in out["results"]] == ["done", "failed: grasp lost", "not ended", ""]
