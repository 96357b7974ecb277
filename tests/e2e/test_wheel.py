"""The comanip wheel installed outside the checkout: built with ``pip wheel`` from a copy of the
source tree, installed with its dependencies into a fresh venv, and run from an empty directory
with a clean environment, so nothing can come from the checkout (the project's own venv holds
an editable install, which would hide a module or a data file the wheel lacks)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from common.zenoh_config import free_tcp_port

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("agents", "bench", "comanip", "common", "coordinator", "lab", "sim")
# What a build of the working tree must not pick up: VCS, venvs, build leftovers, caches, runs.
NOT_SOURCE = shutil.ignore_patterns(
    ".git",
    ".venv",
    "venv",
    "build",
    "dist",
    "*.egg-info",
    "__pycache__",
    ".*_cache",
    ".hypothesis",
    ".cache",
    "runs",
    "wheelhouse",
    "*.db",
    "*.db-*",
    "MUJOCO_LOG.TXT",
)


@dataclass(frozen=True)
class Installed:
    venv: Path
    cwd: Path  # an empty directory
    env: dict[str, str]

    def run(self, *argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            list(argv),
            cwd=self.cwd,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )

    def comanip(self, *args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
        return self.run(str(self.venv / "bin" / "comanip"), *args, timeout_s=timeout_s)


def _check(p: subprocess.CompletedProcess[str], what: str) -> None:
    assert p.returncode == 0, (
        f"{what} failed (exit {p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    )


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Installed]:
    tmp = tmp_path_factory.mktemp("wheel")
    src, wheels, venv, empty = tmp / "src", tmp / "wheels", tmp / "venv", tmp / "empty"
    # A copy, so the build leaves nothing in the checkout and no stale build/ gets into it.
    shutil.copytree(ROOT, src, ignore=NOT_SOURCE, symlinks=True)
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--wheel-dir", str(wheels), str(src)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    _check(build, "pip wheel")
    (wheel,) = wheels.glob("comanip-*.whl")
    _check(
        subprocess.run(
            [sys.executable, "-m", "venv", str(venv)], capture_output=True, text=True, timeout=120
        ),
        "python -m venv",
    )
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV")
    }
    env |= {
        "PATH": f"{venv / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}",
        "VIRTUAL_ENV": str(venv),
        "PYTHONNOUSERSITE": "1",
        "MUJOCO_GL": "osmesa",
    }
    install = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", str(wheel)],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    _check(install, "pip install of the wheel")
    empty.mkdir()
    yield Installed(venv=venv, cwd=empty, env=env)
    # The venv holds a second copy of every dependency (gigabytes): gone once the module ends.
    shutil.rmtree(tmp, ignore_errors=True)


def test_every_package_and_data_file_comes_from_the_new_venv(installed: Installed) -> None:
    probe = (
        "import importlib, json\n"
        "from agents.cli import DEFAULT_FLEET_FILE\n"
        "from agents.settings import load_fleet\n"
        "from sim.world_config import WORLDS_DIR, available_worlds\n"
        f"mods = {{n: importlib.import_module(n).__file__ for n in {PACKAGES!r}}}\n"
        "print(json.dumps({'modules': mods, 'worlds_dir': str(WORLDS_DIR),\n"
        "    'worlds': available_worlds(), 'fleet_file': str(DEFAULT_FLEET_FILE),\n"
        "    'robots': sorted(load_fleet(DEFAULT_FLEET_FILE).robots)}))\n"
    )
    p = installed.run(str(installed.venv / "bin" / "python"), "-c", probe)
    _check(p, "importing the installed packages")
    found = json.loads(p.stdout)
    site = installed.venv.resolve()
    for path in [*found["modules"].values(), found["worlds_dir"], found["fleet_file"]]:
        resolved = Path(path).resolve()
        assert resolved.is_relative_to(site), f"{path} is not in the new venv {site}"
        assert not resolved.is_relative_to(ROOT), f"{path} comes from the checkout"
    assert {"thesis.yaml", "grasp.yaml"} <= set(found["worlds"]), found["worlds"]
    assert found["robots"] == ["d1", "d2", "d3", "d4"]


def test_model_json(installed: Installed) -> None:
    p = installed.comanip("model", "--json")
    _check(p, "comanip model --json")
    summary = json.loads(p.stdout)
    assert summary["name"] == "dingo_gen3lite" and summary["nq"] == 9, summary


def test_sim_runs_the_packaged_thesis_world_alone_on_loopback(installed: Installed) -> None:
    # A peer listening on loopback only, with multicast scouting off: no traffic leaves the host.
    p = installed.comanip(
        "sim",
        "--world",
        "thesis",
        "--duration",
        "2",
        "-m",
        "peer",
        "-l",
        f"tcp/127.0.0.1:{free_tcp_port()}",
        "--no-multicast-scouting",
        timeout_s=300.0,
    )
    _check(p, "comanip sim --world thesis --duration 2")
    assert "thesis" in p.stderr, p.stderr[-2000:]


def test_demo_help(installed: Installed) -> None:
    p = installed.comanip("demo", "--help")
    _check(p, "comanip demo --help")
    assert p.stdout.startswith("usage: comanip demo"), p.stdout[:500]
