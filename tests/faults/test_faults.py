"""Fault tolerance across hosts: the simulator, the coordinator, each agent and an observer in
network namespaces of their own on a private bridge (created and removed by the test), Zenoh
peers with multicast scouting among them and a 1 s lease, real processes started with the
``comanip`` CLIs. Each test injects one fault when the task reaches a phase and checks what must
hold: the cut-off robot stops within 0.25 s, the coordinator notices a lost robot within 2 s and
holds its partner, the robot rejoins and the task resumes or is re-planned, no task is lost from
the store, no process crashes.

The in-CI matrix uses ground-truth perception and the two arm robots (d1, d2) to keep it short;
``comanip bench faults`` runs the full matrix with the four-robot fleet and fused perception.
"""

from __future__ import annotations

import subprocess

import pytest

from lab.faults import FaultLab, FaultResult, inject
from lab.netns import NetLab, list_namespaces, remove_stale_labs

# The timeout is above the sum of a fault's own bounded waits (the lab up, the phase reached:
# 240 s at most, then rejoin and outcome), so that a slow run fails with their diagnosis.
pytestmark = [
    pytest.mark.integration,
    pytest.mark.slow,
    pytest.mark.faults,
    pytest.mark.timeout(600),
]

STOP_S = 0.25
DETECT_S = 2.0


@pytest.fixture
def lab(tmp_path):
    with FaultLab(tmp_path, robots=("d1", "d2"), oracle=True) as lab:
        yield lab
    assert not lab.net.namespaces(), "namespaces left behind"
    assert not lab.unclean, f"processes that did not exit cleanly on SIGINT: {lab.unclean}"


ZENOH_EVENTS = (
    "Using ZID",
    "New transport opened",
    "New transport link",
    "Closing transport",
    "expired after",
)


def why(lab: FaultLab, res: FaultResult) -> str:
    """The whole result, the coordinator's last word on the robots and the task, and what
    Zenoh did to the sessions of the coordinator and the robot at fault: a failure in a
    fresh-clone CI run leaves nothing else behind."""
    out = [str(res)]
    for name in ("coord", res.robot):
        log = lab.workdir / f"{name}.log"
        lines = log.read_text(errors="replace").splitlines() if log.exists() else []
        if name == "coord":
            said = [ln for ln in lines if " INFO " in ln or " WARNING " in ln or " ERROR " in ln]
            out += ["the coordinator's log, its last 25 lines of INFO or worse:", *said[-25:]]
        zenoh = [ln[:220] for ln in lines if any(e in ln for e in ZENOH_EVENTS)]
        out += [f"{name}'s Zenoh sessions, the last 16 events:", *zenoh[-16:]]
    return "\n".join(out)


def assert_safe(lab: FaultLab, res: FaultResult, stop: bool = True, detect: bool = True) -> None:
    assert res.injected, why(lab, res)
    if stop:
        assert res.stop_latency_s is not None and res.stop_latency_s <= STOP_S, why(lab, res)
    if detect:
        assert res.detect_latency_s is not None and res.detect_latency_s <= DETECT_S, why(lab, res)
        # The partner got its hold goal from the coordinator (right after the hold).
        assert res.partner_hold_s is not None and res.partner_hold_s <= DETECT_S + 0.5, why(
            lab, res
        )
    assert res.recovered, why(lab, res)
    assert not res.crashed and not lab.crashes, lab.crashes
    assert lab.tasks_lost() == 0, (lab.submitted, lab.stored_tasks())


def test_the_lab_is_private_and_removed_even_on_failure(tmp_path):
    stale = "cmf999999x0-dead"  # a lab of a process that no longer exists
    subprocess.run(["ip", "netns", "add", stale], check=True)
    assert stale in remove_stale_labs() and stale not in list_namespaces()
    with pytest.raises(RuntimeError), NetLab() as net:
        a, b = net.add_host("a"), net.add_host("b")
        addrs = subprocess.run(
            a.exec_argv(["ip", "-4", "-o", "addr"]), capture_output=True, text=True, check=True
        ).stdout
        assert f"{a.ip}/24" in addrs and a.ip.startswith("10.77.0.")
        routes = subprocess.run(
            a.exec_argv(["ip", "route"]), capture_output=True, text=True, check=True
        ).stdout
        assert "default" not in routes, routes  # nothing can leave the lab
        ping = [
            *b.exec_argv(
                ["python3", "-c", f"import socket; socket.create_connection(('{a.ip}', 9), 1)"]
            )
        ]
        net.link_down("b")
        down = subprocess.run(ping, capture_output=True, text=True)
        assert "unreachable" in down.stderr, down.stderr
        names = net.namespaces()
        assert len(names) == 3
        raise RuntimeError("a test failing inside the lab")
    assert not set(names) & set(list_namespaces())


def test_partition_3s_during_approach(lab):
    assert_safe(lab, inject(lab, "partition-3s", "approach", "d1"))


def test_partition_15s_during_approach(lab):
    res = inject(lab, "partition-15s", "approach", "d2")
    assert_safe(lab, res)
    assert res.outcome == "resumed", why(lab, res)


def test_agent_killed_and_restarted_during_approach(lab):
    assert_safe(lab, inject(lab, "kill-agent", "approach", "d1"))


def test_coordinator_killed_and_restarted_during_approach(lab):
    res = inject(lab, "restart-coordinator", "approach")
    assert_safe(lab, res, stop=False, detect=False)
    # The restarted coordinator read the task back from SQLite and carries on with it.
    assert lab.stored_tasks()[res.task_id] in ("active", "done"), lab.stored_tasks()


def test_simulator_killed_and_restarted_during_approach(lab):
    res = inject(lab, "restart-sim", "approach")
    # Every agent's watchdog reports the lost driver (0.2 s, plus the observer's receipt).
    assert res.watchdog_s is not None and res.watchdog_s <= STOP_S + 0.25, why(lab, res)
    assert_safe(lab, res, stop=False, detect=False)


def test_lossy_delayed_link_during_approach(lab):
    res = inject(lab, "netem", "approach", "d1")
    # The task goes on, or stops safely with a reason (and then picks up again).
    assert_safe(lab, res, stop=False, detect=False)


def test_partition_with_the_box_in_hand(lab):
    res = inject(lab, "partition-3s", "held", "d1", phase_timeout_s=180.0)
    assert res.phase_at_injection in ("grasp", "lift", "carry", "place"), why(lab, res)
    assert_safe(lab, res)
