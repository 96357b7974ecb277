"""A private test network of Linux network namespaces: one namespace per host on one bridge.

Used by the fault tests and ``comanip bench faults``: the simulator, the coordinator, every
agent and an observer each get a namespace of their own with one interface (``eth0``) on a
bridge that lives in a further "switch" namespace. Addresses (``10.77.0.0/24`` by default) exist
only inside those namespaces, so nothing the processes send can leave the lab; multicast (Zenoh
scouting) stays on the bridge.

Faults:

* :meth:`NetLab.link_down` / :meth:`NetLab.link_up`: the host's cable pulled and put back (its
  ``eth0`` goes down; a down link is a partition of that host from all others).
* :meth:`NetLab.impair`: delay, jitter and loss on one host's link, both directions. With the
  kernel's ``sch_netem`` this is ``tc qdisc ... netem``; a kernel built without it (such as this
  project's development machine) gets the same behaviour from :mod:`lab.link_emulator`, a
  user-space NFQUEUE delay line (iptables ``NFQUEUE`` is in every stock kernel). The backend in
  use is :attr:`Impairment.backend`.

Names are unique per lab (``cmf<pid>x<random>-<host>``) and embed the creating process id, so
:func:`remove_stale_labs` can delete what a crashed run left behind without touching a live one.
Needs root (``ip netns`` and ``iptables``), which the tests and the bench have.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import secrets
import shutil
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from common.errors import ComanipError

log = logging.getLogger("comanip.netns")

_LAB_NS = re.compile(r"^cmf(?P<pid>[0-9]+)x[0-9a-f]+-")
IFNAME = "eth0"


class NetLabError(ComanipError):
    """A namespace, link or impairment could not be set up."""


def _run(argv: Sequence[str], check: bool = True) -> subprocess.CompletedProcess[str]:
    p = subprocess.run(list(argv), capture_output=True, text=True, timeout=30)
    if check and p.returncode != 0:
        raise NetLabError(
            f"{' '.join(argv)} failed (exit {p.returncode}): {p.stderr.strip() or p.stdout.strip()}"
        )
    return p


def check_prerequisites() -> None:
    """Raise :class:`NetLabError` naming what is missing: root, ``ip`` (iproute2), ``iptables``."""
    if os.geteuid() != 0:
        raise NetLabError(
            "network-namespace fault tests need root (ip netns, iptables); run them as root"
        )
    for tool, pkg in (("ip", "iproute2"), ("tc", "iproute2"), ("iptables", "iptables")):
        if shutil.which(tool) is None:
            raise NetLabError(
                f"{tool!r} not found: install the Debian package {pkg} (make sysdeps does)"
            )


def list_namespaces() -> list[str]:
    out = _run(["ip", "netns", "list"], check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def remove_stale_labs() -> list[str]:
    """Delete lab namespaces whose creating process is gone (a crashed run). Returns their names."""
    removed = []
    for ns in list_namespaces():
        m = _LAB_NS.match(ns)
        if m and not Path(f"/proc/{m['pid']}").exists():
            _run(["ip", "netns", "del", ns], check=False)
            removed.append(ns)
    return removed


def netem_available() -> bool:
    """Whether the kernel has ``sch_netem`` (tried on a throw-away veth in a throw-away namespace)."""
    ns = f"cmf{os.getpid()}x{secrets.token_hex(3)}-probe"
    try:
        _run(["ip", "netns", "add", ns])
        _run(["ip", "-n", ns, "link", "add", "name", "va", "type", "veth", "peer", "name", "vb"])
        return (
            _run(
                [
                    "ip",
                    "netns",
                    "exec",
                    ns,
                    "tc",
                    "qdisc",
                    "add",
                    "dev",
                    "va",
                    "root",
                    "netem",
                    "delay",
                    "1ms",
                ],
                check=False,
            ).returncode
            == 0
        )
    finally:
        _run(["ip", "netns", "del", ns], check=False)


@dataclass
class Host:
    name: str
    ns: str
    ip: str
    port: str  # the bridge port (in the switch namespace) of this host's link

    def exec_argv(self, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside this host's namespace."""
        return ["ip", "netns", "exec", self.ns, *argv]


@dataclass
class Impairment:
    """Delay, jitter and loss on one host's link; :meth:`clear` removes it."""

    host: Host
    backend: str  # "netem" or "nfqueue"
    delay_ms: float
    jitter_ms: float
    loss: float
    proc: subprocess.Popen[bytes] | None = None
    _ports: list[tuple[str, str]] = field(
        default_factory=list
    )  # (namespace, device) with a netem qdisc

    def clear(self) -> None:
        if self.backend == "netem":
            for ns, dev in self._ports:
                _run(
                    ["ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root"],
                    check=False,
                )
        else:
            _run(self.host.exec_argv(["iptables", "-F"]), check=False)
            if self.proc is not None and self.proc.poll() is None:
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(timeout=5)


class NetLab:
    """Hosts in namespaces on a private bridge. Use as a context manager: everything it made is
    removed on exit, whatever happened inside."""

    def __init__(self, subnet: str = "10.77.0", netem: str = "auto") -> None:
        if not re.fullmatch(r"10\.\d{1,3}\.\d{1,3}", subnet):
            raise NetLabError(
                f"subnet {subnet!r} is not valid: give the first three octets of a 10.x.y.0/24 network"
            )
        if netem not in ("auto", "netem", "nfqueue"):
            raise NetLabError(f"netem backend {netem!r} is not valid: use auto, netem or nfqueue")
        self.subnet = subnet
        self.prefix = f"cmf{os.getpid()}x{secrets.token_hex(3)}"
        self.switch = f"{self.prefix}-sw"
        self.hosts: dict[str, Host] = {}
        self.impairments: list[Impairment] = []
        self._netem_choice = netem
        self._netem: bool | None = None

    # --- lifecycle ----------------------------------------------------------------------
    def __enter__(self) -> NetLab:
        check_prerequisites()
        remove_stale_labs()
        try:
            _run(["ip", "netns", "add", self.switch])
            _run(["ip", "-n", self.switch, "link", "add", "br0", "type", "bridge"])
            _run(["ip", "-n", self.switch, "link", "set", "br0", "up"])
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop impairments and delete every namespace of this lab (their links go with them)."""
        for imp in self.impairments:
            with contextlib.suppress(Exception):
                imp.clear()
        self.impairments.clear()
        for host in self.hosts.values():
            _run(["ip", "netns", "del", host.ns], check=False)
        _run(["ip", "netns", "del", self.switch], check=False)
        self.hosts.clear()

    def namespaces(self) -> list[str]:
        """This lab's namespaces that exist right now."""
        return [ns for ns in list_namespaces() if ns.startswith(self.prefix + "-")]

    # --- hosts --------------------------------------------------------------------------
    def add_host(self, name: str) -> Host:
        if not re.fullmatch(r"[a-z0-9]{1,12}", name) or name in self.hosts or name == "sw":
            raise NetLabError(
                f"host name {name!r} is not valid: 1-12 lower-case letters or digits, unique, not 'sw'"
            )
        idx = len(self.hosts) + 1
        if idx > 250:
            raise NetLabError("a lab has at most 250 hosts")
        host = Host(name, f"{self.prefix}-{name}", f"{self.subnet}.{idx}", f"p{idx}")
        self.hosts[name] = host
        _run(["ip", "netns", "add", host.ns])
        _run(
            [
                "ip",
                "link",
                "add",
                IFNAME,
                "netns",
                host.ns,
                "type",
                "veth",
                "peer",
                "name",
                host.port,
                "netns",
                self.switch,
            ]
        )
        _run(["ip", "-n", self.switch, "link", "set", host.port, "master", "br0"])
        _run(["ip", "-n", self.switch, "link", "set", host.port, "up"])
        _run(["ip", "-n", host.ns, "addr", "add", f"{host.ip}/24", "dev", IFNAME])
        _run(["ip", "-n", host.ns, "link", "set", "lo", "up"])
        _run(["ip", "-n", host.ns, "link", "set", IFNAME, "up"])
        self._routes(host)
        return host

    def _routes(self, host: Host) -> None:
        # Zenoh's multicast scouting (224.0.0.224) goes out of the lab interface, nowhere else.
        _run(["ip", "-n", host.ns, "route", "replace", "224.0.0.0/4", "dev", IFNAME])

    # --- faults -------------------------------------------------------------------------
    def link_down(self, name: str) -> None:
        """Partition ``name`` from every other host."""
        _run(["ip", "-n", self.hosts[name].ns, "link", "set", IFNAME, "down"])

    def link_up(self, name: str) -> None:
        host = self.hosts[name]
        _run(["ip", "-n", host.ns, "link", "set", IFNAME, "up"])
        self._routes(host)

    @property
    def netem_backend(self) -> str:
        if self._netem is None:
            self._netem = (
                netem_available() if self._netem_choice == "auto" else self._netem_choice == "netem"
            )
        return "netem" if self._netem else "nfqueue"

    def impair(
        self, name: str, delay_ms: float, jitter_ms: float, loss: float, seed: int = 0
    ) -> Impairment:
        """Delay (uniform in ``delay_ms ± jitter_ms``) and lose (probability ``loss``) every packet
        on ``name``'s link, in both directions."""
        if not (0 <= jitter_ms <= delay_ms <= 10_000 and 0.0 <= loss < 1.0):
            raise NetLabError(
                f"impairment delay {delay_ms} ms ± {jitter_ms} ms, loss {loss} is not valid: "
                "use 0 <= jitter <= delay <= 10000 ms and 0 <= loss < 1"
            )
        host = self.hosts[name]
        imp = Impairment(host, self.netem_backend, delay_ms, jitter_ms, loss)
        if imp.backend == "netem":
            spec = [
                "netem",
                "delay",
                f"{delay_ms}ms",
                f"{jitter_ms}ms",
                "loss",
                f"{loss * 100:.3f}%",
            ]
            for ns, dev in ((host.ns, IFNAME), (self.switch, host.port)):
                _run(["ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", *spec])
                imp._ports.append((ns, dev))
        else:
            queue = "7"
            argv = [
                sys.executable,
                "-m",
                "lab.link_emulator",
                "--queue",
                queue,
                "--delay-ms",
                str(delay_ms),
                "--jitter-ms",
                str(jitter_ms),
                "--loss",
                str(loss),
                "--seed",
                str(seed),
            ]
            imp.proc = subprocess.Popen(
                host.exec_argv(argv),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
            assert imp.proc.stdout is not None
            first = imp.proc.stdout.readline().decode().strip()
            if first != "bound":
                imp.proc.kill()
                rest = imp.proc.communicate(timeout=5)[0].decode()
                raise NetLabError(f"link emulator did not start on {name}: {first} {rest}")
            for chain, flag in (("OUTPUT", "-o"), ("INPUT", "-i")):
                _run(
                    host.exec_argv(
                        [
                            "iptables",
                            "-A",
                            chain,
                            flag,
                            IFNAME,
                            "-j",
                            "NFQUEUE",
                            "--queue-num",
                            queue,
                        ]
                    )
                )
        self.impairments.append(imp)
        return imp
