"""Save/load as ROS map_server YAML + PNG, placing an odom grid into the map frame, the boundary mask, config."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import yaml

from runtime.config import ConfigError, from_dict
from runtime.frames import Transform2D
from runtime.mapping.boundary import boundary_mask
from runtime.mapping.config import BoundaryConfig, MappingConfig
from runtime.mapping.grid_io import load_grid, place_in_frame, save_grid
from runtime.mapping.mapio import FREE, OCCUPIED, UNKNOWN, MapFileError
from runtime.mapping.pose_buffer import PoseBuffer
from runtime.mapping.snapshot import GridGeometry
from runtime.mapping.stage import MapStage
from runtime.messages import Pose2D

from mapping_scenes import planar_scan, room


def test_stage_save_and_load_round_trip(tmp_path):
    stage = MapStage(MappingConfig(initial_size_m=8.0))
    poses = PoseBuffer()
    poses.add(Pose2D(0.0, 0.4, -0.3, 0.0))
    poses.add(Pose2D(1.0, 0.4, -0.3, 0.0))
    stage.step(planar_scan(room(6.0), (0.4, -0.3, 0.0), stamp_s=0.5), poses, 0.5)
    path = tmp_path / "map.yaml"
    stage.save(path)
    meta = yaml.safe_load(path.read_text())
    assert meta["resolution"] == 0.05 and meta["origin"] == [-4.0, -4.0, 0.0]
    png = cv2.imread(str(tmp_path / meta["image"]), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint8 and set(np.unique(png)) == {OCCUPIED, UNKNOWN, FREE}
    np.testing.assert_array_equal(png[::-1], stage.grid.tri)          # row 0 of the image is the top (max y)
    tri, geo = load_grid(path)
    np.testing.assert_array_equal(tri, stage.grid.tri)
    assert geo == stage.grid.geometry


def test_load_refuses_rotated_origins(tmp_path):
    path = save_grid(tmp_path / "m.yaml", np.full((4, 4), FREE, np.uint8), GridGeometry(0.05, 0, 0, 4, 4))
    meta = yaml.safe_load(path.read_text())
    meta["origin"] = [0.0, 0.0, 0.5]
    path.write_text(yaml.safe_dump(meta))
    with pytest.raises(MapFileError, match="yaw"):
        load_grid(path)


def test_place_in_frame_matches_a_per_pixel_reference():
    rng = np.random.default_rng(5)
    tri = rng.choice(np.array([OCCUPIED, UNKNOWN, FREE], np.uint8), size=(30, 40))
    geo = GridGeometry(0.05, -1.0, -0.75, 30, 40)
    start = Transform2D(2.0, 1.5, 0.7)                  # odom's pose in the map frame
    h, w, res, origin = 60, 80, 0.05, (0.0, 0.0)
    img = place_in_frame(tri, geo, start, h, w, res, origin)
    inv = start.inverse()
    ref = np.full((h, w), UNKNOWN, np.uint8)
    for r in range(h):
        for c in range(w):
            xm, ym = origin[0] + (c + 0.5) * res, origin[1] + (h - r - 0.5) * res
            xo, yo = inv.apply(np.array([[xm, ym]]))[0]
            iy, ix = geo.cell_of(xo, yo)
            if geo.contains(iy, ix):
                ref[r, c] = tri[iy, ix]
    np.testing.assert_array_equal(img, ref)
    assert (img != UNKNOWN).sum() > 0.3 * (tri != UNKNOWN).sum()


def test_place_in_frame_identity_is_a_flip():
    tri = np.arange(12, dtype=np.uint8).reshape(3, 4) % 3
    tri = np.array([OCCUPIED, UNKNOWN, FREE], np.uint8)[tri]
    geo = GridGeometry(0.1, 0.0, 0.0, 3, 4)
    img = place_in_frame(tri, geo, Transform2D(), 3, 4, 0.1, (0.0, 0.0))
    np.testing.assert_array_equal(img, tri[::-1])


def test_boundary_polygon_and_radius_masks():
    geo = GridGeometry(0.1, -2.0, -2.0, 40, 40)
    assert boundary_mask(BoundaryConfig(), geo) is None
    disc = boundary_mask(BoundaryConfig(radius_m=1.0), geo)
    assert disc.sum() * 0.01 == pytest.approx(math.pi, rel=0.05)
    assert disc[geo.cell_of(0.95, 0.0)] and not disc[geo.cell_of(1.05, 0.0)]
    square = boundary_mask(BoundaryConfig(polygon_xy_m=((-1.0, -1.0), (1.0, -1.0), (1.0, 0.5), (-1.0, 0.5))), geo)
    assert square.sum() == pytest.approx(20 * 15, abs=40)
    assert square[geo.cell_of(0.0, 0.0)] and square[geo.cell_of(0.95, 0.45)]
    assert not square[geo.cell_of(0.0, 0.65)] and not square[geo.cell_of(1.15, 0.0)]


def test_config_from_toml_table_and_errors():
    cfg = from_dict(MappingConfig, {"mode": "semi", "projection": {"bin_width_deg": 1.0},
                                    "boundary": {"polygon_xy_m": [[0, 0], [1, 0], [1, 1]]}})
    assert cfg.mode == "semi" and cfg.projection.n_bins == 360 and cfg.boundary.enabled
    assert cfg.l_hit == pytest.approx(math.log(0.7 / 0.3))
    with pytest.raises(ConfigError, match="mode"):
        from_dict(MappingConfig, {"mode": "half"})
    with pytest.raises(ConfigError, match="projection.bin_widht_deg: unknown key"):
        from_dict(MappingConfig, {"projection": {"bin_widht_deg": 1.0}})
    with pytest.raises(ConfigError, match="p_clamp_min"):
        from_dict(MappingConfig, {"p_miss": 0.05})


def test_a_stage_continues_from_a_saved_map(tmp_path):
    truth = room(6.0)
    poses = PoseBuffer()
    poses.add(Pose2D(0.0, 0.0, 0.0, 0.0))
    poses.add(Pose2D(1.0, 0.0, 0.0, 0.0))
    first = MapStage(MappingConfig(initial_size_m=8.0))
    first.step(planar_scan(truth, (0.0, 0.0, 0.0), stamp_s=0.5), poses, 0.5)
    first.save(tmp_path / "m.yaml")
    second = MapStage()
    second.load(tmp_path / "m.yaml")
    np.testing.assert_array_equal(second.grid.tri, first.grid.tri)
    np.testing.assert_array_equal(second.layers.lethal, first.layers.lethal)
    assert second.grid.known_cells == first.grid.known_cells
    update = second.step(planar_scan(truth, (0.0, 0.0, 0.0), stamp_s=0.6), poses, 0.6)
    assert update.stats.known_delta == 0 and np.isfinite(update.snapshot.reach_m).sum() > 1000
    with pytest.raises(MapFileError, match="resolution"):
        MapStage(MappingConfig(resolution_m=0.1)).load(tmp_path / "m.yaml")
