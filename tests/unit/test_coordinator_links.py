"""When a robot's Zenoh session with the coordinator looks split, on fake wall time."""

from __future__ import annotations

from coordinator.links import (
    LIVELINESS_RECHECK_S,
    SPLIT_REOPEN_MIN_INTERVAL_S,
    SPLIT_SESSION_S,
    LinkWatch,
)


def test_a_robot_lost_for_the_split_time_reopens_the_session_once_per_loss() -> None:
    w = LinkWatch()
    w.on_liveliness("d1", True, 0.0)
    assert w.split_robot(100.0) is None  # alive: nothing to heal
    w.on_liveliness("d1", False, 100.0)
    assert w.split_robot(100.0 + SPLIT_SESSION_S - 0.1) is None
    assert w.split_robot(100.0 + SPLIT_SESSION_S) == "d1"
    w.reopened(100.0 + SPLIT_SESSION_S)
    assert w.split_robot(200.0) is None  # this loss was healed already
    # Back and lost again: a new loss, healed once more, but not sooner than the interval.
    w.on_liveliness("d1", True, 201.0)
    w.on_liveliness("d1", False, 202.0)
    assert w.split_robot(202.0 + SPLIT_SESSION_S) == "d1"
    w.reopened(202.0 + SPLIT_SESSION_S)
    w.on_liveliness("d2", False, 210.0)
    assert w.split_robot(210.0 + SPLIT_SESSION_S) is None
    assert w.split_robot(202.0 + SPLIT_SESSION_S + SPLIT_REOPEN_MIN_INTERVAL_S) == "d2"


def test_a_robot_never_seen_alive_is_no_split() -> None:
    w = LinkWatch()
    heard = w.on_state("d1", stopped=False, wall_s=0.0)
    assert not heard.first and heard.ask  # its token is asked for, but it was never lost
    assert w.split_robot(100.0) is None


def test_states_from_a_lost_robot_ask_for_its_token_once_a_second() -> None:
    w = LinkWatch()
    w.on_liveliness("d1", True, 0.0)
    assert w.on_state("d1", stopped=False, wall_s=0.5) == w.on_state("d1", False, 0.6)
    assert not w.on_state("d1", stopped=False, wall_s=0.7).ask  # alive: nothing to ask
    w.on_liveliness("d1", False, 1.0)
    first = w.on_state("d1", stopped=False, wall_s=1.1)
    assert first.first and first.ask
    again = w.on_state("d1", stopped=False, wall_s=1.1 + LIVELINESS_RECHECK_S / 2)
    assert not again.first and not again.ask
    assert w.on_state("d1", stopped=False, wall_s=1.1 + LIVELINESS_RECHECK_S).ask
    # A robot that stops on its way down is not heard while lost.
    assert not w.on_state("d1", stopped=True, wall_s=10.0).ask


def test_a_robot_that_shut_down_is_no_split() -> None:
    w = LinkWatch()
    w.on_liveliness("d1", True, 0.0)
    w.on_state("d1", stopped=False, wall_s=1.0)
    w.on_state("d1", stopped=True, wall_s=2.0)  # its agent stops the robot, then leaves
    w.on_liveliness("d1", False, 2.01)
    assert w.split_robot(2.01 + 10 * SPLIT_SESSION_S) is None
    # Back and moving, then lost without a word: that loss may be a split.
    w.on_liveliness("d1", True, 100.0)
    w.on_state("d1", stopped=False, wall_s=100.1)
    w.on_liveliness("d1", False, 101.0)
    assert w.split_robot(101.0 + SPLIT_SESSION_S) == "d1"
