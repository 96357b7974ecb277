"""A harness for tests and benchmarks: a Zenoh router in the test process on 127.0.0.1 (multicast off), real
``comanip`` processes connected to it as clients, and an observer that records what they
publish. Stopped with SIGINT through :class:`common.process.ManagedProcess`."""

from __future__ import annotations

import queue
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from common.keys import Keys
from common.messages import Message, decode, decode_any, encode
from common.process import ManagedProcess, comanip_command
from common.zenoh_config import ZenohSettings, free_tcp_port
from sim.site_map import agent_world_args
from sim.world_config import load_world


class Fleet:
    """Processes on one loopback router. Use as a context manager."""

    def __init__(self, tmp: Path, fleet: str = "test", observe: tuple[str, ...] = ("**",)) -> None:
        """``observe``: the key expressions, under the fleet's root, whose samples this observer
        records (everything by default). A benchmark names only what it measures: this process
        is also the router, and decoding every joint state, command and lidar sweep costs a
        large share of a core that the agents it measures need."""
        self.tmp = tmp
        self.observe = observe
        port = free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.router = ZenohSettings(
            mode="router", listen=[self.endpoint], multicast_scouting=False, fleet=fleet
        )
        self.client = ZenohSettings(
            mode="client", connect=[self.endpoint], multicast_scouting=False, fleet=fleet
        )
        self.keys: Keys = self.client.keys
        self.procs: dict[str, ManagedProcess] = {}
        self.cond = threading.Condition()
        self.samples: dict[str, list[tuple[float, Message]]] = defaultdict(list)
        self.alive: set[str] = set()
        self.max_samples = 5000  # per key; the oldest fifth goes when a key has more
        self.session: Any = None
        # Samples are decoded off Zenoh's threads: this process is the router, and a callback
        # that decodes (a scan is thousands of points) under a GIL the test's own thread holds
        # stalls the links it routes, and the agents go without driver states.
        self._inbox: queue.SimpleQueue[tuple[str, float, bytes] | None] = queue.SimpleQueue()
        self._decoder: threading.Thread | None = None
        self._map_args: list[str] | None = None

    def __enter__(self) -> Fleet:
        self._decoder = threading.Thread(
            target=self._decode_loop, name="fleet-decoder", daemon=True
        )
        self._decoder.start()
        self.session = zenoh.open(self.router.to_config())
        self._subs = [
            self.session.declare_subscriber(f"{self.keys.root}/{e}", self._on_sample)
            for e in self.observe
        ]
        self._subs.append(
            self.session.liveliness().declare_subscriber(
                f"{self.keys.root}/**", self._on_alive, history=True
            )
        )
        return self

    def __exit__(self, *exc: object) -> None:
        for p in list(self.procs.values()):
            p.stop(timeout_s=8.0)
        for s in self._subs:
            s.undeclare()
        self.session.close()
        self._inbox.put(None)
        if self._decoder is not None:
            self._decoder.join(timeout=5.0)

    def _on_sample(self, sample: Any) -> None:
        self._inbox.put((str(sample.key_expr), time.monotonic(), sample.payload.to_bytes()))

    def _decode_loop(self) -> None:
        while True:
            item = self._inbox.get()
            if item is None:
                return
            key, t, raw = item
            try:
                msg = decode_any(raw)
            except Exception:
                continue
            with self.cond:
                lst = self.samples[key]
                lst.append((t, msg))
                if len(lst) > self.max_samples:
                    del lst[: self.max_samples // 5]
                self.cond.notify_all()

    def _on_alive(self, sample: Any) -> None:
        with self.cond:
            k = str(sample.key_expr)
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(k)
            else:
                self.alive.discard(k)
            self.cond.notify_all()

    def start(self, name: str, *args: str) -> ManagedProcess:
        argv = comanip_command(*args, *self.client.to_args())
        p = ManagedProcess(name, argv, self.tmp / f"{name}.log").start()
        self.procs[name] = p
        return p

    def start_sim(self, world_file: Path, rate: str = "1.0", name: str = "sim") -> ManagedProcess:
        # The agents started after it localize on this world's site map.
        self._map_args = agent_world_args(load_world(world_file), self.tmp / "site")
        return self.start(name, "sim", "--world", str(world_file), "--rate", rate)

    def start_agent(self, robot: str, *extra: str) -> ManagedProcess:
        """An agent; on the site map of the world :meth:`start_sim` started, unless ``extra``
        names a ``--map``."""
        maps = self._map_args if self._map_args is not None and "--map" not in extra else []
        return self.start(f"agent-{robot}", "agent", "--robot", robot, *maps, *extra)

    def wait_alive(self, keys: set[str], timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not keys <= self.alive:
                dead = [
                    f"{n}:\n{p.output()[-3000:]}" for n, p in self.procs.items() if not p.alive()
                ]
                assert not dead, "process exited:\n" + "\n".join(dead)
                left = deadline - time.monotonic()
                assert left > 0, f"not alive after {timeout_s} s: {sorted(keys - self.alive)}"
                self.cond.wait(min(left, 0.5))

    def wait_gone(self, keys: set[str], timeout_s: float = 30.0) -> None:
        """Until every liveliness token in ``keys`` is withdrawn (a killed process's token goes
        when its session closes, a moment after the kill)."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while keys & self.alive:
                left = deadline - time.monotonic()
                assert left > 0, f"still alive after {timeout_s} s: {sorted(keys & self.alive)}"
                self.cond.wait(min(left, 0.2))

    def wait_for(
        self, key: str, pred: Callable[[Message], bool], timeout_s: float, after: float = 0.0
    ) -> tuple[float, Message]:
        """The first message on ``key`` received after monotonic time ``after`` with ``pred``."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                for t, m in self.samples.get(key, []):
                    if t >= after and pred(m):
                        return t, m
                left = deadline - time.monotonic()
                if left <= 0:
                    last = self.samples.get(key, [])[-1:]
                    raise AssertionError(
                        f"no matching message on {key} within {timeout_s} s; last: {last}"
                        f"{self._diagnosis()}"
                    )
                self.cond.wait(min(left, 0.2))

    def _diagnosis(self) -> str:
        """What a timed-out wait should say besides its key: processes that exited (with the
        end of their logs) and how far this observer's decoding is behind."""
        dead = [
            f"\n{n} exited (rc {p.returncode}):\n{p.output()[-2000:]}"
            for n, p in self.procs.items()
            if not p.alive()
        ]
        return f"; {self._inbox.qsize()} samples queued for decoding{''.join(dead)}"

    def latest(self, key: str) -> Message | None:
        with self.cond:
            lst = self.samples.get(key, [])
            return lst[-1][1] if lst else None

    def query(
        self, key: str, msg: Message | bytes, cls: type[Message], timeout_s: float = 15.0
    ) -> Message | None:
        payload = msg if isinstance(msg, bytes) else encode(msg)
        for r in self.session.get(key, payload=payload, timeout=timeout_s):
            if r.ok is not None:
                return decode(cls, r.ok.payload.to_bytes())
        return None

    def put(self, key: str, payload: bytes) -> None:
        # Block rather than drop when the link is congested: a test that sends a burst wants
        # every message to arrive.
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
