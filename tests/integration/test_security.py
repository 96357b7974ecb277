"""Zenoh's own security, as `comanip security init` sets it up, on real sessions over loopback.

Two setups, each with a router that enforces the ACL and every process a client of it:

* ``tcp``: user/password authentication + ACL (default deny);
* ``tls``: TLS with mutual certificates + user/password + ACL (subject = username and CN).

Each test proves three things: a session without credentials (or, with TLS, with a certificate
from another CA) is refused; an authenticated agent (d2) cannot publish another robot's plan,
command its driver, send goals or bids, or fake its liveliness, and the victims never see any of
it; the allowed flows work.
"""

from __future__ import annotations

import copy
import json
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

from common.keys import Keys
from common.security import (
    DEFAULT_ROBOTS,
    DEFAULT_ROS2_DOMAIN,
    SecurityBundle,
    example_configs,
    init_security,
    make_ca,
    make_cert,
    read_config,
)
from common.zenoh_config import ZenohSettings, free_tcp_port

pytestmark = pytest.mark.integration

FLEET = "sectest"
K = Keys(FLEET)
NOTHING_WAIT_S = 1.0  # a bounded wait for the absence of a message
EVENT_WAIT_S = 5.0
IDENTITIES = ("coordinator", "operator", "sim", "agent-d1", "agent-d2")


def _settings(config_file: Path, mode: str = "client") -> ZenohSettings:
    """What ``-m client -c FILE --no-multicast-scouting --fleet-name sectest`` gives."""
    return ZenohSettings(
        mode=mode, config_file=str(config_file), multicast_scouting=False, fleet=FLEET
    )


def _open_dict(conf: dict[str, Any]) -> zenoh.Session:
    c = zenoh.Config.from_json5(json.dumps(conf))
    c.insert_json5("transport/link/tx/lease", "1000")
    return zenoh.open(c)


@dataclass
class Fleet:
    bundle: SecurityBundle
    endpoint: str
    router: zenoh.Session
    sessions: dict[str, zenoh.Session] = field(default_factory=dict)

    def __getitem__(self, identity: str) -> zenoh.Session:
        return self.sessions[identity]

    def config(self, identity: str) -> dict[str, Any]:
        return read_config(self.bundle.config(identity))


@pytest.fixture(scope="module", params=["tcp", "tls"])
def fleet(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Fleet]:
    transport = request.param
    ep = f"{transport}/127.0.0.1:{free_tcp_port()}"
    bundle = init_security(
        tmp_path_factory.mktemp(f"secure-{transport}"),
        ["d1", "d2"],
        fleet=FLEET,
        transport=transport,
        router_listen=ep,
        router_connect=ep,
    )
    router = zenoh.open(_settings(bundle.config("router"), "router").to_config())
    f = Fleet(bundle, ep, router)
    try:
        for ident in IDENTITIES:
            f.sessions[ident] = zenoh.open(_settings(bundle.config(ident)).to_config())
        yield f
    finally:
        for s in f.sessions.values():
            s.close()
        router.close()


class Collector:
    """Every sample or query a victim gets, with an event per arrival."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self._cond = threading.Condition()

    def add(self, key: Any, payload: Any) -> None:
        with self._cond:
            self.items.append((str(key), payload.to_bytes() if payload is not None else b""))
            self._cond.notify_all()

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.add(sample.key_expr, sample.payload)

    def wait_for(self, payload: bytes, timeout: float = EVENT_WAIT_S) -> bool:
        with self._cond:
            return self._cond.wait_for(
                lambda: any(p == payload for _, p in self.items), timeout=timeout
            )

    def forged(self) -> list[tuple[str, bytes]]:
        with self._cond:
            return [(k, p) for k, p in self.items if p.startswith(b"forged")]


def _until_received(send: Any, collector: Collector, payload: bytes) -> bool:
    """Send until ``collector`` sees ``payload`` (declarations take a moment to propagate)."""
    for _ in range(50):
        send()
        if collector.wait_for(payload, timeout=0.1):
            return True
    return False


def _get(session: zenoh.Session, key: str, payload: bytes, timeout: float) -> list[bytes]:
    out = []
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            out.append(reply.ok.payload.to_bytes())
    return out


# --- without credentials ---------------------------------------------------------------------


def _stripped(fleet: Fleet, identity: str, *, password: bool, cert: bool) -> dict[str, Any]:
    """``identity``'s config without its password and/or its client certificate."""
    conf = copy.deepcopy(fleet.config(identity))
    if not password:
        del conf["transport"]["auth"]
    tls = conf["transport"]["link"].get("tls")
    if tls is not None and not cert:
        tls.pop("connect_certificate")
        tls.pop("connect_private_key")
        tls["enable_mtls"] = False
    return conf


def _foreign_certificate(fleet: Fleet) -> dict[str, Any]:
    """agent-d1's config and password with a certificate of the right common name, signed by a
    CA of its own."""
    rogue = fleet.bundle.layout.root / "rogue"
    rogue.mkdir(exist_ok=True)
    make_ca(rogue / "ca.pem", rogue / "ca.key")
    make_cert("agent-d1", rogue / "d1.pem", rogue / "d1.key", rogue / "ca.pem", rogue / "ca.key")
    conf = copy.deepcopy(fleet.config("agent-d1"))
    conf["transport"]["link"]["tls"] |= {
        "connect_certificate": str(rogue / "d1.pem"),
        "connect_private_key": str(rogue / "d1.key"),
    }
    return conf


def test_session_without_credentials_is_refused(fleet: Fleet) -> None:
    victim, goals = Collector(), Collector()
    fleet["coordinator"].declare_subscriber(K.all_robots("plan"), victim.on_sample)
    goal_queryable = fleet["agent-d1"].declare_queryable(
        K.robot_goal("d1"), lambda q: goals.add(q.key_expr, q.payload)
    )
    attempts = {"no credentials": _stripped(fleet, "agent-d1", password=False, cert=False)}
    wrong = _stripped(fleet, "agent-d1", password=True, cert=True)
    wrong["transport"]["auth"]["usrpwd"]["password"] = "not-the-password"
    attempts["wrong password"] = wrong
    if fleet.bundle.transport == "tls":
        attempts["certificate, no password"] = _stripped(
            fleet, "agent-d1", password=False, cert=True
        )
        attempts["password, no certificate"] = _stripped(
            fleet, "agent-d1", password=True, cert=False
        )
        attempts["certificate from another CA"] = _foreign_certificate(fleet)
    for what, conf in attempts.items():
        with pytest.raises(zenoh.ZError):
            _open_dict(conf).close()
        # A peer opens without any link; it must still never reach the victim.
        conf = copy.deepcopy(conf)
        conf["mode"] = "peer"
        with _open_dict(conf) as intruder:
            assert list(intruder.info.routers_zid()) == [], what
            for _ in range(20):
                intruder.put(K.robot_plan("d1"), b"forged " + what.encode())
            assert _get(intruder, K.robot_goal("d1"), b"forged", timeout=0.2) == []
    # The legitimate agent is heard, so the victim was listening all along.
    d1 = fleet["agent-d1"]
    assert _until_received(lambda: d1.put(K.robot_plan("d1"), b"probe"), victim, b"probe")
    assert not victim.wait_for(b"never", timeout=NOTHING_WAIT_S)
    assert victim.forged() == [] and goals.items == []
    goal_queryable.undeclare()


# --- authenticated, but not allowed ----------------------------------------------------------


def test_agent_cannot_act_for_another_robot(fleet: Fleet) -> None:
    coord, d1, d2, sim = fleet["coordinator"], fleet["agent-d1"], fleet["agent-d2"], fleet["sim"]
    plans, driver, observer, tokens = Collector(), Collector(), Collector(), Collector()
    goals, fake, tasks = Collector(), Collector(), Collector()
    coord.declare_subscriber(K.all_robots("plan"), plans.on_sample)
    sim.declare_subscriber(K.sim_cmd("d1"), driver.on_sample)
    coord.declare_subscriber(K.sim_cmd("d1"), observer.on_sample)
    coord.liveliness().declare_subscriber(K.all_robots("alive"), tokens.on_sample)

    def serve(victim: Collector, answer: bytes) -> Any:
        def on_query(query: zenoh.Query) -> None:
            victim.add(query.key_expr, query.payload)
            query.reply(query.key_expr, answer)

        return on_query

    d1.declare_queryable(K.robot_goal("d1"), serve(goals, b"accepted"))
    d1.declare_queryable(K.robot_bid("d1"), serve(goals, b"accepted"))
    coord.declare_queryable(K.coordinator_tasks, serve(tasks, b"task-ok"))
    # Allowed first, so every victim is known to be reachable.
    assert _until_received(lambda: d1.put(K.robot_plan("d1"), b"own-plan"), plans, b"own-plan")
    assert _until_received(lambda: d1.put(K.sim_cmd("d1"), b"own-cmd"), driver, b"own-cmd")
    assert _get(coord, K.robot_goal("d1"), b"goal-1", EVENT_WAIT_S) == [b"accepted"]
    assert _get(coord, K.robot_bid("d1"), b"bid-1", EVENT_WAIT_S) == [b"accepted"]
    assert _get(fleet["operator"], K.coordinator_tasks, b"submit", EVENT_WAIT_S) == [b"task-ok"]

    # d2, authenticated, acts for d1 and for the coordinator; the sim commands a driver.
    pub = d2.declare_publisher(K.robot_plan("d1"))
    for i in range(20):
        pub.put(b"forged plan %d" % i)
        d2.put(K.robot_plan("d1"), b"forged put")
        d2.put(K.sim_cmd("d1"), b"forged cmd")
        sim.put(K.sim_cmd("d1"), b"sim-forged cmd")  # (its own subscriber gets it locally)
    forged_replies = _get(d2, K.robot_goal("d1"), b"forged goal", NOTHING_WAIT_S)
    forged_replies += _get(d2, K.robot_bid("d1"), b"forged bid", 0.2)
    forged_replies += _get(d1, K.coordinator_tasks, b"forged task", 0.2)
    assert forged_replies == []
    token = d2.liveliness().declare_token(K.robot_alive("d1"))
    fake_goal = d2.declare_queryable(K.robot_goal("d1"), serve(fake, b"forged reply"))
    # The coordinator's goal still reaches only the real d1, never d2's queryable.
    for _ in range(5):
        assert _get(coord, K.robot_goal("d1"), b"goal-2", EVENT_WAIT_S) == [b"accepted"]
    assert not plans.wait_for(b"never", timeout=NOTHING_WAIT_S)
    for victim in (plans, driver, observer, goals, tasks):
        assert victim.forged() == []
    assert fake.items == []
    assert tokens.items == []  # d1 declared no token here: d2's is dropped at the router
    assert {p for _, p in plans.items} == {b"own-plan"}
    assert {p for _, p in observer.items} == {b"own-cmd"}  # not the sim's
    token.undeclare()
    fake_goal.undeclare()


@pytest.mark.parametrize("fleet", ["tls"], indirect=True)  # only TLS has certificates
def test_certificate_and_password_of_two_identities_may_do_nothing(fleet: Fleet) -> None:
    """With TLS a subject is the username and the certificate's CN: agent-d1's certificate with
    agent-d2's password opens a session (both are valid) that matches no subject."""
    plans = Collector()
    fleet["coordinator"].declare_subscriber(K.all_robots("plan"), plans.on_sample)
    conf = fleet.config("agent-d1")
    conf["transport"]["auth"] = fleet.config("agent-d2")["transport"]["auth"]
    d1 = fleet["agent-d1"]
    assert _until_received(lambda: d1.put(K.robot_plan("d1"), b"own"), plans, b"own")
    with _open_dict(conf) as mixed:
        for leaf in ("d1", "d2"):
            for _ in range(20):
                mixed.put(K.robot_plan(leaf), b"forged mixed")
        assert _get(mixed, K.robot_goal("d1"), b"forged", timeout=0.2) == []
        assert not plans.wait_for(b"forged mixed", timeout=NOTHING_WAIT_S)


def test_allowed_flows(fleet: Fleet) -> None:
    coord, d1, sim, op = fleet["coordinator"], fleet["agent-d1"], fleet["sim"], fleet["operator"]
    state, clock, events, alive = Collector(), Collector(), Collector(), Collector()
    coord.declare_subscriber(K.robot_state("d1"), state.on_sample)
    d1.declare_subscriber(K.sim_clock, clock.on_sample)
    op.declare_subscriber(K.all_task_events, events.on_sample)
    coord.liveliness().declare_subscriber(K.all_robots("alive"), alive.on_sample)
    assert _until_received(lambda: d1.put(K.robot_state("d1"), b"state"), state, b"state")
    assert _until_received(lambda: sim.put(K.sim_clock, b"tick"), clock, b"tick")
    send_event = lambda: coord.put(K.task_events("t1"), b"phase")  # noqa: E731
    assert _until_received(send_event, events, b"phase")
    token = d1.liveliness().declare_token(K.robot_alive("d1"))
    assert alive.wait_for(b"", timeout=EVENT_WAIT_S)
    assert [k for k, _ in alive.items] == [K.robot_alive("d1")]
    token.undeclare()


def test_observers_ask_each_agent_for_its_own_plan(fleet: Fleet) -> None:
    """The operator's tools (a view) ask ``robot/*/plan`` for the latest plans: d1's own
    queryable answers; d2 serving d1's plan key is never asked."""

    def serve(answer: bytes) -> Any:
        # The reply on the plan's own key (an agent may reply only on its keys, not on the
        # query's wildcard).
        return lambda query: query.reply(K.robot_plan("d1"), answer)

    own = fleet["agent-d1"].declare_queryable(K.robot_plan("d1"), serve(b"d1-plan"))
    fake = fleet["agent-d2"].declare_queryable(K.robot_plan("d1"), serve(b"forged plan"))
    op = fleet["operator"]
    got: list[bytes] = []
    for _ in range(50):  # until d1's queryable is known at the router
        got = _get(op, K.all_robots("plan"), b"", timeout=0.5)
        if got:
            break
    assert got == [b"d1-plan"]
    for _ in range(5):
        assert _get(op, K.all_robots("plan"), b"", timeout=0.5) == [b"d1-plan"]
    fake.undeclare()
    own.undeclare()


def test_only_the_operator_declares_a_view_token(fleet: Fleet) -> None:
    """``comanip view`` and ``comanip record`` run with the operator's identity: its token
    ``view/<name>/alive`` crosses the router; an agent's does not."""
    alive = Collector()
    forged = fleet["agent-d1"].liveliness().declare_token(K.view_alive("forged"))
    token = fleet["operator"].liveliness().declare_token(K.view_alive("view"))
    # With history, the subscriber gets the tokens whether they reached the router before or
    # after its interest did.
    sub = (
        fleet["coordinator"]
        .liveliness()
        .declare_subscriber(f"{K.root}/view/*/alive", alive.on_sample, history=True)
    )
    assert alive.wait_for(b"", timeout=EVENT_WAIT_S)
    time.sleep(NOTHING_WAIT_S)
    assert [k for k, _ in alive.items] == [K.view_alive("view")]
    token.undeclare()
    forged.undeclare()
    sub.undeclare()


def test_each_setup_allows_only_its_own_link_protocol(fleet: Fleet) -> None:
    """TLS setup: every endpoint is tls/ and only tls links are allowed; plain setup: tcp."""
    proto = fleet.bundle.transport
    for ident in ("router", *IDENTITIES):
        conf = fleet.config(ident)
        eps = conf["connect"]["endpoints"] + conf["listen"]["endpoints"]
        assert eps and all(ep.startswith(f"{proto}/") for ep in eps), ident
        assert conf["transport"]["link"]["protocols"] == [proto]
    acl = fleet.config("router")["access_control"]
    assert acl["enabled"] and acl["default_permission"] == "deny"


def test_committed_examples_match_the_generator() -> None:
    from agents.cli import DEFAULT_FLEET_FILE
    from comanip.ros2_acl import ros2_grants

    root = Path(__file__).resolve().parents[2] / "deploy" / "config" / "secure"
    grants = ros2_grants(DEFAULT_ROBOTS, DEFAULT_FLEET_FILE, DEFAULT_ROS2_DOMAIN)
    for name, text in example_configs(DEFAULT_ROBOTS, grants).items():
        assert (root / name).read_text() == text, (
            f"regenerate with `comanip security examples`: {name}"
        )


# --- real processes --------------------------------------------------------------------------


@pytest.mark.timeout(120)
def test_real_router_and_coordinator_with_tls(tmp_path: Path) -> None:
    """``comanip security init`` as a user runs it, then ``comanip router -c`` and
    ``comanip coordinator -c`` as processes (the mode from the files): the operator's request is
    answered and agent-d1's detection reaches the coordinator (its reject counter counts the
    empty one); agent d2's of each never does. ``comanip bench faults`` runs the whole fleet."""
    from bench.fault_input import SECURE_FLEET, SENTINEL, SecureFleet, run_security_init
    from common.messages import TaskOp, TaskReply, TaskRequest, decode, encode

    configs = run_security_init(tmp_path / "secure", f"tls/127.0.0.1:{free_tcp_port()}")
    with SecureFleet(tmp_path, configs, SECURE_FLEET, observe=()) as f:
        k = f.keys
        f.start("coordinator", "coordinator", "--db", str(tmp_path / "tasks.db"))
        f.wait_alive({k.coordinator_alive}, 60)

        def rejected() -> int:
            r = f.query(k.coordinator_tasks, TaskRequest(op=TaskOp.FLEET), TaskReply)
            assert isinstance(r, TaskReply) and r.ok
            return r.rejected

        with f.open("agent-d1") as d1, f.open("agent-d2") as d2:
            listing = encode(TaskRequest(op=TaskOp.LIST))
            assert _get(d2, k.coordinator_tasks, listing, NOTHING_WAIT_S) == []
            assert decode(TaskReply, _get(f.session, k.coordinator_tasks, listing, 15.0)[0]).ok
            before = rejected()
            for _ in range(20):
                d2.put(k.robot_detections("d1"), SENTINEL)
            d1.put(k.robot_detections("d1"), SENTINEL)
            deadline = time.monotonic() + EVENT_WAIT_S
            while rejected() == before and time.monotonic() < deadline:
                time.sleep(0.05)
            # d1's one, and d2's twenty never come: the counter stays put for a while.
            deadline = time.monotonic() + NOTHING_WAIT_S
            while time.monotonic() < deadline:
                assert rejected() == before + 1
                time.sleep(0.1)
