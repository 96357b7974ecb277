"""The agent process: one per robot. Driver, state publisher, live whole-body MPC, plans, peer
awareness, goal and bid queryables, perception, watchdog. Transport sits here; the controller
(:mod:`agents.control` over :mod:`agents.mpc`), goals, bids and perception are pure.

Threads: the control loop (driver rate: state in, command out, RobotState published, watchdog),
the MPC loop (``mpc_rate_hz`` on the driver clock, and at once when a peer's Plan is for a new
goal; publishes a Plan per replan), the perception
loop (box detection from each new lidar sweep, at most ``detection_rate_hz``), and Zenoh's
callbacks (goals, bids, peers' plans and states, liveliness).
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from agents import perception_kernels
from agents.bids import evaluate_bid
from agents.control import Controller, ControlPlan, PeerObstacle
from agents.driver import Driver, DriverCommand, DriverState, SimDriver
from agents.goals import ActiveGoal, GoalRejectedError, check_goal, goal_error
from agents.mpc import horizon_kinematics, robot_spheres
from agents.perception import detect_boxes, points_to_world
from agents.safety import Neighbour, filter_base_twist
from agents.settings import AgentSettings
from common.keys import Keys
from common.messages import (
    BidReply,
    BidRequest,
    Goal,
    GoalReply,
    GripperCommand,
    Message,
    MessageError,
    ObjectDetection,
    Plan,
    RejectCounter,
    RobotState,
    check_stamp,
    encode,
)
from common.robot import RobotModel, load_robot
from common.se3 import matrix_to_quat, pose_from_xyzquat
from common.zenoh_config import ZenohSettings, downsampling

log = logging.getLogger("comanip.agent")

AGENT_SWITCH_INTERVAL_S = 0.001
CONTROL_WAIT_S = 0.02  # the control loop's wait for a driver state (it runs at least this often)
# A control loop that last ran longer ago than this was starved of the CPU, not waiting for the
# driver: it gives the driver's queued states STALL_GRACE_S to arrive before its watchdog judges
# (10 ms: the network thread needs the interpreter for a moment; the watchdog keeps its 0.25 s).
STALLED_LOOP_S = 0.1
STALL_GRACE_S = 0.01
GRIPPER_SPHERES = 3  # the last spheres of robot_spheres cover the gripper (may touch objects)


# A peer's last state is moved on by its own rates for at most this long [s] (its age).
PEER_EXTRAPOLATE_S = 0.2


@dataclass
class Peer:
    robot_id: str
    alive: bool = True
    state: RobotState | None = None
    plan: Plan | None = None
    plan_rx_stamp: float = -1.0


class RateLimiter:
    """At most ``rate`` events per second (sliding one-second window)."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.events: deque[float] = deque()
        self.lock = threading.Lock()

    def allow(self) -> bool:
        now = time.monotonic()
        with self.lock:
            while self.events and now - self.events[0] > 1.0:
                self.events.popleft()
            if len(self.events) >= self.rate:
                return False
            self.events.append(now)
            return True


GOAL_MAX_FUTURE_S = 3.0


class Agent:
    def __init__(self, settings: AgentSettings, zenoh_settings: ZenohSettings) -> None:
        self.s = settings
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
        self.robot: RobotModel = load_robot(
            settings.robot_model,
            mount=settings.mount,
            arm_velocity_rad_s=settings.arm_velocity_rad_s,
        )
        self.variant = "arm" if self.robot.has_arm else "sensors"
        self.rejects = RejectCounter(log)
        self.controller = Controller(self.robot, settings)
        self.lock = threading.RLock()
        self.goal: ActiveGoal | None = None
        self.mode = "idle"
        self.fault_reason = ""
        self.plan: ControlPlan | None = None
        self.plan_id = 0
        self.peers: dict[str, Peer] = {}
        self.safety_interventions = 0
        self._safety_logged = -1e9
        self.gripper: GripperCommand | None = None
        self.stop_event = threading.Event()
        self.mpc_rate_hz = 0.0
        self.mpc_misses = 0
        self.mpc_fault = ""
        self._last_command_stamp: float | None = None
        self.last_state: DriverState | None = None
        self.query_limiter = RateLimiter(settings.max_queries_per_s)
        self._mpc_stamps: deque[float] = deque(maxlen=100)
        # Pinocchio data are per model: one model per thread that does kinematics.
        self._query_robot = self._load_model()
        self._query_lock = threading.Lock()
        self._control_robot = self._load_model()
        perception_kernels.compile_kernels()  # now, not at the first sweep
        self._peer_models: dict[str, RobotModel] = {}
        self.driver: Driver | None = None
        self.started = threading.Event()
        self._reset_mpc = False
        # Set by a peer's Plan for a new goal: the MPC loop replans at the next driver state.
        self._peer_changed = threading.Event()
        # The control loop hands each new lidar sweep (with the state it came with) to the
        # perception thread: detection never delays a command.
        self._scan_ready = threading.Event()
        self._scan_job: tuple[DriverState, np.ndarray] | None = None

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
        with zenoh.open(self.z.to_config()) as session:
            self.session = session
            self.driver = SimDriver(
                session,
                self.keys,
                self.s.robot_id,
                self.rejects,
                twist_dim=self.robot.base.twist_dim,
            )
            self.pub_state = session.declare_publisher(self.keys.robot_state(self.s.robot_id))
            self.pub_plan = session.declare_publisher(self.keys.robot_plan(self.s.robot_id))
            self.pub_det = session.declare_publisher(self.keys.robot_detections(self.s.robot_id))
            entities: list[Any] = [
                session.declare_queryable(self.keys.robot_goal(self.s.robot_id), self._on_goal),
                session.declare_queryable(self.keys.robot_bid(self.s.robot_id), self._on_bid),
                session.declare_subscriber(self.keys.all_robots("plan"), self._on_peer_plan),
                session.declare_subscriber(self.keys.all_robots("state"), self._on_peer_state),
                session.liveliness().declare_subscriber(
                    self.keys.all_robots("alive"), self._on_alive, history=True
                ),
            ]
            token = session.liveliness().declare_token(self.keys.robot_alive(self.s.robot_id))
            log.info("agent %s (%s) up on fleet %s", self.s.robot_id, self.robot.name, self.z.fleet)
            mpc_thread = threading.Thread(target=self._mpc_loop, name="mpc", daemon=True)
            mpc_thread.start()
            perception_thread = threading.Thread(
                target=self._perception_loop, name="perception", daemon=True
            )
            perception_thread.start()
            self.started.set()
            try:
                self._control_loop()
            finally:
                self.stop_event.set()
                self._scan_ready.set()
                mpc_thread.join(timeout=2.0)
                perception_thread.join(timeout=2.0)
                st = self.driver.latest()
                # Stop the robot first, then withdraw the token.
                for _ in range(3):
                    self.driver.stop(st.stamp if st else 0.0)
                self._publish_state(st, mode_override="stopped")
                token.undeclare()
                for e in entities:
                    e.undeclare()
                self.driver.close()
        log.info(
            "agent %s stopped (rejected messages: %s)", self.s.robot_id, self.rejects.by_reason()
        )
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
            if stalled and (
                latest is None or now_wall - latest.received_wall_s > self.s.driver_timeout_s
            ):
                # This loop did not run for a while (the agent's process got no CPU): the driver's
                # states of that time may be waiting in the network layer, behind this thread.
                # Give them the time of one more wait before calling the driver silent; a
                # driver that really went quiet is faulted that much later, and only here.
                st = self.driver.wait_state(last_stamp, timeout_s=STALL_GRACE_S) or st
                now_wall = loop_wall = time.monotonic()
                latest = self.driver.latest()
            if latest is None or now_wall - latest.received_wall_s > self.s.driver_timeout_s:
                self._set_fault(
                    f"no fresh state from the driver for {self.s.driver_timeout_s:.2f} s"
                )
                self.driver.stop(latest.stamp if latest else 0.0)
                if latest is not None and st is None:
                    self._publish_state(latest)
                continue
            if st is None or st.stamp == last_stamp:
                continue
            if st.stamp < last_stamp - 1.0:
                log.warning(
                    "driver clock went back from %.2f to %.2f s: driver restarted",
                    last_stamp,
                    st.stamp,
                )
                with self.lock:
                    self.plan = None
                    self._reset_mpc = True
                    if self.goal is not None:
                        self.goal = None
                        self.mode = "idle"
            last_stamp = st.stamp
            self.last_state = st
            self._clear_fault_if_recovered()
            self.driver.send(self._command(st), st.stamp)
            self._publish_state(st)
            if st.stamp - last_detection >= 1.0 / self.s.detection_rate_hz:
                scan = self.driver.latest_scan()
                if scan is not None and abs(scan.stamp - st.stamp) < 0.5:
                    last_detection = st.stamp
                    with self.lock:
                        self._scan_job = (st, scan.points)
                    self._scan_ready.set()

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

    def _command(self, st: DriverState) -> DriverCommand:
        zero_base = np.zeros(self.robot.base.twist_dim)
        with self.lock:
            goal, plan, mode = self.goal, self.plan, self.mode
            gripper = goal.gripper if goal is not None else self.gripper
        hold = DriverCommand(zero_base, np.zeros(0), gripper, hold_arm=True)
        if goal is None or (goal.kind not in ("hold", "stop") and goal.goal.ee_force_n == 0.0):
            self.controller.end_contact()  # no longer asked to press: the next press starts afresh
        if (
            mode == "fault"
            or goal is None
            or goal.kind in ("hold", "stop", "gripper")
            or plan is None
            or not plan.ok
        ):
            # A hold keeps the servos' targets, a squeeze included, and stays engaged: a box
            # held through a fault or a coordinator's hold is still held afterwards.
            self._last_command_stamp = None
            return hold
        u = plan.input_at(st.stamp, st.q)
        nb = self.robot.base.twist_dim
        if self.robot.has_arm and goal.goal.ee_force_n > 0.0:
            dt = (
                st.stamp - self._last_command_stamp if self._last_command_stamp is not None else 0.0
            )
            self._last_command_stamp = st.stamp
            return self._keep_clear(
                st, self.controller.contact_command(st.q, u, goal, st.stamp, gripper, min(dt, 0.1))
            )
        self._last_command_stamp = None
        return self._keep_clear(
            st, DriverCommand(u[:nb], u[nb:] if self.robot.has_arm else np.zeros(0), gripper)
        )

    def _keep_clear(self, st: DriverState, cmd: DriverCommand) -> DriverCommand:
        """The base command through the safety filter (:mod:`agents.safety`): every peer's
        footprint, where its last state puts it now (extrapolated at most PEER_EXTRAPOLATE_S),
        stays ``safety_clearance_m`` away. A peer that went silent is still physically there."""
        if self.s.safety_clearance_m <= 0.0:
            return cmd
        with self.lock:
            states = [p.state for p in self.peers.values() if p.state is not None]
        near = []
        for ps in states:
            if ps.q.shape[0] < 3 or ps.dq.shape[0] < 3:
                continue
            ahead = float(np.clip(st.stamp - ps.stamp, 0.0, PEER_EXTRAPOLATE_S))
            pose = ps.q[:3] + ps.dq[:3] * ahead
            near.append(Neighbour((float(pose[0]), float(pose[1]), float(pose[2]))))
        if not near:
            return cmd
        kind = "omni" if self.robot.base.kind == "omni" else "diff"
        res = filter_base_twist(
            st.q[:3],
            cmd.base_twist,
            near,
            self.s.safety_clearance_m,
            self.s.safety_rate_per_s,
            kind,
        )
        if not res.active:
            return cmd
        self.safety_interventions += 1
        if st.stamp - self._safety_logged >= 2.0:
            self._safety_logged = st.stamp
            log.info(
                "safety filter: a peer's footprint %.3f m away (keeping %.2f m); base command %s -> %s "
                "(%d interventions)",
                res.min_gap_m,
                self.s.safety_clearance_m,
                np.round(cmd.base_twist, 3).tolist(),
                np.round(res.twist, 3).tolist(),
                self.safety_interventions,
            )
        return dataclasses.replace(cmd, base_twist=res.twist)

    # --- MPC loop --------------------------------------------------------------------------
    def _mpc_loop(self) -> None:
        assert self.driver is not None
        period = 1.0 / self.s.mpc_rate_hz
        next_t = -1.0
        seen = -1.0
        idle_publish = 0.0
        while not self.stop_event.is_set():
            # Every driver state wakes the loop: a cycle runs on the period's grid, or at once
            # when a peer's plan has changed (a new goal), so that this robot's next Plan
            # accounts for it a driver period later rather than up to an MPC period later.
            st = self.driver.wait_state(seen, timeout_s=0.05)
            if st is None:
                continue
            seen = st.stamp
            if st.stamp < next_t - 1.0:
                next_t = st.stamp  # clock reset
            woken = self._peer_changed.is_set()
            if st.stamp < next_t - 1e-6 and not woken:
                continue
            self._peer_changed.clear()
            # Keep to the period's grid (driver states come every driver period, so "one period
            # after this state" would add up to a driver period of slack per cycle); when
            # behind by more than a period, or off the grid for a peer, start it again from now.
            on_grid = not woken and st.stamp - next_t < period
            next_t = next_t + period if on_grid else st.stamp + period
            with self.lock:
                goal, mode = self.goal, self.mode
            if mode == "fault" and not self.mpc_fault:
                continue
            obstacles = self._peer_obstacles(st.stamp)
            if goal is None or goal.kind in ("hold", "stop", "gripper"):
                if st.stamp - idle_publish >= 0.1 or woken:
                    idle_publish = st.stamp
                    self._publish_plan(st, None, goal, obstacles)
                continue
            t0 = time.perf_counter()
            if self._reset_mpc:
                self._reset_mpc = False
                self.controller.reset()
            try:
                plan = self.controller.plan(st.stamp, st.q, goal, obstacles)
            except Exception as exc:  # the MPC must never take the agent down
                log.exception("MPC failed")
                self._set_fault(f"MPC failed: {type(exc).__name__}: {exc}"[:200], mpc=True)
                continue
            dur = time.perf_counter() - t0
            # On the driver clock (sim time in simulation): the rate of replans, and how far the
            # clock ran on while this one was computed.
            latest = self.driver.latest()
            lag = (latest.stamp - st.stamp) if latest is not None else 0.0
            self._mpc_stamps.append(st.stamp)
            if len(self._mpc_stamps) >= 2:
                span = self._mpc_stamps[-1] - self._mpc_stamps[0]
                self.mpc_rate_hz = (len(self._mpc_stamps) - 1) / span if span > 0 else 0.0
            if lag > self.s.mpc_deadline_factor * period or not plan.ok:
                self.mpc_misses += 1
                if self.mpc_misses >= self.s.mpc_max_misses:
                    why = (
                        "no solution"
                        if not plan.ok
                        else f"{dur * 1e3:.0f} ms per cycle, {lag * 1e3:.0f} ms of driver time"
                    )
                    self._set_fault(
                        f"MPC missed its deadline {self.mpc_misses} times ({why})", mpc=True
                    )
            else:
                self.mpc_misses = 0
                if self.mpc_fault:
                    self._clear_fault(mpc=True)
            with self.lock:
                if self.goal is goal:
                    self.plan = plan
                    err_m, err_rad = goal_error(goal, self.robot, st.q, st.stamp)
                    speed = float(np.linalg.norm(st.dq))
                    done = (
                        err_m <= goal.tolerance_m
                        and err_rad <= goal.tolerance_rad
                        and speed <= self.s.goal_settle_speed
                        and st.stamp >= goal.end_time
                    )
                    if done and not goal.reached:
                        goal.reached, goal.reached_at = True, st.stamp
                        log.info("goal %s reached at %.2f s", goal.goal.goal_id, st.stamp)
                    if self.mode != "fault":
                        self.mode = "holding" if goal.reached else "moving"
            self._publish_plan(st, plan, goal, obstacles)

    # --- peers -----------------------------------------------------------------------------
    def _peer_obstacles(self, now: float) -> list[PeerObstacle]:
        out: list[PeerObstacle] = []
        with self.lock:
            peers = list(self.peers.values())
        for p in peers:
            if not p.alive:
                continue
            if (
                p.plan is not None
                and now - p.plan.stamp <= self.s.stale_plan_age_s
                and p.plan.times.size > 0
            ):
                out.append(
                    PeerObstacle(
                        p.robot_id,
                        p.plan.plan_id,
                        p.plan.times,
                        p.plan.sphere_centres,
                        p.plan.sphere_radii,
                    )
                )
            elif (pst := p.state) is not None:
                model = self._peer_model(pst.variant)
                if model is None or pst.q.shape != (model.nq,):
                    continue
                c, r = robot_spheres(model, pst.q)
                out.append(
                    PeerObstacle(p.robot_id, -1, np.array([now]), c[None], r + self.s.peer_margin_m)
                )
        return out

    def _peer_model(self, variant: str) -> RobotModel | None:
        name = "dingo_gen3lite" if variant == "arm" else "dingo_sensors"
        if name not in self._peer_models:
            self._peer_models[name] = load_robot(name)
        return self._peer_models[name]

    def _peer(self, rid: str) -> Peer:
        p = self.peers.get(rid)
        if p is None:
            p = self.peers[rid] = Peer(rid)
        return p

    def _on_alive(self, sample: Any) -> None:
        key = str(sample.key_expr)
        try:
            rid = self.keys.robot_id_of(key)
        except Exception:
            self.rejects.reject(key, "bad_key", "liveliness key without a robot id")
            return
        if rid == self.s.robot_id:
            return
        with self.lock:
            p = self._peer(rid)
            p.alive = sample.kind == zenoh.SampleKind.PUT
            if not p.alive:
                p.plan = None
        log.info("peer %s %s", rid, "joined" if sample.kind == zenoh.SampleKind.PUT else "left")

    def _fresh(self, key: str, msg: Message, max_age_s: float, max_future_s: float = 1.0) -> bool:
        """Reject (count and log) a stale or future-stamped message, on the driver clock."""
        if self.last_state is None:
            return True
        try:
            check_stamp(msg, self.last_state.stamp, max_age_s, max_future_s=max_future_s)
        except MessageError as exc:
            self.rejects.reject(key, exc.reason, exc.detail)
            return False
        return True

    def _on_peer_plan(self, sample: Any) -> None:
        key = str(sample.key_expr)
        if key == self.keys.robot_plan(self.s.robot_id):
            return
        msg = self.rejects.decode(Plan, key, sample.payload.to_bytes(), self.s.max_payload_bytes)
        if msg is None or not self._fresh(key, msg, self.s.stale_plan_age_s * 4):
            return
        if self.keys.robot_id_of(key) != msg.robot_id:
            self.rejects.reject(
                key, "wrong_robot", f"plan of {msg.robot_id!r} on another robot's key"
            )
            return
        with self.lock:
            p = self._peer(msg.robot_id)
            changed = p.plan is None or p.plan.goal_id != msg.goal_id
            p.plan = msg
            p.plan_rx_stamp = self.last_state.stamp if self.last_state else 0.0
        if changed:
            self._peer_changed.set()

    def _on_peer_state(self, sample: Any) -> None:
        key = str(sample.key_expr)
        if key == self.keys.robot_state(self.s.robot_id):
            return
        msg = self.rejects.decode(
            RobotState, key, sample.payload.to_bytes(), self.s.max_payload_bytes
        )
        if msg is None or not self._fresh(key, msg, 5.0):
            return
        if self.keys.robot_id_of(key) != msg.robot_id:
            self.rejects.reject(
                key, "wrong_robot", f"state of {msg.robot_id!r} on another robot's key"
            )
            return
        with self.lock:
            self._peer(msg.robot_id).state = msg

    # --- queryables ------------------------------------------------------------------------
    def _reply(self, query: Any, msg: Message) -> None:
        query.reply(query.key_expr, encode(msg))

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

    def _on_goal(self, query: Any) -> None:
        key = self.keys.robot_goal(self.s.robot_id)
        raw = self._query_payload(query, key)
        now = self.last_state.stamp if self.last_state else 0.0
        if raw is None:
            self._reply(
                query,
                GoalReply(
                    goal_id="", accepted=False, reason="rejected: empty or rate-limited", stamp=now
                ),
            )
            return
        goal = self.rejects.decode(Goal, key, raw, self.s.max_payload_bytes)
        if goal is None:
            self._reply(
                query,
                GoalReply(goal_id="", accepted=False, reason="rejected: malformed goal", stamp=now),
            )
            return
        # A goal a little ahead of this robot's clock is from a coordinator whose clock runs
        # ahead of this agent's view (a loaded machine, a late state): not a reason to refuse.
        if not self._fresh(key, goal, 5.0, max_future_s=GOAL_MAX_FUTURE_S):
            self._reply(
                query,
                GoalReply(
                    goal_id=goal.goal_id,
                    accepted=False,
                    reason=f"rejected: goal stamp {goal.stamp:.2f} s is stale or in the future (now {now:.2f} s)",
                    stamp=now,
                ),
            )
            return
        st = self.last_state
        if st is None:
            self._reply(
                query,
                GoalReply(
                    goal_id=goal.goal_id, accepted=False, reason="no driver state yet", stamp=now
                ),
            )
            return
        with self.lock:
            prev = self.goal
        # A trajectory that continues the current one (the carry sends a fresh window at the
        # coordinator's rate) skips the IK reachability check: its end is next to the last end.
        ik_check = True
        if (
            goal.kind == "trajectory"
            and prev is not None
            and prev.kind == "trajectory"
            and prev.final_ee is not None
            and goal.traj_poses.shape[0] > 0
        ):
            ik_check = float(np.linalg.norm(goal.traj_poses[-1, :3] - prev.final_ee[:3, 3])) > 0.3
        try:
            with self._query_lock:
                active = check_goal(goal, self._query_robot, st.q, st.stamp, ik_check=ik_check)
        except GoalRejectedError as exc:
            self.rejects.reject(key, "goal_rejected", str(exc))
            self._reply(
                query, GoalReply(goal_id=goal.goal_id, accepted=False, reason=str(exc), stamp=now)
            )
            return
        if log.isEnabledFor(logging.DEBUG):
            log.debug(
                "goal %s (%s) at %.2f s: ee %s base %s; trajectory %s .. %s, base %s .. %s; force %.1f N",
                goal.goal_id,
                goal.kind,
                st.stamp,
                goal.ee_pose[:3].round(3).tolist(),
                goal.base_pose.round(3).tolist(),
                goal.traj_poses[:1, :3].round(3).tolist(),
                goal.traj_poses[-1:, :3].round(3).tolist(),
                goal.traj_base[:1].round(3).tolist(),
                goal.traj_base[-1:].round(3).tolist(),
                goal.ee_force_n,
            )
        with self.lock:
            if goal.kind == "stop":
                self.goal, self.mode, self.plan = active, "stopped", None
            else:
                if goal.kind == "gripper":
                    self.gripper = active.gripper
                    active.reached = True
                elif active.gripper is None:
                    active.gripper = self.gripper
                else:
                    self.gripper = active.gripper
                if goal.kind == "hold":
                    active.reached = True
                # The current plan stays in force until the MPC has planned for the new goal
                # (within one MPC period), warm-started from the last solution.
                self.goal = active
                if self.mode != "fault":
                    self.mode = "holding" if active.reached else "moving"
        log.debug("goal %s (%s) accepted", goal.goal_id, goal.kind)
        self._reply(query, GoalReply(goal_id=goal.goal_id, accepted=True, stamp=now))

    def _on_bid(self, query: Any) -> None:
        key = self.keys.robot_bid(self.s.robot_id)
        raw = self._query_payload(query, key)
        if raw is None:
            return
        req = self.rejects.decode(BidRequest, key, raw, self.s.max_payload_bytes)
        if req is None:
            return
        st = self.last_state
        q_now = st.q if st is not None else self.robot.neutral()
        robot = self._query_robot
        feasible, etas, qs, reasons = [], [], [], []
        for p7 in req.poses:
            try:
                T = pose_from_xyzquat(p7)
            except Exception as exc:
                feasible.append(False)
                etas.append(-1.0)
                qs.append(q_now)
                reasons.append(str(exc))
                continue
            with self._query_lock:
                bid = evaluate_bid(
                    robot,
                    q_now,
                    T,
                    robot_spheres,
                    req.object_position,
                    req.object_yaw,
                    req.object_size,
                    clearance_m=0.0,
                    ignore_spheres=GRIPPER_SPHERES,
                )
            feasible.append(bid.feasible)
            etas.append(bid.eta_s)
            qs.append(bid.q)
            reasons.append(bid.reason)
        reply = BidReply(
            request_id=req.request_id,
            robot_id=self.s.robot_id,
            feasible=np.array(feasible),
            eta_s=np.array(etas),
            q=np.array(qs),
            reasons=reasons,
            stamp=st.stamp if st else 0.0,
        )
        self._reply(query, reply)

    # --- publishing ------------------------------------------------------------------------
    def _publish_state(self, st: DriverState | None, mode_override: str | None = None) -> None:
        if st is None:
            return
        with self.lock:
            mode = mode_override or self.mode
            goal = self.goal
            reason = self.fault_reason
        msg = RobotState(
            robot_id=self.s.robot_id,
            variant=self.variant,
            mode=mode,
            q=st.q,
            dq=st.dq,  # type: ignore[arg-type]
            base_twist=st.base_twist,
            gripper_position_rad=st.gripper_position_rad,
            gripper_effort=st.gripper_effort,
            goal_id=goal.goal.goal_id if goal else "",
            ee_force_n=self.controller.press_force_n,
            goal_reached=bool(goal.reached) if goal else False,
            fault_reason=reason,
            mpc_rate_hz=self.mpc_rate_hz,
            rejected=self.rejects.total,
            stamp=st.stamp,
        )
        self.pub_state.put(encode(msg))

    def _publish_plan(
        self,
        st: DriverState,
        plan: ControlPlan | None,
        goal: ActiveGoal | None,
        obstacles: list[PeerObstacle],
    ) -> None:
        n = self.s.plan_samples
        if plan is not None and plan.ok:
            idx = np.unique(np.linspace(0, len(plan.times) - 1, n).round().astype(int))
            times, states = plan.times[idx], plan.states[idx]
        else:
            times, states = (
                np.array([st.stamp, st.stamp + self.s.horizon_s]),
                np.stack([st.q, st.q]),
            )
        # Spheres and end-effector poses of every sample in one pass of the horizon kinematics.
        kin_model = horizon_kinematics(self.robot)
        kin = kin_model.compute(states, jacobians=False)
        centres = kin.sphere_p
        radii = kin_model.spheres.radius_m.copy()
        ee = (
            np.concatenate([kin.ee_p, np.stack([matrix_to_quat(R) for R in kin.ee_rot])], axis=1)
            if self.robot.has_arm
            else np.zeros((0, 7))
        )
        eta, progress = 0.0, 1.0
        if goal is not None and goal.kind not in ("hold", "stop", "gripper"):
            err_m, err_rad = goal_error(goal, self.robot, st.q, st.stamp)
            err = err_m + 0.2 * err_rad
            progress = float(np.clip(1.0 - err / goal.initial_error, 0.0, 1.0))
            eta = 0.0 if goal.reached else (plan.eta_s if plan is not None else -1.0)
        self.plan_id += 1
        msg = Plan(
            robot_id=self.s.robot_id,
            plan_id=self.plan_id,
            goal_id=goal.goal.goal_id if goal else "",
            times=times,
            base=states[:, :3],
            ee=ee,
            sphere_centres=centres,
            sphere_radii=radii,
            eta_s=float(max(eta, 0.0)),
            progress=progress,
            goal_reached=bool(goal.reached) if goal else False,
            peer_plans={o.robot_id: o.plan_id for o in obstacles},
            stamp=st.stamp,
        )
        self.pub_plan.put(encode(msg))

    def _detect(self, st: DriverState, points: np.ndarray) -> None:
        if len(points) == 0:
            return
        T_ws = self._control_robot.fk(st.q, "lidar_link")
        pw = points_to_world(points, T_ws)
        with self.lock:
            states = [p.state for p in self.peers.values() if p.alive]
        others = [s for s in states if s is not None]
        exclude = [(float(st.q[0]), float(st.q[1]), float(st.q[2]))] + [
            (float(s.q[0]), float(s.q[1]), float(s.q[2])) for s in others
        ]
        # Peers' arms reach beyond their footprints (and hold the box when carrying): their
        # collision spheres are not boxes either.
        centres, radii = [], []
        for o in others:
            model = self._peer_model(o.variant)
            if model is not None and model.has_arm and o.q.shape == (model.nq,):
                c, r = robot_spheres(model, o.q)
                centres.append(c)
                radii.append(r)
        spheres = (np.concatenate(centres), np.concatenate(radii)) if centres else None
        fits = detect_boxes(
            pw,
            exclude,
            sensor_xyz=(float(T_ws[0, 3]), float(T_ws[1, 3]), float(T_ws[2, 3])),
            exclude_spheres=spheres,
        )
        for fit in fits[:4]:
            det = ObjectDetection(
                robot_id=self.s.robot_id,
                object_id="box",
                position=fit.position,
                yaw=fit.yaw,
                size=fit.size,
                covariance=fit.covariance,
                quality=fit.quality,
                n_points=fit.n_points,
                stamp=st.stamp,
            )
            self.pub_det.put(encode(det))

    # --- faults ----------------------------------------------------------------------------
    def _set_fault(self, reason: str, mpc: bool = False) -> None:
        with self.lock:
            if mpc:
                self.mpc_fault = reason
            if self.mode != "fault" or self.fault_reason != reason:
                log.warning("fault: %s", reason)
            self.mode, self.fault_reason = "fault", reason
            self.plan = None

    def _clear_fault(self, mpc: bool = False) -> None:
        with self.lock:
            if mpc:
                self.mpc_fault = ""
            if self.mode == "fault" and not self.mpc_fault:
                log.info("recovered from fault: %s", self.fault_reason)
                self.fault_reason = ""
                self.mode = (
                    "idle" if self.goal is None else ("holding" if self.goal.reached else "moving")
                )
                self._reset_mpc = True  # the MPC thread cold-starts at its next cycle

    def _clear_fault_if_recovered(self) -> None:
        with self.lock:
            driver_fault = self.mode == "fault" and not self.mpc_fault
        if driver_fault:
            self._clear_fault()


def main(
    settings: AgentSettings,
    zenoh_settings: ZenohSettings,
    stop_event: threading.Event | None = None,
) -> int:
    """Run one agent until SIGINT/SIGTERM (or ``stop_event``)."""
    return Agent(settings, zenoh_settings).run(stop_event)
