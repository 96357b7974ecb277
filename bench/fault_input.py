"""The input half of ``comanip bench faults``: malformed payloads against live processes, and
unauthorized actions against the secure setup.

* ``malformed_sent`` / ``malformed_accepted``: payloads from :mod:`bench.fuzz_payloads` (the
  fuzz tests' generators) sent to an agent's goal and bid queryables, the coordinator's task
  queryable, and the peer-plan and detection keys that agent and coordinator subscribe to
  (a loopback fleet: simulator, agent d1, coordinator). A query counts as accepted when its
  answer says so (a goal accepted, a task request ``ok``, a bid answered); a published payload
  when the receivers' reject counters do not count it.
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
from pathlib import Path
from typing import Any

import zenoh

from bench.fuzz_payloads import draw_payloads, malformed_payloads
from common.keys import Keys
from common.messages import (
    BidReply,
    BidRequest,
    Goal,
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


def _accepted_reply(cls: type, raw: bytes) -> bool:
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


def malformed(workdir: Path, n: int) -> dict[str, int]:
    if n <= 0:
        return {"malformed_sent": 0, "malformed_accepted": 0}
    sent = accepted = 0
    with input_fleet(workdir, "faultsin") as f:
        per = max(1, n // 5)

        def agent_rejected() -> int:
            m = f.latest(f.keys.robot_state("d1"))
            return m.rejected if isinstance(m, RobotState) else 0

        def coord_rejected() -> int:
            r = f.query(f.keys.coordinator_tasks, TaskRequest(op=TaskOp.FLEET), TaskReply)
            return r.rejected if isinstance(r, TaskReply) else 0

        for key, cls in (
            (f.keys.robot_goal("d1"), Goal),
            (f.keys.robot_bid("d1"), BidRequest),
            (f.keys.coordinator_tasks, TaskRequest),
        ):
            lock, acc = threading.Lock(), [0]
            pending = threading.Semaphore(32)

            def on_reply(
                reply: Any, cls: type = cls, lock: threading.Lock = lock, acc: list[int] = acc
            ) -> None:
                if reply.ok is not None and _accepted_reply(cls, reply.ok.payload.to_bytes()):
                    with lock:
                        acc[0] += 1

            for p in draw_payloads(malformed_payloads(cls), per):
                pending.acquire()
                f.session.get(key, payload=p, timeout=2.0, handler=on_reply)
                pending.release()
                sent += 1
            time.sleep(2.5)  # the last answers (the query timeout)
            accepted += acc[0]
        # Published payloads: a peer plan goes to the agent and the coordinator, a detection to the
        # coordinator. Sent in chunks, each waiting for the receivers' counters to catch up.
        published: tuple[tuple[str, type[Message], Callable[[], int]], ...] = (
            (f.keys.robot_plan("d7"), Plan, agent_rejected),
            (f.keys.robot_detections("d7"), ObjectDetection, coord_rejected),
        )
        for key, pub_cls, counter in published:
            payloads = draw_payloads(malformed_payloads(pub_cls), per)
            start = counter()
            for i in range(0, len(payloads), 50):
                for p in payloads[i : i + 50]:
                    f.put(key, p)
                deadline = time.monotonic() + 10.0
                while (
                    counter() - start < min(i + 50, len(payloads)) and time.monotonic() < deadline
                ):
                    time.sleep(0.05)
            sent += len(payloads)
            accepted += max(0, len(payloads) - (counter() - start))
    return {"malformed_sent": sent, "malformed_accepted": accepted}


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


def input_hardening(workdir: Path, n_malformed: int) -> dict[str, int]:
    return {**malformed(workdir / "malformed", n_malformed), **unauthorized(workdir)}
