"""The observer of the fault lab: a Zenoh session on its own host of the lab that records what
the fleet does, as one JSON object per line on stdout, each stamped with this machine's
``CLOCK_MONOTONIC`` (``t``, shared by every namespace), so the process that injects the faults
can time them against its own clock.

Lines (``k``):

* ``js``: a robot's driver state, on a change of ``fresh`` (the driver acts on a fresh command)
  or ``still`` (the robot stands: base speed < 0.02 m/s, yaw rate < 0.05 rad/s, arm rates
  < 0.05 rad/s) and otherwise at 2 Hz: ``r``, sim ``s``, ``fresh``, ``age`` (of the driver's last
  command), ``still``, ``v``.
* ``state``: an agent's RobotState on a change of mode, goal or fault, else once a second: ``r``,
  ``mode``, ``goal``, ``fault``.
* ``alive``: a liveliness token appeared or went: ``key``, ``up``.
* ``truth``: the simulator's ground truth, once a second of sim time: ``s``, ``objects`` (each
  object's ``[x, y, z, yaw]``).
* ``event``: a task event (``progress`` at most once a second): ``task``, ``kind``, ``phase``, ``detail``.
* ``mark``: an answer to ``{"op": "mark", "label": ...}`` on stdin, with the latest sim time
  ``sim`` and each robot's latest driver stamp ``js``.
* ``reply``: the coordinator's answer to a ``{"op": "submit"|"list"|"show"|"fleet", "id": N, ...}``
  request on stdin (``ok``, ``reason``, ``tasks``, ``fleet``), or ``ok: false`` without an answer.

Run inside the observer's namespace: ``python -m lab.probe -l tcp/10.77.0.9:7447``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from typing import Any

import numpy as np
import zenoh

from common.messages import (
    JointState,
    RobotState,
    TaskEvent,
    TaskOp,
    TaskReply,
    TaskRequest,
    TaskSpec,
    Truth,
    decode,
    encode,
)
from common.zenoh_config import add_zenoh_args, settings_from_args

STILL_LINEAR_M_S = 0.02
STILL_YAW_RAD_S = 0.05
STILL_ARM_RAD_S = 0.05


class Probe:
    def __init__(self, session: Any, keys: Any) -> None:
        self.session, self.keys = session, keys
        self.out_lock = threading.Lock()
        self.js_last: dict[str, tuple[bool, bool, float]] = {}
        self.js_stamp: dict[str, float] = {}
        self.state_last: dict[str, tuple[tuple[str, str, str], float]] = {}
        self.progress_last: dict[str, float] = {}
        self.sim_time = 0.0
        self.truth_last = -1.0

    def emit(self, **obj: Any) -> None:
        obj["t"] = time.monotonic()
        line = json.dumps(obj, default=float)
        with self.out_lock:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()

    def on_js(self, sample: Any) -> None:
        try:
            js = decode(JointState, sample.payload.to_bytes())
        except Exception:
            return
        tw = np.asarray(js.base_twist, float)
        v = float(np.hypot(tw[0], tw[1])) if tw.size == 3 else abs(float(tw[0]))
        w = abs(float(tw[-1]))
        arm = float(np.max(np.abs(js.dq[3:]))) if js.dq.size > 3 else 0.0
        still = v < STILL_LINEAR_M_S and w < STILL_YAW_RAD_S and arm < STILL_ARM_RAD_S
        self.js_stamp[js.robot_id] = js.stamp
        self.sim_time = (
            max(self.sim_time, js.stamp) if js.stamp >= self.sim_time - 1.0 else js.stamp
        )
        last = self.js_last.get(js.robot_id)
        if (
            last is None
            or last[0] != js.command_fresh
            or last[1] != still
            or js.stamp - last[2] >= 0.5
            or js.stamp < last[2]
        ):
            self.js_last[js.robot_id] = (js.command_fresh, still, js.stamp)
            self.emit(
                k="js",
                r=js.robot_id,
                s=js.stamp,
                fresh=js.command_fresh,
                age=round(js.command_age_s, 4),
                still=still,
                v=round(v, 4),
            )

    def on_state(self, sample: Any) -> None:
        try:
            st = decode(RobotState, sample.payload.to_bytes())
        except Exception:
            return
        cur = (st.mode, st.goal_id, st.fault_reason)
        now = time.monotonic()
        last = self.state_last.get(st.robot_id)
        if last is None or last[0] != cur or now - last[1] >= 1.0:
            self.state_last[st.robot_id] = (cur, now)
            self.emit(
                k="state",
                r=st.robot_id,
                s=st.stamp,
                mode=st.mode,
                goal=st.goal_id,
                fault=st.fault_reason,
            )

    def on_truth(self, sample: Any) -> None:
        try:
            tr = decode(Truth, sample.payload.to_bytes())
        except Exception:
            return
        if 0.0 <= tr.stamp - self.truth_last < 1.0:
            return
        self.truth_last = tr.stamp
        objects = {}
        for o in tr.objects:
            x, y, z, qw, qx, qy, qz = (float(v) for v in o.pose[:7])
            yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            objects[o.object_id] = [round(x, 4), round(y, 4), round(z, 4), round(yaw, 4)]
        self.emit(k="truth", s=tr.stamp, objects=objects)

    def on_event(self, sample: Any) -> None:
        try:
            ev = decode(TaskEvent, sample.payload.to_bytes())
        except Exception:
            return
        if ev.kind == "progress":
            now = time.monotonic()
            if now - self.progress_last.get(ev.task_id, 0.0) < 1.0:
                return
            self.progress_last[ev.task_id] = now
        self.emit(
            k="event", task=ev.task_id, s=ev.stamp, kind=ev.kind, phase=ev.phase, detail=ev.detail
        )

    def on_alive(self, sample: Any) -> None:
        self.emit(k="alive", key=str(sample.key_expr), up=sample.kind == zenoh.SampleKind.PUT)

    def request(self, req: dict[str, Any]) -> None:
        rid = req.get("id", 0)
        op = req.get("op")
        if op == "mark":
            self.emit(
                k="mark",
                id=rid,
                label=req.get("label", ""),
                sim=self.sim_time,
                js=dict(self.js_stamp),
            )
            return
        try:
            if op == "submit":
                spec = TaskSpec(
                    object_id=req.get("object", "box1"),
                    goal=np.array(req["goal"], float),
                    strategy=req.get("strategy", "flat"),
                    robots=req.get("robots", []),
                )
                msg = TaskRequest(op=TaskOp.SUBMIT, task=spec)
            elif op in ("list", "fleet"):
                msg = TaskRequest(op=TaskOp(op))
            elif op == "show":
                msg = TaskRequest(op=TaskOp.SHOW, task_id=req["task_id"])
            else:
                raise ValueError(f"unknown op {op!r}")
            for r in self.session.get(
                self.keys.coordinator_tasks,
                payload=encode(msg),
                timeout=float(req.get("timeout", 10.0)),
            ):
                if r.ok is not None:
                    rep = decode(TaskReply, r.ok.payload.to_bytes())
                    self.emit(
                        k="reply",
                        id=rid,
                        ok=rep.ok,
                        reason=rep.reason,
                        tasks=[
                            {
                                "task_id": t.task_id,
                                "status": t.status,
                                "phase": t.phase,
                                "failure_reason": t.failure_reason,
                            }
                            for t in rep.tasks
                        ],
                        fleet=[
                            {
                                "robot_id": f.robot_id,
                                "alive": f.alive,
                                "mode": f.mode,
                                "variant": f.variant,
                            }
                            for f in rep.fleet
                        ],
                    )
                    return
            self.emit(k="reply", id=rid, ok=False, reason="no reply from the coordinator")
        except Exception as exc:
            self.emit(k="reply", id=rid, ok=False, reason=f"{type(exc).__name__}: {exc}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.probe", description=__doc__.splitlines()[0])
    add_zenoh_args(p)
    z = settings_from_args(p.parse_args(argv))
    keys = z.keys
    with zenoh.open(z.to_config()) as session:
        probe = Probe(session, keys)
        subs = [
            session.declare_subscriber(f"{keys.root}/sim/robot/*/joint_state", probe.on_js),
            session.declare_subscriber(keys.all_robots("state"), probe.on_state),
            session.declare_subscriber(keys.all_task_events, probe.on_event),
            session.declare_subscriber(keys.sim_truth, probe.on_truth),
            session.liveliness().declare_subscriber(
                f"{keys.root}/**", probe.on_alive, history=True
            ),
        ]
        probe.emit(k="ready")
        for line in sys.stdin:
            line = line.strip()
            if not line:
                continue
            try:
                req = json.loads(line)
            except json.JSONDecodeError:
                probe.emit(k="reply", id=-1, ok=False, reason=f"not JSON: {line[:80]}")
                continue
            if req.get("op") == "quit":
                break
            # Queries wait on the network: answer them on a thread so marks are never delayed.
            threading.Thread(target=probe.request, args=(req,), daemon=True).start()
        for s in subs:
            s.undeclare()
    return 0


if __name__ == "__main__":
    sys.exit(main())
