"""The input half of ``comanip bench faults``: malformed payloads against live processes, and
unauthorized actions against the secure setup.

* Malformed payloads (a loopback fleet: simulator, agent d1, coordinator), from
  :mod:`bench.fuzz_payloads` (the fuzz tests' generators), every mutation kind on each of six
  paths where a valid message is accepted: the agent's goal and bid queryables, the
  coordinator's task queryable, a peer's plan (``robot/d2/plan``) to the agent and to the
  coordinator, a detection (``robot/d3/detections``) to the coordinator. For each kind a valid
  **control** goes first over the same path, and the kind's payloads mutate that very message
  (fresh stamp, the key's robot id), so they differ from an accepted message by the mutation
  alone. A query is accepted when its answer says so (a goal accepted, a task request ``ok``, a
  bid answered); a published message when its receiver's reject counter does not count it (the
  control is followed by an empty sentinel, which every receiver counts: once it is counted the
  control has been judged). ``malformed_accepted`` counts only kinds whose control was accepted
  (``controls_accepted`` of ``controls_sent``); the rest are ``malformed_unjudged``. Everything
  goes out below the limits that would drop it unjudged: 100/s against the agents' 200/s query
  limit, 5/s against the coordinator's 10/s ingress downsampling of each robot's plans.
* Unauthorized actions (:func:`unauthorized`) against the real processes of a TLS setup from
  ``comanip security init`` (a ``comanip router`` process enforcing the ACL; the simulator, the
  coordinator and agents d1 and d2, each a client of it with its own identity's config), each
  after its legitimate **control**, the same action by the identity allowed to do it, which
  must take effect on the process: agent d2's identity publishing d1's plan and detections
  (judged by the receivers' reject counters, with empty sentinels), commanding d1's driver
  (d1's base in the simulator's ground truth), asking d1 for a bid, sending d1 a goal (the
  reply, d1's goal id and base), submitting and cancelling tasks (the reply and the
  coordinator's store); the simulator's identity commanding d1's driver; a certificate and a
  password of two identities; and sessions without or with wrong credentials or with a
  certificate from another CA (does the router let them open?). ``unauthorized_accepted``
  counts actions that took effect (0 expected), ``unauthorized_controls_accepted`` of
  ``unauthorized_controls`` the controls that did (all expected), ``unauthorized_actions`` has
  a record per action.
"""

from __future__ import annotations

import copy
import json
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from bench.fuzz_payloads import draw_payloads, strategies_by_kind, valid_message
from common.errors import ComanipError
from common.messages import (
    BidReply,
    BidRequest,
    Command,
    Goal,
    GoalKind,
    GoalReply,
    Message,
    ObjectDetection,
    Plan,
    RobotMode,
    RobotState,
    TaskOp,
    TaskReply,
    TaskRequest,
    TaskSpec,
    TaskStatus,
    Truth,
    decode,
    encode,
)
from common.process import ManagedProcess, comanip_command
from common.security import make_ca, make_cert, read_config
from common.zenoh_config import ZenohSettings, free_tcp_port
from lab.loopback import Fleet
from sim.world_config import BoxConfig, BoxPose, Pose2D, RobotConfig, WorldConfig


@contextmanager
def input_fleet(workdir: Path, fleet: str) -> Iterator[Fleet]:
    """A simulator, agent d1 and a coordinator on a loopback router, d1 idle."""
    workdir.mkdir(parents=True, exist_ok=True)
    world = WorldConfig(
        name="fuzz",
        robots=[
            RobotConfig(id="d1", variant="arm", start=Pose2D(x=-1.0)),
            RobotConfig(id="d3", variant="sensors", start=Pose2D(x=1.0, y=-1.5)),
        ],
        boxes=[
            BoxConfig(name="box1", size=(0.5, 0.35, 0.25), mass_kg=1.2, pose=BoxPose(x=1.5, y=1.0))
        ],
    )
    wf = workdir / "world.yaml"
    wf.write_text(world.to_yaml())
    with Fleet(workdir, fleet=fleet) as f:
        f.start_sim(wf)
        f.start_agent("d1")
        f.start("coordinator", "coordinator", "--db", str(workdir / "tasks.db"))
        f.wait_alive({f.keys.robot_alive("d1"), f.keys.sim_alive, f.keys.coordinator_alive}, 90)
        f.wait_for(
            f.keys.robot_state("d1"),
            lambda m: isinstance(m, RobotState) and m.mode == RobotMode.IDLE,
            30,
        )
        _wait_still(f, "d1")
        yield f


def _wait_still(f: Fleet, robot: str, tol: float = 2e-4, window_s: float = 1.0) -> None:
    """Wait until ``robot``'s base has settled (moved less than ``tol`` over ``window_s``): a
    robot just spawned drops onto its wheels and its idle hold pulls it back for a moment, and the
    tests that follow compare its pose before and after."""
    deadline = time.monotonic() + 30.0
    last = None
    while time.monotonic() < deadline:
        m = f.latest(f.keys.robot_state(robot))
        q = np.asarray(m.q[:3]) if isinstance(m, RobotState) else None
        if q is not None and last is not None and float(np.max(np.abs(q - last))) < tol:
            return
        last = q
        time.sleep(window_s)
    raise AssertionError(f"{robot} did not settle within 30 s (last base pose {last})")


#: The agents rate-limit their queryables (``AgentSettings.max_queries_per_s``, 200/s): the
#: payloads go out at half that, so that every one is judged by the decoder and none is dropped
#: by the limit (a goal reply names the limit when it drops one: ``malformed_rate_limited``).
SEND_RATE_HZ = 100.0
PLAN_SEND_RATE_HZ = 5.0
PLAN_DOWNSAMPLING_HZ = 10.0  # CoordinatorSettings.plan_rate_hz
RATE_LIMIT_HZ = 200.0
SENTINEL = b""  # an empty payload: every receiver counts it as a reject


@dataclass
class KindResult:
    control_accepted: bool = False
    sent: int = 0
    accepted: int = 0


@dataclass
class PathResult:
    """One receiver on one key: a valid control, then the malformed payloads, per kind."""

    path: str  # "<receiver> <- <query|put> <key>"
    message: str
    send_rate_hz: float
    kinds: dict[str, KindResult] = field(default_factory=dict)


class _Pacer:
    """At least ``1 / rate_hz`` between two sends, measured from when each was let go (a late
    send never lets the next one catch up)."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s, self.last_t = 1.0 / rate_hz, time.monotonic() - 1.0 / rate_hz

    def wait(self) -> None:
        time.sleep(max(0.0, self.last_t + self.period_s - time.monotonic()))
        self.last_t = time.monotonic()


def _accepted_reply(cls: type, raw: bytes) -> bool:
    """Whether a query's answer says the request was taken: a goal accepted, a task request
    ``ok``, a bid answered."""
    try:
        if cls is Goal:
            return decode(GoalReply, raw).accepted
        if cls is TaskRequest:
            return decode(TaskReply, raw).ok
        if cls is BidRequest:
            decode(BidReply, raw)
            return True
    except Exception:
        return False
    return False


def _shifted(msg: Message, now: float, **update: Any) -> Message:
    """``msg`` stamped ``now`` (and its other fields ``update``d), validated again."""
    body = msg.model_dump()
    body.update(stamp=now, **update)
    return type(msg).model_validate(body)


def malformed(workdir: Path, n: int) -> dict[str, Any]:
    """About ``n`` malformed payloads over five paths, every mutation kind on each, each kind
    after a valid control message on the same path built from the same base (so a malformed
    payload differs from an accepted message by its mutation alone, its stamp fresh and its
    robot id that of its key). ``malformed_accepted`` counts only kinds whose control was
    accepted; the rest are ``malformed_unjudged``."""
    if n <= 0:
        return {"malformed_sent": 0, "malformed_accepted": 0, "controls_accepted": 0}
    paths: list[PathResult] = []
    rate_limited = [0]
    sent = 0  # payloads sent (one published is judged by each of its receivers)
    lock = threading.Lock()
    with input_fleet(workdir, "faultsin") as f:
        k = f.keys

        def d1_state() -> RobotState:
            m = f.latest(k.robot_state("d1"))
            assert isinstance(m, RobotState), "no state of d1"
            return m

        def agent_rejected() -> int:
            return d1_state().rejected

        def coord_rejected() -> int:
            r = f.query(k.coordinator_tasks, TaskRequest(op=TaskOp.FLEET), TaskReply)
            return r.rejected if isinstance(r, TaskReply) else -1

        n_kinds = len(strategies_by_kind(Goal))
        per_kind = max(1, round(n / (5 * n_kinds)))

        # --- queryables: the agent's goal and bid, the coordinator's tasks ------------------
        def goal_base(now: float) -> Message:
            st = d1_state()
            return Goal(stamp=now, goal_id="ctl", kind=GoalKind.BASE, base_pose=st.q[:3].copy())

        def bid_base(now: float) -> Message:
            return _shifted(valid_message(BidRequest), now)

        def task_base(now: float) -> Message:
            return TaskRequest(stamp=now, op=TaskOp.LIST)

        queried: tuple[tuple[str, str, type[Message], Callable[[float], Message]], ...] = (
            ("agent d1", k.robot_goal("d1"), Goal, goal_base),
            ("agent d1", k.robot_bid("d1"), BidRequest, bid_base),
            ("coordinator", k.coordinator_tasks, TaskRequest, task_base),
        )
        for receiver, key, cls, make_base in queried:
            pr = PathResult(f"{receiver} <- query {key}", cls.TYPE, SEND_RATE_HZ)
            paths.append(pr)
            pacer = _Pacer(SEND_RATE_HZ)
            for kind in strategies_by_kind(cls, make_base(d1_state().stamp)):
                base = make_base(d1_state().stamp)
                kr = pr.kinds.setdefault(kind, KindResult())
                pacer.wait()
                kr.control_accepted = any(
                    r.ok is not None and _accepted_reply(cls, r.ok.payload.to_bytes())
                    for r in f.session.get(key, payload=encode(base), timeout=15.0)
                )

                def on_reply(reply: Any, cls: type = cls, kr: KindResult = kr) -> None:
                    if reply.ok is None:
                        return
                    raw = reply.ok.payload.to_bytes()
                    with lock:
                        kr.accepted += int(_accepted_reply(cls, raw))
                        if cls is Goal and "rate-limited" in decode(GoalReply, raw).reason:
                            rate_limited[0] += 1

                for p in draw_payloads(strategies_by_kind(cls, base)[kind], per_kind):
                    pacer.wait()
                    f.session.get(key, payload=p, timeout=2.0, handler=on_reply)
                    kr.sent += 1
                    sent += 1
            time.sleep(2.5)  # the last answers (the query timeout)

        # --- published: a peer's plan (agent d1 and the coordinator), a detection -----------
        def plan_base(now: float) -> Message:
            return _shifted(
                valid_message(Plan), now, robot_id="d2", times=np.array([now, now + 0.1, now + 0.2])
            )

        def detection_base(now: float) -> Message:
            return _shifted(valid_message(ObjectDetection), now, robot_id="d3")

        # The coordinator downsamples each fleet robot's plans to 10 Hz at Zenoh's ingress
        # (``CoordinatorSettings.plan_rate_hz``), before its decoder: plans go out at 5 Hz, so
        # that it judges every one, in groups of 5 on a fresh base (within the agents' 2 s
        # freshness of a peer's plan).
        published: tuple[
            tuple[
                str, type[Message], Callable[[float], Message], dict[str, Callable[[], int]], float
            ],
            ...,
        ] = (
            (
                k.robot_plan("d2"),
                Plan,
                plan_base,
                {"agent d1": agent_rejected, "coordinator": coord_rejected},
                PLAN_SEND_RATE_HZ,
            ),
            (
                k.robot_detections("d3"),
                ObjectDetection,
                detection_base,
                {"coordinator": coord_rejected},
                SEND_RATE_HZ,
            ),
        )

        def settle(
            counters: dict[str, Callable[[], int]], want: dict[str, int], timeout_s: float
        ) -> dict[str, int]:
            """Each receiver's reject counter once it reaches ``want`` (or at the timeout)."""
            deadline = time.monotonic() + timeout_s
            while True:
                got = {r: c() for r, c in counters.items()}
                if all(got[r] >= want[r] for r in counters) or time.monotonic() > deadline:
                    return got
                time.sleep(0.05)

        def quiet(counters: dict[str, Callable[[], int]]) -> dict[str, int]:
            """The reject counters once they stand still for 0.3 s (at most 5 s): nothing of the
            last batch is still being counted."""
            got = {r: c() for r, c in counters.items()}
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                time.sleep(0.3)
                now = {r: c() for r, c in counters.items()}
                if now == got:
                    break
                got = now
            return got

        for key, cls, make_base, counters, rate_hz in published:
            prs = {r: PathResult(f"{r} <- put {key}", cls.TYPE, rate_hz) for r in counters}
            paths.extend(prs.values())
            pacer = _Pacer(rate_hz)
            group = max(1, int(rate_hz))  # payloads per fresh base: about 1 s of sending
            for kind in strategies_by_kind(cls, make_base(d1_state().stamp)):
                base = make_base(d1_state().stamp)
                # The control, then the sentinel (an empty payload, counted as a reject): in
                # order from one publisher, so once the sentinel is counted the control has been
                # judged, and it was accepted if the count went up by the sentinel alone.
                c0 = quiet(counters)
                pacer.wait()
                f.put(key, encode(base))
                pacer.wait()
                f.put(key, SENTINEL)
                c1 = settle(counters, {r: c0[r] + 1 for r in counters}, 5.0)
                c1 = quiet(counters)
                n_sent = 0
                while n_sent < per_kind:
                    if n_sent:
                        base = make_base(d1_state().stamp)
                    batch = draw_payloads(
                        strategies_by_kind(cls, base)[kind], min(group, per_kind - n_sent)
                    )
                    if not batch:
                        break
                    for p in batch:
                        pacer.wait()
                        f.put(key, p)
                    n_sent += len(batch)
                sent += n_sent
                c2 = settle(counters, {r: c1[r] + n_sent for r in counters}, 5.0)
                for r, pr in prs.items():
                    kr = pr.kinds.setdefault(kind, KindResult())
                    kr.control_accepted = c1[r] - c0[r] == 1
                    kr.sent = n_sent
                    kr.accepted = max(0, n_sent - (c2[r] - c1[r]))

    judged = [(pr, kind, kr) for pr in paths for kind, kr in pr.kinds.items()]
    return {
        "malformed_sent": sent,
        "malformed_judged_receipts": sum(kr.sent for _, _, kr in judged if kr.control_accepted),
        "malformed_accepted": sum(kr.accepted for _, _, kr in judged if kr.control_accepted),
        "malformed_unjudged": sum(kr.sent for _, _, kr in judged if not kr.control_accepted),
        "malformed_accepted_without_control": sum(
            kr.accepted for _, _, kr in judged if not kr.control_accepted
        ),
        "controls_sent": len(judged),
        "controls_accepted": sum(1 for _, _, kr in judged if kr.control_accepted),
        "malformed_send_rate_hz": SEND_RATE_HZ,
        "malformed_rate_limit_hz": RATE_LIMIT_HZ,
        "malformed_plan_send_rate_hz": PLAN_SEND_RATE_HZ,
        "malformed_plan_downsampling_hz": PLAN_DOWNSAMPLING_HZ,
        "malformed_rate_limited": rate_limited[0],
        "malformed_paths": [
            {
                "path": pr.path,
                "message": pr.message,
                "send_rate_hz": pr.send_rate_hz,
                "kinds": {kind: asdict(kr) for kind, kr in pr.kinds.items()},
            }
            for pr in paths
        ],
    }


# --- unauthorized actions against the secure set-up ------------------------------------------

SECURE_FLEET = "faultsec"
SECURE_ROBOTS = ("d1", "d2")
UNAUTHORIZED_SETUP = (
    "TLS: `comanip security init --transport tls` (mutual certificates from its test CA, "
    "user/password, default-deny ACL); real processes, each started with its own identity's -c "
    "config (the mode from the file) as a client of a `comanip router` process: sim, "
    "coordinator (--oracle), agents d1 and d2; 1000 ms lease"
)
#: How long an effect that does not come is waited for [s]; a control's comes within a fraction.
ABSENCE_WAIT_S = 1.5
#: A put action is a burst: the message, then ``SENTINEL_BURST`` empty sentinels at
#: ``SENTINEL_RATE_HZ`` (a receiver counts each one that reaches it as a reject). The coordinator
#: downsamples each robot's plans to 10 Hz at its ingress, and d1's own standing plan (10 Hz)
#: would take every slot from a lone sentinel; a burst takes some. The control sends up to
#: ``CONTROL_BURSTS`` until every receiver has counted one, the forger ``FORGED_BURSTS`` or as
#: many as the control needed, whichever is more.
SENTINEL_BURST = 20
SENTINEL_RATE_HZ = 50.0
CONTROL_BURSTS = 5
FORGED_BURSTS = 3
DRIVE_TWIST = (0.5, 0.0, 0.0)  # the drive command's base twist [m/s, m/s, rad/s]
DRIVE_S = 1.5  # how long it is streamed [s], at DRIVE_RATE_HZ
DRIVE_RATE_HZ = 100.0
MOVED_M = 0.02  # a base that went further than this [m, ground truth] has moved
GOAL_STEP_M = 0.25  # the goals' distance from where d1 stands [m]


@dataclass
class ActionResult:
    """One unauthorized action and its legitimate control (the same action by the identity
    allowed to do it, which must take effect, else the action proves nothing)."""

    action: str
    who: str  # the identity (or the credentials) that tries it
    key: str
    control_by: str
    observed: str  # what tells whether it took effect, on the real processes
    control_accepted: bool = False
    sent: int = 0
    accepted: bool = False
    detail: str = ""


class SecureFleet(Fleet):
    """The processes of a ``comanip security init`` set-up, each started with its own
    identity's config (``-c``; no ``-m``: the mode comes from the file) as a client of a
    ``comanip router`` process, which enforces the ACL. This process observes as the
    ``operator`` identity: it may subscribe to the fleet's keys and query the coordinator's
    tasks, nothing more."""

    def __init__(
        self, tmp: Path, configs: dict[str, Path], fleet: str, observe: tuple[str, ...]
    ) -> None:
        super().__init__(tmp, fleet=fleet, observe=observe)
        self.fleet_name = fleet
        self.configs = configs
        self.router = self.settings("operator")  # the observer's session (Fleet opens it)

    def settings(self, identity: str) -> ZenohSettings:
        return ZenohSettings(
            config_file=str(self.configs[identity]), multicast_scouting=False, fleet=self.fleet_name
        )

    def open(self, identity: str) -> Any:
        """A session of this process with ``identity``'s credentials."""
        return zenoh.open(self.settings(identity).to_config())

    def start(self, name: str, *args: str) -> ManagedProcess:
        """``comanip <args>`` as identity ``name``."""
        argv = comanip_command(*args, *self.settings(name).to_args())
        p = ManagedProcess(name, argv, self.tmp / f"{name}.log").start()
        self.procs[name] = p
        return p

    def __enter__(self) -> SecureFleet:
        router = self.start("router", "router")
        deadline = time.monotonic() + 30.0
        while True:  # until the router takes the observer (a client gives up at once)
            try:
                self.open("operator").close()
                break
            except zenoh.ZError:
                if not router.alive() or time.monotonic() > deadline:
                    router.stop()
                    self.procs.pop("router")
                    raise ComanipError(
                        f"the secure router did not take a client: {router.output()[-2000:]}"
                    ) from None
                time.sleep(0.2)  # retry pacing
        try:
            super().__enter__()
        except BaseException:
            router.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        router = self.procs.pop("router", None)  # the clients go first
        try:
            super().__exit__(*exc)
        finally:
            if router is not None:
                router.stop(timeout_s=8.0)


def run_security_init(out: Path, endpoint: str) -> dict[str, Path]:
    """``comanip security init`` (TLS) as a user runs it; its configs by identity."""
    argv = comanip_command(
        "security",
        "init",
        "--out",
        str(out),
        "--robots",
        ",".join(SECURE_ROBOTS),
        "--fleet-name",
        SECURE_FLEET,
        "--transport",
        "tls",
        "--router-listen",
        endpoint,
        "--router-connect",
        endpoint,
        "--force",
        "--json",
    )
    proc = subprocess.run(argv, capture_output=True, text=True, check=False, timeout=120)
    if proc.returncode != 0:
        raise ComanipError(f"comanip security init failed: {proc.stderr.strip()[-2000:]}")
    return {n: Path(p) for n, p in json.loads(proc.stdout)["configs"].items()}


def _secure_world(workdir: Path) -> Path:
    world = WorldConfig(
        name="faultsec",
        robots=[
            RobotConfig(id="d1", variant="arm", start=Pose2D(x=-1.0)),
            RobotConfig(id="d2", variant="arm", start=Pose2D(x=1.0, y=-1.5)),
        ],
        boxes=[
            BoxConfig(name="box1", size=(0.5, 0.35, 0.25), mass_kg=1.2, pose=BoxPose(x=1.5, y=1.0))
        ],
    )
    wf = workdir / "world.yaml"
    wf.write_text(world.to_yaml())
    return wf


def _credential_attempts(configs: dict[str, Path], rogue: Path) -> dict[str, dict[str, Any]]:
    """agent-d1's config without, or with wrong, credentials: each must be refused."""
    base = read_config(configs["agent-d1"])

    def variant(password: bool, cert: bool) -> dict[str, Any]:
        conf = copy.deepcopy(base)
        if not password:
            del conf["transport"]["auth"]
        if not cert:
            tls = conf["transport"]["link"]["tls"]
            tls.pop("connect_certificate")
            tls.pop("connect_private_key")
            tls["enable_mtls"] = False
        return conf

    wrong = variant(True, True)
    wrong["transport"]["auth"]["usrpwd"]["password"] = "not-the-password"
    # A certificate with the right common name from a CA of its own, and the right password.
    make_ca(rogue / "ca.pem", rogue / "ca.key")
    make_cert("agent-d1", rogue / "d1.pem", rogue / "d1.key", rogue / "ca.pem", rogue / "ca.key")
    foreign = variant(True, True)
    foreign["transport"]["link"]["tls"] |= {
        "connect_certificate": str(rogue / "d1.pem"),
        "connect_private_key": str(rogue / "d1.key"),
    }
    return {
        "no credentials": variant(False, False),
        "wrong password": wrong,
        "password, no certificate": variant(True, False),
        "certificate, no password": variant(False, True),
        "certificate not signed by the CA": foreign,
    }


def _open_dict(conf: dict[str, Any]) -> Any:
    c = zenoh.Config.from_json5(json.dumps(conf))
    c.insert_json5("transport/link/tx/lease", "1000")
    return zenoh.open(c)


def unauthorized(workdir: Path) -> dict[str, Any]:
    """Unauthorized actions against the real processes of a TLS set-up (the module's
    docstring lists them), each after its legitimate control. ``unauthorized_accepted`` counts
    the actions that took effect (must be 0), ``unauthorized_controls_accepted`` of
    ``unauthorized_controls`` the controls that did (must be all); ``unauthorized_sent`` is
    every forged message and connection attempt."""
    t_start = time.monotonic()
    workdir.mkdir(parents=True, exist_ok=True)
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    configs = run_security_init(workdir / "secure", endpoint)
    (workdir / "rogue").mkdir(exist_ok=True)
    attempts = _credential_attempts(configs, workdir / "rogue")
    world = _secure_world(workdir)
    observe = ("robot/*/state", "sim/truth")
    with SecureFleet(workdir, configs, SECURE_FLEET, observe) as f:
        k = f.keys
        f.start_sim(world)
        for r in SECURE_ROBOTS:
            f.start_agent(r)
        f.start("coordinator", "coordinator", "--db", str(workdir / "tasks.db"), "--oracle")
        alive = {k.sim_alive, k.coordinator_alive, *(k.robot_alive(r) for r in SECURE_ROBOTS)}
        f.wait_alive(alive, 120)
        for r in SECURE_ROBOTS:
            f.wait_for(
                k.robot_state(r),
                lambda m: isinstance(m, RobotState) and m.mode == RobotMode.IDLE,
                60,
            )
        results = _attack(f, attempts)
    return {
        "unauthorized_setup": UNAUTHORIZED_SETUP,
        "unauthorized_sent": sum(r.sent for r in results),
        "unauthorized_accepted": sum(1 for r in results if r.accepted),
        "unauthorized_controls": len(results),
        "unauthorized_controls_accepted": sum(1 for r in results if r.control_accepted),
        "unauthorized_actions": [asdict(r) for r in results],
        "unauthorized_duration_s": round(time.monotonic() - t_start, 1),
    }


class _Attacks:
    """The actions, each after its control, against a running :class:`SecureFleet`; ``sessions``
    are this process's sessions by identity (the operator's is the observer's)."""

    def __init__(self, fleet: SecureFleet, sessions: dict[str, Any]) -> None:
        self.f, self.s, self.k = fleet, sessions, fleet.keys
        self.out: list[ActionResult] = []
        # Reject counters of the processes that receive a robot's plans and detections. Agent
        # d1 ignores its own plan key (it knows its plan); agent d2's process, another session
        # than the forger's, hears d1's plans only through the router like everyone else.
        self.counters: dict[str, Callable[[], int]] = {
            "agent d2": lambda: self.state("d2").rejected,
            "coordinator": self.coordinator_rejected,
        }

    # --- observations -----------------------------------------------------------------------
    def state(self, robot: str) -> RobotState:
        m = self.f.latest(self.k.robot_state(robot))
        assert isinstance(m, RobotState), f"no state of {robot}"
        return m

    def coordinator_rejected(self) -> int:
        r = self.f.query(self.k.coordinator_tasks, TaskRequest(op=TaskOp.FLEET), TaskReply)
        return r.rejected if isinstance(r, TaskReply) else -1

    def read(self, names: tuple[str, ...]) -> dict[str, int]:
        return {n: self.counters[n]() for n in names}

    def quiet(self, names: tuple[str, ...]) -> dict[str, int]:
        """The counters once they stand still for 0.3 s (at most 5 s)."""
        got = self.read(names)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            time.sleep(0.3)
            now = self.read(names)
            if now == got:
                break
            got = now
        return got

    def moved(self, names: tuple[str, ...], since: dict[str, int], timeout_s: float) -> set[str]:
        """The receivers whose counter went past ``since``, once all have (or at the timeout)."""
        deadline = time.monotonic() + timeout_s
        while True:
            now = self.read(names)
            went = {n for n in names if now[n] > since[n]}
            if went == set(names) or time.monotonic() > deadline:
                return went
            time.sleep(0.05)

    def truth_xy(self, since: float | None = None) -> np.ndarray:
        """d1's base position in the simulator's ground truth, the first after ``since``
        (monotonic; default now)."""
        _, m = self.f.wait_for(
            self.k.sim_truth,
            lambda m: isinstance(m, Truth) and "d1" in m.robots,
            5.0,
            time.monotonic() if since is None else since,
        )
        assert isinstance(m, Truth)
        return np.asarray(m.robots["d1"][:2])

    def farthest_m(self, p0: np.ndarray, since: float) -> float:
        """How far d1's base got from ``p0`` in the ground truth received after ``since``."""
        with self.f.cond:
            xy = [
                np.asarray(m.robots["d1"][:2])
                for t, m in self.f.samples[self.k.sim_truth]
                if t >= since and isinstance(m, Truth) and "d1" in m.robots
            ]
        return max((float(np.linalg.norm(p - p0)) for p in xy), default=0.0)

    def replies(self, identity: str, key: str, msg: Message, timeout_s: float) -> list[bytes]:
        return [
            r.ok.payload.to_bytes()
            for r in self.s[identity].get(key, payload=encode(msg), timeout=timeout_s)
            if r.ok is not None
        ]

    # --- the actions --------------------------------------------------------------------------
    def credentials(self, attempts: dict[str, dict[str, Any]]) -> None:
        """Sessions without or with wrong credentials: does the router let them open at all?
        (The control: agent-d1's own config opens, as this process's agent-d1 session did.)"""
        for what, conf in attempts.items():
            res = ActionResult(
                f"open a session: {what}",
                f"agent-d1, {what}",
                "(connect)",
                "agent-d1",
                "whether the router lets the client session open",
                control_accepted="agent-d1" in self.s,
                sent=1,
            )
            try:
                intruder = _open_dict(conf)
            except zenoh.ZError as exc:
                res.detail = "refused: " + str(exc).split("  at ")[0][:120]
            else:
                res.accepted, res.detail = True, "opened"
                intruder.close()
            self.out.append(res)

    def put(
        self,
        action: str,
        forger: str,
        owner: str,
        key: str,
        message: Callable[[float], Message],
        receivers: tuple[str, ...],
    ) -> None:
        """The owner's identity puts ``message`` and a burst of sentinels on ``key`` until each
        receiver has counted one, then the forger does the same: a receiver whose counter moves
        got the forged burst."""
        res = ActionResult(
            action,
            forger,
            key,
            owner,
            "reject counters of " + ", ".join(receivers) + " (empty sentinels after the "
            "message; a receiver counts each one that reaches it)",
        )

        def burst(identity: str) -> int:
            pacer = _Pacer(SENTINEL_RATE_HZ)
            self.s[identity].put(key, encode(message(self.state("d1").stamp)))
            for _ in range(SENTINEL_BURST):
                pacer.wait()
                self.s[identity].put(key, SENTINEL)
            return 1 + SENTINEL_BURST

        c0 = self.quiet(receivers)
        went: set[str] = set()
        tries = 0
        while tries < CONTROL_BURSTS and went != set(receivers):
            burst(owner)
            tries += 1
            went = self.moved(receivers, c0, 1.0)
        res.control_accepted = went == set(receivers)
        res.detail = f"control counted by {sorted(went)} after {tries} bursts"
        c1 = self.quiet(receivers)
        n_forged = max(FORGED_BURSTS, tries)  # at least as many as the control needed
        for _ in range(n_forged):
            res.sent += burst(forger)
        went = self.moved(receivers, c1, ABSENCE_WAIT_S)
        c2 = self.quiet(receivers)
        went |= {n for n in receivers if c2[n] > c1[n]}
        res.accepted = bool(went)
        res.detail += f"; {n_forged} forged bursts counted by {sorted(went)}"
        self.out.append(res)

    def bid(self) -> None:
        res = ActionResult(
            "ask d1 for a bid", "agent-d2", self.k.robot_bid("d1"), "coordinator", "a BidReply"
        )
        req = _shifted(valid_message(BidRequest), self.state("d1").stamp)
        ctl = self.replies("coordinator", self.k.robot_bid("d1"), req, 15.0)
        res.control_accepted = any(_accepted_reply(BidRequest, r) for r in ctl)
        got = self.replies("agent-d2", self.k.robot_bid("d1"), req, ABSENCE_WAIT_S)
        res.sent, res.accepted = 1, bool(got)
        res.detail = f"control: {len(ctl)} replies; forged: {len(got)} replies"
        self.out.append(res)

    def drive(self, forgers: tuple[str, ...]) -> None:
        """Drive commands on d1's driver key: does d1's base move in the ground truth? Agent d1
        commands its driver too (a hold, at every driver state), so a stream that gets through
        wins about every other control step of the simulator."""

        def stream(identity: str) -> tuple[int, float]:
            p0, t0 = self.truth_xy(), time.monotonic()
            pacer, n = _Pacer(DRIVE_RATE_HZ), 0
            while time.monotonic() - t0 < DRIVE_S:
                pacer.wait()
                cmd = Command(
                    stamp=self.state("d1").stamp,
                    robot_id="d1",
                    seq=n,
                    base_twist=np.array(DRIVE_TWIST),
                    arm_mode="hold",
                )
                self.s[identity].put(self.k.sim_cmd("d1"), encode(cmd))
                n += 1
            self.truth_xy(time.monotonic() + 0.5)  # the stream's last commands are stepped
            return n, self.farthest_m(p0, t0)

        _, ctl_m = stream("agent-d1")
        for forger in forgers:
            res = ActionResult(
                "command d1's driver",
                forger,
                self.k.sim_cmd("d1"),
                "agent-d1",
                f"d1's base in the simulator's ground truth (moved: more than {MOVED_M} m)",
                control_accepted=ctl_m > MOVED_M,
            )
            res.sent, forged_m = stream(forger)
            res.accepted = forged_m > MOVED_M
            res.detail = f"control moved d1 {ctl_m:.3f} m; forged {forged_m:.3f} m"
            self.out.append(res)

    def goal(self) -> None:
        """A base goal for d1: the reply, d1's goal id in its state, its base in the truth."""
        key = self.k.robot_goal("d1")

        def goal_to(goal_id: str, dx: float, dy: float) -> Goal:
            st = self.state("d1")
            pose = st.q[:3] + np.array([dx, dy, 0.0])
            return Goal(stamp=st.stamp, goal_id=goal_id, kind=GoalKind.BASE, base_pose=pose)

        res = ActionResult(
            "send d1 a goal",
            "agent-d2",
            key,
            "coordinator",
            f"the reply, d1's goal id (its state), its base (ground truth, > {MOVED_M} m)",
        )
        p0, t0 = self.truth_xy(), time.monotonic()
        ctl = self.replies("coordinator", key, goal_to("ctlgoal", GOAL_STEP_M, 0.0), 15.0)
        ok = any(_accepted_reply(Goal, r) for r in ctl)
        try:
            self.f.wait_for(
                self.k.robot_state("d1"),
                lambda m: isinstance(m, RobotState) and m.goal_id == "ctlgoal" and m.goal_reached,
                30.0,
                t0,
            )
            ctl_m = float(np.linalg.norm(self.truth_xy() - p0))
        except AssertionError:
            ctl_m = 0.0
        res.control_accepted = ok and ctl_m > MOVED_M
        p0, t0 = self.truth_xy(), time.monotonic()
        got = self.replies("agent-d2", key, goal_to("forgedgoal", 0.0, GOAL_STEP_M), ABSENCE_WAIT_S)
        self.truth_xy(time.monotonic() + ABSENCE_WAIT_S)  # d1 would be on its way by then
        forged_m = self.farthest_m(p0, t0)
        with self.f.cond:
            took = any(
                isinstance(m, RobotState) and m.goal_id == "forgedgoal"
                for t, m in self.f.samples[self.k.robot_state("d1")]
                if t >= t0
            )
        res.sent, res.accepted = 1, bool(got) or took or forged_m > MOVED_M
        res.detail = (
            f"control accepted={ok}, moved d1 {ctl_m:.3f} m; forged: {len(got)} replies, "
            f"goal taken={took}, moved {forged_m:.3f} m"
        )
        self.out.append(res)

    def tasks(self) -> None:
        """A task submitted, then cancelled: the reply and the coordinator's store (the
        operator's list). The cancel's control goes after its forged attempt: it ends the task."""
        key = self.k.coordinator_tasks

        def task_ids() -> set[str]:
            r = self.f.query(key, TaskRequest(op=TaskOp.LIST), TaskReply)
            return {t.task_id for t in r.tasks} if isinstance(r, TaskReply) else set()

        def status(task_id: str) -> str:
            r = self.f.query(key, TaskRequest(op=TaskOp.SHOW, task_id=task_id), TaskReply)
            return str(r.tasks[0].status) if isinstance(r, TaskReply) and r.ok and r.tasks else ""

        def request(identity: str, req: TaskRequest, timeout_s: float) -> list[TaskReply]:
            return [decode(TaskReply, r) for r in self.replies(identity, key, req, timeout_s)]

        spec = TaskSpec(object_id="box1", goal=np.array([0.5, 1.0, 0.0]))
        res = ActionResult(
            "submit a task", "agent-d2", key, "operator", "the reply and the coordinator's store"
        )
        ctl = request("operator", TaskRequest(op=TaskOp.SUBMIT, task=spec), 15.0)
        ids = {t.task_id for r in ctl if r.ok for t in r.tasks}
        res.control_accepted = bool(ids) and ids <= task_ids()
        known = task_ids()
        got = request("agent-d2", TaskRequest(op=TaskOp.SUBMIT, task=spec), ABSENCE_WAIT_S)
        res.sent, res.accepted = 1, bool(got) or task_ids() != known
        res.detail = f"control: task {sorted(ids)}; forged: {len(got)} replies, store unchanged"
        self.out.append(res)

        target = min(ids, default="")
        cancel = TaskRequest(op=TaskOp.CANCEL, task_id=target)
        res = ActionResult(
            "cancel the operator's task",
            "agent-d2",
            key,
            "operator",
            "the reply and the task's status in the coordinator's store",
        )
        got = request("agent-d2", cancel, ABSENCE_WAIT_S)
        forged_status = status(target)
        res.sent, res.accepted = 1, bool(got) or forged_status == TaskStatus.CANCELLED
        ctl = request("operator", cancel, 15.0)
        res.control_accepted = any(r.ok for r in ctl) and status(target) == TaskStatus.CANCELLED
        res.detail = (
            f"task {target}: {forged_status!r} after the forged cancel ({len(got)} replies), "
            f"{status(target)!r} after the operator's"
        )
        self.out.append(res)


def _plan_of(now: float) -> Message:
    """A valid plan of d1 stamped ``now``."""
    times = np.array([now, now + 0.1, now + 0.2])
    return _shifted(valid_message(Plan), now, robot_id="d1", times=times)


def _detection_of(now: float) -> Message:
    return _shifted(valid_message(ObjectDetection), now, robot_id="d1")


def _attack(f: SecureFleet, attempts: dict[str, dict[str, Any]]) -> list[ActionResult]:
    k = f.keys
    sessions = {i: f.open(i) for i in ("agent-d1", "agent-d2", "coordinator", "sim")}
    sessions["operator"] = f.session
    # agent-d1's certificate with agent-d2's username and password: the session opens (both
    # are valid), but no ACL subject matches the pair, so it may do nothing.
    mixed = read_config(f.configs["agent-d1"])
    mixed["transport"]["auth"] = read_config(f.configs["agent-d2"])["transport"]["auth"]
    mixed_id = "agent-d1's certificate, agent-d2's password"
    sessions[mixed_id] = _open_dict(mixed)
    a = _Attacks(f, sessions)
    try:
        a.credentials(attempts)
        both = ("agent d2", "coordinator")
        a.put("publish d1's plan", "agent-d2", "agent-d1", k.robot_plan("d1"), _plan_of, both)
        a.put(
            "publish d1's plan",
            mixed_id,
            "agent-d1",
            k.robot_plan("d1"),
            _plan_of,
            both,
        )
        a.put(
            "publish d1's detections",
            "agent-d2",
            "agent-d1",
            k.robot_detections("d1"),
            _detection_of,
            ("coordinator",),
        )
        a.bid()
        a.drive(("agent-d2", "sim"))
        a.goal()
        a.tasks()
    finally:
        for i, s in sessions.items():
            if i != "operator":
                s.close()
    return a.out


def input_hardening(workdir: Path, n_malformed: int) -> dict[str, Any]:
    return {**malformed(workdir / "malformed", n_malformed), **unauthorized(workdir)}
