"""``comanip task carry``'s arguments (a bad mass, priority or deadline is refused with the value
and what is valid) and `task list`'s line."""

from __future__ import annotations

import argparse

import pytest

from coordinator.task_cli import register


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="comanip")
    register(p.add_subparsers(dest="command"))
    return p


def test_a_declared_mass_reaches_the_task() -> None:
    args = _parser().parse_args(["task", "carry", "--to", "1,0,0", "--mass", "1.25"])
    assert args.mass == 1.25
    assert _parser().parse_args(["task", "carry", "--to", "1,0,0"]).mass is None


@pytest.mark.parametrize("bad", ["0", "-2", "heavy", "nan", "101"])
def test_a_mass_that_is_no_mass_is_refused_with_its_value(bad, capsys) -> None:
    with pytest.raises(SystemExit):
        _parser().parse_args(["task", "carry", "--to", "1,0,0", "--mass", bad])
    err = capsys.readouterr().err
    assert f"--mass {bad!r} is not valid: give kg, above 0, at most 100" in err


def test_a_priority_and_a_deadline_reach_the_task() -> None:
    args = _parser().parse_args(
        ["task", "carry", "--to", "1,0,0", "--priority", "7", "--deadline", "90"]
    )
    assert (args.priority, args.deadline) == (7, 90.0)
    plain = _parser().parse_args(["task", "carry", "--to", "1,0,0"])
    assert (plain.priority, plain.deadline) == (0, None)


@pytest.mark.parametrize(
    ("flag", "bad", "valid"),
    [
        ("--priority", "high", "an integer from -1000 to 1000"),
        ("--priority", "1001", "an integer from -1000 to 1000"),
        ("--priority", "2.5", "an integer from -1000 to 1000"),
        ("--deadline", "0", "seconds after submission, above 0, at most 86400"),
        ("--deadline", "soon", "seconds after submission, above 0, at most 86400"),
        ("--deadline", "inf", "seconds after submission, above 0, at most 86400"),
    ],
)
def test_a_bad_priority_or_deadline_is_refused_with_its_value(flag, bad, valid, capsys) -> None:
    with pytest.raises(SystemExit):
        _parser().parse_args(["task", "carry", "--to", "1,0,0", flag, bad])
    err = capsys.readouterr().err
    assert f"{flag} {bad!r} is not valid: give {valid}" in err


def test_a_task_line_shows_team_eta_urgency_and_why_it_waits() -> None:
    import numpy as np

    from common.messages import TaskInfo, TaskSpec, TaskStatus
    from coordinator.task_cli import _describe

    spec = TaskSpec(object_id="box2", goal=np.array([1.0, 2.0, 0.0]), priority=3, deadline_s=60.0)
    busy = TaskInfo(
        task_id="t1",
        spec=spec,
        status=TaskStatus.ACTIVE,
        phase="approach",
        robots=["d1", "d2"],
        created=10.0,
        eta=14.5,
    )
    line = _describe(busy)
    assert "team d1,d2" in line and "ETA t = 14.5 s" in line
    assert "priority 3" in line and "due t = 70.0 s" in line
    waits = TaskInfo(
        task_id="t2", spec=spec, status=TaskStatus.PENDING, waiting="waiting for robots: x"
    )
    assert "team -" in _describe(waits) and "waiting for robots: x" in _describe(waits)


def test_an_object_named_by_where_it_is_reaches_the_task(capsys) -> None:
    args = _parser().parse_args(["task", "carry", "--to", "1,0,0", "--object-at", "1.5,-2"])
    assert args.object_at == (1.5, -2.0) and args.object is None
    with pytest.raises(SystemExit):
        _parser().parse_args(["task", "carry", "--to", "1,0,0", "--object-at", "1.5"])
    assert "--object-at '1.5' is not valid: give x,y [m], two finite numbers" in (
        capsys.readouterr().err
    )
    with pytest.raises(SystemExit):  # a name or a place, not both
        _parser().parse_args(
            ["task", "carry", "--to", "1,0,0", "--object", "box1", "--object-at", "1,2"]
        )
