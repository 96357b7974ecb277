"""The simulator's pure core on a real MuJoCo model, without a network."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from common.errors import ComanipError, InvalidInputError
from common.messages import Command, GripperCommand, Truth, decode, encode
from common.robot import load_robot
from sim.world import RenderUnavailableError, SimWorld
from sim.world_config import (
    ArenaConfig,
    BoxConfig,
    BoxPose,
    LidarConfig,
    NoiseConfig,
    ObstacleConfig,
    Pose2D,
    RobotConfig,
    WorldConfig,
    load_world,
)

NO_LIDAR = LidarConfig(enabled=False)


def _world(
    *robots: RobotConfig,
    boxes: tuple[BoxConfig, ...] = (),
    walls: bool = False,
    obstacles: tuple[ObstacleConfig, ...] = (),
) -> SimWorld:
    return SimWorld(
        WorldConfig(
            robots=list(robots),
            boxes=list(boxes),
            obstacles=list(obstacles),
            arena=ArenaConfig(walls=walls),
        )
    )


def _twist_cmd(rid: str, twist: tuple[float, ...]) -> Command:
    return Command(robot_id=rid, base_twist=np.array(twist, dtype=float))


def _drive(w: SimWorld, rid: str, twist: tuple[float, ...], seconds: float) -> list[np.ndarray]:
    """Command ``twist`` every 20 ms for ``seconds``; the true body twist after each command."""
    out = []
    for _ in range(round(seconds / 0.02)):
        w.set_command(rid, _twist_cmd(rid, twist))
        w.step_for(0.02)
        out.append(w.base_twist(rid))
    return out


@pytest.mark.parametrize("variant", ["arm", "sensors"])
def test_mjcf_frames_match_pinocchio_fk(variant: str) -> None:
    w = _world(
        RobotConfig(id="r", variant=variant, start=Pose2D(x=0.4, y=-0.3, yaw=0.7), lidar=NO_LIDAR)
    )
    robot = load_robot(w.config.robot("r").model_name)
    rng = np.random.default_rng(0)
    m, d = w.model, w.data
    rr = w._robots["r"]
    for _ in range(5):
        q = robot.neutral()
        q[:3] = rng.uniform(-1, 1, 3)
        q[3:] = rng.uniform(robot.limits.lower[3:], robot.limits.upper[3:]) * 0.9
        d.qpos[rr.qadr_base] = q[:3]
        d.qpos[rr.qadr_arm] = q[3:]
        mujoco.mj_kinematics(m, d)
        frame = "tool_frame" if variant == "arm" else "lidar_link"
        site = m.site(f"r/{frame}").id
        T = robot.fk(q, frame)
        np.testing.assert_allclose(d.site_xpos[site], T[:3, 3], atol=1e-8)
        np.testing.assert_allclose(d.site_xmat[site].reshape(3, 3), T[:3, :3], atol=1e-8)


def test_dropped_box_settles_on_the_floor() -> None:
    box = BoxConfig(name="box", size=(0.5, 0.35, 0.25), mass_kg=1.2, pose=BoxPose(z=0.6, yaw=0.4))
    w = _world(
        RobotConfig(id="d3", variant="sensors", start=Pose2D(x=-2.0), lidar=NO_LIDAR), boxes=(box,)
    )
    w.step_for(2.5)
    pose = w.box_pose("box")
    assert pose[2] == pytest.approx(0.125, abs=2e-3)
    up = pose[3] ** 2 - pose[4] ** 2 - pose[5] ** 2 + pose[6] ** 2  # R[2, 2]
    assert up == pytest.approx(1.0, abs=1e-3)
    dof = int(w.model.joint("box/box").dofadr[0])
    assert np.linalg.norm(w.data.qvel[dof : dof + 6]) < 1e-3


def test_a_1_m_s_command_ramps_at_1_m_s2_then_holds_the_velocity() -> None:
    w = _world(RobotConfig(id="d3", variant="sensors", start=Pose2D(x=-2.0), lidar=NO_LIDAR))
    v = np.array(_drive(w, "d3", (1.0, 0.0, 0.0), 2.0))[:, 0]
    t = 0.02 * np.arange(1, v.size + 1)
    ramp = (t > 0.2) & (t < 0.8)
    slope = np.polyfit(t[ramp], v[ramp], 1)[0]
    assert slope == pytest.approx(1.0, rel=0.05)
    assert np.all(v[t > 1.3] == pytest.approx(1.0, abs=0.01))
    assert np.max(v) < 1.02


def test_yaw_rate_ramps_at_2_rad_s2() -> None:
    w = _world(RobotConfig(id="d3", variant="sensors", lidar=NO_LIDAR))
    wz = np.array(_drive(w, "d3", (0.0, 0.0, 1.0), 1.0))[:, 2]
    t = 0.02 * np.arange(1, wz.size + 1)
    ramp = (t > 0.1) & (t < 0.4)
    assert np.polyfit(t[ramp], wz[ramp], 1)[0] == pytest.approx(2.0, rel=0.05)
    assert wz[-1] == pytest.approx(1.0, abs=0.02)


def test_an_infeasible_twist_is_clipped_as_h_and_f_clip_it() -> None:
    w = _world(RobotConfig(id="d3", variant="sensors", lidar=NO_LIDAR))
    base = w.description("d3").base
    cmd = (1.3, 1.3, 4.0)  # each axis at its limit: far beyond what the wheels can do together
    expected = base.saturate(cmd)
    assert np.max(np.abs(base.twist_to_wheels(expected))) == pytest.approx(
        base.max_wheel_speed_rad_s
    )
    twist = _drive(w, "d3", cmd, 3.0)[-1]
    np.testing.assert_allclose(twist, expected, atol=0.02)
    js = w.joint_state("d3")
    assert np.max(np.abs(js.wheel_speeds)) <= base.max_wheel_speed_rad_s * 1.01


def test_differential_base_follows_v_omega() -> None:
    w = _world(RobotConfig(id="d5", variant="sensors", base="differential", lidar=NO_LIDAR))
    twist = _drive(w, "d5", (0.5, 0.5), 2.0)[-1]
    np.testing.assert_allclose(twist, [0.5, 0.0, 0.5], atol=0.02)
    js = w.joint_state("d5")
    assert js.base_twist.shape == (2,) and js.wheel_speeds.shape == (2,)
    with pytest.raises(InvalidInputError, match="takes 2"):
        w.set_command("d5", _twist_cmd("d5", (0.5, 0.0, 0.1)))


def test_command_timeout_stops_the_base_and_holds_the_arm() -> None:
    w = _world(RobotConfig(id="d1", start=Pose2D(x=-1.0), lidar=NO_LIDAR))
    for _ in range(50):  # 1 s at 0.5 m/s with joint 1 turning at 0.2 rad/s
        w.set_command(
            "d1",
            Command(
                robot_id="d1",
                base_twist=np.array([0.5, 0.0, 0.0]),
                arm=np.array([0.2, 0, 0, 0, 0, 0.0]),
            ),
        )
        w.step_for(0.02)
    assert w.base_twist("d1")[0] == pytest.approx(0.5, abs=0.01)
    w.step_for(0.2)  # still within the 0.25 s timeout: keeps going
    assert w.base_twist("d1")[0] == pytest.approx(0.5, abs=0.01)
    assert w.command_fresh("d1")
    w.step_for(0.1)
    assert not w.command_fresh("d1")
    q1 = w.arm_q("d1")[0]
    w.step_for(0.7)  # decelerates at 1 m/s^2, then stays still
    assert abs(w.base_twist("d1")[0]) < 0.01
    x = w.base_pose("d1")[0]
    w.step_for(0.5)
    assert w.base_pose("d1")[0] == pytest.approx(x, abs=1e-3)
    assert w.arm_q("d1")[0] == pytest.approx(q1, abs=0.01)


def test_base_can_be_pushed_but_holds_against_a_small_push() -> None:
    w = _world(RobotConfig(id="d3", variant="sensors", lidar=NO_LIDAR))
    body = w.model.body("d3/base_link").id
    w.data.xfrc_applied[body, 0] = 30.0  # well under traction: the wheel loops hold
    w.step_for(1.0)
    assert abs(w.base_pose("d3")[0]) < 0.01
    w.data.xfrc_applied[body, 0] = 600.0  # beyond traction: the base slides
    w.step_for(0.5)
    assert w.base_pose("d3")[0] > 0.05


def test_arm_position_mode_reaches_targets_within_velocity_limits() -> None:
    w = _world(RobotConfig(id="d1", lidar=NO_LIDAR))
    goal = np.array([0.5, 0.6, 1.9, 0.3, 0.8, -0.4])
    speeds = []
    q_prev = w.arm_q("d1")
    for _ in range(200):  # 4 s
        w.set_command(
            "d1", Command(robot_id="d1", base_twist=np.zeros(3), arm_mode="position", arm=goal)
        )
        w.step_for(0.02)
        q = w.arm_q("d1")
        speeds.append(np.abs(q - q_prev) / 0.02)
        q_prev = q
    np.testing.assert_allclose(w.arm_q("d1"), goal, atol=2e-3)
    assert (
        np.max(speeds) < 0.5 * 1.25
    )  # the targets move at 0.5 rad/s; the servo overshoots a little
    effort = w.joint_state("d1").arm_effort
    assert np.all(np.abs(effort) <= np.array([10, 14, 10, 7, 7, 7]) + 1e-6)


def test_lidar_reports_a_box_face_at_its_true_distance() -> None:
    # Robot at the origin facing +y; the box's near face is 1.75 m ahead of the lidar.
    lidar = LidarConfig()
    w = _world(
        RobotConfig(
            id="d3",
            variant="sensors",
            start=Pose2D(yaw=math.pi / 2),
            lidar=lidar,
            noise=NoiseConfig.ideal(),
        ),
        boxes=(
            BoxConfig(
                name="box", size=(0.5, 0.35, 0.25), mass_kg=1.2, pose=BoxPose(y=1.75 + 0.175)
            ),
        ),
        walls=True,
    )
    scan = w.scan("d3")
    assert scan.frame == "lidar_link" and scan.points.dtype == np.float32
    p = scan.points.astype(float)
    # The lidar sits 0.15 m above base_link: the box spans z = -0.15 .. 0.10 in the sensor frame.
    face = p[(np.abs(p[:, 1]) < 0.2) & (p[:, 0] > 1.0) & (p[:, 0] < 2.5) & (p[:, 2] > -0.14)]
    assert len(face) >= 10
    assert np.all(np.abs(face[:, 0] - 1.75) < 0.02)
    floor = p[p[:, 2] < -0.1]
    assert np.allclose(floor[:, 2], -0.15, atol=0.02)
    walls = p[np.abs(p[:, 2]) < 0.05]
    r = np.linalg.norm(walls[:, :2], axis=1)
    assert r.max() < 3.0 * math.sqrt(2) + 0.05 and r.min() > 1.7
    assert w.lidar_rays == 16 * 360


def test_lidar_filters_its_own_robot_and_sees_the_other() -> None:
    # d3 stands 2 m behind d1; d1's lidar sits on a mast at the rear of its base (x = -0.25).
    w = _world(
        RobotConfig(id="d1", start=Pose2D(x=0.0)),
        RobotConfig(id="d3", variant="sensors", start=Pose2D(x=-2.0), lidar=NO_LIDAR),
    )
    p = w.scan("d1").points.astype(float)
    assert np.min(np.linalg.norm(p, axis=1)) > 0.5  # nothing of d1 itself
    behind = p[(np.abs(p[:, 1]) < 0.2) & (p[:, 0] < 0) & (p[:, 2] > -0.25)]
    # The nearest return behind is d3's front bumper, at x = -2.0 + 0.345 in the world.
    assert -np.max(behind[:, 0]) == pytest.approx(2.0 - 0.345 - 0.25, abs=0.03)


def test_lidar_runs_at_10_hz_of_sim_time() -> None:
    w = _world(RobotConfig(id="d3", variant="sensors", lidar=LidarConfig(columns=90)))
    w.step_for(1.0)
    assert w.scan_seq("d3") in (10, 11)


def test_gripper_force_mode_closes_on_a_thin_post_and_squeezes() -> None:
    probe = _world(RobotConfig(id="d1", start=Pose2D(x=-1.0), lidar=NO_LIDAR))
    m, d = probe.model, probe.data
    pads = [d.geom_xpos[m.geom(f"d1/{s}_pad").id].copy() for s in ("right", "left")]
    mid = (pads[0] + pads[1]) / 2
    post = ObstacleConfig(
        name="post",
        size=(0.015, 0.015, float(mid[2]) + 0.05),
        pose=Pose2D(x=float(mid[0]), y=float(mid[1])),
    )
    w = _world(RobotConfig(id="d1", start=Pose2D(x=-1.0), lidar=NO_LIDAR), obstacles=(post,))
    for _ in range(100):
        w.set_command(
            "d1",
            Command(
                robot_id="d1",
                base_twist=np.zeros(3),
                arm_mode="hold",
                gripper=GripperCommand(mode="force", value=1.0),
            ),
        )
        w.step_for(0.02)
    js = w.joint_state("d1")
    assert js.gripper_effort == pytest.approx(1.0, abs=0.05)
    assert js.gripper_position_rad < 0.25  # stopped by the post, short of closing on itself
    assert w.contact_force("obstacle/post", "d1/") > 1.0
    # Position mode opens it again.
    for _ in range(100):
        w.set_command(
            "d1",
            Command(
                robot_id="d1",
                base_twist=np.zeros(3),
                arm_mode="hold",
                gripper=GripperCommand(mode="position", value=-0.05),
            ),
        )
        w.step_for(0.02)
    assert w.joint_state("d1").gripper_position_rad == pytest.approx(-0.05, abs=0.01)


def test_the_gripper_keeps_its_last_command_through_silence_and_commands_without_one() -> None:
    """A squeeze, once commanded, goes on: commands that leave the gripper out, and a command
    timeout (which stops the base and holds the arm), do not stop it closing."""
    w = _world(RobotConfig(id="d1", start=Pose2D(x=-1.0), lidar=NO_LIDAR))

    def send(gripper: GripperCommand | None) -> None:
        w.set_command(
            "d1",
            Command(robot_id="d1", base_twist=np.zeros(3), arm_mode="hold", gripper=gripper),
        )

    send(GripperCommand(mode="force", value=1.0))
    w.step_for(0.05)
    closing = w.joint_state("d1").gripper_position_rad
    for _ in range(10):  # 0.5 s of commands without a gripper command
        send(None)
        w.step_for(0.05)
    w.step_for(1.0)  # then nothing: the command times out
    js = w.joint_state("d1")
    assert js.gripper_position_rad > closing + 0.2  # closed on until the pads met
    assert js.gripper_effort == pytest.approx(1.0, abs=0.05)


def test_joint_state_noise_and_odometry_drift() -> None:
    noise = NoiseConfig(encoder_rad=0.01, odom_linear_frac=0.05, odom_yaw_frac=0.05)
    w = _world(RobotConfig(id="d1", start=Pose2D(x=-1.0), noise=noise, lidar=NO_LIDAR))
    errs = [w.joint_state("d1").q[3:] - w.arm_q("d1") for _ in range(200)]
    assert np.std(errs) == pytest.approx(0.01, rel=0.2)
    _drive(w, "d1", (0.5, 0.0, 0.3), 2.0)
    js = w.joint_state("d1")
    drift = np.linalg.norm(js.q[:2] - w.base_pose("d1")[:2])
    assert 1e-4 < drift < 0.2
    exact = _world(
        RobotConfig(id="d1", start=Pose2D(x=-1.0), lidar=NO_LIDAR, noise=NoiseConfig.ideal())
    )
    _drive(exact, "d1", (0.5, 0.0, 0.3), 2.0)
    np.testing.assert_allclose(exact.joint_state("d1").q[:3], exact.base_pose("d1"), atol=1e-9)


def test_commands_that_do_not_fit_the_robot_are_refused() -> None:
    w = _world(
        RobotConfig(id="d1", lidar=NO_LIDAR),
        RobotConfig(id="d3", variant="sensors", lidar=NO_LIDAR),
    )
    with pytest.raises(InvalidInputError, match="no arm"):
        w.set_command("d3", Command(robot_id="d3", base_twist=np.zeros(3), arm=np.zeros(6)))
    with pytest.raises(InvalidInputError, match="sent to robot"):
        w.set_command("d1", _twist_cmd("d3", (0, 0, 0)))
    with pytest.raises(InvalidInputError, match=r"gripper position 1\.5"):
        w.set_command(
            "d1",
            Command(
                robot_id="d1",
                base_twist=np.zeros(3),
                gripper=GripperCommand(mode="position", value=1.5),
            ),
        )
    with pytest.raises(InvalidInputError, match="joint limits"):
        w.set_command(
            "d1",
            Command(
                robot_id="d1", base_twist=np.zeros(3), arm_mode="position", arm=np.full(6, 3.0)
            ),
        )
    with pytest.raises(ComanipError, match="robots are"):
        w.joint_state("d9")


def test_render_gives_an_image_or_says_what_is_missing() -> None:
    w = _world(RobotConfig(id="d1", lidar=NO_LIDAR))
    try:
        img = w.render(160, 120, "overview")
    except RenderUnavailableError as exc:
        assert "libosmesa6" in str(exc)
    else:
        assert img.shape == (120, 160, 3) and img.dtype == np.uint8 and img.max() > 0
    finally:
        w.close()


def test_culled_lidar_equals_casting_every_ray_against_the_whole_model() -> None:
    # Exact ranges: the culled cast is compared ray by ray with the brute-force one.
    w = SimWorld(load_world("thesis").with_ideal_sensors())
    rng = np.random.default_rng(3)
    # Several poses: the self-occlusion found in the first one serves the others, and robots
    # come close enough to stand in front of each other's bodies.
    for trial in range(4):
        spread = 2.0 if trial < 2 else 0.6
        for rid in w.robot_ids:  # move everything about so that windows wrap and overlap
            r = w._robots[rid]
            w.data.qpos[r.qadr_base] = [
                rng.uniform(-spread, spread),
                rng.uniform(-spread, spread),
                rng.uniform(-3, 3),
            ]
            if r.has_arm:
                w.data.qpos[r.qadr_arm] += rng.normal(scale=0.6, size=6)
        mujoco.mj_forward(w.model, w.data)
        for rid in w.robot_ids:
            _check_lidar_against_brute_force(w, rid)


def _check_lidar_against_brute_force(w: SimWorld, rid: str) -> None:
    lidar = w._robots[rid].lidar
    assert lidar is not None
    fast = lidar.cast(w.data).astype(float)
    R = w.data.site_xmat[lidar.site_id].reshape(3, 3)
    vec = np.ascontiguousarray((lidar.dirs @ R.T).ravel())
    geomid = np.zeros(lidar.n_rays, dtype=np.int32)
    dist = np.zeros(lidar.n_rays)
    mujoco.mj_multiRay(
        w.model,
        w.data,
        w.data.site_xpos[lidar.site_id].copy(),
        vec,
        None,
        True,
        lidar.body_id,
        geomid,
        dist,
        None,
        lidar.n_rays,
        100.0,
    )
    ok = (geomid >= 0) & (dist >= lidar.config.min_range_m)
    ok[ok] = ~lidar.own_geoms[geomid[ok]]
    brute = lidar.dirs[ok] * dist[ok][:, None]
    assert fast.shape == brute.shape
    np.testing.assert_allclose(fast, brute, atol=1e-4)


def test_a_base_driven_into_a_wall_is_stopped_by_it() -> None:
    w = _world(
        RobotConfig(id="d3", variant="sensors", start=Pose2D(x=2.0), lidar=NO_LIDAR), walls=True
    )
    _drive(w, "d3", (1.0, 0.0, 0.0), 3.0)
    # The arena's inner face is at x = 3.0; the chassis reaches 0.345 m ahead of base_link.
    assert w.base_pose("d3")[0] == pytest.approx(3.0 - 0.345, abs=0.01)
    assert abs(w.base_twist("d3")[0]) < 0.05


def test_png_encoder_writes_a_valid_image() -> None:
    import struct
    import zlib

    from sim.node import encode_png

    rgb = np.zeros((4, 5, 3), dtype=np.uint8)
    rgb[1, 2] = (255, 10, 20)
    png = encode_png(rgb)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", png[16:24])
    assert (w, h) == (5, 4)
    n = struct.unpack(">I", png[33:37])[0]
    raw = zlib.decompress(png[41 : 41 + n])
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(4, 1 + 5 * 3)
    np.testing.assert_array_equal(rows[:, 1:].reshape(4, 5, 3), rgb)


def test_rate_flag() -> None:
    from sim.cli import parse_rate

    assert parse_rate("max") is None
    assert parse_rate("5.0") == 5.0
    with pytest.raises(InvalidInputError, match="'fast'"):
        parse_rate("fast")
    with pytest.raises(InvalidInputError, match=r"0\.01-1000"):
        parse_rate("0")


def test_a_feed_forward_arm_torque_adds_to_the_servo_and_is_bounded() -> None:
    w = _world(RobotConfig(id="d1", lidar=NO_LIDAR))
    q0 = w.arm_q("d1")
    tau = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5])

    def hold(torque: np.ndarray, seconds: float) -> None:
        for _ in range(round(seconds / 0.02)):
            w.set_command(
                "d1",
                Command(
                    robot_id="d1",
                    base_twist=np.zeros(3),
                    arm_mode="position",
                    arm=q0,
                    arm_torque=torque,
                ),
            )
            w.step_for(0.02)

    hold(np.zeros(6), 1.0)
    rest = w.arm_q("d1")
    hold(tau, 2.0)
    # A free joint settles where the servo's spring balances the push: tau / kp (kp 200 on j6).
    moved = w.arm_q("d1") - rest
    assert moved[5] == pytest.approx(0.5 / 200.0, rel=0.15)
    assert np.all(np.abs(moved[:5]) < 5e-4)
    # A hold keeps the push (a squeezed box stays squeezed when the commands stop).
    w.set_command("d1", Command(robot_id="d1", base_twist=np.zeros(3), arm_mode="hold"))
    w.step_for(0.5)
    assert w.arm_q("d1")[5] - rest[5] == pytest.approx(0.5 / 200.0, rel=0.15)
    with pytest.raises(InvalidInputError, match="arm_torque"):
        w.set_command(
            "d1",
            Command(
                robot_id="d1",
                base_twist=np.zeros(3),
                arm_mode="position",
                arm=q0,
                arm_torque=np.array([0.0, 20.0, 0.0, 0.0, 0.0, 0.0]),
            ),
        )


@pytest.mark.parametrize("site", ["lab", "warehouse"])
def test_a_shipped_site_is_solid_where_its_map_is_occupied(site: str) -> None:
    """Each obstacle of a shipped site is a geom of its shape at its place in the physics (the
    map's side of it: tests/unit/test_site_map.py), and the robots' lidars return points."""
    from sim.world_config import ObstacleShape, load_world

    config = load_world(site).with_ideal_sensors()
    w = SimWorld(config)
    for ob in config.obstacles:
        g = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_GEOM, f"obstacle/{ob.name}")
        assert g >= 0, ob.name
        want = (
            mujoco.mjtGeom.mjGEOM_CYLINDER
            if ob.shape == ObstacleShape.CYLINDER
            else (mujoco.mjtGeom.mjGEOM_BOX)
        )
        assert w.model.geom_type[g] == want
        np.testing.assert_allclose(w.data.geom_xpos[g][:2], (ob.pose.x, ob.pose.y), atol=1e-9)
    points = sum(len(w.scan(r.id).points) for r in config.robots)
    assert points > 0


def test_contacts_with_static_obstacles_are_recorded() -> None:
    # The lab: d1 starts at (-3, -1) facing +x, pillar_1 (0.3 m across) stands at (-1.5, -1.2).
    w = SimWorld(load_world("lab"))
    _drive(w, "d2", (0.3, 0.0, 0.0), 2.0)  # d2 along open floor
    assert w.static_contacts == []
    _drive(w, "d1", (0.5, 0.0, 0.0), 5.0)
    hits = {(c.who, c.obstacle): c for c in w.static_contacts}
    assert set(hits) == {("d1", "pillar_1")}, hits
    c = hits[("d1", "pillar_1")]
    # Pressed on it from first contact (about 4 s in: d2's 2 s, then 1 m) to the end, once a tick.
    assert 3.0 < c.first_t < 6.0 and 0.5 * (7.0 - c.first_t) * 100 <= c.ticks <= 301
    truth = decode(Truth, encode(w.truth()))
    assert [(t.who, t.obstacle, t.ticks) for t in truth.static_contacts] == [
        ("d1", "pillar_1", c.ticks)
    ]
    w.reset()
    assert w.static_contacts == []
