"""The user CLI: ``comanip task carry|list|show|cancel|watch`` and ``comanip fleet``. It talks to
the coordinator over Zenoh queries (``coordinator/tasks``) and follows ``task/<id>/events``."""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from typing import Any, get_args

import numpy as np

from common.errors import ComanipError, InvalidInputError
from common.keys import Keys
from common.messages import (
    OBJECT_AT_RADIUS_M,
    GraspStrategy,
    MessageError,
    TaskEvent,
    TaskInfo,
    TaskOp,
    TaskReply,
    TaskRequest,
    TaskSpec,
    decode,
    encode,
)
from common.zenoh_config import add_zenoh_args, settings_from_args

TERMINAL = ("done", "failed", "cancelled")


def query_tasks(session: Any, keys: Keys, req: TaskRequest, timeout_s: float = 20.0) -> TaskReply:
    """One request to the coordinator's task queryable."""
    for r in session.get(keys.coordinator_tasks, payload=encode(req), timeout=timeout_s):
        if r.ok is None:
            continue
        try:
            return decode(TaskReply, r.ok.payload.to_bytes())
        except MessageError as exc:
            raise ComanipError(f"the coordinator's reply is not valid: {exc}") from None
    raise ComanipError(
        "no coordinator answered on "
        + keys.coordinator_tasks
        + " (is `comanip coordinator` running "
        "and reachable with these Zenoh flags?)"
    )


def _parse_goal(text: str) -> np.ndarray:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise InvalidInputError(f"--to {text!r} is not valid: give x,y,yaw [m, m, rad]") from None
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise InvalidInputError(f"--to {text!r} is not valid: give three finite numbers x,y,yaw")
    return np.array(vals)


def _positive_float(text: str, flag: str, most: float, what: str) -> float:
    """``text`` as a finite float in (0, ``most``], else an error naming ``flag`` and ``what``."""
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v) or not 0.0 < v <= most:
        raise argparse.ArgumentTypeError(f"{flag} {text!r} is not valid: give {what}")
    return v


def _parse_mass(text: str) -> float:
    return _positive_float(text, "--mass", 100.0, "kg, above 0, at most 100")


def _parse_point(text: str) -> tuple[float, float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 2 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(
            f"--object-at {text!r} is not valid: give x,y [m], two finite numbers"
        )
    return vals[0], vals[1]


def _parse_priority(text: str) -> int:
    try:
        p = int(text)
    except ValueError:
        p = 10**9
    if not -1000 <= p <= 1000:
        raise argparse.ArgumentTypeError(
            f"--priority {text!r} is not valid: give an integer from -1000 to 1000 (higher: more "
            "urgent; 0 by default)"
        )
    return p


def _parse_deadline(text: str) -> float:
    return _positive_float(
        text, "--deadline", 86400.0, "seconds after submission, above 0, at most 86400"
    )


def _describe(t: TaskInfo) -> str:
    g = t.spec.goal
    urgency = f"  priority {t.spec.priority}" if t.spec.priority else ""
    if t.spec.deadline_s is not None:
        urgency += f"  due t = {t.created + t.spec.deadline_s:.1f} s"
    eta = f"  ETA t = {t.eta:.1f} s" if t.eta is not None else ""
    line = (
        f"{t.task_id}  {t.status:<9} phase {t.phase or '-':<10} object {t.spec.object_id} -> "
        f"({g[0]:.2f}, {g[1]:.2f}, {g[2]:.2f})  {t.spec.strategy}  team {','.join(t.robots) or '-'}"
        f"{eta}{urgency}"
    )
    if t.waiting:
        line += f"\n    {t.waiting}"
    if t.failure_reason:
        line += f"\n    reason: {t.failure_reason}"
    return line


def _open(args: argparse.Namespace) -> Any:
    import zenoh

    zs = settings_from_args(args)
    try:
        return zenoh.open(zs.to_config()), zs.keys
    except zenoh.ZError as exc:
        raise ComanipError(f"cannot open a Zenoh session with {zs.to_args()}: {exc}") from None


def _wait_for_coordinator(session: Any, keys: Keys, timeout_s: float) -> None:
    """Zenoh needs a moment to learn of the queryable after the session opens: wait for the
    coordinator's liveliness token."""
    seen = threading.Event()
    sub = session.liveliness().declare_subscriber(
        keys.coordinator_alive, lambda s: seen.set(), history=True
    )
    try:
        if not seen.wait(timeout_s):
            raise ComanipError(
                f"no coordinator is alive on fleet {keys.fleet!r} (waited {timeout_s:.0f} s)"
            )
    finally:
        sub.undeclare()


def _cmd_carry(args: argparse.Namespace) -> int:
    robots = [r for r in (args.robots or "").split(",") if r]
    spec = TaskSpec(
        object_id=args.object or "box1",
        object_at=args.object_at,
        goal=_parse_goal(args.to),
        strategy=args.strategy,
        robots=robots,
        mass_kg=args.mass,
        priority=args.priority,
        deadline_s=args.deadline,
    )
    session, keys = _open(args)
    with session:
        _wait_for_coordinator(session, keys, args.timeout)
        reply = query_tasks(session, keys, TaskRequest(op=TaskOp.SUBMIT, task=spec), args.timeout)
        if not reply.ok:
            print(f"comanip task carry: rejected: {reply.reason}", file=sys.stderr)
            return 2
        task = reply.tasks[0]
        print(
            json.dumps({"task_id": task.task_id, "status": task.status})
            if args.json
            else f"submitted {task.task_id}"
        )
        if args.wait:
            return _watch(session, keys, task.task_id, args)
    return 0


def _request(args: argparse.Namespace, req: TaskRequest) -> TaskReply:
    """One request to the coordinator, in a session of its own."""
    session, keys = _open(args)
    with session:
        _wait_for_coordinator(session, keys, args.timeout)
        return query_tasks(session, keys, req, args.timeout)


def _cmd_list(args: argparse.Namespace) -> int:
    reply = _request(args, TaskRequest(op=TaskOp.LIST))
    if args.json:
        print(json.dumps([t.as_json() for t in reply.tasks]))
    else:
        for t in reply.tasks:
            print(_describe(t))
        if not reply.tasks:
            print("no tasks")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    reply = _request(args, TaskRequest(op=TaskOp.SHOW, task_id=args.id))
    if not reply.ok:
        print(f"comanip task show: {reply.reason}", file=sys.stderr)
        return 2
    t = reply.tasks[0]
    if args.json:
        print(json.dumps(t.as_json()))
    else:
        print(_describe(t))
        for h in t.history:
            print(
                f"    {h.get('stamp', 0.0):8.2f} s  {h.get('phase', ''):<10} {h.get('reason', '')}"
            )
    return 0


def _cmd_cancel(args: argparse.Namespace) -> int:
    reply = _request(args, TaskRequest(op=TaskOp.CANCEL, task_id=args.id))
    if not reply.ok:
        print(f"comanip task cancel: {reply.reason}", file=sys.stderr)
        return 2
    print(f"cancelled {args.id}")
    return 0


def _watch(session: Any, keys: Keys, task_id: str, args: argparse.Namespace) -> int:
    """Follow a task's events until it ends; a live progress line on a terminal."""
    done = threading.Event()
    state: dict[str, Any] = {"phase": "", "status": "", "reason": "", "t": 0.0, "data": {}}

    def on_event(sample: Any) -> None:
        try:
            ev = decode(TaskEvent, sample.payload.to_bytes())
        except MessageError:
            return
        state["t"] = ev.stamp
        if ev.kind == "progress":
            state["data"] = ev.data
            return
        if ev.phase:
            state["phase"] = ev.phase
        if not args.json:
            print(
                f"\n{ev.stamp:8.2f} s  {ev.kind:<9} {ev.phase:<10} {ev.detail}", end="", flush=True
            )
        if ev.kind in TERMINAL:
            state["status"], state["reason"] = ev.kind, ev.detail
            done.set()

    sub = session.declare_subscriber(keys.task_events(task_id), on_event)
    deadline = time.monotonic() + args.watch_timeout
    try:
        while not done.wait(1.0):
            reply = query_tasks(
                session, keys, TaskRequest(op=TaskOp.SHOW, task_id=task_id), args.timeout
            )
            if not reply.ok:
                print(f"comanip task watch: {reply.reason}", file=sys.stderr)
                return 2
            t = reply.tasks[0]
            if t.status in TERMINAL:
                state["status"], state["reason"], state["phase"] = (
                    t.status,
                    t.failure_reason,
                    t.phase,
                )
                break
            if sys.stdout.isatty() and not args.json:
                extra = " ".join(f"{k}={v:.3f}" for k, v in sorted(state["data"].items())[:4])
                print(
                    f"\r[{state['t']:7.1f} s] {t.status} {t.phase:<10} {extra}", end="", flush=True
                )
            if time.monotonic() > deadline:
                print(
                    f"\ncomanip task watch: task {task_id} still {t.status} after {args.watch_timeout:.0f} s",
                    file=sys.stderr,
                )
                return 3
    finally:
        sub.undeclare()
    ok = state["status"] == "done"
    if args.json:
        print(
            json.dumps({"task_id": task_id, "status": state["status"], "reason": state["reason"]})
        )
    else:
        print(
            f"\ntask {task_id}: {state['status']}"
            + (f" ({state['reason']})" if state["reason"] else "")
        )
    return 0 if ok else 1


def _cmd_watch(args: argparse.Namespace) -> int:
    session, keys = _open(args)
    with session:
        _wait_for_coordinator(session, keys, args.timeout)
        return _watch(session, keys, args.id, args)


def _cmd_fleet(args: argparse.Namespace) -> int:
    reply = _request(args, TaskRequest(op=TaskOp.FLEET))
    if args.json:
        print(json.dumps([f.model_dump(mode="json") for f in reply.fleet]))
        return 0
    print(
        f"{'robot':<8} {'alive':<6} {'variant':<8} {'mode':<9} {'x':>7} {'y':>7} {'yaw':>6}  task / fault"
    )
    for f in reply.fleet:
        x, y, yaw = (f.base_pose + [math.nan] * 3)[:3]
        print(
            f"{f.robot_id:<8} {('yes' if f.alive else 'no'):<6} {f.variant:<8} {f.mode:<9} {x:7.2f} {y:7.2f} {yaw:6.2f}  "
            f"{f.task_id or f.fault_reason}"
        )
    return 0


def register(sub: Any) -> None:
    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--json", action="store_true")
        p.add_argument("--timeout", type=float, default=20.0, help="query timeout [s]")
        add_zenoh_args(p)

    task = sub.add_parser("task", help="submit, list, show, cancel or watch tasks")
    tsub = task.add_subparsers(dest="task_command", metavar="ACTION")
    tsub.required = True
    carry = tsub.add_parser("carry", help="carry an object to a pose with two or more robots")
    which = carry.add_mutually_exclusive_group()
    which.add_argument("--object", help="the object's name as perception gave it (box1)")
    which.add_argument(
        "--object-at",
        type=_parse_point,
        metavar="X,Y",
        help=f"the perceived object nearest this site point (within {OBJECT_AT_RADIUS_M} m) "
        "that no other task has",
    )
    carry.add_argument("--to", required=True, help="x,y,yaw [m, m, rad]")
    carry.add_argument(
        "--strategy",
        choices=get_args(GraspStrategy),
        default="auto",
        help="the grasp: auto (the coordinator picks from the object: one robot pinches one "
        "narrow and light enough, two press the faces of anything else), flat, two-finger, or "
        "pinch (one robot)",
    )
    carry.add_argument(
        "--mass",
        type=_parse_mass,
        help="the object's mass [kg], if known: a grasp that cannot hold it is refused, and "
        "auto gives an object heavier than one arm's payload to two robots",
    )
    carry.add_argument(
        "--robots", help="comma-separated robot ids (default: the coordinator picks)"
    )
    carry.add_argument(
        "--priority",
        type=_parse_priority,
        default=0,
        help="higher goes first and may take robots from a lower priority's task that does "
        "not hold its box (default 0)",
    )
    carry.add_argument(
        "--deadline",
        type=_parse_deadline,
        help="seconds after submission to be done by: earlier goes first among equal "
        "priorities; still waiting for robots then, the task fails",
    )
    carry.add_argument("--wait", action="store_true", help="watch the task until it ends")
    carry.add_argument("--watch-timeout", type=float, default=600.0)
    common(carry)
    carry.set_defaults(func=_cmd_carry)
    lst = tsub.add_parser("list", help="list tasks")
    common(lst)
    lst.set_defaults(func=_cmd_list)
    for name, fn, helptext in (
        ("show", _cmd_show, "show one task and its phase history"),
        ("cancel", _cmd_cancel, "cancel a task"),
        ("watch", _cmd_watch, "follow a task's phases until it ends"),
    ):
        p = tsub.add_parser(name, help=helptext)
        p.add_argument("id")
        p.add_argument("--watch-timeout", type=float, default=600.0)
        common(p)
        p.set_defaults(func=fn)
    fleet = sub.add_parser("fleet", help="print the fleet as the coordinator sees it")
    common(fleet)
    fleet.set_defaults(func=_cmd_fleet)
