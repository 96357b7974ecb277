"""``comanip bench fleet``'s scale run on a small fleet: the joint assignment is never worse for
the most urgent class than the sequential peer, never inverts priorities, and bad sizes are
refused with the value."""

from __future__ import annotations

import argparse

import pytest

from bench import fleet


def _args(**kw: int) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    fleet.add_arguments(p)
    args = p.parse_args([])
    for k, v in {"robots": 10, "tasks": 5, "classes": 2, "repeats": 6, **kw}.items():
        setattr(args, k, v)
    return args


def test_the_scale_run_reports_the_joint_assignment_against_the_sequential_one() -> None:
    out = fleet.run(_args())
    assert out["priority_inversions"] == 0
    assert out["top_class_rounds"] > 0
    assert out["top_class_makespan_ratio_median"] >= 1.0 - 1e-9
    assert out["top_class_makespan_ratio_max"] >= out["top_class_makespan_ratio_median"]
    assert out["tasks_served_joint"] >= 1 and out["assign_ms_p95"] >= out["assign_ms_p50"] > 0


@pytest.mark.parametrize(("name", "bad"), [("robots", 1), ("tasks", 0), ("repeats", 0)])
def test_a_size_that_is_no_size_is_refused_with_its_value(name: str, bad: int) -> None:
    with pytest.raises(ValueError, match=f"--{name} {bad} is not valid"):
        fleet.run(_args(**{name: bad}))
