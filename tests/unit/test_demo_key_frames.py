"""A report's key frames: the run replayed from its recording in the simulator's model of the
run's world, rendered offscreen after the run (real MuJoCo; ``make test`` sets
``MUJOCO_GL=osmesa``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from comanip.demo import Recorder
from comanip.report import render_key_frames
from comanip.scenario import OBJECT_ID, Scenario, world_for
from sim.world import RenderUnavailableError, SimWorld
from sim.world_config import load_world


def _recording(world_file: Path) -> Recorder:
    """Two instants of a run: the robots at their starts and the box on the floor, then d1
    driven 1 m on and the box lifted 10 cm."""
    w = SimWorld(load_world(world_file))
    rec = Recorder()
    for rid in w.robot_ids:
        q0 = w.q(rid).tolist()
        q1 = list(q0)
        if rid == "d1":
            q1[0] += 1.0
        rec.states[rid] = [(0.0, q0, "idle"), (20.0, q1, "moving")]
    p0 = w.box_pose(OBJECT_ID).tolist()
    p1 = list(p0)
    p1[2] += 0.10
    rec.box = [(0.0, p0), (20.0, p1)]
    rec.events = [
        {"t": 0.5, "kind": "phase", "phase": "approach"},
        {"t": 20.0, "kind": "phase", "phase": "carry"},
        {"t": 20.5, "kind": "phase", "phase": "carry"},
    ]
    return rec


def test_key_frames_replay_the_recording_at_each_key_phase_and_the_end(tmp_path) -> None:
    (tmp_path / "world.yaml").write_text(world_for(Scenario()).to_yaml())
    rec = _recording(tmp_path / "world.yaml")
    try:
        frames = render_key_frames(tmp_path, rec, width=160, height=120)
    except RenderUnavailableError as exc:
        pytest.fail(f"offscreen rendering is part of the report: {exc}")
    assert [f.name for f in frames] == [
        "frame_00_approach.png",
        "frame_01_carry.png",
        "frame_02_end.png",
    ]
    from PIL import Image

    imgs = [np.asarray(Image.open(f).convert("RGB"), dtype=int) for f in frames]
    assert all(i.shape == (120, 160, 3) and i.max() > 0 for i in imgs)
    # The scene moved between the approach and the carry (d1 1 m on, the box lifted); the
    # carry and the end are the same instant of the recording.
    assert np.abs(imgs[1] - imgs[0]).mean() > 0.5
    assert np.array_equal(imgs[1], imgs[2])
