"""The Docker compose deployment end to end, on a real Docker engine: `deploy/compose_test.sh`
builds the base image (debootstrap), the wheelhouse and the image offline, starts the stack
(router, sim, coordinator, four agents), submits a carry from the CLI in a container, and tears
everything down. COMPOSE_TEST_STEP5=fleet in the environment swaps the carry for a check that
the whole fleet is up."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "deploy" / "compose_test.sh"
# The script's own cold run is well under 30 minutes; this only catches a hang.
TIMEOUT_S = 45 * 60
TEARDOWN_S = 180


@pytest.mark.slow
@pytest.mark.compose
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
        try:
            rc = proc.wait(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            # SIGTERM: the script's trap tears the stack (and a dockerd it started) down.
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=TEARDOWN_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            rc = None
    text = log.read_text(errors="replace")
    tail = "\n".join(text.splitlines()[-80:])
    assert rc is not None, f"{SCRIPT.name} did not finish in {TIMEOUT_S} s; its last lines:\n{tail}"
    assert rc == 0, f"{SCRIPT.name} exited {rc}; its last lines:\n{tail}"
    assert "PASSED" in text, tail
