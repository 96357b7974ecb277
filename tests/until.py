"""Bounded loops for tests: step a state machine until a condition holds, or poll the world
until it does, never past a step count or a timeout. A loop that reaches its limit fails with
what it waited for and the last state it saw, instead of hanging until the test's timeout.

    res = run_until(advance, res, lambda r: r.state.phase == Phase.LIFT, max_steps=500,
                    what="the lift", show=lambda r: (r.state.phase, r.state.reason))
    wait_until(lambda: node.rejects.total >= 5, 15, "5 rejects", show=node.rejects.by_reason)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

S = TypeVar("S")
T = TypeVar("T")


def run_until(
    step: Callable[[S], S],
    state: S,
    done: Callable[[S], bool],
    *,
    max_steps: int,
    what: str,
    show: Callable[[S], object] = repr,
) -> S:
    """``state = step(state)`` until ``done(state)``, at most ``max_steps`` times; the state that
    is done (``state`` itself if it already is). A state machine stuck short of ``done`` (a
    failed or held task that steps to itself) raises AssertionError naming ``what`` and the
    last state, as ``show`` renders it."""
    for _ in range(max_steps):
        if done(state):
            return state
        state = step(state)
    if done(state):
        return state
    raise AssertionError(f"{what} not reached within {max_steps} steps; last: {show(state)}")


def poll_until(cond: Callable[[], T], timeout_s: float, poll_s: float = 0.01) -> T | None:
    """``cond()`` every ``poll_s`` [s] until it is truthy, for at most ``timeout_s`` [s]; its
    truthy value, or None at the timeout (for a caller that goes on to its own assertion)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        time.sleep(min(poll_s, left))  # the poll interval


def wait_until(
    cond: Callable[[], T],
    timeout_s: float,
    what: str,
    poll_s: float = 0.01,
    show: Callable[[], object] | None = None,
) -> T:
    """:func:`poll_until`, failing at the timeout with an AssertionError that names ``what``
    was awaited and, with ``show``, the last state it returns."""
    value = poll_until(cond, timeout_s, poll_s)
    if not value:
        last = f"; last: {show()}" if show is not None else ""
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}{last}")
    return value
