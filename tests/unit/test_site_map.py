"""Site maps in the map_server format: written and read back, refused when malformed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.site_map import Cell, SiteMapError, load_site_map, save_site_map
from sim.site_map import world_site_map
from sim.world_config import ObstacleConfig, Pose2D, load_world

SHIPPED = Path(__file__).resolve().parents[2] / "agents" / "sites"


def test_a_world_map_round_trips_through_its_files(tmp_path: Path) -> None:
    config = load_world("thesis")
    config = config.model_copy(
        update={
            "obstacles": [
                ObstacleConfig(name="pillar", size=(0.3, 0.3, 1.0), pose=Pose2D(x=1.0, y=-1.0))
            ]
        }
    )
    m = world_site_map(config)
    back = load_site_map(save_site_map(m, tmp_path / "map.yaml"))
    np.testing.assert_array_equal(back.cells, m.cells)
    assert back.resolution_m == m.resolution_m and back.origin == m.origin
    # The walls' inner faces are at +-3 m: the edges lie on them exactly.
    edges = back.edge_points()
    on_walls = np.isclose(np.abs(edges), 3.0, atol=1e-6).any(axis=1)
    # The pillar's faces to within a cell (its sides fall on cell centres).
    near = 0.15 + m.resolution_m
    on_pillar = (np.abs(edges[:, 0] - 1.0) <= near) & (np.abs(edges[:, 1] + 1.0) <= near)
    assert np.all(on_walls | on_pillar) and on_pillar.sum() >= 4 * 14

    # Inside the arena is free, the pillar occupied, beyond the walls unknown.
    def ij(x: float, y: float) -> tuple[int, int]:
        return int((y - m.origin[1]) / m.resolution_m), int((x - m.origin[0]) / m.resolution_m)

    assert back.cells[ij(0.0, 0.0)] == Cell.FREE
    assert back.cells[ij(1.0, -1.0)] == Cell.OCCUPIED
    assert back.cells[ij(3.05, 0.0)] == Cell.OCCUPIED
    assert back.cells[ij(3.15, 0.0)] == Cell.UNKNOWN


@pytest.mark.parametrize("site", ["thesis", "lab", "warehouse"])
def test_each_shipped_site_map_is_its_world_s(site: str) -> None:
    shipped = load_site_map(SHIPPED / site / "map.yaml")
    np.testing.assert_array_equal(shipped.cells, world_site_map(load_world(site)).cells)


def test_a_cylinder_is_a_disc_on_the_map() -> None:
    config = load_world("thesis").model_copy(
        update={
            "obstacles": [
                ObstacleConfig(
                    name="pillar",
                    shape="cylinder",
                    size=(0.4, 0.4, 2.0),
                    pose=Pose2D(x=1.0, y=-1.0),
                )
            ]
        }
    )
    m = world_site_map(config)
    centres = m.to_site(np.argwhere(np.ones(m.shape, dtype=bool)) + 0.5)
    r = np.hypot(centres[:, 0] - 1.0, centres[:, 1] + 1.0).reshape(m.shape)
    assert (m.cells[r <= 0.2] == Cell.OCCUPIED).all()
    assert (m.cells[(r > 0.2) & (r < 1.0)] == Cell.FREE).all()


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        (
            "image: map.pgm\nresolution: -0.05\norigin: [0, 0, 0]\n",
            r"resolution -0\.05 .* \(0, 1\]",
        ),
        ("image: map.pgm\nresolution: 0.05\norigin: [0, 0]\n", r"origin \[0, 0\] .* \[x, y, yaw\]"),
        ("resolution: 0.05\norigin: [0, 0, 0]\n", "field 'image' is missing"),
        ("image: map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 2\n", "negate 2"),
        (
            "image: map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nfree_thresh: 0.7\n",
            "free_thresh 0.7 and occupied_thresh 0.65",
        ),
        ("image: map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nmode: fancy\n", "mode 'fancy'"),
        (
            "image: map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\ncolour: red\n",
            r"unknown field\(s\) \['colour'\]",
        ),
        ("image: map.pgm\nresolution: [0.05\n", "not valid YAML at line"),
        ("image: other.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n", "other.pgm does not exist"),
        ("image: map.yaml\nresolution: 0.05\norigin: [0, 0, 0]\n", "not a readable PGM"),
    ],
)
def test_malformed_maps_are_refused_with_the_field(
    tmp_path: Path, yaml_text: str, message: str
) -> None:
    save_site_map(world_site_map(load_world("thesis"), 0.05), tmp_path / "map.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml_text)
    if "map.yaml" in yaml_text:
        (tmp_path / "map.yaml").write_text("not an image")
    with pytest.raises(SiteMapError, match=message):
        load_site_map(bad)


def test_the_distance_to_what_the_map_has_standing() -> None:
    """The thesis map: walls' inner faces at +-3 m, a 0.05 m grid. Inside, the distance to the
    nearest wall to within a cell; on a wall 0; off the map infinite (nothing known there)."""
    m = load_site_map(SHIPPED / "thesis" / "map.yaml")
    xy = np.array([[0.0, 0.0], [2.5, 0.0], [0.0, -2.8], [2.9, 2.9], [3.05, 0.0], [50.0, 0.0]])
    d = m.distance_to_occupied(xy)
    expected = [3.0, 0.5, 0.2, 0.1, 0.0]
    np.testing.assert_allclose(d[:5], expected, atol=m.resolution_m)
    assert d[4] == 0.0 and np.isinf(d[5])
