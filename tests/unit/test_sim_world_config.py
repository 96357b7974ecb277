"""World config: YAML and Python construction, and clear errors for bad worlds."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.errors import ComanipError, UnknownNameError
from sim.world_config import (
    WORLDS_DIR,
    BoxConfig,
    Pose2D,
    RobotConfig,
    WorldConfig,
    WorldConfigError,
    load_world,
)


def test_thesis_world_is_the_thesis_fleet() -> None:
    w = load_world(WORLDS_DIR / "thesis.yaml")
    assert [(r.id, r.variant) for r in w.robots] == [
        ("d1", "arm"),
        ("d2", "arm"),
        ("d3", "sensors"),
        ("d4", "sensors"),
    ]
    assert all(r.lidar.enabled and r.lidar.beams == 16 and r.lidar.columns == 360 for r in w.robots)
    box = w.box("box1")
    assert box.size == (0.5, 0.35, 0.25) and box.mass_kg == 1.2 and box.centre_z == 0.125
    assert w.arena.walls and w.arena.size_m == (6.0, 6.0)
    assert w.timestep_s == 0.002 and w.command_timeout_s == 0.25
    assert load_world("thesis") == w  # a bare name is looked up in the packaged worlds


def test_world_built_in_python_round_trips_through_yaml(tmp_path: Path) -> None:
    w = WorldConfig(
        name="random",
        robots=[
            RobotConfig(id="d1", start=Pose2D(x=-1.0, yaw=0.3)),
            RobotConfig(id="d3", variant="sensors", base="differential"),
        ],
        boxes=[BoxConfig(name="b", size=(0.62, 0.41, 0.33), mass_kg=1.7)],
        seed=4,
    )
    path = tmp_path / "w.yaml"
    path.write_text(w.to_yaml())
    assert load_world(path) == w
    assert w.robot("d3").model_name == "dingo_sensors_diff"


@pytest.mark.parametrize(
    ("yaml_text", "expected"),
    [
        ("robots: [{id: d1, variant: wheels}]", "variant"),
        ("robots: [{id: d1}, {id: d1}]", "used twice"),
        ("robots: [{id: d1, start: {x: 9.0}}]", "outside the arena"),
        ("robots: [{id: d1}]\nboxes: [{name: b, size: [0.5, 0.3, 0.2], mass_kg: -1}]", "mass_kg"),
        ("robots: [{id: d1}]\nboxes: [{name: b, size: [0.5, 0.3], mass_kg: 1}]", "size"),
        ("robots: []", "robots"),
        ("robots: [{id: d1}]\ntimestep_s: 0.5", "timestep_s 0.5"),
        ("- just a list", "mapping"),
        ("robots: [{id: d1, lidar: {vertical_fov_deg: [20, -20]}}]", "vertical_fov_deg"),
        (
            "robots: [{id: d1}]\nobstacles: [{name: p, shape: cylinder, size: [0.3, 0.4, 1]}]",
            "[diameter, diameter, height]",
        ),
        ("robots: [{id: d1}]\nobstacles: [{name: p, shape: cone, size: [1, 1, 1]}]", "shape"),
        (
            "robots: [{id: d1}]\nobstacles: [{name: p, size: [1, 1, 1], pose: {x: 0.9}}]",
            "within 0.432 m of obstacle 'p'",
        ),
        (
            "robots: [{id: d1, start: {x: -2}}]\n"
            "obstacles: [{name: p, shape: cylinder, size: [1, 1, 1], pose: {x: -1.1}}]",
            "within 0.432 m of obstacle 'p'",
        ),
        (
            "robots: [{id: d1, start: {x: -2}}]\n"
            "boxes: [{name: b, size: [0.5, 0.3, 0.2], mass_kg: 1, pose: {x: 1.05, y: 0.3}}]\n"
            "obstacles: [{name: p, size: [1, 0.2, 1], pose: {x: 1, y: 0.5, yaw: 1.5708}}]",
            "box 'b' at (1.05, 0.3) is inside obstacle 'p'",
        ),
    ],
)
def test_bad_world_yaml_names_the_bad_value(tmp_path: Path, yaml_text: str, expected: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml_text)
    with pytest.raises(WorldConfigError) as exc:
        load_world(path)
    assert expected in str(exc.value)
    assert isinstance(exc.value, ComanipError)


def test_a_bare_name_is_a_shipped_world_even_beside_a_directory_of_that_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "lab").mkdir()  # as the checkout's fault-lab package is
    monkeypatch.chdir(tmp_path)
    assert load_world("lab").name == "lab"


def test_missing_world_lists_the_known_worlds() -> None:
    with pytest.raises(UnknownNameError) as exc:
        load_world("no_such_world.yaml")
    assert "thesis.yaml" in str(exc.value)


def test_unknown_robot_and_box_names_list_the_known_ones() -> None:
    w = load_world("thesis")
    with pytest.raises(UnknownNameError, match="d1"):
        w.robot("d9")
    with pytest.raises(UnknownNameError, match="box"):
        w.box("crate")


@pytest.mark.parametrize("name", [p.name for p in sorted(WORLDS_DIR.glob("*.yaml"))])
def test_every_shipped_world_loads(name: str) -> None:
    w = load_world(WORLDS_DIR / name)
    assert w.robots and all(r.id for r in w.robots)
