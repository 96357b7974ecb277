"""Managed child processes: start ``comanip ...`` commands, stop them with SIGINT (then SIGTERM,
then SIGKILL), and never leave one behind, even when the parent fails or is interrupted.

Used by the demo and by the tests that start real processes.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path

_LIVE: set[ManagedProcess] = set()
_LIVE_LOCK = threading.Lock()


def comanip_command(*args: str) -> list[str]:
    """The command line that runs ``comanip <args>`` with this interpreter."""
    return [sys.executable, "-m", "comanip", *args]


class ManagedProcess:
    """A child process in its own process group, its output kept (last lines) or written to a
    log file."""

    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        log_path: str | Path | None = None,
        env: dict[str, str] | None = None,
        keep_lines: int = 400,
    ) -> None:
        self.name = name
        self.argv = list(argv)
        self.log_path = Path(log_path) if log_path else None
        self.env = {**os.environ, **(env or {})}
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.env.setdefault("COMANIP_LOG", "INFO")
        self.lines: deque[str] = deque(maxlen=keep_lines)
        self.proc: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None
        self._line_event = threading.Condition()

    def start(self) -> ManagedProcess:
        self.proc = subprocess.Popen(
            self.argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=self.env,
            start_new_session=True,
        )
        with _LIVE_LOCK:
            _LIVE.add(self)
        self._reader = threading.Thread(target=self._read, name=f"{self.name}-out", daemon=True)
        self._reader.start()
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        log = self.log_path.open("a") if self.log_path else None
        try:
            for line in self.proc.stdout:
                with self._line_event:
                    self.lines.append(line.rstrip("\n"))
                    self._line_event.notify_all()
                if log:
                    log.write(line)
                    log.flush()
        finally:
            if log:
                log.close()

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def output(self) -> str:
        with self._line_event:
            return "\n".join(self.lines)

    def wait_for_line(self, text: str, timeout_s: float) -> bool:
        """Wait until a line containing ``text`` has been printed (or the process exits)."""
        deadline = time.monotonic() + timeout_s
        with self._line_event:
            while True:
                if any(text in line for line in self.lines):
                    return True
                if not self.alive():
                    return False
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._line_event.wait(min(left, 0.2))

    def signal(self, sig: int) -> None:
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.pid, sig)

    def kill(self) -> None:
        """SIGKILL the whole process group (fault injection)."""
        self.signal(signal.SIGKILL)
        if self.proc is not None:
            self.proc.wait(timeout=10)
        self._forget()

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
        if self.proc is None:
            return None
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if not self.alive():
                break
            self.signal(sig)
            try:
                self.proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        if self._reader is not None:
            self._reader.join(timeout=2.0)
        self._forget()
        return self.proc.poll()

    def _forget(self) -> None:
        with _LIVE_LOCK:
            _LIVE.discard(self)

    def __enter__(self) -> ManagedProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def stop_all() -> None:
    """Stop every process this interpreter started and has not stopped yet."""
    with _LIVE_LOCK:
        procs = list(_LIVE)
    for p in procs:
        p.signal(signal.SIGINT)
    deadline = time.monotonic() + 8.0
    for p in procs:
        while p.alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        if p.alive():
            p.signal(signal.SIGKILL)
        p._forget()


atexit.register(stop_all)
