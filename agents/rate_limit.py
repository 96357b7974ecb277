"""A sliding-window rate limit on network input (the agent's queryables)."""

from __future__ import annotations

import threading
import time
from collections import deque


class RateLimiter:
    """At most ``rate`` events per second (sliding one-second window). Thread-safe."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.events: deque[float] = deque()
        self.lock = threading.Lock()

    def allow(self, now: float | None = None) -> bool:
        """Whether one more event at ``now`` (monotonic seconds; the clock's now by default)
        stays within the rate; an allowed event counts."""
        t = time.monotonic() if now is None else now
        with self.lock:
            while self.events and t - self.events[0] > 1.0:
                self.events.popleft()
            if len(self.events) >= self.rate:
                return False
            self.events.append(t)
            return True
