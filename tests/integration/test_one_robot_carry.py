"""A small, light object carried by one robot, as real processes: a simulator, one arm agent and
a coordinator on a loopback router (multicast off). The task leaves the team to the coordinator
(``strategy auto``): it gives the object to one robot, which pinches it with its two fingers,
lifts it, carries it to its goal and sets it down, by friction alone (ground truth).

Lidar perception does not resolve an object a few centimetres wide (its columns are 1 degree
apart): the coordinator takes the objects from the simulator's truth (``--oracle``), so this
tests the team choice and the carry, not the perception."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from common.messages import TaskEvent, TaskReply, TaskRequest, TaskSpec, Truth
from lab.loopback import Fleet
from sim.world_config import WORLDS_DIR
from tests.until import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SIZE = (0.08, 0.02, 0.18)
START = (0.0, 0.0, 0.3)
GOAL = (0.7, 0.9, 1.2)


def _world(tmp: Path) -> Path:
    base = yaml.safe_load((WORLDS_DIR / "thesis.yaml").read_text())
    base["name"] = "one-robot"
    base["robots"] = [
        {"id": "d1", "variant": "arm", "start": {"x": -1.2, "y": -0.5, "yaw": 0.4}},
    ]
    base["boxes"] = [
        {
            "name": "part1",
            "size": list(SIZE),
            "mass_kg": 0.3,
            "pose": dict(zip(("x", "y", "yaw"), START, strict=True)),
            "friction": 0.5,
        }
    ]
    wf = tmp / "world.yaml"
    wf.write_text(yaml.safe_dump(base, sort_keys=False))
    return wf


@pytest.mark.timeout(900)
def test_one_robot_pinches_a_small_object_and_carries_it_to_its_goal(tmp_path: Path) -> None:
    with Fleet(tmp_path, observe=("task/*/events", "sim/truth")) as f:
        f.start_sim(_world(tmp_path), rate="0.5")
        f.start_agent("d1")
        assert f._map_args is not None
        f.start(
            "coordinator", "coordinator", "--oracle", "--db", str(tmp_path / "t.db"), *f._map_args
        )
        f.wait_alive({f.keys.robot_alive("d1"), f.keys.sim_alive, f.keys.coordinator_alive}, 120)

        def sees_d1() -> bool:
            reply = f.query(f.keys.coordinator_tasks, TaskRequest(op="fleet"), TaskReply)
            assert isinstance(reply, TaskReply)
            return any(
                e.robot_id == "d1" and e.alive and e.variant == "arm" and e.mode != "fault"
                for e in reply.fleet
            )

        wait_until(sees_d1, 90, "the coordinator to see d1", poll_s=0.2)
        spec = TaskSpec(object_id="part1", goal=np.array(GOAL))
        reply = f.query(f.keys.coordinator_tasks, TaskRequest(op="submit", task=spec), TaskReply)
        assert isinstance(reply, TaskReply) and reply.ok, reply
        tid = reply.tasks[0].task_id

        def events() -> list[TaskEvent]:
            with f.cond:
                return [
                    m
                    for _, m in f.samples.get(f.keys.task_events(tid), [])
                    if isinstance(m, TaskEvent)
                ]

        def ended() -> TaskEvent | None:
            return next((e for e in events() if e.kind in ("done", "failed")), None)

        wait_until(
            ended,
            600,
            "the carry to end",
            poll_s=1.0,
            show=lambda: [(e.kind, e.detail[:100]) for e in events()][-4:],
        )
        end = ended()
        with f.cond:
            truths = [m for _, m in f.samples.get(f.keys.sim_truth, []) if isinstance(m, Truth)]
        # The object's and d1's truth every half second, for a failure's post-mortem.
        (tmp_path / "truth.txt").write_text(
            "\n".join(
                f"{t.stamp:.2f} {np.round(t.objects[0].pose[:3], 3).tolist()} "
                f"{t.objects[0].contact_forces_n} {np.round(t.robots['d1'], 3).tolist()}"
                for t in truths[::5]
            )
        )
        assert end is not None and end.kind == "done", [(e.kind, e.detail) for e in events()]
        info = f.query(f.keys.coordinator_tasks, TaskRequest(op="show", task_id=tid), TaskReply)
        assert isinstance(info, TaskReply)
        assert info.tasks[0].robots == ["d1"] and info.tasks[0].spec.strategy == "pinch"
        assert truths
        z = [float(t.objects[0].pose[2]) for t in truths]
        # Lifted clear of the floor, then set down on it at the goal.
        assert max(z) > SIZE[2] / 2 + 0.05, max(z)
        final = truths[-1].objects[0].pose
        assert final[2] == pytest.approx(SIZE[2] / 2, abs=0.01)
        err = float(np.hypot(final[0] - GOAL[0], final[1] - GOAL[1]))
        assert err < 0.05, (final, err)
        # Held by d1's pads alone while off the floor.
        up = [t for t in truths if t.objects[0].pose[2] > SIZE[2] / 2 + 0.03]
        assert up and all(set(t.objects[0].contact_forces_n) == {"d1"} for t in up), {
            tuple(t.objects[0].contact_forces_n) for t in up
        }
