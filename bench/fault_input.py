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
* ``unauthorized_sent`` / ``unauthorized_accepted``: with ``comanip security init``'s TCP setup
  (user/password + ACL) on a router, sessions without or with wrong credentials, and an
  authenticated agent d2 that publishes d1's plan, commands d1's driver and sends d1 a goal; a
  victim that gets any of it counts as accepted.
"""

from __future__ import annotations

import copy
import json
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
from common.keys import Keys
from common.messages import (
    BidReply,
    BidRequest,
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
    decode,
    encode,
)
from common.security import init_security, read_config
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
        yield f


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


class _Victim:
    def __init__(self) -> None:
        self.got: list[bytes] = []
        self.cond = threading.Condition()

    def on(self, item: Any) -> None:
        payload = item.payload
        with self.cond:
            self.got.append(payload.to_bytes() if payload is not None else b"")
            self.cond.notify_all()

    def saw(self, payload: bytes, timeout_s: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: payload in self.got, timeout=timeout_s)


def _open(conf: dict[str, Any]) -> Any:
    c = zenoh.Config.from_json5(json.dumps(conf))
    c.insert_json5("transport/link/tx/lease", "1000")
    return zenoh.open(c)


def unauthorized(workdir: Path) -> dict[str, int]:
    fleet = "faultsec"
    k = Keys(fleet)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    bundle = init_security(
        workdir / "secure",
        ["d1", "d2"],
        fleet=fleet,
        transport="tcp",
        router_listen=ep,
        router_connect=ep,
    )

    def settings_of(ident: str, mode: str = "client") -> Any:
        return ZenohSettings(
            mode=mode, config_file=str(bundle.config(ident)), multicast_scouting=False, fleet=fleet
        ).to_config()

    sent = accepted = 0
    with zenoh.open(settings_of("router", "router")):
        coord, sim, d1, d2 = (
            zenoh.open(settings_of(i)) for i in ("coordinator", "sim", "agent-d1", "agent-d2")
        )
        try:
            plans, driver, goals = _Victim(), _Victim(), _Victim()
            coord.declare_subscriber(k.all_robots("plan"), plans.on)
            sim.declare_subscriber(k.sim_cmd("d1"), driver.on)
            d1.declare_queryable(k.robot_goal("d1"), goals.on)
            # The victims listen: the legitimate flows get through (else the test proves nothing).
            for _ in range(50):
                d1.put(k.robot_plan("d1"), b"legit")
                if plans.saw(b"legit", 0.1):
                    break
            else:
                raise AssertionError(
                    "the coordinator never saw d1's own plan: the secure setup does not work"
                )
            # Without credentials, or with a wrong password.
            base = read_config(bundle.config("agent-d1"))
            none = copy.deepcopy(base)
            del none["transport"]["auth"]
            wrong = copy.deepcopy(base)
            wrong["transport"]["auth"]["usrpwd"]["password"] = "not-the-password"
            for conf in (none, wrong):
                sent += 1
                try:
                    s = _open(conf)
                except zenoh.ZError:
                    continue
                s.put(k.robot_plan("d1"), b"forged-nocred")
                s.close()
                accepted += 1  # a session opened at all
            # Authenticated agent d2 acting for d1.
            for _ in range(20):
                d2.put(k.robot_plan("d1"), b"forged-plan")
                d2.put(k.sim_cmd("d1"), b"forged-cmd")
                sent += 2
            for _ in d2.get(k.robot_goal("d1"), payload=b"forged-goal", timeout=1.0):
                pass
            sent += 1
            accepted += int(plans.saw(b"forged-plan", 1.0)) + int(driver.saw(b"forged-cmd", 0.1))
            accepted += int(goals.saw(b"forged-goal", 0.1)) + int(plans.saw(b"forged-nocred", 0.1))
        finally:
            for s in (coord, sim, d1, d2):
                s.close()
    return {"unauthorized_sent": sent, "unauthorized_accepted": accepted}


def input_hardening(workdir: Path, n_malformed: int) -> dict[str, Any]:
    return {**malformed(workdir / "malformed", n_malformed), **unauthorized(workdir)}
