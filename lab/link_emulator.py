"""A user-space delay line for a kernel without ``sch_netem``: ``tc netem delay D J loss L``.

iptables sends the packets of one link to an NFQUEUE; this process takes each one, drops it
with probability ``loss``, and otherwise accepts it ``delay ± jitter`` ms (uniform, as netem's
default) after it arrived. Like netem with jitter, packets may be reordered. It speaks the
kernel's nfnetlink_queue protocol directly over a netlink socket (no C library needed), in
metadata-only copy mode, so no packet bytes cross into user space.

Run inside the namespace of the link (see :meth:`lab.netns.NetLab.impair`):

    python -m lab.link_emulator --queue 7 --delay-ms 100 --jitter-ms 50 --loss 0.1

It prints ``bound`` once the queue is bound, and its counts when it stops (SIGTERM or SIGINT).
"""

from __future__ import annotations

import argparse
import heapq
import random
import signal
import socket
import struct
import sys
import threading
import time

NETLINK_NETFILTER = 12
NFNL_SUBSYS_QUEUE = 3
NFQNL_MSG_PACKET, NFQNL_MSG_VERDICT, NFQNL_MSG_CONFIG = 0, 1, 2
NFQA_CFG_CMD, NFQA_CFG_PARAMS, NFQA_CFG_QUEUE_MAXLEN = 1, 2, 3
NFQNL_CFG_CMD_BIND = 1
NFQNL_COPY_META = 1
NFQA_PACKET_HDR = 1
NFQA_VERDICT_HDR = 2
NF_DROP, NF_ACCEPT = 0, 1
NLM_F_REQUEST, NLM_F_ACK = 1, 4
NLMSG_ERROR = 2
QUEUE_MAXLEN = 8192


def _attr(kind: int, payload: bytes) -> bytes:
    a = struct.pack("=HH", 4 + len(payload), kind) + payload
    return a + b"\0" * (-len(a) % 4)


def _message(
    msg_type: int, queue: int, attrs: bytes, seq: int, flags: int = NLM_F_REQUEST
) -> bytes:
    body = struct.pack("=BBH", socket.AF_UNSPEC, 0, socket.htons(queue)) + attrs
    return (
        struct.pack("=IHHII", 16 + len(body), (NFNL_SUBSYS_QUEUE << 8) | msg_type, flags, seq, 0)
        + body
    )


def _packet_ids(data: bytes) -> list[int]:
    """The packet ids of the NFQNL_MSG_PACKET messages in one netlink datagram."""
    ids, off = [], 0
    while off + 16 <= len(data):
        length, mtype = struct.unpack_from("=IH", data, off)
        if length < 16:
            break
        if mtype == (NFNL_SUBSYS_QUEUE << 8) | NFQNL_MSG_PACKET:
            a = off + 20  # nlmsghdr (16) + nfgenmsg (4)
            while a + 4 <= off + length:
                alen, akind = struct.unpack_from("=HH", data, a)
                if alen < 4:
                    break
                if akind & 0x7FFF == NFQA_PACKET_HDR:
                    ids.append(struct.unpack_from("!I", data, a + 4)[0])
                    break
                a += (alen + 3) & ~3
        elif mtype == NLMSG_ERROR:
            err = struct.unpack_from("=i", data, off + 16)[0]
            if err != 0:
                raise OSError(-err, f"nfnetlink_queue error {err}")
        off += (length + 3) & ~3
    return ids


class DelayLine:
    def __init__(
        self, queue: int, delay_ms: float, jitter_ms: float, loss: float, seed: int
    ) -> None:
        self.queue = queue
        self.delay_s, self.jitter_s, self.loss = delay_ms / 1e3, jitter_ms / 1e3, loss
        self.rng = random.Random(seed)
        self.sock = socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, NETLINK_NETFILTER)
        for opt in (33, socket.SO_RCVBUF):  # SO_RCVBUFFORCE (root), else the plain limit
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, opt, 8 << 20)
                break
            except OSError:
                continue
        self.sock.bind((0, 0))
        self.seq = 0
        self.pending: list[tuple[float, int]] = []
        self.cond = threading.Condition()
        self.stop = threading.Event()
        self.counts = {"received": 0, "dropped": 0, "accepted": 0}

    def _send(self, msg_type: int, attrs: bytes, flags: int = NLM_F_REQUEST) -> None:
        self.seq += 1
        self.sock.send(_message(msg_type, self.queue, attrs, self.seq, flags))

    def bind(self) -> None:
        self._send(
            NFQNL_MSG_CONFIG,
            _attr(NFQA_CFG_CMD, struct.pack("!BxH", NFQNL_CFG_CMD_BIND, socket.AF_INET)),
            NLM_F_REQUEST | NLM_F_ACK,
        )
        _packet_ids(self.sock.recv(65536))  # the ack (raises on an error)
        params = _attr(NFQA_CFG_PARAMS, struct.pack("!IB", 0, NFQNL_COPY_META))
        params += _attr(NFQA_CFG_QUEUE_MAXLEN, struct.pack("!I", QUEUE_MAXLEN))
        self._send(NFQNL_MSG_CONFIG, params, NLM_F_REQUEST | NLM_F_ACK)
        _packet_ids(self.sock.recv(65536))

    def _verdict(self, packet_id: int, verdict: int) -> None:
        self._send(
            NFQNL_MSG_VERDICT, _attr(NFQA_VERDICT_HDR, struct.pack("!II", verdict, packet_id))
        )

    def receive(self) -> None:
        self.sock.settimeout(0.2)
        while not self.stop.is_set():
            try:
                data = self.sock.recv(1 << 16)
            except TimeoutError:
                continue
            except OSError as exc:
                if exc.errno == 105:  # ENOBUFS: the kernel queue overflowed; those packets are lost
                    continue
                raise
            now = time.monotonic()
            for pid in _packet_ids(data):
                self.counts["received"] += 1
                if self.rng.random() < self.loss:
                    self.counts["dropped"] += 1
                    self._verdict(pid, NF_DROP)
                    continue
                due = now + self.delay_s + self.rng.uniform(-self.jitter_s, self.jitter_s)
                with self.cond:
                    heapq.heappush(self.pending, (due, pid))
                    self.cond.notify()

    def release(self) -> None:
        while not self.stop.is_set():
            with self.cond:
                while not self.pending and not self.stop.is_set():
                    self.cond.wait(0.2)
                if not self.pending:
                    continue
                due, pid = self.pending[0]
                wait = due - time.monotonic()
                if wait > 0:
                    self.cond.wait(wait)
                    continue
                heapq.heappop(self.pending)
            self.counts["accepted"] += 1
            self._verdict(pid, NF_ACCEPT)

    def run(self) -> None:
        self.bind()
        print("bound", flush=True)
        rel = threading.Thread(target=self.release, daemon=True)
        rel.start()
        try:
            self.receive()
        finally:
            self.stop.set()
            with self.cond:
                self.cond.notify_all()
            rel.join(timeout=1.0)
            # Whatever is still queued passes when the queue is unbound (the socket closes).
            self.sock.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m lab.link_emulator", description=__doc__.splitlines()[0]
    )
    p.add_argument("--queue", type=int, default=7, help="NFQUEUE number (0-65535)")
    p.add_argument("--delay-ms", type=float, required=True)
    p.add_argument("--jitter-ms", type=float, default=0.0)
    p.add_argument("--loss", type=float, default=0.0, help="drop probability, 0-1")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    line = DelayLine(a.queue, a.delay_ms, a.jitter_ms, a.loss, a.seed)

    def _stop(*_: object) -> None:
        line.stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        line.run()
    except OSError as exc:
        print(f"link emulator failed: {exc}", flush=True)
        return 1
    print(f"link emulator stopped: {line.counts}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
