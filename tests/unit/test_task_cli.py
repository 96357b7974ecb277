"""``comanip task carry``'s arguments: a bad mass is refused with the value and what is valid."""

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
