"""``comanip model``: inspect the robot model, run FK/IK, export URDF and MJCF."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from common.description import ROBOT_NAMES
from common.errors import InvalidInputError
from common.ik import METHODS, solve_ik
from common.robot import RobotModel, home_configuration, load_robot
from common.se3 import pose_from_xyzquat, pose_to_xyzquat


def parse_floats(text: str, n: int | None, what: str) -> list[float]:
    """Comma-separated numbers, checked: ``n`` of them (if given), all finite."""
    try:
        values = [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise InvalidInputError(
            f"{what} {text!r} is not valid: give comma-separated numbers"
        ) from None
    if n is not None and len(values) != n:
        raise InvalidInputError(f"{what} {text!r} has {len(values)} numbers; it needs {n}")
    if not all(math.isfinite(v) for v in values):
        raise InvalidInputError(f"{what} {text!r} contains NaN or inf")
    return values


def _robot(args: argparse.Namespace) -> RobotModel:
    mount: dict[str, object] | None = None
    if getattr(args, "mount", None):
        v = parse_floats(args.mount, 6, "--mount")
        mount = {"xyz": v[:3], "rpy": v[3:]}
    return load_robot(args.robot, mount=mount)


def _emit(args: argparse.Namespace, payload: dict[str, Any], text: str) -> None:
    print(json.dumps(payload) if args.json else text)


def _cmd_summary(args: argparse.Namespace) -> int:
    robot = _robot(args)
    s = robot.summary()
    lines = [
        f"{s['name']}: {s['variant']} variant, {s['base']} base, nq = {s['nq']}, "
        f"ee frame {s['ee_frame']}, payload {s['payload_kg']} kg",
        f"arm mount xyz {s['mount']['xyz']} rpy {s['mount']['rpy']}"  # type: ignore[index]
        if robot.has_arm
        else "no arm",
        f"{'joint':<10} {'lower':>8} {'upper':>8} {'vel':>6}",
    ]
    for j in s["joints"]:  # type: ignore[attr-defined]
        lo = "-inf" if j["lower"] is None else f"{j['lower']:.3f}"
        hi = "inf" if j["upper"] is None else f"{j['upper']:.3f}"
        lines.append(f"{j['name']:<10} {lo:>8} {hi:>8} {j['velocity']:>6.2f}")
    lines.append("frames: " + ", ".join(s["frames"]))  # type: ignore[arg-type]
    T = robot.fk(home_configuration(robot))
    lines.append(f"{robot.ee_frame} at home: xyz {np.round(T[:3, 3], 4).tolist()}")
    _emit(args, s, "\n".join(lines))
    return 0


def _cmd_fk(args: argparse.Namespace) -> int:
    robot = _robot(args)
    q = parse_floats(args.q, robot.nq, "--q") if args.q else home_configuration(robot).tolist()
    T = robot.fk(q, args.frame)
    pose = pose_to_xyzquat(T)
    payload = {
        "frame": args.frame or robot.ee_frame,
        "q": q,
        "xyz": pose[:3].tolist(),
        "quat_wxyz": pose[3:].tolist(),
        "matrix": T.tolist(),
    }
    text = (
        f"{payload['frame']}: xyz {np.round(pose[:3], 5).tolist()} "
        f"quat(w,x,y,z) {np.round(pose[3:], 5).tolist()}\n{np.array2string(T, precision=5)}"
    )
    _emit(args, payload, text)
    return 0


def _cmd_ik(args: argparse.Namespace) -> int:
    robot = _robot(args)
    target = pose_from_xyzquat(parse_floats(args.target, 7, "--target"))
    q0 = parse_floats(args.q0, robot.nq, "--q0") if args.q0 else home_configuration(robot)
    res = solve_ik(robot, target, q0, args.method, frame=args.frame)
    payload = {
        "q": res.q.tolist(),
        "converged": res.converged,
        "position_error_m": res.position_error_m,
        "rotation_error_rad": res.rotation_error_rad,
        "iterations": res.iterations,
        "method": args.method,
    }
    text = (
        f"q = {np.round(res.q, 5).tolist()}\nconverged {res.converged}: position error "
        f"{res.position_error_m:.3g} m, rotation error {res.rotation_error_rad:.3g} rad, "
        f"{res.iterations} iterations ({args.method})"
    )
    _emit(args, payload, text)
    return 0 if res.converged else 1


def _cmd_export(args: argparse.Namespace) -> int:
    if not args.urdf and not args.mjcf:
        raise InvalidInputError("model export needs --urdf FILE and/or --mjcf FILE")
    robot = _robot(args)
    written = []
    if args.urdf:
        Path(args.urdf).write_text(robot.urdf)
        written.append(args.urdf)
    if args.mjcf:
        Path(args.mjcf).write_text(robot.mjcf())
        written.append(args.mjcf)
    _emit(args, {"written": written}, "wrote " + ", ".join(written))
    return 0


def register(sub: Any) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--robot", default="dingo_gen3lite", choices=ROBOT_NAMES)
    common.add_argument("--mount", help="arm mount x,y,z,roll,pitch,yaw in base_link [m, rad]")
    common.add_argument("--json", action="store_true", help="print JSON")
    p = sub.add_parser("model", parents=[common], help="robot model: joints, FK, IK, export")
    p.set_defaults(func=_cmd_summary)
    msub = p.add_subparsers(dest="model_command", metavar="ACTION")
    fk = msub.add_parser("fk", parents=[common], help="forward kinematics of a configuration")
    fk.add_argument("--q", help="comma-separated joint values (default: home posture)")
    fk.add_argument("--frame", default=None)
    fk.set_defaults(func=_cmd_fk)
    ik = msub.add_parser("ik", parents=[common], help="whole-body IK to a pose")
    ik.add_argument("--target", required=True, help="x,y,z,qw,qx,qy,qz in the world frame")
    ik.add_argument("--q0", help="start configuration (default: home posture)")
    ik.add_argument("--method", default="extended_jacobian", choices=METHODS)
    ik.add_argument("--frame", default=None)
    ik.set_defaults(func=_cmd_ik)
    ex = msub.add_parser("export", parents=[common], help="write the URDF and/or MJCF")
    ex.add_argument("--urdf", help="URDF output file")
    ex.add_argument("--mjcf", help="MJCF output file")
    ex.set_defaults(func=_cmd_export)
