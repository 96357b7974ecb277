"""``comanip view`` and ``comanip record`` in front of a running fleet (simulator, two agents,
coordinator as processes over Zenoh on loopback): a Foxglove-protocol WebSocket client sees the
robots move on /tf and /scene, calls the operator services, disconnects mid-stream; the MCAP
recording is read back with the ``mcap`` reader and its protobuf decoder."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from common.messages import Goal, GoalReply, RobotState, TaskOp, TaskReply, TaskRequest
from common.zenoh_config import free_tcp_port
from lab.foxglove_client import FoxgloveClient
from lab.loopback import Fleet
from sim.site_map import agent_world_args
from sim.world_config import BoxConfig, BoxPose, Pose2D, RobotConfig, WorldConfig
from tests.until import poll_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SCENE_HZ = 20.0
ROBOTS = ("d1", "d2", "d3")
CHANNELS = {
    "/tf": "foxglove.FrameTransforms",
    "/scene": "foxglove.SceneUpdate",
    "/events": "foxglove.Log",
    "/map": "foxglove.Grid",
    "/map/obstacles": "foxglove.SceneUpdate",
    "/truth": "",
    "/tasks": "",
    "/robots/d1/state": "",
    "/robots/d2/state": "",
    "/robots/d3/state": "",
}


def world() -> WorldConfig:
    return WorldConfig(
        name="view",
        robots=[
            RobotConfig(id="d1", variant="arm", start=Pose2D(x=-1.5, y=-0.8, yaw=0.0)),
            RobotConfig(id="d2", variant="arm", start=Pose2D(x=-1.5, y=0.8, yaw=0.0)),
            RobotConfig(id="d3", variant="sensors", start=Pose2D(x=0.0, y=1.5, yaw=0.0)),
        ],
        boxes=[
            BoxConfig(name="box1", size=(0.5, 0.35, 0.25), mass_kg=1.2, pose=BoxPose(x=1.5, y=-1.5))
        ],
    )


def tf_of(client: FoxgloveClient, frame: str) -> list[tuple[int, dict]]:
    out = []
    for ns, msg in client.received("/tf"):
        for t in msg.get("transforms", []):
            if t["child_frame_id"] == frame:
                out.append((ns, t))
    return out


def test_view_and_record_follow_the_fleet(tmp_path):
    wf = tmp_path / "world.yaml"
    wf.write_text(world().to_yaml())
    port = free_tcp_port()
    rec_file = tmp_path / "rec.mcap"
    with Fleet(tmp_path, observe=("robot/*/state",)) as f:
        f.start_sim(wf)
        for rid in ROBOTS:
            f.start_agent(rid)
        f.start("coordinator", "coordinator", "--db", str(tmp_path / "tasks.db"))
        # The site map the agents localize on, which the view shows.
        hz = ("--scene-hz", str(SCENE_HZ), *agent_world_args(world(), tmp_path / "site"))
        view = f.start("view", "view", "--port", str(port), *hz)
        f.wait_alive(
            {f.keys.robot_alive(r) for r in ROBOTS} | {f.keys.sim_alive, f.keys.coordinator_alive},
            timeout_s=90,
        )
        for rid in ROBOTS:
            f.wait_for(f.keys.robot_state(rid), lambda m: m.mode != "fault", 30)
        recorder = f.start("record", "record", "--out", str(rec_file), *hz)
        f.wait_alive({f.keys.view_alive("record")}, timeout_s=30)  # recording from here
        rec_started = time.monotonic()
        url = f"ws://127.0.0.1:{port}"
        assert poll_until(lambda: "comanip view: serving" in view.output(), 30)

        # A client that goes away mid-stream costs the view nothing.
        with FoxgloveClient(url) as early:
            early.subscribe("/tf", "/scene")
            early.wait(lambda: len(early.received("/tf")) >= 3, 20, "three /tf messages")

        # Garbage on the keys it reads is counted, logged and dropped; the view goes on.
        for key in (f.keys.robot_state("d4"), f.keys.robot_detections("d9"), f.keys.sim_truth):
            f.put(key, b"\x93not msgpack")
        assert poll_until(lambda: "dropped message on" in view.output(), 10)

        with FoxgloveClient(url) as c:
            assert {"time", "services"} <= set(c.server_info["capabilities"])
            c.wait(lambda: "/robots/d3/state" in c.topics(), 20, "d3's series channel")
            c.subscribe("/tf", "/scene", "/robots/d3/state", "/tasks", "/events")
            c.wait(lambda: len(tf_of(c, "d3/base_link")) >= 2, 20, "d3 on /tf")
            start = tf_of(c, "d3/base_link")[-1][1]["translation"]
            # The robot is driven 1 m along x; the view shows it going there.
            st = f.latest(f.keys.robot_state("d3"))
            assert isinstance(st, RobotState)
            target = np.array([st.q[0] + 1.0, st.q[1], 0.0])
            reply = f.query(
                f.keys.robot_goal("d3"),
                Goal(goal_id="view1", kind="base", base_pose=target, stamp=st.stamp),
                GoalReply,
            )
            assert isinstance(reply, GoalReply) and reply.accepted, reply
            f.wait_for(
                f.keys.robot_state("d3"), lambda m: m.goal_id == "view1" and m.goal_reached, 60
            )

            def arrived() -> bool:
                got = tf_of(c, "d3/base_link")
                return bool(got) and got[-1][1]["translation"]["x"] > start["x"] + 0.9

            assert poll_until(arrived, 10)
            # The estimate and the simulator's truth agree within the localization's error.
            est = tf_of(c, "d3/base_link")[-1][1]["translation"]
            true = tf_of(c, "d3/base_link_true")[-1][1]["translation"]
            assert math.hypot(est["x"] - true["x"], est["y"] - true["y"]) < 0.05
            # d1's tool is under its base, where its arm puts it (about half a metre up).
            tool = tf_of(c, "d1/tool")[-1][1]
            assert tool["parent_frame_id"] == "d1/base_link"
            assert 0.2 < tool["translation"].get("z", 0.0) < 1.2
            scenes = c.received("/scene")
            ids = {e["id"] for _, m in scenes[-3:] for e in m.get("entities", [])}
            assert {"robot/d1", "robot/d3", "plan/d3", "truth/box1"} <= ids, ids
            # Log times follow the sim clock the view broadcasts.
            assert c.time_ns is not None and c.time_ns > 0
            series = c.received("/robots/d3/state")
            assert series and series[-1][1]["x"] == pytest.approx(est["x"], abs=0.05)

            # Operator actions: a bad carry is refused naming the field, a good one becomes a
            # task the coordinator reports, and cancel ends it.
            ok, why = c.call("carry", {"object": "box1", "x": 1.0, "y": "far", "yaw": 0.0})
            assert not ok and "'y'" in why, why
            ok, body = c.call("carry", {"object": "box1", "x": 0.5, "y": 0.5, "yaw": 0.0})
            assert ok and body["ok"], body
            tid = body["task_id"]
            listed = f.query(f.keys.coordinator_tasks, TaskRequest(op=TaskOp.LIST), TaskReply)
            assert isinstance(listed, TaskReply) and tid in {t.task_id for t in listed.tasks}
            ok, body = c.call("cancel", {"task_id": tid})
            assert ok and body["ok"], body
            c.wait(
                lambda: any(
                    t["task_id"] == tid and t["status"] == "cancelled"
                    for _, m in c.received("/tasks")
                    for t in m["tasks"]
                ),
                20,
                "the cancelled task on /tasks",
            )
            assert any(tid == m.get("name") for _, m in c.received("/events"))
        assert view.alive() and recorder.alive()
        recorder.stop(timeout_s=10.0)
        wall = time.monotonic() - rec_started
        assert recorder.returncode == 0, recorder.output()[-2000:]

    with rec_file.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert set(CHANNELS) <= set(topics), sorted(topics)
        for topic, schema in CHANNELS.items():
            if schema:
                assert summary.schemas[topics[topic].schema_id].name == schema
        counts = {
            summary.channels[cid].topic: n
            for cid, n in summary.statistics.channel_message_counts.items()
        }
        # One scene per tick while the fleet publishes: the recording's length in messages.
        assert 0.5 * SCENE_HZ * wall <= counts["/tf"] <= 1.1 * SCENE_HZ * wall, (counts, wall)
        assert counts["/scene"] == counts["/tf"]
        xs = []
        for _schema, _channel, _message, proto in reader.iter_decoded_messages(topics=["/tf"]):
            for t in proto.transforms:
                if t.child_frame_id == "d3/base_link":
                    xs.append(t.translation.x)
        assert max(xs) - min(xs) > 0.9  # the drive is in the recording


def test_bad_arguments_are_refused_naming_them(tmp_path):
    existing = tmp_path / "old.mcap"
    existing.write_bytes(b"keep me")
    port = free_tcp_port()
    z = ["--no-multicast-scouting"]
    cases = [
        (["record", "--out", str(existing), *z], f"{existing} exists"),
        (["record", "--out", str(tmp_path / "a.mcap"), "--scene-hz", "0", *z], "--scene-hz 0"),
        (["view", "--port", "70000", *z], "--port 70000"),
        (["view", "--name", "bad/name", *z], "view name"),
    ]
    for argv, named in cases:
        p = subprocess.run(
            [sys.executable, "-m", "comanip", *argv], capture_output=True, text=True, timeout=60
        )
        assert p.returncode == 2 and named in p.stderr, (argv, p.returncode, p.stderr[-500:])
    assert existing.read_bytes() == b"keep me"
    # A port another process holds: the view says which and stops.
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        p = subprocess.run(
            [sys.executable, "-m", "comanip", "view", "--port", str(port), *z],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert p.returncode == 2 and f"cannot serve on 127.0.0.1:{port}" in p.stderr, p.stderr[-500:]
