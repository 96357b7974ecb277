"""What holds a task, as the coordinator reports it when the cause changes under a hold."""

from __future__ import annotations

import numpy as np

from coordinator.phases import Observations, RobotObservation
from coordinator.supervisor import hold_cause


def _obs(lost=frozenset(), **modes):
    robots = {
        r: RobotObservation(
            r, 1.0, np.eye(4), mode=m, fault_reason="late driver state" if m == "fault" else ""
        )
        for r, m in modes.items()
    }
    return Observations(now=1.0, robots=robots, lost=frozenset(lost))


def test_a_fault_then_a_loss_are_told_apart():
    assert (
        hold_cause(("d1", "d2"), _obs(d1="fault", d2="holding"))
        == "robot d1 in fault: late driver state"
    )
    assert hold_cause(("d1", "d2"), _obs({"d1"}, d1="fault", d2="holding")) == "robot d1 lost"
    # Out of view counts as lost; robots of other tasks are not looked at.
    assert (
        hold_cause(("d1", "d2"), _obs(d2="fault", d3="fault"))
        == "robot d1 lost; robot d2 in fault: late driver state"
    )


def test_all_well_is_no_cause():
    assert hold_cause(("d1", "d2"), _obs(d1="moving", d2="holding")) == ""
