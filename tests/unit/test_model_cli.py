"""``comanip model`` subcommands, called through the real entry point."""

from __future__ import annotations

import json

import mujoco
import pinocchio as pin

from comanip.cli import main


def run_json(capsys, *argv: str) -> tuple[int, dict]:
    rc = main(list(argv))
    out = capsys.readouterr().out.strip().splitlines()[-1]
    return rc, json.loads(out)


def test_summary(capsys):
    rc, s = run_json(capsys, "model", "--json")
    assert rc == 0 and s["nq"] == 9 and s["joints"][3]["name"] == "joint_1"


def test_fk_and_ik_round_trip(capsys):
    q = "0.5,-0.2,0.3,0.1,0.4,2.0,0.2,0.8,-0.3"
    rc, fk = run_json(capsys, "model", "fk", "--q", q, "--json")
    assert rc == 0
    target = ",".join(str(v) for v in fk["xyz"] + fk["quat_wxyz"])
    rc, ik = run_json(capsys, "model", "ik", "--target", target, "--json")
    assert rc == 0 and ik["converged"] and ik["position_error_m"] < 1e-4


def test_bad_values_exit_nonzero_with_reason(capsys):
    assert main(["model", "fk", "--q", "1,2,3"]) == 2
    assert "needs 9" in capsys.readouterr().err
    assert main(["model", "ik", "--target", "1,0,0.5,0,0,0,0"]) == 2
    assert "quaternion" in capsys.readouterr().err


def test_export_writes_loadable_files(tmp_path, capsys):
    urdf, mjcf = tmp_path / "r.urdf", tmp_path / "r.xml"
    assert main(["model", "export", "--urdf", str(urdf), "--mjcf", str(mjcf)]) == 0
    assert pin.buildModelFromUrdf(str(urdf)).nq == 13  # 9 + 4 finger joints in the full URDF
    m = mujoco.MjModel.from_xml_path(str(mjcf))
    names = {m.actuator(i).name for i in range(m.nu)}
    assert {f"joint_{i}_pos" for i in range(1, 7)} <= names and "gripper_pos" in names
