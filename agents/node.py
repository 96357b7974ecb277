"""The agent process: one per robot. Transport and threads around pure cores: the supervisor
(:mod:`agents.supervisor`: mode, goals, goal reached, faults) decides, the controller
(:mod:`agents.control` over :mod:`agents.mpc`) plans and commands, and peers, bids, perception
and reports are pure too. This module decodes what arrives, feeds it to them under one lock,
and publishes what they return.

Threads: the control loop (driver rate: state in, command out, RobotState published, watchdog),
the MPC loop (``mpc_rate_hz`` on the driver clock, and at once when a peer's Plan is for a new
goal; publishes a Plan per replan), the perception loop (box detection from each new lidar
sweep, at most ``detection_rate_hz``), and Zenoh's callbacks (goals, bids, peers' plans and
states, liveliness).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import zenoh

from agents import perception_kernels
from agents.bids import bid_for_pose, bid_reply, site_clearance
from agents.control import Controller, ControlPlan, Drive, DriveDecision, PeerObstacle
from agents.driver import Driver, DriverCommand, DriverState, SimDriver
from agents.estimating_driver import EstimatingDriver
from agents.goals import ActiveGoal
from agents.joint_filter import JointFilter, JointFilterSettings
from agents.localization import LocalizationSettings, Localizer, MapMatcher
from agents.mpc import StaticField
from agents.peers import PeerModels, PeerTable, neighbours, peer_obstacles, perception_exclusions
from agents.perception import sweep_detections
from agents.rate_limit import RateLimiter
from agents.reports import plan_message, robot_state
from agents.safety import SafetyFilter
from agents.settings import AgentSettings
from agents.supervisor import AgentSupervisor, GoalCheck, GoalRejected, MpcGrid, MpcStep
from agents.tool_load import ToolLoad
from common.keys import Keys
from common.messages import (
    BidRequest,
    Goal,
    GoalReply,
    Message,
    MessageError,
    Plan,
    RejectCounter,
    RobotMode,
    RobotState,
    Variant,
    check_stamp,
    encode,
)
from common.robot import RobotModel, load_robot
from common.site_map import SiteMap, load_site_map
from common.zenoh_config import ZenohSettings, downsampling

log = logging.getLogger("comanip.agent")
P = TypeVar("P", Plan, RobotState)
# Builds the robot's driver on the agent's session: (session, keys, robot id, reject counter,
# base twist dimension) -> Driver. SimDriver by default; agents/ros2_driver.py has another.
DriverFactory = Callable[[Any, Keys, str, RejectCounter, int], Driver]

AGENT_SWITCH_INTERVAL_S = 0.001
CONTROL_WAIT_S = 0.02  # the control loop's wait for a driver state (it runs at least this often)
# A control loop that last ran longer ago than this was starved of the CPU, not waiting for the
# driver: it gives the driver's queued states STALL_GRACE_S to arrive before its watchdog judges
# (10 ms: the network thread needs the interpreter for a moment; the watchdog keeps its 0.25 s).
STALLED_LOOP_S = 0.1
STALL_GRACE_S = 0.01
MPC_WAIT_S = 0.05  # the MPC loop's wait for a driver state
REMOTE = zenoh.Locality.REMOTE
IDLE_PLAN_PERIOD_S = 0.1  # a robot without a goal to plan for republishes its standing Plan
SCAN_MAX_AGE_S = 0.5  # a sweep older than this against the state it would be placed with is old


@dataclass
class AgentStats:
    """What the agent's MPC cost, for ``--stats-out`` (the CPU bench's physical floor): solves,
    their wall time and the CPU time of the thread that ran them, over the driver-clock span of
    the solves."""

    robot_id: str
    mpc_solves: int = 0
    mpc_solve_s: float = 0.0
    mpc_solve_cpu_s: float = 0.0
    first_stamp: float | None = None
    last_stamp: float | None = None

    def as_json(self) -> dict[str, Any]:
        span = (
            self.last_stamp - self.first_stamp
            if self.first_stamp is not None and self.last_stamp is not None
            else 0.0
        )
        return {
            "robot_id": self.robot_id,
            "mpc_solves": self.mpc_solves,
            "mpc_solve_s": round(self.mpc_solve_s, 4),
            "mpc_solve_cpu_s": round(self.mpc_solve_cpu_s, 4),
            "driver_time_s": round(span, 3),
        }


class Agent:
    def __init__(
        self,
        settings: AgentSettings,
        zenoh_settings: ZenohSettings,
        stats_out: Path | None = None,
        driver_factory: DriverFactory = SimDriver,
    ) -> None:
        self.s = settings
        self.driver_factory = driver_factory
        self.stats_out = stats_out
        self.stats = AgentStats(settings.robot_id)
        self.keys: Keys = zenoh_settings.keys
        rates = {
            self.keys.robot_state(r): settings.peer_state_rate_hz
            for r in settings.fleet_robots
            if r != settings.robot_id
        }
        if rates:
            extra = {**zenoh_settings.extra, "downsampling": downsampling(rates)}
            zenoh_settings = dataclasses.replace(zenoh_settings, extra=extra)
        self.z = zenoh_settings
        # Pinocchio data are per model: one model per thread that does kinematics (the MPC
        # thread's, the goal and bid queryables', the perception thread's).
        self.robot = self._load_model()
        self._query_robot = self._load_model()
        self._perception_robot = self._load_model()
        # The control loop's, for the tool's measured load at every driver state.
        self.tool_load = ToolLoad(self._load_model()) if self.robot.has_arm else None
        self.variant = Variant.ARM if self.robot.has_arm else Variant.SENSORS
        self.rejects = RejectCounter(log)
        # The site map, when the site has one (a bad map fails here, at start): the base
        # localizes on it and the MPC keeps clear of its obstacles.
        self.site_map: SiteMap | None = None
        if settings.site_map is not None:
            self.site_map = load_site_map(settings.site_map)
        static_field = None
        if self.site_map is not None and settings.mpc_static_obstacles:
            static_field = StaticField.from_site_map(self.site_map)
        self.controller = Controller(self.robot, settings, static_field=static_field)
        # Bids take no stance the MPC's static barrier would hold the robot off.
        self._bid_static = site_clearance(static_field) if static_field is not None else None
        self.safety = SafetyFilter(
            settings.safety_clearance_m,
            settings.safety_rate_per_s,
            "omni" if self.robot.base.kind == "omni" else "diff",
        )
        # The supervisor, the peers and the perception hand-over are shared by the threads:
        # each changes under this lock only.
        self.lock = threading.RLock()
        self.sup = AgentSupervisor(self.robot, settings)
        self.peers = PeerTable(settings.robot_id)
        self._scan_job: tuple[DriverState, np.ndarray] | None = None
        self._mpc_models, self._perception_models = PeerModels(), PeerModels()
        self._query_lock = threading.Lock()
        self.query_limiter = RateLimiter(settings.max_queries_per_s)
        # A limit of their own, so that observers asking for plans never crowd out goals.
        self.plan_query_limiter = RateLimiter(settings.max_plan_queries_per_s)
        self._plan_payload: bytes | None = None  # the latest plan as published
        self.plan_id = 0
        self.stop_event = threading.Event()
        self.started = threading.Event()
        # Set by a peer's Plan for a new goal: the MPC loop replans at the next driver state.
        self._peer_changed = threading.Event()
        # The control loop hands each new lidar sweep (with the state it came with) to the
        # perception thread: detection never delays a command.
        self._scan_ready = threading.Event()
        self.driver: Driver | None = None
        self.localizer: Localizer | None = None
        if self.site_map is not None:
            loc = LocalizationSettings()
            self.localizer = Localizer(MapMatcher(self.site_map, loc), loc, settings.initial_pose)
        perception_kernels.compile_kernels()  # now, not at the first sweep

    def _T_base_lidar(self) -> np.ndarray:
        """The lidar's pose on the base (fixed: the base's joints at zero place the base frame
        at the world's origin)."""
        return self._perception_robot.fk(np.zeros(self.robot.nq), "lidar_link")

    def _load_model(self) -> RobotModel:
        return load_robot(
            self.s.robot_model, mount=self.s.mount, arm_velocity_rad_s=self.s.arm_velocity_rad_s
        )

    # --- lifecycle ------------------------------------------------------------------------
    def run(self, stop_event: threading.Event | None = None) -> int:
        if stop_event is not None:
            self.stop_event = stop_event
        # The control, MPC and perception threads share the interpreter: a thread that waited
        # (for the network, a state) gets it back within 1 ms rather than Python's default 5 ms
        # switch interval while another one computes.
        sys.setswitchinterval(AGENT_SWITCH_INTERVAL_S)
        rid = self.s.robot_id
        with zenoh.open(self.z.to_config()) as session:
            driver: Driver = self.driver_factory(
                session, self.keys, rid, self.rejects, self.robot.base.twist_dim
            )
            joints = (
                JointFilter(self.robot.nq - 3, JointFilterSettings())
                if self.robot.has_arm and self.s.filter_joints
                else None
            )
            if self.localizer is not None or joints is not None:
                driver = EstimatingDriver(driver, self.localizer, joints, self._T_base_lidar())
            self.driver = driver
            self.pub_state = session.declare_publisher(self.keys.robot_state(rid))
            self.pub_plan = session.declare_publisher(self.keys.robot_plan(rid))
            self.pub_det = session.declare_publisher(self.keys.robot_detections(rid))
            entities: list[Any] = [
                session.declare_queryable(self.keys.robot_goal(rid), self._on_goal),
                session.declare_queryable(self.keys.robot_bid(rid), self._on_bid),
                # Observers (a view, a recorder) ask for the latest plan at their own rate
                # rather than take in all 50 a second.
                session.declare_queryable(self.keys.robot_plan(rid), self._on_plan_query),
                # Peers' only: this robot's own plans and states would come back to it, 150 a
                # second, to be dropped.
                session.declare_subscriber(
                    self.keys.all_robots("plan"), self._on_peer_plan, allowed_origin=REMOTE
                ),
                session.declare_subscriber(
                    self.keys.all_robots("state"), self._on_peer_state, allowed_origin=REMOTE
                ),
                session.liveliness().declare_subscriber(
                    self.keys.all_robots("alive"), self._on_alive, history=True
                ),
            ]
            token = session.liveliness().declare_token(self.keys.robot_alive(rid))
            log.info("agent %s (%s) up on fleet %s", rid, self.robot.name, self.z.fleet)
            threads = [
                threading.Thread(target=self._mpc_loop, name="mpc", daemon=True),
                threading.Thread(target=self._perception_loop, name="perception", daemon=True),
            ]
            for t in threads:
                t.start()
            self.started.set()
            try:
                self._control_loop()
            finally:
                self.stop_event.set()
                self._scan_ready.set()
                for t in threads:
                    t.join(timeout=2.0)
                st = self.driver.latest()
                # Stop the robot first, then withdraw the token.
                for _ in range(3):
                    self.driver.stop(st.stamp if st else 0.0)
                self._publish_state(st, mode=RobotMode.STOPPED)
                token.undeclare()
                for e in entities:
                    e.undeclare()
                self.driver.close()
        if self.stats_out is not None:
            self.stats_out.write_text(json.dumps(self.stats.as_json()) + "\n")
        log.info("agent %s stopped (rejected messages: %s)", rid, self.rejects.by_reason())
        return 0

    # --- control loop ----------------------------------------------------------------------
    def _control_loop(self) -> None:
        assert self.driver is not None
        last_stamp = -1.0
        last_detection = -1e9
        loop_wall = time.monotonic()
        while not self.stop_event.is_set():
            st = self.driver.wait_state(last_stamp, timeout_s=CONTROL_WAIT_S)
            now_wall = time.monotonic()
            stalled, loop_wall = now_wall - loop_wall > STALLED_LOOP_S, now_wall
            latest = self.driver.latest()
            if stalled and self.sup.driver_silent(latest, now_wall):
                # This loop did not run for a while (the agent's process got no CPU): the driver's
                # states of that time may be waiting in the network layer, behind this thread.
                # Give them the time of one more wait before calling the driver silent; a
                # driver that really went quiet is faulted that much later, and only here.
                st = self.driver.wait_state(last_stamp, timeout_s=STALL_GRACE_S) or st
                now_wall = loop_wall = time.monotonic()
                latest = self.driver.latest()
            if self.sup.driver_silent(latest, now_wall):
                with self.lock:
                    self.sup.on_driver_silent()
                self.driver.stop(latest.stamp if latest else 0.0)
                if latest is not None and st is None:
                    self._publish_state(latest)
                continue
            if st is None or st.stamp == last_stamp:
                continue
            last_stamp = st.stamp
            if self.tool_load is not None and st.arm_effort is not None:
                self.tool_load.update(st.stamp, st.q, st.arm_effort)
            with self.lock:
                self.sup.on_driver_state(st)
                if isinstance(self.driver, EstimatingDriver):
                    self.sup.on_localization(self.driver.fault)
                decision = self.sup.drive(st.stamp)
            self.driver.send(self._command(st, decision), st.stamp)
            self._publish_state(st)
            if st.stamp - last_detection >= 1.0 / self.s.detection_rate_hz:
                scan = self.driver.latest_scan()
                if scan is not None and abs(scan.stamp - st.stamp) < SCAN_MAX_AGE_S:
                    last_detection = st.stamp
                    with self.lock:
                        self._scan_job = (st, scan.points)
                    self._scan_ready.set()

    def _command(self, st: DriverState, decision: DriveDecision) -> DriverCommand:
        """The supervisor's decision as a command; a moving one's base twist through the safety
        filter (:mod:`agents.safety`): every peer's footprint stays ``safety_clearance_m`` away."""
        force = self.tool_load.force_n if self.tool_load is not None else None
        cmd = self.controller.command(decision, st.stamp, st.q, force)
        if decision.drive is Drive.HOLD:
            return cmd
        with self.lock:
            peers = self.peers.snapshot()
        return self.safety.apply(cmd, st.q[:3], neighbours(peers, st.stamp), st.stamp)

    def _perception_loop(self) -> None:
        """Detect boxes in the sweeps the control loop hands over (the latest one wins)."""
        while not self.stop_event.is_set():
            if not self._scan_ready.wait(timeout=0.5):
                continue
            self._scan_ready.clear()
            with self.lock:
                job, self._scan_job = self._scan_job, None
            if job is None:
                continue
            try:
                self._detect(*job)
            except Exception:  # perception must never take the agent down
                log.exception("box detection failed")

    def _detect(self, st: DriverState, points: np.ndarray) -> None:
        with self.lock:
            peers = self.peers.snapshot()
        poses, spheres = perception_exclusions(peers, self._perception_models)
        own = (float(st.q[0]), float(st.q[1]), float(st.q[2]))
        T_ws = self._perception_robot.fk(st.q, "lidar_link")
        walls = self.site_map.distance_to_occupied if self.site_map is not None else None
        for det in sweep_detections(
            self.s.robot_id,
            st.stamp,
            points,
            T_ws,
            [own, *poses],
            spheres,
            st.pose_covariance,
            static_distance=walls,
        ):
            self.pub_det.put(encode(det))

    # --- MPC loop --------------------------------------------------------------------------
    def _mpc_loop(self) -> None:
        assert self.driver is not None
        grid = MpcGrid(1.0 / self.s.mpc_rate_hz)
        seen = -1.0
        idle_publish = 0.0
        while not self.stop_event.is_set():
            # Every driver state wakes the loop; a cycle runs when the grid says so.
            st = self.driver.wait_state(seen, timeout_s=MPC_WAIT_S)
            if st is None:
                continue
            seen = st.stamp
            woken = self._peer_changed.is_set()
            if not grid.due(st.stamp, woken):
                continue
            self._peer_changed.clear()
            with self.lock:
                job = self.sup.mpc_job()
                peers = self.peers.snapshot()
            if job.step is MpcStep.SKIP:
                continue
            goal = job.goal if job.step is not MpcStep.IDLE else None
            if goal is None and st.stamp - idle_publish < IDLE_PLAN_PERIOD_S and not woken:
                continue
            obstacles = peer_obstacles(
                peers, st.stamp, self._mpc_models, self.s.stale_plan_age_s, self.s.peer_margin_m
            )
            if goal is None:
                idle_publish = st.stamp
                self._publish_plan(st, None, job.goal, obstacles)
                continue
            t0, c0 = time.perf_counter(), time.thread_time()
            if job.cold_start:
                self.controller.reset()
            try:
                plan = self.controller.plan(st.stamp, st.q, goal, obstacles)
            except Exception as exc:  # the MPC must never take the agent down
                log.exception("MPC failed")
                with self.lock:
                    self.sup.on_mpc_error(exc)
                continue
            solve_s = time.perf_counter() - t0
            self.stats.mpc_solves += 1
            self.stats.mpc_solve_s += solve_s
            self.stats.mpc_solve_cpu_s += time.thread_time() - c0
            if self.stats.first_stamp is None:
                self.stats.first_stamp = st.stamp
            self.stats.last_stamp = st.stamp
            # On the driver clock (sim time in simulation): how far the clock ran on while this
            # plan was computed.
            latest = self.driver.latest()
            lag_s = (latest.stamp - st.stamp) if latest is not None else 0.0
            with self.lock:
                self.sup.on_plan(goal, plan, st, lag_s, solve_s)
            self._publish_plan(st, plan, goal, obstacles)

    # --- peers -----------------------------------------------------------------------------
    def _on_alive(self, sample: Any) -> None:
        key = str(sample.key_expr)
        try:
            rid = self.keys.robot_id_of(key)
        except Exception:
            self.rejects.reject(key, "bad_key", "liveliness key without a robot id")
            return
        if rid == self.s.robot_id:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self.lock:
            self.peers.on_alive(rid, alive)
        log.info("peer %s %s", rid, "joined" if alive else "left")

    def _fresh(self, key: str, msg: Message, max_age_s: float) -> bool:
        """Reject (count and log) a stale or future-stamped message, on the driver clock."""
        now = self.sup.now
        if now is None:
            return True
        try:
            check_stamp(msg, now, max_age_s, max_future_s=1.0)
        except MessageError as exc:
            self.rejects.reject(key, exc.reason, exc.detail)
            return False
        return True

    def _peer_message(self, sample: Any, kind: type[P], own_key: str, max_age_s: float) -> P | None:
        """A peer's Plan or RobotState from ``sample``, valid, fresh and on its robot's key, or
        None (this robot's own on ``own_key``, or rejected)."""
        key = str(sample.key_expr)
        if key == own_key:
            return None
        msg = self.rejects.decode(kind, key, sample.payload.to_bytes(), self.s.max_payload_bytes)
        if msg is None or not self._fresh(key, msg, max_age_s):
            return None
        if self.keys.robot_id_of(key) != msg.robot_id:
            what = "plan" if kind is Plan else "state"
            self.rejects.reject(
                key, "wrong_robot", f"{what} of {msg.robot_id!r} on another robot's key"
            )
            return None
        return msg

    def _on_peer_plan(self, sample: Any) -> None:
        own = self.keys.robot_plan(self.s.robot_id)
        msg = self._peer_message(sample, Plan, own, self.s.stale_plan_age_s * 4)
        if msg is None:
            return
        with self.lock:
            changed = self.peers.on_plan(msg)
        if changed:
            self._peer_changed.set()

    def _on_peer_state(self, sample: Any) -> None:
        msg = self._peer_message(sample, RobotState, self.keys.robot_state(self.s.robot_id), 5.0)
        if msg is not None:
            with self.lock:
                self.peers.on_state(msg)

    # --- queryables ------------------------------------------------------------------------
    def _query_payload(self, query: Any, key: str) -> bytes | None:
        if not self.query_limiter.allow():
            self.rejects.reject(
                key, "rate_limited", f"more than {self.s.max_queries_per_s} queries/s"
            )
            return None
        payload = query.payload
        if payload is None:
            self.rejects.reject(key, "empty", "query without payload")
            return None
        return payload.to_bytes()

    def _on_plan_query(self, query: Any) -> None:
        """The latest plan, as published (nothing before the first)."""
        key = self.keys.robot_plan(self.s.robot_id)
        if not self.plan_query_limiter.allow():
            self.rejects.reject(
                key, "rate_limited", f"more than {self.s.max_plan_queries_per_s} plan queries/s"
            )
            return
        payload = self._plan_payload
        if payload is not None:
            query.reply(key, payload)

    def _on_goal(self, query: Any) -> None:
        key = self.keys.robot_goal(self.s.robot_id)
        now = self.sup.now or 0.0
        raw = self._query_payload(query, key)
        goal = (
            None if raw is None else self.rejects.decode(Goal, key, raw, self.s.max_payload_bytes)
        )
        if goal is None:
            why = "empty or rate-limited" if raw is None else "malformed goal"
            reply = GoalReply(goal_id="", accepted=False, reason=f"rejected: {why}", stamp=now)
            query.reply(query.key_expr, encode(reply))
            return
        with self.lock:
            verdict: GoalCheck | GoalRejected | ActiveGoal = self.sup.screen_goal(goal)
        if isinstance(verdict, GoalCheck):
            with self._query_lock:
                verdict = verdict.run(self._query_robot)
        if isinstance(verdict, GoalRejected):
            if verdict.count_as:
                self.rejects.reject(key, verdict.count_as, verdict.detail)
            reply = GoalReply(
                goal_id=goal.goal_id, accepted=False, reason=verdict.reason, stamp=now
            )
        else:
            with self.lock:
                self.sup.accept_goal(verdict)
            reply = GoalReply(goal_id=goal.goal_id, accepted=True, stamp=now)
        query.reply(query.key_expr, encode(reply))

    def _on_bid(self, query: Any) -> None:
        key = self.keys.robot_bid(self.s.robot_id)
        raw = self._query_payload(query, key)
        req = (
            None
            if raw is None
            else self.rejects.decode(BidRequest, key, raw, self.s.max_payload_bytes)
        )
        if req is None:
            return
        st = self.sup.state
        q_now = st.q if st is not None else self.robot.neutral()
        bids = []
        for pose in req.poses:
            with self._query_lock:
                bids.append(
                    bid_for_pose(
                        self._query_robot,
                        q_now,
                        pose,
                        req,
                        self._bid_static,
                        self.s.contact_effort_fraction,
                    )
                )
        reply = bid_reply(req, self.s.robot_id, bids, st.stamp if st else 0.0)
        query.reply(query.key_expr, encode(reply))

    # --- publishing ------------------------------------------------------------------------
    def _publish_state(self, st: DriverState | None, mode: RobotMode | None = None) -> None:
        if st is None:
            return
        with self.lock:
            status = self.sup.status()
        force, rejected = self.controller.press_force_n, self.rejects.total
        load = self.tool_load.wrench if self.tool_load is not None else None
        msg = robot_state(
            self.s.robot_id,
            self.variant,
            status,
            st,
            force,
            rejected,
            mode,
            ee_load_n=None if load is None else load[:3],
        )
        self.pub_state.put(encode(msg))

    def _publish_plan(
        self,
        st: DriverState,
        plan: ControlPlan | None,
        goal: ActiveGoal | None,
        obstacles: list[PeerObstacle],
    ) -> None:
        self.plan_id += 1  # the MPC thread's alone
        msg = plan_message(self.robot, self.s, self.plan_id, st, plan, goal, obstacles)
        payload = encode(msg)
        self.pub_plan.put(payload)
        self._plan_payload = payload


def main(
    settings: AgentSettings,
    zenoh_settings: ZenohSettings,
    stop_event: threading.Event | None = None,
    stats_out: Path | None = None,
    driver_factory: DriverFactory = SimDriver,
) -> int:
    """Run one agent until SIGINT/SIGTERM (or ``stop_event``); with ``stats_out``, write what its
    MPC cost there (JSON) when it stops."""
    return Agent(settings, zenoh_settings, stats_out, driver_factory).run(stop_event)
