"""The Docker compose deployment end to end, on a real Docker engine: `deploy/compose_test.sh`
builds the base image (debootstrap), the wheelhouse and the image offline, starts the stack
(router, sim, coordinator, four agents), submits a carry from the CLI in a container, and tears
everything down. COMPOSE_TEST_STEP5=fleet in the environment swaps the carry for a check that
the whole fleet is up."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from common.process import ManagedProcess, comanip_command
from common.zenoh_config import free_tcp_port

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "deploy" / "compose_test.sh"
# The script's own cold run is well under 30 minutes; this only catches a hang.
TIMEOUT_S = 45 * 60
TEARDOWN_S = 180


def probe(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
    """The compose health checks' command: ``python -m comanip.router_cli health ...``."""
    argv = [sys.executable, "-m", "comanip.router_cli", "health", *args]
    return subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)


@pytest.mark.integration
def test_health_probe_sees_the_router_and_an_agent_token_on_loopback() -> None:
    """What every compose health check relies on, without Docker: the router answers, and an
    agent's liveliness token is present while the agent runs and gone once it stopped."""
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    flags = ["-e", ep, "--no-multicast-scouting"]
    missing = probe("--router", *flags, "--timeout-s", "0.5")
    assert missing.returncode == 2 and "cannot open" in missing.stdout, missing
    with ManagedProcess("router", comanip_command("router", "-l", ep, "--no-multicast-scouting")):
        up = probe("--router", *flags, "--timeout-s", "20")
        assert up.returncode == 0, up
        absent = probe("--robot", "d1", *flags, "--timeout-s", "1", "--json")
        assert (
            absent.returncode == 1
            and '"missing": ["comanip/default/robot/d1/alive"]' in absent.stdout
        )
        agent = ManagedProcess(
            "agent-d1", comanip_command("agent", "--robot", "d1", "-m", "client", *flags)
        )
        with agent:
            present = probe(
                "--robot",
                "d1",
                "--key",
                "comanip/default/robot/d1/alive",
                *flags,
                "--timeout-s",
                "60",
            )
            assert present.returncode == 0, (present, agent.output())
        assert agent.returncode in (0, 130), agent.output()
        gone = probe("--robot", "d1", *flags, "--timeout-s", "1")
        assert gone.returncode == 1, gone


@pytest.mark.slow
@pytest.mark.compose
# Past the test's own limit and the script's teardown: that limit fires first and tears down.
@pytest.mark.timeout(TIMEOUT_S + TEARDOWN_S + 120)
def test_compose_stack_builds_offline_and_runs(tmp_path: Path) -> None:
    log = tmp_path / "compose_test.log"
    with log.open("w") as out:
        proc = subprocess.Popen(
            ["bash", str(SCRIPT)],
            cwd=ROOT,
            env={**os.environ},
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
        rc: int | None = None
        try:
            rc = proc.wait(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pass
        finally:
            if proc.poll() is None:  # timed out, or the test was interrupted
                # SIGTERM: the script's trap tears the stack (and a dockerd it started) down.
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=TEARDOWN_S)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    text = log.read_text(errors="replace")
    tail = "\n".join(text.splitlines()[-80:])
    assert rc is not None, f"{SCRIPT.name} did not finish in {TIMEOUT_S} s; its last lines:\n{tail}"
    assert rc == 0, f"{SCRIPT.name} exited {rc}; its last lines:\n{tail}"
    assert "PASSED" in text, tail
