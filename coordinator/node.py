"""The coordinator process: the Zenoh session and its healing, decoding, and the dispatch of the
task supervisor's actions. The decisions are the supervisor's (:mod:`coordinator.supervisor`)
and those of the pure cores it uses.

One loop ticks the supervisor at ``tick_hz`` on the sim clock (wall time when there is no
simulator). The Zenoh callbacks feed it events as they come. Every call into the supervisor and
the dispatch of what it returns hold one lock, so the supervisor sees one event at a time and
its actions leave in the order it made them. Bids are asked for on a thread of their own and fed
back when they have all come or the bid timeout is over; goals go out through the
:class:`GoalSender`.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from common.errors import ComanipError, InvalidInputError
from common.keys import Keys
from common.messages import (
    BidReply,
    Clock,
    EventKind,
    GoalReply,
    MessageError,
    ObjectDetection,
    Plan,
    RejectCounter,
    RobotMode,
    RobotState,
    TaskReply,
    TaskRequest,
    Truth,
    check_stamp,
    decode,
    encode,
)
from common.zenoh_config import ZenohSettings, downsampling
from coordinator.goal_sender import GoalSender
from coordinator.links import LIVELINESS_RECHECK_S, SPLIT_SESSION_S, LinkWatch
from coordinator.settings import CoordinatorSettings
from coordinator.store import TaskStore
from coordinator.supervisor import Actions, RequestBids, SendGoal, TaskSupervisor

log = logging.getLogger("comanip.coordinator")

# How long a reopen or a shutdown waits for the old Zenoh session to close [s, wall].
CLOSE_WAIT_S = 2.0

__all__ = ["Coordinator", "CoordinatorSettings", "GoalSender", "main"]


class Coordinator:
    def __init__(self, settings: CoordinatorSettings, zenoh_settings: ZenohSettings) -> None:
        self.s = settings
        self.keys: Keys = zenoh_settings.keys
        rates = {self.keys.robot_state(r): settings.state_rate_hz for r in settings.fleet_robots}
        rates.update(
            {self.keys.robot_plan(r): settings.plan_rate_hz for r in settings.fleet_robots}
        )
        if rates:
            zenoh_settings = dataclasses.replace(
                zenoh_settings, extra={**zenoh_settings.extra, "downsampling": downsampling(rates)}
            )
        self.z = zenoh_settings
        self.rejects = RejectCounter(log)
        # Serializes the supervisor's events and the dispatch of its actions.
        self.lock = threading.RLock()
        # The last clock message and when it came [s, sim; s, monotonic]; None: no simulator.
        self._clock: tuple[float, float] | None = None
        self.links = LinkWatch()
        self.stop_event = threading.Event()
        self.started = threading.Event()
        self.goal_sender = GoalSender(self._get_goal)
        self.session_reopens = 0
        self.session_lost = False  # a reopen failed: run() stops and exits 1
        self.pub_events: dict[str, Any] = {}
        Path(self.s.db_path).parent.mkdir(parents=True, exist_ok=True)
        self.store = TaskStore(self.s.db_path)
        self.supervisor = TaskSupervisor(settings, self.store)

    # --- time ------------------------------------------------------------------------------
    def now(self) -> float:
        """Sim time, extrapolated from the last clock message by the wall time since; wall time
        when no simulator clock has been seen."""
        clock = self._clock
        if clock is None:
            return time.time()
        return clock[0] + min(time.monotonic() - clock[1], 0.2)

    # --- lifecycle -------------------------------------------------------------------------
    def run(self, stop_event: threading.Event | None = None) -> int:
        if stop_event is not None:
            self.stop_event = stop_event
        entities = self._open_session()
        try:
            self._feed(lambda now: self.supervisor.resume(now))
            log.info(
                "coordinator up on fleet %s (store %s, %s)",
                self.z.fleet,
                self.s.db_path,
                "oracle perception" if self.s.oracle else "fused perception",
            )
            self.started.set()
            period = 1.0 / self.s.tick_hz
            while not self.stop_event.wait(period):
                try:
                    split = self.links.split_robot(time.monotonic())
                    if split is not None:
                        entities = self._reopen_session(entities, split)
                    self._feed(lambda now: self.supervisor.tick(now, time.monotonic()))
                except Exception:  # a bug in one tick must not take the coordinator down
                    log.exception("coordinator tick failed")
        finally:
            self.stop_event.set()
            self.goal_sender.stop()
            self._close_session(entities)
            self.store.close()
        log.info("coordinator stopped (rejected messages: %s)", self.rejects.by_reason())
        return 1 if self.session_lost else 0

    def _feed(self, event: Callable[[float], Actions], t_rx: float | None = None) -> None:
        """Call ``event(now)`` on the supervisor and dispatch the actions it returns."""
        with self.lock:
            self.dispatch(event(self.now()), t_rx)

    def _open_session(self) -> list[Any]:
        """Open the Zenoh session and declare everything on it; returns what to undeclare."""
        session = zenoh.open(self.z.to_config())
        with self.lock:
            self.session, self.pub_events = session, {}
        entities: list[Any] = [
            session.liveliness().declare_subscriber(
                self.keys.all_robots("alive"), self._on_alive, history=True
            ),
            session.declare_subscriber(self.keys.all_robots("state"), self._on_state),
            session.declare_subscriber(self.keys.all_robots("plan"), self._on_plan),
            session.declare_subscriber(self.keys.all_robots("detections"), self._on_detection),
            session.declare_subscriber(self.keys.sim_clock, self._on_clock),
        ]
        if self.s.oracle:
            entities.append(session.declare_subscriber(self.keys.sim_truth, self._on_truth))
        entities.append(session.declare_queryable(self.keys.coordinator_tasks, self._on_tasks))
        entities.append(session.liveliness().declare_token(self.keys.coordinator_alive))
        return entities

    def _close_session(self, entities: list[Any]) -> None:
        """Undeclare everything and close the session, waiting at most ``CLOSE_WAIT_S``.
        Zenoh's close can block for its own 10 s timeout (a lossy or half-dead link,
        eclipse-zenoh/zenoh#2675); it runs on a thread of its own so that neither a reopen nor a
        shutdown on SIGINT waits for it longer than that."""
        session = self.session
        with self.lock:
            pubs, self.pub_events = list(self.pub_events.values()), {}

        def close() -> None:
            # The token first: peers see this coordinator leave.
            for e in [*reversed(entities), *pubs]:
                try:
                    e.undeclare()
                except Exception as exc:  # a session Zenoh has closed already
                    log.debug("undeclare failed: %s", exc)
            try:
                session.close()
            except Exception as exc:  # closed already (a reopen that failed), or timed out
                log.debug("close failed: %s", exc)

        closer = threading.Thread(target=close, name="zenoh-close", daemon=True)
        closer.start()
        closer.join(CLOSE_WAIT_S)
        if closer.is_alive():
            log.warning(
                "the Zenoh session did not close within %.1f s; going on without waiting for it",
                CLOSE_WAIT_S,
            )

    def _reopen_session(self, entities: list[Any], rid: str) -> list[Any]:
        """Close this coordinator's Zenoh session and open a new one (a new Zenoh id): every
        peer's session with the old one ends, the split one included, and each forms a fresh one
        with the new, declarations and all. Tasks, robots and objects are kept; a held task
        resumes when the robot's token comes back."""
        self.session_reopens += 1
        log.warning(
            "robot %s has been lost for %.0f s: its Zenoh session with this coordinator may be "
            "split (a reconnect joined into a stale session, eclipse-zenoh/zenoh#2806). Reopening "
            "this coordinator's session (%d so far)",
            rid,
            SPLIT_SESSION_S,
            self.session_reopens,
        )
        with self.lock:
            self.links.reopened(time.monotonic())
        self._close_session(entities)
        for _attempt in range(10):
            try:
                return self._open_session()
            except Exception:
                log.exception("reopening the Zenoh session failed; trying again in 0.5 s")
                if self.stop_event.wait(0.5):
                    return []
        # No session: nothing this process can do. Its tasks are in the store; a supervisor's
        # restart resumes them.
        log.error("cannot reopen the Zenoh session: stopping")
        self.session_lost = True
        self.stop_event.set()
        return []

    # --- network input ---------------------------------------------------------------------
    def _on_alive(self, sample: Any) -> None:
        key = str(sample.key_expr)
        try:
            rid = self.keys.robot_id_of(key)
        except InvalidInputError:
            self.rejects.reject(key, "bad_key", "liveliness key without a robot id")
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self.lock:
            self.links.on_liveliness(rid, alive, time.monotonic())
            self.dispatch(self.supervisor.on_liveliness(rid, alive, self.now()))
        log.info("robot %s %s", rid, "joined" if alive else "lost (liveliness withdrawn)")

    def _on_alive_reply(self, reply: Any) -> None:
        if reply.ok is not None:
            self._on_alive(reply.ok)

    def _decode(self, cls: type[Any], sample: Any) -> Any:
        key = str(sample.key_expr)
        msg = self.rejects.decode(cls, key, sample.payload.to_bytes(), self.s.max_payload_bytes)
        if msg is None:
            return None
        if self._clock is not None and not isinstance(msg, Clock):
            try:
                check_stamp(msg, self.now(), max_age_s=10.0, max_future_s=2.0)
            except MessageError as exc:
                self.rejects.reject(key, exc.reason, exc.detail)
                return None
        rid = getattr(msg, "robot_id", None)
        if rid is not None:
            try:
                if self.keys.robot_id_of(key) != rid:
                    self.rejects.reject(
                        key, "wrong_robot", f"{cls.__name__} of {rid!r} on another robot's key"
                    )
                    return None
            except InvalidInputError:
                self.rejects.reject(key, "bad_key", "not a robot key")
                return None
        return msg

    def _on_state(self, sample: Any) -> None:
        msg = self._decode(RobotState, sample)
        if msg is None:
            return
        with self.lock:
            heard = self.links.on_state(
                msg.robot_id, msg.mode == RobotMode.STOPPED, time.monotonic()
            )
            self.dispatch(self.supervisor.on_state(msg, self.now()))
        if heard.first:
            log.info(
                "robot %s publishes again with its liveliness withdrawn: asking for its token",
                msg.robot_id,
            )
        if heard.ask:
            # A robot withdrawn (its link went down) that publishes again: its token is back too,
            # but a peer mesh that re-forms after a partition can drop the liveliness put. Ask.
            self.session.liveliness().get(
                self.keys.robot_alive(msg.robot_id),
                handler=self._on_alive_reply,
                timeout=LIVELINESS_RECHECK_S,
            )

    def _on_plan(self, sample: Any) -> None:
        t_rx = time.perf_counter()
        msg = self._decode(Plan, sample)
        if msg is not None:
            self._feed(lambda now: self.supervisor.on_plan(msg, now), t_rx)

    def _on_detection(self, sample: Any) -> None:
        msg = self._decode(ObjectDetection, sample)
        if msg is not None:
            self._feed(lambda now: self.supervisor.on_detections(msg, now))

    def _on_clock(self, sample: Any) -> None:
        msg = self._decode(Clock, sample)
        if msg is None:
            return
        clock = self._clock
        if clock is not None and msg.stamp < clock[0] - 1.0:
            log.warning(
                "sim clock went back from %.2f to %.2f s: simulator restarted", clock[0], msg.stamp
            )
        self._clock = (msg.stamp, time.monotonic())
        with self.lock:
            self.supervisor.on_clock(msg.stamp)

    def _on_truth(self, sample: Any) -> None:
        msg = self._decode(Truth, sample)
        if msg is not None:
            with self.lock:
                self.supervisor.on_truth(msg)

    def _on_tasks(self, query: Any) -> None:
        now = self.now()
        payload = query.payload
        reply = TaskReply(ok=False, reason="empty request", stamp=now)
        if payload is None:
            self.rejects.reject(self.keys.coordinator_tasks, "empty", "query without payload")
            query.reply(query.key_expr, encode(reply))
            return
        req = self.rejects.decode(
            TaskRequest, self.keys.coordinator_tasks, payload.to_bytes(), self.s.max_payload_bytes
        )
        if req is None:
            reply = TaskReply(ok=False, reason="malformed request", stamp=now)
            query.reply(query.key_expr, encode(reply))
            return
        try:
            with self.lock:
                reply, actions = self.supervisor.on_task_request(req, now, self.rejects.total)
                self.dispatch(actions)
        except ComanipError as exc:
            reply = TaskReply(ok=False, reason=str(exc)[:500], stamp=now)
        except Exception as exc:  # a bug must not leave the caller without an answer
            log.exception("task request %s failed", req.op)
            reply = TaskReply(
                ok=False, reason=f"internal error: {type(exc).__name__}: {exc}"[:500], stamp=now
            )
        query.reply(query.key_expr, encode(reply))

    # --- output ----------------------------------------------------------------------------
    def dispatch(self, actions: Actions, t_rx: float | None = None) -> None:
        """Send the goals, publish the events and ask for the bids of ``actions`` (the only
        place that sends). ``t_rx``: when the message that caused them came (perf_counter):
        events that ask for it get ``resync_ms``, from then to their goals being sent."""
        for g in actions.goals:
            self._send_goal(g)
        for ev in actions.events:
            msg = ev.event
            if ev.resync and t_rx is not None:
                data = {**msg.data, "resync_ms": (time.perf_counter() - t_rx) * 1e3}
                msg = msg.model_copy(update={"data": data})
            tid = msg.task_id
            try:
                pub = self.pub_events.get(tid)
                if pub is None:
                    pub = self.pub_events[tid] = self.session.declare_publisher(
                        self.keys.task_events(tid)
                    )
                pub.put(encode(msg))
            except Exception as exc:  # the session reopened under it: the store has the event
                log.warning("task %s: event %s not published: %s", tid, msg.kind, exc)
            if msg.kind != EventKind.PROGRESS:
                log.info("task %s: %s %s %s", tid, msg.kind, msg.phase, msg.detail)
        for b in actions.bids:
            threading.Thread(target=self._collect_bids, args=(b,), name="bids", daemon=True).start()

    def _get_goal(self, key: str, payload: bytes, handler: Any) -> None:
        self.session.get(key, handler=handler, payload=payload, timeout=self.s.goal_timeout_s)

    def _send_goal(self, action: SendGoal) -> None:
        rid = action.robot_id

        def on_reply(reply: Any) -> None:
            if reply.ok is None:
                return
            try:
                gr = decode(GoalReply, reply.ok.payload.to_bytes())
            except Exception:
                self.rejects.reject(self.keys.robot_goal(rid), "bad_reply", "goal reply not valid")
                return
            self._feed(
                lambda now: self.supervisor.on_goal_reply(action.task_id, rid, action.goal, gr)
            )

        self.goal_sender.send(rid, self.keys.robot_goal(rid), encode(action.goal), on_reply)

    def _collect_bids(self, action: RequestBids) -> None:
        """Ask for the bids of ``action`` and feed back those that come within the timeout."""
        req_id = action.request.request_id
        replies: dict[str, BidReply] = {}
        done = threading.Condition()

        def collect(rid: str) -> Any:
            def on_reply(reply: Any) -> None:
                if reply.ok is None:
                    return
                try:
                    msg = decode(BidReply, reply.ok.payload.to_bytes())
                except Exception:
                    self.rejects.reject(
                        self.keys.robot_bid(rid), "bad_reply", "bid reply not valid"
                    )
                    return
                if msg.robot_id == rid and msg.request_id == req_id:
                    with done:
                        replies[rid] = msg
                        done.notify_all()

            return on_reply

        try:
            payload = encode(action.request)
            for rid in action.robot_ids:
                self.session.get(
                    self.keys.robot_bid(rid),
                    handler=collect(rid),
                    payload=payload,
                    timeout=self.s.bid_timeout_s,
                )
            deadline = time.monotonic() + self.s.bid_timeout_s
            with done:
                while (
                    len(replies) < len(action.robot_ids)
                    and time.monotonic() < deadline
                    and not self.stop_event.is_set()
                ):
                    done.wait(0.1)
        except Exception:  # a session closing under the queries: what came is all there is
            log.exception("asking for bids %s failed", req_id)
        finally:
            with done:
                got = dict(replies)
            if not self.stop_event.is_set():
                self._feed(lambda now: self.supervisor.on_bids(req_id, got, now))


def main(
    settings: CoordinatorSettings,
    zenoh_settings: ZenohSettings,
    stop_event: threading.Event | None = None,
) -> int:
    return Coordinator(settings, zenoh_settings).run(stop_event)
