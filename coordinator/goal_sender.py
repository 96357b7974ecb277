"""The coordinator's goal sender: each robot's goals from a thread of its own."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

log = logging.getLogger("comanip.coordinator")


class GoalSender:
    """Sends each robot's goals from a thread of its own, the newest goal only.

    A send can block: Zenoh queues a query on a congested link, and a link that went down
    silently stays congested until its lease runs out. On the coordinator's tick that would
    stall every task (the partners' holds too) for as long; here only that robot's own goals
    wait, and a goal that is still waiting when a newer one comes is replaced by it."""

    def __init__(self, send: Any) -> None:
        self._send = send  # send(key, payload, handler) -> None
        self._cond = threading.Condition()
        self._pending: dict[str, tuple[str, bytes, Any]] = {}
        self._threads: dict[str, threading.Thread] = {}
        self._stopped = False

    def send(self, rid: str, key: str, payload: bytes, handler: Any) -> None:
        with self._cond:
            if self._stopped:
                return
            self._pending[rid] = (key, payload, handler)
            if rid not in self._threads:
                t = threading.Thread(
                    target=self._loop, args=(rid,), name=f"goals-{rid}", daemon=True
                )
                self._threads[rid] = t
                t.start()
            self._cond.notify_all()

    def _loop(self, rid: str) -> None:
        while True:
            with self._cond:
                while rid not in self._pending and not self._stopped:
                    self._cond.wait()
                if self._stopped:
                    return
                key, payload, handler = self._pending.pop(rid)
            try:
                self._send(key, payload, handler)
            except Exception:  # a session closing under a send; the next goal tries again
                log.exception("sending a goal to %s failed", rid)

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop every robot's thread, waiting ``timeout_s`` in all (a send blocked on a
        congested link is left to the process's exit)."""
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
        deadline = time.monotonic() + timeout_s
        for t in self._threads.values():
            t.join(max(deadline - time.monotonic(), 0.0))
