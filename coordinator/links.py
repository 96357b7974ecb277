"""When a robot's Zenoh session with this coordinator looks split, and when to ask a robot for
its liveliness token. Pure: wall time [s] comes from the arguments; the node does the asking
and the reopening.

A robot lost for ``SPLIT_SESSION_S``, its states arriving or not, may have a split session with
this coordinator: a reconnect that joined its stale session leaves one side without the other's
declarations (eclipse-zenoh/zenoh#2806), so a split can carry nothing either way. Reopening this
coordinator's session (a new Zenoh id) heals it; once per loss of a robot, and not more often
than ``SPLIT_REOPEN_MIN_INTERVAL_S``. A robot whose last state before its token went was
``stopped`` shut down (an agent stops its robot and says so before it withdraws its token): no
split, nothing to heal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# How often a robot that is lost but heard from is asked for its liveliness token [s].
LIVELINESS_RECHECK_S = 1.0
SPLIT_SESSION_S = 5.0
SPLIT_REOPEN_MIN_INTERVAL_S = 20.0


@dataclass
class _Link:
    alive: bool = False
    lost_since: float | None = None  # when its liveliness was withdrawn [s, wall]
    heard_lost_since: float | None = None  # since when states come while it is lost [s, wall]
    recheck_at: float = -math.inf  # when its token was last asked for [s, wall]
    reopened_for: float | None = None  # the loss (lost_since) the session was reopened for
    stopped: bool = False  # its last state's mode was stopped
    left: bool = False  # it was stopped when its token went: a shutdown, not a split


@dataclass(frozen=True)
class HeardWhileLost:
    """What a robot's state tells while its liveliness is withdrawn: ``first``: the first such
    state of this loss (worth a log line); ``ask``: time to ask for its token again."""

    first: bool
    ask: bool


class LinkWatch:
    def __init__(self) -> None:
        self._links: dict[str, _Link] = {}
        self.reopened_at = -math.inf  # [s, wall]

    def _link(self, rid: str) -> _Link:
        return self._links.setdefault(rid, _Link())

    def on_liveliness(self, rid: str, alive: bool, wall_s: float) -> None:
        e = self._link(rid)
        e.alive = alive
        e.lost_since = None if alive else wall_s
        e.left = not alive and e.stopped
        e.heard_lost_since = None

    def on_state(self, rid: str, stopped: bool, wall_s: float) -> HeardWhileLost:
        """A state of ``rid`` came (``stopped``: its mode is stopped, a robot shutting down)."""
        e = self._link(rid)
        e.stopped = stopped
        heard_lost = not e.alive and not stopped
        first = heard_lost and e.heard_lost_since is None and e.lost_since is not None
        if first:
            e.heard_lost_since = wall_s
        ask = heard_lost and wall_s - e.recheck_at >= LIVELINESS_RECHECK_S
        if ask:
            e.recheck_at = wall_s
        return HeardWhileLost(first, ask)

    def split_robot(self, wall_s: float) -> str | None:
        """A robot whose session with this coordinator may be split, if it is time to reopen
        the session for it (then counted as done for this loss)."""
        if wall_s - self.reopened_at < SPLIT_REOPEN_MIN_INTERVAL_S:
            return None
        for rid, e in self._links.items():
            if e.alive or e.left or e.lost_since is None or e.reopened_for == e.lost_since:
                continue
            if wall_s - e.lost_since >= SPLIT_SESSION_S:
                e.reopened_for = e.lost_since
                return rid
        return None

    def reopened(self, wall_s: float) -> None:
        self.reopened_at = wall_s
        for e in self._links.values():
            e.heard_lost_since = None
