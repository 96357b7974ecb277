from __future__ import annotations

import pytest

from common.errors import InvalidInputError
from common.keys import Keys


def test_key_space():
    k = Keys("lab")
    assert k.robot_state("d1") == "comanip/lab/robot/d1/state"
    assert k.sim_cmd("d2") == "comanip/lab/sim/robot/d2/cmd"
    assert k.all_robots("alive") == "comanip/lab/robot/*/alive"
    assert k.task_events("t-1") == "comanip/lab/task/t-1/events"
    assert k.robot_id_of("comanip/lab/robot/d3/plan") == "d3"
    assert k.robot_id_of("comanip/lab/sim/robot/d4/scan") == "d4"


@pytest.mark.parametrize("bad", ["", "d/1", "*", "**", "d 1", "x" * 65])
def test_bad_ids(bad):
    with pytest.raises(InvalidInputError, match="not valid"):
        Keys().robot_plan(bad)
