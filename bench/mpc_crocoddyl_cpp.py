"""Crocoddyl peer of ``comanip bench mpc`` at its best: compiled C++ action models, C++ FDDP.

Crocoddyl's stock library has no action model for this OCP (a kinematic mobile base with the
midpoint-yaw step plus arm joint rates as inputs, relaxed log barriers with an activation
distance), so ``bench/crocoddyl_cpp/whole_body_action.hpp`` is one: a
``crocoddyl::ActionModelAbstract`` per node with analytic ``calc``/``calcDiff``, evaluating the
same dynamics, kinematics (our chain of :mod:`agents.mpc.kinematics`, not Pinocchio: the MPC does
not call Pinocchio either) and the same named terms with the same node weights and Gauss-Newton
Hessians as our solver. Our solver has no box on the inputs (their limits are barrier terms of
the cost), so the solver is plain ``SolverFDDP``, as in the Python-model peer
(:mod:`bench.mpc_crocoddyl`), from the same warm start with the same ``th_stop`` and iteration
cap.

The C++ side is a driver executable (``bench/crocoddyl_cpp/driver.cpp``): :func:`solve_compiled`
writes the problems to a file of named arrays, runs the driver once for all of them and reads
its results. The driver times only the ``solve()`` call (wall and process CPU time), not the
building of the models. It also evaluates its models at the warm start, and
:func:`solve_compiled` raises :class:`CompiledPeerError` unless their cost, gradients, Hessians
and dynamics Jacobians match :meth:`~agents.mpc.problem.HorizonProblem.approximate` to
:data:`SAMENESS_RTOL`: both solvers minimise the same function, or there is no figure.

The driver builds against ``.venv-croc`` (made on first use, gitignored), whose versions are
pinned in ``bench/crocoddyl_cpp/requirements.txt``: pin 4.0.0 with crocoddyl 3.2.1, whose C++
Pinocchio-based models misbehave beside the main venv's pin 4.1.0. The binary is cached under
``.cache/crocoddyl_cpp/<hash of the sources>/``.

``python -m bench.mpc_crocoddyl_cpp`` (``make bench-croc``) runs the bench's deployed cycles and
compares this peer with our SLQ and the Python-model peer on the sampled ones.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.mpc.constraints import (
    BoxLimits,
    LinearInputLimits,
    ObstacleClearance,
    RelaxedBarrier,
    SelfCollision,
)
from agents.mpc.costs import (
    BasePoseTracking,
    EeTracking,
    InputRegularization,
    PostureRegularization,
)
from agents.mpc.problem import HorizonProblem
from bench.mpc_crocoddyl import CrocoddylResult
from common.errors import ComanipError

Array = NDArray[np.float64]

_REPO = Path(__file__).resolve().parents[1]
SOURCE_DIR = Path(__file__).resolve().parent / "crocoddyl_cpp"
REQUIREMENTS = SOURCE_DIR / "requirements.txt"
SOURCES: tuple[str, ...] = ("driver.cpp", "whole_body_action.hpp", "named_arrays.hpp")
VENV_DIR = _REPO / ".venv-croc"
BUILD_ROOT = _REPO / ".cache" / "crocoddyl_cpp"
DRIVER_NAME = "croc_mpc_driver"
#: Relative difference allowed between the compiled model and ours at the warm start (cost, and
#: the norm of each derivative array).
SAMENESS_RTOL = 1e-6
_MAGIC = b"CNA1"


class CompiledPeerError(ComanipError):
    """The compiled Crocoddyl peer could not be built, failed, or does not match our OCP."""


@dataclass(frozen=True)
class CompiledResult(CrocoddylResult):
    """One solve by the compiled peer (the Python peer's fields: Crocoddyl's cost, iterations,
    wall and process CPU time of the ``solve()`` call [ms], the trajectory), and
    ``warm_cost_rel_diff``, the relative difference of the compiled model's cost from ours at
    the warm start."""

    warm_cost_rel_diff: float


# --- environment and build -------------------------------------------------------------------
def _run(cmd: list[str], what: str, cwd: Path | None = None) -> None:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-30:])
        raise CompiledPeerError(f"{what} failed (exit {proc.returncode}): {' '.join(cmd)}\n{tail}")


def _digest(paths: list[Path], extra: str = "") -> str:
    h = hashlib.sha256(extra.encode())
    for p in paths:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def ensure_environment() -> Path:
    """The cmeel prefix (headers, libraries) of ``.venv-croc``, made with pip on first use and
    again when the requirements change."""
    stamp = VENV_DIR / ".installed"
    want = _digest([REQUIREMENTS])
    if not (stamp.is_file() and stamp.read_text().strip() == want):
        if not (VENV_DIR / "bin" / "python").exists():
            _run([sys.executable, "-m", "venv", str(VENV_DIR)], "creating .venv-croc")
        _run(
            [
                str(VENV_DIR / "bin" / "python"),
                "-m",
                "pip",
                "install",
                "--quiet",
                "-r",
                str(REQUIREMENTS),
            ],
            f"pip install -r {REQUIREMENTS.relative_to(_REPO)} into .venv-croc",
        )
        stamp.write_text(want + "\n")
    prefixes = sorted(VENV_DIR.glob("lib/python3*/site-packages/cmeel.prefix"))
    if not prefixes or not (prefixes[0] / "include" / "crocoddyl").is_dir():
        raise CompiledPeerError(
            f"{VENV_DIR} has no cmeel.prefix with crocoddyl's headers; remove it and run again"
        )
    return prefixes[0]


def _compile_command(prefix: Path, output: Path) -> list[str]:
    return [
        "g++",
        "-std=c++17",
        "-O2",
        "-DNDEBUG",
        "-DPINOCCHIO_ENABLE_COMPATIBILITY_WITH_VERSION_2",
        f"-I{prefix / 'include'}",
        f"-I{prefix / 'include' / 'eigen3'}",
        str(SOURCE_DIR / "driver.cpp"),
        "-o",
        str(output),
        f"-L{prefix / 'lib'}",
        "-lcrocoddyl",
        # DT_RPATH (not RUNPATH): libcrocoddyl's own dependencies resolve from the prefix too.
        f"-Wl,--disable-new-dtags,-rpath,{prefix / 'lib'}",
    ]


def ensure_driver() -> Path:
    """The driver executable, compiled (``nice``, one job) on first use and whenever its sources,
    the requirements or the compile command change."""
    prefix = ensure_environment()
    if shutil.which("g++") is None:
        raise CompiledPeerError("g++ is not on PATH: install Debian's g++ to build the peer")
    paths = [SOURCE_DIR / name for name in SOURCES] + [REQUIREMENTS]
    key = _digest(paths, " ".join(_compile_command(prefix, Path(DRIVER_NAME))))[:16]
    out_dir = BUILD_ROOT / key
    binary = out_dir / DRIVER_NAME
    if binary.is_file():
        return binary
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / f"{DRIVER_NAME}.{os.getpid()}.tmp"
    _run(["nice", "-n", "10", *_compile_command(prefix, tmp)], f"compiling {DRIVER_NAME}")
    tmp.replace(binary)
    return binary


# --- the exchange file -----------------------------------------------------------------------
def write_arrays(path: Path, arrays: dict[str, ArrayLike]) -> None:
    """Named float64 arrays in the format of ``bench/crocoddyl_cpp/named_arrays.hpp``."""
    with path.open("wb") as f:
        f.write(_MAGIC)
        for name, value in arrays.items():
            a = np.ascontiguousarray(value, dtype="<f8")
            key = name.encode()
            f.write(struct.pack("<I", len(key)))
            f.write(key)
            f.write(struct.pack("<I", a.ndim))
            f.write(struct.pack(f"<{a.ndim}Q", *a.shape))
            f.write(a.tobytes())


def read_arrays(path: Path) -> dict[str, Array]:
    """The named arrays of a file written by :func:`write_arrays` or the driver."""
    data = path.read_bytes()
    if data[:4] != _MAGIC:
        raise CompiledPeerError(f"{path} is not a named-array file (it does not start {_MAGIC!r})")
    out: dict[str, Array] = {}
    i = 4
    while i < len(data):
        (n,) = struct.unpack_from("<I", data, i)
        i += 4
        name = data[i : i + n].decode()
        i += n
        (ndim,) = struct.unpack_from("<I", data, i)
        i += 4
        shape = struct.unpack_from(f"<{ndim}Q", data, i)
        i += 8 * ndim
        size = int(np.prod(shape)) if ndim else 1
        out[name] = np.frombuffer(data, "<f8", size, i).reshape(shape).astype(np.float64)
        i += 8 * size
    return out


def _barrier(b: RelaxedBarrier) -> Array:
    return np.array([b.mu, b.delta, b.activation])


# Term kinds, numbered as TermKind in whole_body_action.hpp.
_EE, _BASE, _INPUT, _POSTURE, _BOX, _LINEAR, _SELF, _OBSTACLES = range(1, 9)


def robot_arrays(problem: HorizonProblem) -> dict[str, ArrayLike]:
    """The robot's dynamics dimensions and kinematic geometry, as the driver reads them."""
    m = problem.model
    kin = m.kinematics
    if not kin.has_arm or m.nx != 9:
        raise CompiledPeerError(
            f"{m.robot.name} has nx = {m.nx}: the compiled model needs a base and a six-joint arm"
        )
    ch, sph = kin.chain, kin.spheres
    return {
        "robot/nx": m.nx,
        "robot/nu": m.nu,
        "robot/nb": m.dynamics.nb,
        "robot/N": m.N,
        "robot/omni": float(m.dynamics.kind == "omni"),
        "robot/dt": m.dt,
        "robot/mount_rot": ch.mount_rot,
        "robot/mount_p": ch.mount_p,
        "robot/joint_rot": ch.joint_rot,
        "robot/joint_p": ch.joint_p,
        "robot/tool_rot": ch.tool_rot,
        "robot/tool_p": ch.tool_p,
        "robot/sphere_frame": sph.frame,
        "robot/sphere_centre": sph.centre_local,
        "robot/sphere_radius": sph.radius_m,
        "robot/sphere_n_joints": sph.n_joints,
    }


def check_trajectories(
    problem: HorizonProblem, U0: Array, random: int, seed: int = 0
) -> list[tuple[Array, Array]]:
    """Where the compiled model is compared with ours: the warm start (the rollout of ``U0``)
    and ``random`` perturbed trajectories: inputs with noise of half their limits, and states,
    not rolled out, with noise of 0.3 m and rad on the base and 1 rad on the arm joints, which
    moves every constraint (self-collision too) into and out of its barrier's activation
    distance."""
    rng = np.random.default_rng(seed)
    u_max = problem.model.dynamics.u_max
    scale = np.full(problem.model.nx, 1.0)
    scale[:3] = 0.3
    out = [(problem.rollout(U0), U0)]
    for _ in range(random):
        U = U0 + 0.5 * u_max * rng.standard_normal(U0.shape)
        X = problem.rollout(U) + scale * rng.standard_normal((U0.shape[0] + 1, scale.size))
        out.append((X, U))
    return out


def problem_arrays(
    problem: HorizonProblem, U0: Array, prefix: str, checks: list[tuple[Array, Array]]
) -> dict[str, ArrayLike]:
    """One bound problem as named arrays under ``prefix``: start state, warm start (inputs and
    their rollout), every term with its parameters and node weights, and the trajectories to
    evaluate the models at for :func:`check_sameness`. A term of a type the compiled model does
    not implement raises :class:`CompiledPeerError`."""
    U0 = np.asarray(U0, dtype=np.float64)
    out: dict[str, ArrayLike] = {
        f"{prefix}x0": problem.x0,
        f"{prefix}U0": U0,
        f"{prefix}X0": problem.rollout(U0),
        f"{prefix}terms": len(problem.costs),
        f"{prefix}checks": len(checks),
    }
    for n, (X, U) in enumerate(checks):
        out[f"{prefix}check{n}/X"] = X
        out[f"{prefix}check{n}/U"] = U
    for j, c in enumerate(problem.costs):
        t = f"{prefix}t{j}/"
        term = c.term
        fields: dict[str, ArrayLike]
        if type(term) is EeTracking:
            assert problem.ee_p_ref is not None and problem.ee_rot_ref is not None
            fields = {
                "kind": _EE,
                "w": term.w,
                "p_ref": problem.ee_p_ref,
                "rot_ref": problem.ee_rot_ref,
            }
        elif type(term) is BasePoseTracking:
            assert problem.base_ref is not None
            fields = {"kind": _BASE, "w": term.w, "ref": problem.base_ref}
        elif type(term) is InputRegularization:
            fields = {"kind": _INPUT, "r": term.r}
        elif type(term) is PostureRegularization:
            fields = {"kind": _POSTURE, "nominal": term.nominal, "w": term.w}
        elif type(term) is BoxLimits:
            fields = {
                "kind": _BOX,
                "index": term.index,
                "lower": term.lower,
                "upper": term.upper,
                "barrier": _barrier(term.barrier),
            }
        elif type(term) is LinearInputLimits:
            fields = {"kind": _LINEAR, "A": term.A, "b": term.b, "barrier": _barrier(term.barrier)}
        elif type(term) is SelfCollision:
            fields = {
                "kind": _SELF,
                "arm": term.arm,
                "distal": term.distal,
                "proximal": term.proximal,
                "box_centre": term.box_centre,
                "box_half": term.box_half,
                "margin": term.margin,
                "barrier": _barrier(term.barrier),
            }
        elif type(term) is ObstacleClearance:
            fields = {
                "kind": _OBSTACLES,
                "centres": problem.obstacle_c,
                "radius": problem.obstacle_r,
                "margin": term.margin,
                "barrier": _barrier(term.barrier),
            }
        else:
            raise CompiledPeerError(
                f"term {c.name!r} is a {type(term).__name__}, which the compiled Crocoddyl model "
                "does not implement; add it to bench/crocoddyl_cpp/whole_body_action.hpp"
            )
        fields["on_input"] = float(term.variable == "input")
        fields["node_weights"] = c.node_weights
        out.update({t + k: v for k, v in fields.items()})
    return out


def _rel(a: Array, b: Array) -> float:
    """|a - b| / |b| (Frobenius), with a floor on |b| for arrays that are zero."""
    return float(np.linalg.norm(a - b) / max(float(np.linalg.norm(b)), 1e-9))


def check_sameness(
    problem: HorizonProblem, X: Array, U: Array, theirs: dict[str, Array], where: str
) -> float:
    """Compare the compiled model's cost and LQ model at ``(X, U)`` with our
    :meth:`~agents.mpc.problem.HorizonProblem.approximate` there; raise
    :class:`CompiledPeerError` on any relative difference above :data:`SAMENESS_RTOL`, return
    the cost's relative difference."""
    ours = problem.approximate(X, U)
    cost = float(theirs["cost"][0])
    cost_rel = abs(cost - ours.cost) / max(abs(ours.cost), 1e-12)
    diffs = {"cost": cost_rel}
    for name in ("lx", "lxx", "lu", "luu", "A", "B"):
        diffs[name] = _rel(theirs[name], getattr(ours, name))
    bad = {k: v for k, v in diffs.items() if not v <= SAMENESS_RTOL}
    if bad:
        raise CompiledPeerError(
            f"the compiled model differs from ours at {where} (relative, limit "
            f"{SAMENESS_RTOL:g}): {bad}; cost {cost!r} against ours {ours.cost!r}"
        )
    return cost_rel


# --- solving ---------------------------------------------------------------------------------
def solve_compiled(
    problems: list[tuple[HorizonProblem, Array]],
    tolerance: float,
    max_iterations: int,
    random_checks: int = 2,
) -> list[CompiledResult]:
    """Solve each ``(problem, U_init)`` with Crocoddyl's C++ ``SolverFDDP`` over the compiled
    models, from the rollout of ``U_init``, with ``th_stop = tolerance``, up to
    ``max_iterations``. Builds the environment and the driver on first use; raises
    :class:`CompiledPeerError` if that fails or if a compiled model does not match ours at the
    warm start or at ``random_checks`` perturbed trajectories per problem
    (:func:`check_trajectories`)."""
    if not problems:
        return []
    driver = ensure_driver()
    arrays: dict[str, ArrayLike] = {
        "meta/count": len(problems),
        "meta/tolerance": tolerance,
        "meta/max_iterations": max_iterations,
    }
    arrays.update(robot_arrays(problems[0][0]))
    checks: list[list[tuple[Array, Array]]] = []
    for i, (problem, U0) in enumerate(problems):
        if problem.model is not problems[0][0].model:
            raise CompiledPeerError("every problem of one call must come from the same OcpModel")
        U = np.asarray(U0, dtype=np.float64)
        checks.append(check_trajectories(problem, U, random_checks, seed=i))
        arrays.update(problem_arrays(problem, U, f"p{i}/", checks[-1]))
    with tempfile.TemporaryDirectory(prefix="croc_mpc_") as tmp:
        src, dst = Path(tmp) / "problems.bin", Path(tmp) / "results.bin"
        write_arrays(src, arrays)
        _run([str(driver), str(src), str(dst)], f"{DRIVER_NAME} on {len(problems)} problems")
        res = read_arrays(dst)
    out: list[CompiledResult] = []
    for i, (problem, _) in enumerate(problems):
        p = f"p{i}/"
        rel = []
        for c, (X, U) in enumerate(checks[i]):
            q = f"{p}check{c}/"
            theirs = {k[len(q) :]: v for k, v in res.items() if k.startswith(q)}
            where = f"problem {i}'s " + ("warm start" if c == 0 else f"perturbed trajectory {c}")
            rel.append(check_sameness(problem, X, U, theirs, where))
        wall, cpu, iters, converged, cost = (float(v) for v in res[p + "stats"])
        iterations = int(iters)
        out.append(
            CompiledResult(
                cost=cost,
                iterations=iterations,
                solve_ms=wall,
                iter_ms=wall / max(iterations, 1),
                converged=bool(converged),
                solve_cpu_ms=cpu,
                X=res[p + "X"],
                U=res[p + "U"],
                warm_cost_rel_diff=rel[0],
            )
        )
    return out


# --- measurement -----------------------------------------------------------------------------
def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else float("nan")


def measure(cycles: int, peer_cycles: int, python_peer: bool = True) -> dict[str, Any]:
    """The bench's deployed cycles, and on ``peer_cycles`` sampled ones: our SLQ to tolerance,
    the compiled Crocoddyl peer and (with ``python_peer``) the Python-model one, each cost
    judged by our cost function."""
    from agents.mpc import Mpc
    from bench.mpc import (
        BARRIER_TERMS,
        MAX_ITERATIONS,
        _our_cost,
        deployed_settings,
        run_cycles,
        sample_cycles,
        scenario,
        solve_ours,
    )
    from common.robot import load_robot

    robot = load_robot("dingo_gen3lite")
    settings = deployed_settings(robot)
    _, ref, obs = scenario(robot)
    timed = run_cycles(robot, settings, max(10, cycles))
    sampled = sample_cycles(timed, max(1, peer_cycles))
    model = Mpc(robot, settings).model
    problems = [(model.bind(c.t, c.q, ref, obs), c.warm_inputs) for c in sampled]
    ours = [solve_ours(p, settings, U0) for p, U0 in problems]
    build_start = time.perf_counter()
    ensure_driver()
    build_s = time.perf_counter() - build_start
    compiled = solve_compiled(problems, settings.tolerance, MAX_ITERATIONS)
    comp_cost = [_our_cost(p, r.U) for (p, _), r in zip(problems, compiled, strict=True)]
    out: dict[str, Any] = {
        "peer_cycles": len(problems),
        "peer_cycles_binding": {
            k: round(sum(k in c.binding for c in sampled) / len(sampled), 4) for k in BARRIER_TERMS
        },
        "build_s": round(build_s, 1),
        "ours_deployed_iter_cpu_ms_median": round(
            _median([c.cpu_ms / max(c.iterations, 1) for c in timed]), 4
        ),
        "ours_iter_cpu_ms_median": round(_median([o.iter_cpu_ms for o in ours]), 4),
        "ours_iter_ms_median": round(_median([o.iter_ms for o in ours]), 4),
        "ours_iterations_median": _median([float(o.iterations) for o in ours]),
        "ours_converged_fraction": sum(o.converged for o in ours) / len(ours),
        "crocoddyl_cpp_iter_cpu_ms_median": round(
            _median([r.solve_cpu_ms / max(r.iterations, 1) for r in compiled]), 4
        ),
        "crocoddyl_cpp_iter_ms_median": round(_median([r.iter_ms for r in compiled]), 4),
        "crocoddyl_cpp_solve_ms_median": round(_median([r.solve_ms for r in compiled]), 3),
        "crocoddyl_cpp_iterations_median": _median([float(r.iterations) for r in compiled]),
        "crocoddyl_cpp_converged_fraction": sum(r.converged for r in compiled) / len(compiled),
        "crocoddyl_cpp_warm_cost_rel_diff_max": max(r.warm_cost_rel_diff for r in compiled),
        "cost_rel_diff_vs_ours": _median(
            [abs(c - o.cost) / abs(o.cost) for c, o in zip(comp_cost, ours, strict=True)]
        ),
        "cost_rel_diff_vs_ours_max": max(
            abs(c - o.cost) / abs(o.cost) for c, o in zip(comp_cost, ours, strict=True)
        ),
    }
    if python_peer:
        from bench.mpc_crocoddyl import solve_fddp

        py = [solve_fddp(p, U0, settings.tolerance, MAX_ITERATIONS) for p, U0 in problems]
        py_cost = [_our_cost(p, r.U) for (p, _), r in zip(problems, py, strict=True)]
        rel = [abs(c - q) / abs(q) for c, q in zip(comp_cost, py_cost, strict=True)]
        out.update(
            {
                "crocoddyl_python_iter_cpu_ms_median": round(
                    _median([r.solve_cpu_ms / max(r.iterations, 1) for r in py]), 4
                ),
                "crocoddyl_python_iterations_median": _median([float(r.iterations) for r in py]),
                "iterations_equal_fraction": sum(
                    r.iterations == c.iterations for r, c in zip(py, compiled, strict=True)
                )
                / len(py),
                "cost_rel_diff_vs_crocoddyl_python": _median(rel),
                "cost_rel_diff_vs_crocoddyl_python_max": max(rel),
            }
        )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bench.mpc_crocoddyl_cpp",
        description="Compiled Crocoddyl peer against our SLQ on the bench's sampled MPC problems",
    )
    parser.add_argument("--cycles", type=int, default=400, help="deployed MPC cycles to run")
    parser.add_argument("--peer-cycles", type=int, default=20, help="cycles every solver solves")
    parser.add_argument(
        "--no-python-peer", action="store_true", help="skip the Python-model Crocoddyl peer"
    )
    args = parser.parse_args(argv)
    result = measure(args.cycles, args.peer_cycles, python_peer=not args.no_python_peer)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
