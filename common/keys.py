"""Every Zenoh key comanip uses, built in one place (see ARCHITECTURE.md, "Key space").

comanip/<fleet>/robot/<id>/{alive,state,plan,cmd,bid,goal,detections}
comanip/<fleet>/sim/clock
comanip/<fleet>/sim/robot/<id>/{joint_state,cmd,scan,snapshot}
comanip/<fleet>/coordinator/{alive,tasks}
comanip/<fleet>/task/<task_id>/events
comanip/<fleet>/view/<name>/alive, comanip/<fleet>/ros2/<name>/alive
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from common.errors import InvalidInputError

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]{0,63}$")
DEFAULT_FLEET = "default"


def check_name(value: str, what: str = "robot id") -> str:
    """A key chunk: letters, digits, ``_`` and ``-``, 1-64 characters, no wildcards."""
    if not isinstance(value, str) or not _NAME.match(value):
        raise InvalidInputError(
            f"{what} {value!r} is not valid: use 1-64 letters, digits, '_' or '-', starting with a "
            "letter or digit"
        )
    return value


@dataclass(frozen=True)
class Keys:
    """Key builder for one fleet."""

    fleet: str = DEFAULT_FLEET

    def __post_init__(self) -> None:
        check_name(self.fleet, "fleet name")

    @property
    def root(self) -> str:
        return f"comanip/{self.fleet}"

    # --- agents -----------------------------------------------------------------------------
    def robot(self, robot_id: str, leaf: str) -> str:
        return f"{self.root}/robot/{check_name(robot_id)}/{leaf}"

    def robot_alive(self, robot_id: str) -> str:
        return self.robot(robot_id, "alive")

    def robot_state(self, robot_id: str) -> str:
        return self.robot(robot_id, "state")

    def robot_plan(self, robot_id: str) -> str:
        return self.robot(robot_id, "plan")

    def robot_cmd(self, robot_id: str) -> str:
        return self.robot(robot_id, "cmd")

    def robot_bid(self, robot_id: str) -> str:
        return self.robot(robot_id, "bid")

    def robot_goal(self, robot_id: str) -> str:
        return self.robot(robot_id, "goal")

    def robot_detections(self, robot_id: str) -> str:
        return self.robot(robot_id, "detections")

    def all_robots(self, leaf: str) -> str:
        """Wildcard over every robot, e.g. ``all_robots("alive")``."""
        return f"{self.root}/robot/*/{leaf}"

    # --- simulator (the driver-level interface) ---------------------------------------------
    @property
    def sim_clock(self) -> str:
        return f"{self.root}/sim/clock"

    @property
    def sim_alive(self) -> str:
        return f"{self.root}/sim/alive"

    @property
    def sim_snapshot(self) -> str:
        return f"{self.root}/sim/snapshot"

    @property
    def sim_truth(self) -> str:
        """Ground truth of the objects, for ``--oracle`` and for reports; never used silently."""
        return f"{self.root}/sim/truth"

    def sim_robot(self, robot_id: str, leaf: str) -> str:
        return f"{self.root}/sim/robot/{check_name(robot_id)}/{leaf}"

    def sim_joint_state(self, robot_id: str) -> str:
        return self.sim_robot(robot_id, "joint_state")

    def sim_cmd(self, robot_id: str) -> str:
        return self.sim_robot(robot_id, "cmd")

    def sim_scan(self, robot_id: str) -> str:
        return self.sim_robot(robot_id, "scan")

    # --- coordinator ------------------------------------------------------------------------
    @property
    def coordinator_alive(self) -> str:
        return f"{self.root}/coordinator/alive"

    @property
    def coordinator_tasks(self) -> str:
        return f"{self.root}/coordinator/tasks"

    def task_events(self, task_id: str) -> str:
        return f"{self.root}/task/{check_name(task_id, 'task id')}/events"

    @property
    def all_task_events(self) -> str:
        return f"{self.root}/task/*/events"

    # --- views and recorders -----------------------------------------------------------------
    def view_alive(self, name: str) -> str:
        """Liveliness token of a ``comanip view`` or ``comanip record`` process."""
        return f"{self.root}/view/{check_name(name, 'view name')}/alive"

    def ros2_bridge_alive(self, name: str) -> str:
        """Liveliness token of a ``comanip ros2-bridge`` process (its ROS 2 graph is in
        rmw_zenoh's own key space, outside this fleet's)."""
        return f"{self.root}/ros2/{check_name(name, 'bridge name')}/alive"

    # --- parsing ----------------------------------------------------------------------------
    def robot_id_of(self, key: str) -> str:
        """The robot id in a ``.../robot/<id>/...`` key of this fleet."""
        prefix = f"{self.root}/robot/"
        sim_prefix = f"{self.root}/sim/robot/"
        for p in (prefix, sim_prefix):
            if key.startswith(p):
                rid = key[len(p) :].split("/", 1)[0]
                return check_name(rid)
        raise InvalidInputError(f"key {key!r} is not a robot key of fleet {self.fleet!r}")
