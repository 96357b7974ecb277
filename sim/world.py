"""The simulator's pure core: a MuJoCo world of several robots behind a driver-level interface.

:class:`SimWorld` knows nothing of the network. What it exposes per robot is what a real driver
of a Dingo-O with a Gen3 Lite would: :meth:`SimWorld.set_command` takes a
:class:`~common.messages.Command`; :meth:`SimWorld.joint_state` reports encoders and odometry;
:meth:`SimWorld.scan` the latest lidar sweep. Ground truth (:meth:`box_pose`, :meth:`base_pose`,
:meth:`truth`) is there for tests and reports, never mixed into the sensor readings.

The driver loop runs at ``control_rate_hz`` of sim time (100 Hz by default), the physics at
``1 / timestep_s`` (500 Hz):

* **Base.** The commanded twist is clipped as the real base clips it
  (:meth:`common.mecanum.WheelBase.saturate`: per-axis limits, then wheel-speed saturation through
  H and back through F), then approached with the Dingo-O's acceleration limits (1.0 m/s^2,
  2.0 rad/s^2) per axis. The result drives the base's velocity servos, whose force is limited
  by floor traction, so the base can be pushed and can collide.
* **Arm.** ``velocity`` mode integrates joint velocities (clipped to the joint velocity limits)
  into joint targets; ``position`` mode moves the targets towards the goal at the velocity
  limits; ``hold`` keeps them. The joint servos are PD plus gravity compensation clamped to the
  Gen3 Lite's efforts (see :mod:`common.mjcf`).
* **Gripper.** ``position``: the driven finger's target moves to the value at 0.6 rad/s, at
  most 2 N m. ``force``: the target closes at 0.6 rad/s with the effort capped at the value, so
  the fingers stop on the object and squeeze it with that effort. The gripper keeps its last
  command until another comes, through commands without one and through a timeout.
* **Timeout.** A robot whose last command would be older than ``command_timeout_s`` of sim
  time (0.25 s) at the next control tick gets a zero twist (the base ramps down at its deceleration limit) and its arm holds
  its current targets, as the Dingo's ``cmd_vel_timeout`` does.
* **Sensors.** Encoders and odometry (optionally noisy: odometry integrates noisy increments,
  so it drifts), and a lidar per robot (:mod:`sim.lidar`) at ``rate_hz`` of sim time.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from common.description import (
    GRIPPER_FINGER_RANGE_RAD,
    GRIPPER_FINGER_SPEED_RAD_S,
    RobotDescription,
)
from common.errors import ComanipError, InvalidInputError, UnknownNameError
from common.messages import (
    SCHEMA_VERSION,
    Command,
    GripperCommand,
    JointState,
    ObjectTruth,
    Scan,
    StaticContact,
    Truth,
    construct_trusted,
)
from sim import driver
from sim.builder import BuiltWorld, build_world
from sim.lidar import Lidar, StaticPlanes
from sim.world_config import RobotConfig, WorldConfig, load_world

Array = NDArray[np.float64]
GRIPPER_MAX_EFFORT_NM = 2.0
# Integral gain [1/s] of the base's wheel velocity loops and the limit of the integrated twist
# error [m, m, rad] (anti-windup).
BASE_KI_PER_S = 8.0
BASE_INTEGRAL_LIMIT_M = 0.05  # [m] on v_x, v_y, [rad] on omega
# How far the joints may move along a command's compliant direction (Command.arm_compliance)
# from its targets before the servos pull them back [rad] (2-3 cm of tool travel on the Gen3
# Lite's long joints).
ARM_COMPLIANCE_RANGE_RAD = 0.08
# The share of the servos' damping cancelled along a pressing command's compliant direction.
COMPLIANT_LEAD_FRACTION = 0.8
_ZERO3 = (0.0, 0.0, 0.0)


class RenderUnavailableError(ComanipError):
    """Offscreen rendering is not available on this machine; the message says what to install."""


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _servo_lead(model: mujoco.MjModel, actuators: list[int]) -> Array:
    """kv / kp [s] of position servos: the lead that turns a velocity reference into control."""
    ids = np.array(actuators)
    return -model.actuator_biasprm[ids, 2] / model.actuator_gainprm[ids, 0]


def _servo_reach(model: mujoco.MjModel, actuators: list[int]) -> Array:
    """Effort limit / kp [rad] of position servos: the largest following error that still adds
    torque. A velocity-commanded joint's target stays within it of the joint, so pushing on
    something it cannot move (a squeezed box) holds a steady torque at the effort limit instead
    of winding the target up far ahead (a jump when the load goes away)."""
    ids = np.array(actuators)
    joints = model.actuator_trnid[ids, 0]
    return model.jnt_actfrcrange[joints, 1] / model.actuator_gainprm[ids, 0]


@dataclass
class _Robot:
    """Indices into the model and the driver state of one robot."""

    config: RobotConfig
    desc: RobotDescription
    qadr_base: NDArray[np.int64]
    vadr_base: NDArray[np.int64]
    act_base: NDArray[np.int64]
    qadr_arm: NDArray[np.int64]
    vadr_arm: NDArray[np.int64]
    act_arm_pos: NDArray[np.int64]
    arm_lead_s: Array
    arm_reach_rad: Array
    arm_kp: Array
    arm_lower: Array
    arm_upper: Array
    arm_vel_limit: Array
    act_grip: int
    qadr_grip: int
    vadr_grip: int
    tool_site: int
    lidar: Lidar | None
    joint_layout: tuple[slice, slice, slice, slice, slice]  # of driver.joint_arrays
    rng: np.random.Generator
    cmd: Command | None = None
    cmd_time: float = -math.inf
    cmd_target: tuple[float, float, float] = (0.0, 0.0, 0.0)  # cmd's twist saturated by the base
    cmd_arm: Array = field(default_factory=lambda: np.zeros(0))  # cmd.arm, contiguous float64
    cmd_ff_rad: Array = field(default_factory=lambda: np.zeros(6))  # cmd's torque / kp
    accel_step: tuple[float, float, float] = (0.0, 0.0, 0.0)  # velocity change per tick
    twist_ref: Array = field(default_factory=lambda: np.zeros(3))
    twist_int: Array = field(default_factory=lambda: np.zeros(3))
    slip: Array = field(default_factory=lambda: np.zeros(3))  # odometry slip state (unit normal)
    arm_target: Array = field(default_factory=lambda: np.zeros(0))
    # The servo target offset [rad] of the feed-forward torque (torque / kp); a hold keeps it.
    arm_ff_rad: Array = field(default_factory=lambda: np.zeros(6))
    # The compliant direction of the last position command (Command.arm_compliance), kept
    # through a hold as the feed-forward torque is: a held press stays a press.
    arm_compliance: Array | None = None
    arm_rate: Array = field(default_factory=lambda: np.zeros(0))
    grip_target: float = 0.0
    # The last gripper command: the gripper's own controller keeps it (a force-mode squeeze
    # goes on squeezing) through commands without one and through a command timeout.
    grip_cmd: GripperCommand | None = None
    odom: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y, yaw
    last_true: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scan: Scan | None = None
    scan_seq: int = 0
    next_scan_time: float = 0.0

    @property
    def has_arm(self) -> bool:
        return self.qadr_arm.size > 0


class SimWorld:
    """A MuJoCo world of robots and boxes, stepped in process. Not thread-safe: one thread
    steps it (the node serialises access)."""

    def __init__(self, config: WorldConfig) -> None:
        driver.compile_kernels()
        self.config = config
        self.built: BuiltWorld = build_world(config)
        self.model: mujoco.MjModel = self.built.model
        self.data = mujoco.MjData(self.model)
        dt = config.timestep_s
        self.control_every = max(1, round(1.0 / (config.control_rate_hz * dt)))
        self.control_dt_s = self.control_every * dt
        self._steps = 0
        self._renderer: mujoco.Renderer | None = None
        self._renderer_size: tuple[int, int] = (0, 0)
        self._robots: dict[str, _Robot] = {}
        self._box_qadr: dict[str, int] = {}
        self._forcerange0 = self.model.actuator_forcerange.copy()
        root_of = self._geom_robot_index()
        arena = config.arena
        self._static = StaticPlanes(
            arena.size_m[0] / 2 if arena.walls else None,
            arena.size_m[1] / 2 if arena.walls else None,
            arena.wall_height_m,
        )
        for k, rc in enumerate(config.robots):
            self._robots[rc.id] = self._index_robot(rc, k, root_of)
        for b in config.boxes:
            self._box_qadr[b.name] = int(self.model.joint(f"box/{b.name}").qposadr[0])
        self._contact_who, self._contact_static = self._static_contact_index(root_of)
        self._static_contacts: dict[tuple[str, str], StaticContact] = {}
        self.reset()

    # --- construction -------------------------------------------------------------------
    @classmethod
    def from_yaml(cls, path: str | Path) -> SimWorld:
        return cls(load_world(path))

    def _geom_robot_index(self) -> NDArray[np.int64]:
        """For each geom, the index of the robot it belongs to (by name prefix), or -1."""
        out = np.full(self.model.ngeom, -1, dtype=np.int64)
        ids = [r.id for r in self.config.robots]
        for g in range(self.model.ngeom):
            body = self.model.body(int(self.model.geom_bodyid[g])).name
            rid = body.split("/", 1)[0] if "/" in body else ""
            if rid in ids:
                out[g] = ids.index(rid)
        return out

    def _static_contact_index(
        self, root_of: NDArray[np.int64]
    ) -> tuple[list[str | None], list[str | None]]:
        """For each geom, who it belongs to (a robot id or a box's name, else None), and the
        static obstacle it is part of (an obstacle's name or ``wall/<side>``, else None)."""
        m = self.model
        ids = [r.id for r in self.config.robots]
        boxes = {f"box/{b.name}": b.name for b in self.config.boxes}
        who: list[str | None] = []
        static: list[str | None] = []
        for g in range(m.ngeom):
            name = m.geom(g).name
            body = m.body(int(m.geom_bodyid[g])).name
            who.append(ids[root_of[g]] if root_of[g] >= 0 else boxes.get(body))
            if name.startswith("obstacle/"):
                static.append(name.split("/", 1)[1])
            elif name.startswith("wall/"):
                static.append("/".join(name.split("/")[:2]))
            else:
                static.append(None)
        return who, static

    def _record_static_contacts(self) -> None:
        """Note every contact between a robot or a box and a static obstacle (once per control
        tick: a touch that lasts less than a tick, 10 ms, can pass unseen)."""
        d = self.data
        n = int(d.ncon)
        if n == 0:
            return
        pairs = d.contact.geom[:n]
        depth = d.contact.dist[:n]
        deepest: dict[tuple[str, str], float] = {}
        for k in range(n):
            a, b = int(pairs[k, 0]), int(pairs[k, 1])
            for g_who, g_static in ((a, b), (b, a)):
                who, obstacle = self._contact_who[g_who], self._contact_static[g_static]
                if who is not None and obstacle is not None:
                    pen = max(0.0, -float(depth[k]))
                    deepest[(who, obstacle)] = max(deepest.get((who, obstacle), 0.0), pen)
        for (who, obstacle), pen in deepest.items():
            prev = self._static_contacts.get((who, obstacle))
            if prev is None:
                self._static_contacts[(who, obstacle)] = StaticContact(
                    who=who, obstacle=obstacle, first_t=self.time, ticks=1, max_depth_m=pen
                )
            else:
                prev.ticks += 1
                prev.max_depth_m = max(prev.max_depth_m, pen)

    @property
    def static_contacts(self) -> list[StaticContact]:
        """Every robot or box that has touched a static obstacle since the start (or reset)."""
        return list(self._static_contacts.values())

    def _index_robot(self, rc: RobotConfig, k: int, root_of: NDArray[np.int64]) -> _Robot:
        m, p = self.model, self.built.prefixes[rc.id]
        desc = self.built.descriptions[rc.id]

        def qadr(name: str) -> int:
            return int(m.joint(p + name).qposadr[0])

        def vadr(name: str) -> int:
            return int(m.joint(p + name).dofadr[0])

        def act(name: str) -> int:
            return int(m.actuator(p + name).id)

        base_j = ("base_x", "base_y", "base_yaw")
        arm = [j for j in desc.actuated_joints if j.group == "arm"]
        has_arm = rc.variant == "arm"
        rng = np.random.default_rng([self.config.seed, k])
        lidar = None
        if rc.lidar.enabled:
            site = int(m.site(p + "lidar_link").id)
            lidar = Lidar(
                m, rc.lidar, site, root_of == k, self._static, rng, rc.noise.lidar_range_m
            )
        empty_i = np.zeros(0, dtype=np.int64)
        return _Robot(
            config=rc,
            desc=desc,
            qadr_base=np.array([qadr(j) for j in base_j]),
            vadr_base=np.array([vadr(j) for j in base_j]),
            act_base=np.array([act(a) for a in ("base_vx", "base_vy", "base_wz")]),
            qadr_arm=np.array([qadr(j.name) for j in arm]) if has_arm else empty_i,
            vadr_arm=np.array([vadr(j.name) for j in arm]) if has_arm else empty_i,
            act_arm_pos=np.array([act(f"{j.name}_pos") for j in arm]) if has_arm else empty_i,
            arm_lead_s=_servo_lead(m, [act(f"{j.name}_pos") for j in arm])
            if has_arm
            else np.zeros(0),
            arm_reach_rad=_servo_reach(m, [act(f"{j.name}_pos") for j in arm])
            if has_arm
            else np.zeros(0),
            arm_kp=m.actuator_gainprm[[act(f"{j.name}_pos") for j in arm], 0].copy()
            if has_arm
            else np.zeros(0),
            arm_lower=np.array([j.lower for j in arm]),
            arm_upper=np.array([j.upper for j in arm]),
            arm_vel_limit=np.array([j.velocity for j in arm]),
            act_grip=act("gripper_pos") if has_arm else -1,
            qadr_grip=qadr("right_finger_bottom_joint") if has_arm else -1,
            vadr_grip=vadr("right_finger_bottom_joint") if has_arm else -1,
            tool_site=int(m.site(p + "tool_frame").id) if has_arm else -1,
            lidar=lidar,
            joint_layout=driver.joint_layout(6 if has_arm else 0, desc.base.kind == "omni"),
            rng=rng,
        )

    def reset(self) -> None:
        """Back to the configured start: robots at their start poses, arms at their start
        postures, boxes where the config puts them, time 0."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        m.actuator_forcerange[:] = self._forcerange0  # undo force-mode gripper limits
        self._steps = 0
        self._static_contacts.clear()
        for k, r in enumerate(self._robots.values()):
            rc = r.config
            start = np.array([rc.start.x, rc.start.y, rc.start.yaw])
            d.qpos[r.qadr_base] = start
            r.cmd, r.cmd_time = None, -math.inf
            r.cmd_target = _ZERO3
            b, dt = r.desc.base, self.control_dt_s
            r.accel_step = (
                dt * b.max_linear_accel_m_s2,
                dt * b.max_linear_accel_m_s2,
                dt * b.max_yaw_accel_rad_s2,
            )
            r.twist_ref = np.zeros(3)
            r.twist_int = np.zeros(3)
            r.odom = r.last_true = (rc.start.x, rc.start.y, rc.start.yaw)
            # The slip starts in its stationary distribution: the base has been driven before.
            nz = rc.noise
            slipping = nz.odom_linear_frac > 0 or nz.odom_yaw_frac > 0
            r.slip = r.rng.standard_normal(3) if slipping else np.zeros(3)
            r.scan, r.scan_seq = None, 0
            # Stagger the lidars' phases so that their work spreads over the control ticks.
            period = 1.0 / rc.lidar.rate_hz
            r.next_scan_time = (k % 4) * period / 4
            if r.has_arm:
                q0 = np.clip(np.array(rc.arm_start), r.arm_lower, r.arm_upper)
                d.qpos[r.qadr_arm] = q0
                r.arm_target, r.arm_rate, r.arm_ff_rad = q0.copy(), np.zeros(6), np.zeros(6)
                r.arm_compliance = None
                d.ctrl[r.act_arm_pos] = q0
                r.grip_target, r.grip_cmd = rc.gripper_start_rad, None
                self._set_gripper_qpos(r, rc.gripper_start_rad)
                d.ctrl[r.act_grip] = rc.gripper_start_rad
        mujoco.mj_forward(m, d)

    def _set_gripper_qpos(self, r: _Robot, value: float) -> None:
        """Put the driven finger and its mimics at ``value`` (for a consistent start)."""
        m, p = self.model, self.built.prefixes[r.config.id]
        self.data.qpos[r.qadr_grip] = value
        for j in r.desc.gripper_joints:
            if j.mimic is not None:
                adr = int(m.joint(p + j.name).qposadr[0])
                self.data.qpos[adr] = j.mimic.offset + j.mimic.multiplier * value

    # --- identity -----------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Sim time [s]."""
        return float(self.data.time)

    @property
    def timestep_s(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def robot_ids(self) -> list[str]:
        return list(self._robots)

    @property
    def box_names(self) -> list[str]:
        return list(self._box_qadr)

    @property
    def lidar_rays(self) -> int:
        """Rays per sweep summed over every robot's lidar."""
        return sum(r.lidar.n_rays for r in self._robots.values() if r.lidar is not None)

    def _robot(self, robot_id: str) -> _Robot:
        try:
            return self._robots[robot_id]
        except KeyError:
            raise UnknownNameError(
                f"no robot {robot_id!r} in this world; robots are {self.robot_ids}"
            ) from None

    def description(self, robot_id: str) -> RobotDescription:
        return self._robot(robot_id).desc

    # --- commands -----------------------------------------------------------------------
    def check_command(self, robot_id: str, cmd: Command) -> None:
        """Raise :class:`InvalidInputError` if ``cmd`` does not fit robot ``robot_id``."""
        r = self._robot(robot_id)
        if cmd.robot_id != robot_id:
            raise InvalidInputError(
                f"command for robot {cmd.robot_id!r} sent to robot {robot_id!r}"
            )
        dim = r.desc.base.twist_dim
        if cmd.base_twist.shape != (dim,):
            raise InvalidInputError(
                f"base_twist has {cmd.base_twist.shape[0]} values; the {r.desc.base.kind} base of "
                f"{robot_id} takes {dim}"
            )
        if not r.has_arm:
            if (
                cmd.arm.size
                or cmd.arm_torque.size
                or cmd.arm_compliance.size
                or cmd.gripper is not None
            ):
                raise InvalidInputError(
                    f"robot {robot_id} has no arm: send arm = [], arm_torque = [], arm_compliance = [] "
                    "and gripper = None"
                )
            return
        if cmd.arm_torque.size:
            limit = r.arm_reach_rad * r.arm_kp
            if np.any(np.abs(cmd.arm_torque) > limit + 1e-9):
                raise InvalidInputError(
                    f"arm_torque {np.round(cmd.arm_torque, 3).tolist()} N m exceeds the joints' "
                    f"effort limits {np.round(limit, 3).tolist()} N m"
                )
        if cmd.arm_mode in ("velocity", "position") and cmd.arm.size not in (0, 6):
            raise InvalidInputError(f"arm has {cmd.arm.size} values; the Gen3 Lite takes 6")
        if cmd.arm_mode == "position" and cmd.arm.size == 6:
            lo, hi = r.arm_lower, r.arm_upper
            if np.any(cmd.arm < lo - 1e-6) or np.any(cmd.arm > hi + 1e-6):
                raise InvalidInputError(
                    f"arm position targets {np.round(cmd.arm, 4).tolist()} rad are outside the "
                    f"joint limits {np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()}"
                )
        g = cmd.gripper
        if g is not None:
            lo_g, hi_g = GRIPPER_FINGER_RANGE_RAD
            if g.mode == "position" and not (lo_g <= g.value <= hi_g):
                raise InvalidInputError(
                    f"gripper position {g.value} rad is not valid: use [{lo_g}, {hi_g}] rad"
                )
            if g.mode == "force" and not (0.0 < g.value <= GRIPPER_MAX_EFFORT_NM):
                raise InvalidInputError(
                    f"gripper force {g.value} N m is not valid: use (0, {GRIPPER_MAX_EFFORT_NM}] N m"
                )

    def set_command(self, robot_id: str, cmd: Command) -> None:
        """Give robot ``robot_id`` a command (checked with :meth:`check_command`). It counts as
        received now, in sim time; it expires ``command_timeout_s`` later."""
        self.check_command(robot_id, cmd)
        r = self._robots[robot_id]
        r.cmd, r.cmd_time = cmd, self.time
        # The base's saturation of this command (H/F), once per command rather than per tick.
        base = r.desc.base
        sat = base.saturate(cmd.base_twist).tolist()
        r.cmd_target = (sat[0], sat[1], sat[2]) if base.kind == "omni" else (sat[0], 0.0, sat[1])
        if r.has_arm:
            r.cmd_arm = np.ascontiguousarray(cmd.arm, dtype=np.float64)
            torque = cmd.arm_torque
            r.cmd_ff_rad = torque / r.arm_kp if torque.size else np.zeros(6)
        if r.has_arm and cmd.arm_mode == "velocity" and cmd.arm.size == 0:
            r.arm_rate = np.zeros(6)

    def command_fresh(self, robot_id: str) -> bool:
        r = self._robot(robot_id)
        return r.cmd is not None and self._fresh(self.time - r.cmd_time)

    def _fresh(self, age_s: float) -> bool:
        """Whether a command ``age_s`` old still drives the robot. The driver checks at its
        control ticks, so a command expires at the last tick before it would be older than the
        timeout: the robot stops within ``command_timeout_s`` of its last command, not a tick later."""
        return age_s <= self.config.command_timeout_s - self.control_dt_s + 1e-9

    # --- stepping -----------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps; the driver loop runs every ``control_every`` steps."""
        if n < 0:
            raise InvalidInputError(f"step count {n} is not valid: use n >= 0")
        m, d, k = self.model, self.data, self.control_every
        while n > 0:
            phase = self._steps % k
            if phase == 0:
                self._control_tick()
            chunk = min(k - phase, n)
            mujoco.mj_step(m, d, chunk)
            self._steps += chunk
            n -= chunk

    def step_for(self, seconds: float) -> None:
        """Advance by ``seconds`` of sim time (rounded to whole physics steps)."""
        self.step(max(0, round(seconds / self.timestep_s)))

    def _control_tick(self) -> None:
        self._record_static_contacts()
        d, dt = self.data, self.control_dt_s
        now = self.time
        qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
        for r in self._robots.values():
            cmd = r.cmd
            fresh = cmd is not None and self._fresh(now - r.cmd_time)
            # Base: the command saturated through H/F (at set_command), ramped per axis at the
            # acceleration limits. The wheel loops are PI velocity controllers: the integral of
            # the twist error holds the base still against a steady push (up to the traction
            # limit). Odometry: the true increment in the base frame, with noise on it (drawn
            # as rng.normal draws it: its scale times a standard normal).
            nz = r.config.noise
            odom_noise = (nz.odom_linear_frac, nz.odom_yaw_frac)
            z = _ZERO3
            if odom_noise[0] > 0 or odom_noise[1] > 0:
                # The slip: a unit-variance Ornstein-Uhlenbeck process per axis.
                a = math.exp(-dt / nz.odom_slip_time_s)
                r.slip = r.slip * a + math.sqrt(1.0 - a * a) * r.rng.standard_normal(3)
                z0, z1, z2 = r.slip.tolist()
                z = (z0, z1, z2)
            r.odom, r.last_true = driver.base_tick(
                qpos,
                qvel,
                r.qadr_base,
                r.vadr_base,
                r.cmd_target if fresh else _ZERO3,
                r.accel_step,
                r.twist_ref,
                r.twist_int,
                dt,
                BASE_KI_PER_S,
                BASE_INTEGRAL_LIMIT_M,
                ctrl,
                r.act_base,
                r.odom,
                r.last_true,
                odom_noise,
                z,
            )
            if r.has_arm:
                self._arm_tick(r, cmd if fresh else None, dt)
            if r.lidar is not None and now + 1e-9 >= r.next_scan_time:
                self._take_scan(r)
                r.next_scan_time += 1.0 / r.config.lidar.rate_hz
                if r.next_scan_time < now:
                    r.next_scan_time = now + 1.0 / r.config.lidar.rate_hz

    def _arm_tick(self, r: _Robot, cmd: Command | None, dt: float) -> None:
        d = self.data
        if cmd is None or cmd.arm_mode == "hold" or cmd.arm.size == 0:
            mode = driver.ARM_HOLD
        elif cmd.arm_mode == "velocity":
            mode = driver.ARM_VELOCITY
        else:  # position: move the targets to the goal at the velocity limits
            mode = driver.ARM_POSITION
        if cmd is not None and cmd.arm_mode != "hold":
            r.arm_ff_rad = r.cmd_ff_rad
        # A velocity-commanded joint keeps a bounded following error (_servo_reach). The
        # velocity reference enters as a lead; a feed-forward torque as a target offset.
        r.arm_target, r.arm_rate = driver.arm_targets(
            mode,
            cmd is not None and cmd.arm_mode == "velocity",
            r.cmd_arm,
            r.arm_target,
            r.arm_lower,
            r.arm_upper,
            r.arm_vel_limit,
            d.qpos,
            r.qadr_arm,
            r.arm_reach_rad,
            r.arm_lead_s,
            r.arm_ff_rad,
            dt,
            d.ctrl,
            r.act_arm_pos,
        )
        if cmd is not None and cmd.arm_mode != "hold":
            c = cmd.arm_compliance if cmd.arm_mode == "position" else None
            # Kept as a unit vector: normalised once a command, not every tick.
            r.arm_compliance = (
                c / math.sqrt(float(c @ c))
                if c is not None and c.size and float(c @ c) > 1e-12
                else None
            )
        new = r.arm_target
        servo = new
        u = r.arm_compliance
        if u is not None:
            # Compliant along c: the servos' offset from the joints as they are now is kept
            # orthogonal to it, so they add no force along it (the press is the feed-forward
            # torque's), through a hold and a command timeout too (frozen targets would turn the
            # drift of a stopping base into tens of newtons on the box, or none). Within
            # ARM_COMPLIANCE_RANGE_RAD of the commanded targets: a press that loses its face is
            # caught there by the servos rather than flung to a joint limit.
            q = d.qpos[r.qadr_arm]
            along = float(u @ (new - q))
            take = min(max(along, -ARM_COMPLIANCE_RANGE_RAD), ARM_COMPLIANCE_RANGE_RAD)
            servo = np.minimum(np.maximum(new - take * u, r.arm_lower), r.arm_upper)
            if cmd is not None and cmd.arm_mode == "position":
                # Pressing, the velocity lead along c is most of the joints' own rate: the
                # servos' damping barely brakes the pads, and the targets' jumps along c (a
                # reading's latency varies) do not kick them. Held, it is the targets' (none):
                # the damping catches whatever moves.
                rate = r.arm_rate
                lead_c = COMPLIANT_LEAD_FRACTION * float(u @ d.qvel[r.vadr_arm])
                r.arm_rate = rate + (lead_c - float(u @ rate)) * u
        if r.arm_compliance is not None:
            d.ctrl[r.act_arm_pos] = servo + r.arm_lead_s * r.arm_rate + r.arm_ff_rad
        if cmd is not None and cmd.gripper is not None:
            r.grip_cmd = cmd.gripper
        g = r.grip_cmd
        lo_g, hi_g = GRIPPER_FINGER_RANGE_RAD
        if g is not None:
            goal = g.value if g.mode == "position" else hi_g
            effort = GRIPPER_MAX_EFFORT_NM if g.mode == "position" else g.value
            self.model.actuator_forcerange[r.act_grip] = (-effort, effort)
            step = GRIPPER_FINGER_SPEED_RAD_S * dt
            r.grip_target = min(
                max(r.grip_target + min(max(goal - r.grip_target, -step), step), lo_g), hi_g
            )
        d.ctrl[r.act_grip] = r.grip_target

    def _take_scan(self, r: _Robot) -> None:
        assert r.lidar is not None
        points = r.lidar.cast(self.data)
        r.scan = Scan.model_construct(
            stamp=self.time, robot_id=r.config.id, frame="lidar_link", points=points
        )
        r.scan_seq += 1

    # --- sensors ------------------------------------------------------------------------
    def joint_state(self, robot_id: str) -> JointState:
        """Encoders and odometry of one robot, as its driver reports them (with the configured
        noise). ``q[:3]`` is the odometry pose, ``dq[:3]`` world-frame base rates,
        ``base_twist`` the measured body twist, ``arm_effort`` the joint torques [N m]."""
        r, d = self._robot(robot_id), self.data
        nz = r.config.noise
        noise = _ZERO3
        if nz.twist_m_s > 0:
            ex, ey, ew = r.rng.normal(0.0, nz.twist_m_s, 3).tolist()
            noise = (ex, ey, ew)
        # Odometry up to now: the last control tick's estimate plus the motion since then.
        base = r.desc.base
        out = driver.joint_arrays(
            d.qpos,
            d.qvel,
            d.qfrc_actuator,
            r.qadr_base,
            r.vadr_base,
            r.qadr_arm,
            r.vadr_arm,
            r.odom,
            r.last_true,
            noise,
            base.H,
            base.kind == "omni",
        )
        s_q, s_dq, s_twist, s_wheels, s_effort = r.joint_layout
        q, dq, effort = out[s_q], out[s_dq], out[s_effort]
        grip_q = grip_f = 0.0
        if r.has_arm:
            if nz.encoder_rad > 0:
                q[3:] += r.rng.normal(0.0, nz.encoder_rad, 6)
            if nz.encoder_velocity_rad_s > 0:
                dq[3:] += r.rng.normal(0.0, nz.encoder_velocity_rad_s, 6)
            if nz.arm_effort_n_m > 0:
                effort += r.rng.normal(0.0, nz.arm_effort_n_m, effort.shape[0])
            grip_q = float(d.qpos[r.qadr_grip])
            grip_f = float(d.actuator_force[r.act_grip])
        # Built from the simulator's own arrays: no need to validate (receivers validate).
        return construct_trusted(
            JointState,
            schema_=SCHEMA_VERSION,
            stamp=float(d.time),
            robot_id=robot_id,
            q=q,
            dq=dq,
            base_twist=out[s_twist],
            wheel_speeds=out[s_wheels],
            arm_effort=effort,
            gripper_position_rad=grip_q,
            gripper_effort=grip_f,
            command_fresh=r.cmd is not None and self._fresh(d.time - r.cmd_time),
            command_age_s=d.time - r.cmd_time if r.cmd is not None else 0.0,
        )

    def scan(self, robot_id: str) -> Scan:
        """The latest lidar sweep of ``robot_id`` (taken now if none was taken yet)."""
        r = self._robot(robot_id)
        if r.lidar is None:
            raise InvalidInputError(f"robot {robot_id} has no lidar (lidar.enabled is false)")
        if r.scan is None:
            self._take_scan(r)
        assert r.scan is not None
        return r.scan

    def scan_seq(self, robot_id: str) -> int:
        """How many sweeps ``robot_id``'s lidar has taken (to spot a new one)."""
        return self._robot(robot_id).scan_seq

    # --- ground truth -------------------------------------------------------------------
    def base_pose(self, robot_id: str) -> Array:
        """True (x, y, yaw) of the robot's base_link."""
        r = self._robot(robot_id)
        return self.data.qpos[r.qadr_base].copy()

    def base_twist(self, robot_id: str) -> Array:
        """True body twist (v_x, v_y, omega_z) of the base."""
        return self._body_twist(self._robot(robot_id))

    def _body_twist(self, r: _Robot) -> Array:
        yaw = float(self.data.qpos[r.qadr_base[2]])
        v = self.data.qvel[r.vadr_base]
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])

    def arm_q(self, robot_id: str) -> Array:
        r = self._robot(robot_id)
        return self.data.qpos[r.qadr_arm].copy()

    def q(self, robot_id: str) -> Array:
        """True whole-body configuration (x, y, yaw, theta_1..theta_6), as ``common.robot``."""
        r = self._robot(robot_id)
        return np.concatenate([self.data.qpos[r.qadr_base], self.data.qpos[r.qadr_arm]])

    def tool_pose(self, robot_id: str) -> Array:
        """True (4, 4) pose of the robot's tool_frame in the world."""
        r = self._robot(robot_id)
        if r.tool_site < 0:
            raise InvalidInputError(f"robot {robot_id} has no arm, so no tool_frame")
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[r.tool_site].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[r.tool_site]
        return T

    def box_pose(self, name: str) -> Array:
        """(7,) pose of box ``name``: x, y, z [m], qw, qx, qy, qz."""
        try:
            adr = self._box_qadr[name]
        except KeyError:
            raise UnknownNameError(f"no box {name!r}; boxes are {self.box_names}") from None
        return self.data.qpos[adr : adr + 7].copy()

    def set_box_pose(self, name: str, pose: Array) -> None:
        """Place box ``name`` at (x, y, z, qw, qx, qy, qz), at rest (tests and resets)."""
        self.box_pose(name)
        adr = self._box_qadr[name]
        self.data.qpos[adr : adr + 7] = np.asarray(pose, dtype=float)
        dof = int(self.model.joint(f"box/{name}").dofadr[0])
        self.data.qvel[dof : dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def set_configuration(self, robot_id: str, q: Array) -> None:
        """Put robot ``robot_id`` at whole-body configuration ``q`` (x, y, yaw, then the arm's
        joints), at rest: replays of a recorded run (a report's key frames) and tests."""
        r = self._robot(robot_id)
        q = np.asarray(q, dtype=float)
        n = len(r.qadr_base) + len(r.qadr_arm)
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            raise InvalidInputError(
                f"configuration of {robot_id} has shape {q.shape}; it takes {n} finite values"
            )
        self.data.qpos[r.qadr_base] = q[:3]
        self.data.qvel[r.vadr_base] = 0.0
        if r.has_arm:
            self.data.qpos[r.qadr_arm] = q[3:]
            self.data.qvel[r.vadr_arm] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def truth(self) -> Truth:
        objects = [
            ObjectTruth(
                object_id=b.name,
                pose=self.box_pose(b.name),
                size=np.array(b.size),
                contact_forces_n=self._box_contacts(b.name),
            )
            for b in self.config.boxes
        ]
        robots = {rid: self.base_pose(rid).tolist() for rid in self._robots}
        return Truth(
            stamp=self.time,
            objects=objects,
            robots=robots,
            static_contacts=[c.model_copy() for c in self._static_contacts.values()],
        )

    def _box_contacts(self, box: str) -> dict[str, float]:
        """Normal force on box ``box`` from each robot that touches it [N]."""
        m, d = self.model, self.data
        gb = int(m.geom(f"box/{box}").id)
        out: dict[str, float] = {}
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            other = c.geom2 if c.geom1 == gb else c.geom1 if c.geom2 == gb else -1
            if other < 0:
                continue
            rid = m.geom(int(other)).name.split("/", 1)[0]
            if rid in self._robots:
                mujoco.mj_contactForce(m, d, i, f6)
                out[rid] = out.get(rid, 0.0) + float(f6[0])
        return out

    def contact_force(self, geom_a: str, geom_b_prefix: str) -> float:
        """Sum of normal contact forces [N] between geom ``geom_a`` and geoms whose names start
        with ``geom_b_prefix`` (diagnostics for tests)."""
        m, d = self.model, self.data
        ga = int(m.geom(geom_a).id)
        total = 0.0
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            other = c.geom2 if c.geom1 == ga else c.geom1 if c.geom2 == ga else -1
            if other < 0 or not m.geom(int(other)).name.startswith(geom_b_prefix):
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            total += float(f6[0])
        return total

    # --- rendering ----------------------------------------------------------------------
    def render(
        self, width: int = 640, height: int = 480, camera: str = "overview"
    ) -> NDArray[np.uint8]:
        """An RGB image ``(height, width, 3)`` from ``camera`` (``overview``, ``top`` or
        ``<id>/camera``). Needs an OpenGL backend: ``MUJOCO_GL=osmesa`` (Debian ``libosmesa6``)
        or ``egl``, set before mujoco is imported."""
        m = self.model
        names = [m.camera(i).name for i in range(m.ncam)]
        if camera not in names:
            raise UnknownNameError(f"unknown camera {camera!r}; cameras are {names}")
        if width > m.vis.global_.offwidth or height > m.vis.global_.offheight:
            raise InvalidInputError(
                f"image {width}x{height} is larger than the offscreen buffer "
                f"{m.vis.global_.offwidth}x{m.vis.global_.offheight}"
            )
        if self._renderer is None or self._renderer_size != (width, height):
            self.close_renderer()
            backend = getattr(getattr(mujoco, "GLContext", None), "__module__", "")
            if backend.endswith("glfw") and not os.environ.get("DISPLAY"):
                raise RenderUnavailableError(
                    "offscreen rendering is not available: mujoco was imported with its GLFW "
                    "back end and there is no display. Install Debian libosmesa6 and set "
                    "MUJOCO_GL=osmesa before mujoco is first imported"
                )
            try:
                self._renderer = mujoco.Renderer(m, height, width)
            except Exception as exc:  # GL back ends raise many unrelated types
                raise RenderUnavailableError(
                    "offscreen rendering is not available: "
                    f"{type(exc).__name__}: {exc}. Install Debian libosmesa6 and set "
                    "MUJOCO_GL=osmesa (or MUJOCO_GL=egl with a GPU) before starting the simulator"
                ) from None
            self._renderer_size = (width, height)
        option = mujoco.MjvOption()
        option.geomgroup[:] = 1  # the floor and walls are in group 3
        self._renderer.update_scene(self.data, camera=camera, scene_option=option)
        return np.asarray(self._renderer.render(), dtype=np.uint8).copy()

    def close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def close(self) -> None:
        self.close_renderer()
