"""The simulated world: map loading, start pose, footprint collisions, the true-pose history."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drivers.sim.world import PoseHistory, World
from runtime.mapping.mapio import FREE, OCCUPIED, UNKNOWN, MapFile, MapFileError, save_map

DEMO_MAP = Path(__file__).resolve().parents[1] / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"


def room_map(width_m: float = 8.0, height_m: float = 6.0, res: float = 0.05, wall_cells: int = 2,
             start=(3.0, 2.5, 0.4), pillars=()) -> MapFile:
    """A rectangular room: free interior [wall, width - wall] x [wall, height - wall], walls ``wall_cells``
    thick, optional square pillars given as (x0, y0, x1, y1) in metres. Image convention: row 0 at the top."""
    h, w = round(height_m / res), round(width_m / res)
    tri = np.full((h, w), OCCUPIED, dtype=np.uint8)
    tri[wall_cells:h - wall_cells, wall_cells:w - wall_cells] = FREE
    for x0, y0, x1, y1 in pillars:
        c0, c1 = round(x0 / res), round(x1 / res)
        r0, r1 = h - round(y1 / res), h - round(y0 / res)
        tri[r0:r1, c0:c1] = OCCUPIED
    return MapFile(tri=tri, resolution_m=res, origin=(0.0, 0.0, 0.0), start=start)


def test_loads_a_map_file_with_its_start_pose():
    world = World.from_yaml(DEMO_MAP)
    assert world.start == pytest.approx((6.425, 6.775, -0.8516))
    assert world.pose == world.start
    assert not world.collides(*world.start)
    # The image's row 0 is the top: the grid's last row. A free image pixel is a free grid cell.
    tri = world.truth.tri
    row, col = np.argwhere(tri == FREE)[0]
    assert not world.blocked[tri.shape[0] - 1 - row, col]
    x, y = world.truth.xy_of(int(row), int(col))
    assert world.free_at(x, y)


def test_unknown_counts_as_wall_and_missing_start_is_an_error(tmp_path):
    truth = room_map()
    tri = truth.tri.copy()
    tri[40:60, 100:120] = UNKNOWN
    world = World(MapFile(tri=tri, resolution_m=0.05, origin=(0.0, 0.0, 0.0), start=(3.0, 2.5, 0.0)))
    assert not world.free_at(*MapFile(tri=tri, resolution_m=0.05, origin=(0, 0, 0), start=None).xy_of(50, 110))
    path = save_map(tmp_path / "nostart.yaml", truth.tri, 0.05)
    with pytest.raises(MapFileError, match="no start pose"):
        World.from_yaml(path)
    with pytest.raises(MapFileError, match="overlaps a wall"):
        World(truth, start=(0.2, 2.5, 0.0))


def test_footprint_collision_is_the_exact_rectangle():
    world = World(room_map())            # inner wall faces at x = 0.1 and x = 7.9
    half_l, half_w = 0.306, 0.290
    # Facing +x: the front edge is half_l ahead of the centre.
    assert not world.collides(7.9 - half_l - 0.01, 3.0, 0.0)
    assert world.collides(7.9 - half_l + 0.01, 3.0, 0.0)
    # Turned 90 degrees, the same distance to the wall is governed by the half width.
    assert not world.collides(7.9 - half_w - 0.01, 3.0, math.pi / 2)
    assert world.collides(7.9 - half_w + 0.01, 3.0, math.pi / 2)
    # At 45 degrees the corner reaches farther: the half diagonal projected on x.
    reach = half_l * math.cos(math.pi / 4) + half_w * math.sin(math.pi / 4)
    assert not world.collides(7.9 - reach - 0.01, 3.0, math.pi / 4)
    assert world.collides(7.9 - reach + 0.01, 3.0, math.pi / 4)


def test_a_pillar_inside_the_circumscribed_circle_but_outside_the_rectangle_is_no_collision():
    world = World(room_map(pillars=[(4.0, 3.0, 4.1, 3.1)]))
    x, y = 4.0 - 0.33, 3.05                  # the pillar's face is 0.33 m ahead: inside the 0.42 m circle
    assert 0.33 < world.robot.circumscribed_radius_m
    assert not world.collides(x, y, 0.0)             # the front edge is at 0.306 m
    assert not world.collides(x, y, math.pi / 2)     # the side is at 0.29 m
    assert world.collides(x, y, math.pi / 4)         # a corner sweeps out to 0.42 m


def test_collision_checks_agree_with_point_sampling():
    """Against an independent oracle: sample the rectangle densely and look the points up in the grid."""
    world = World(room_map(pillars=[(4.0, 3.0, 4.3, 3.4), (2.0, 1.0, 2.15, 4.0)]))
    rng = np.random.default_rng(5)
    u, v = np.meshgrid(np.linspace(-0.306, 0.306, 62), np.linspace(-0.29, 0.29, 59))
    disagreements = 0
    for _ in range(300):
        x, y, yaw = rng.uniform(0.5, 7.5), rng.uniform(0.5, 5.5), rng.uniform(-math.pi, math.pi)
        px = x + math.cos(yaw) * u - math.sin(yaw) * v
        py = y + math.sin(yaw) * u + math.cos(yaw) * v
        sampled = bool(world.blocked[np.floor(py / 0.05).astype(int), np.floor(px / 0.05).astype(int)].any())
        disagreements += sampled != world.collides(x, y, yaw)
    # Sampling at 1 cm can miss a sliver of overlap, never invent one; allow a couple of grazing cases.
    assert disagreements <= 3


def test_try_move_refuses_and_records_collisions():
    world = World(room_map())
    assert world.try_move(0.1, 4.0, 2.5, 0.0)
    assert not world.try_move(0.2, 7.8, 2.5, 0.0)
    assert world.pose == (4.0, 2.5, 0.0)
    assert len(world.collisions) == 1 and world.collisions[0].t_s == 0.2 and world.collisions[0].x_m == 7.8
    np.testing.assert_allclose(world.history(np.array([0.2])), [[4.0, 2.5, 0.0]])


def test_pose_history_interpolates_and_unwraps_yaw():
    hist = PoseHistory(0.0, (0.0, 0.0, math.pi - 0.1), keep=8)
    hist.append(1.0, (1.0, 2.0, -math.pi + 0.1))          # crossed +-pi: a 0.2 rad turn, not 2pi - 0.2
    p = hist(np.array([-1.0, 0.5, 2.0]))
    np.testing.assert_allclose(p[:, 0], [0.0, 0.5, 1.0])
    np.testing.assert_allclose(p[:, 1], [0.0, 1.0, 2.0])
    assert p[1, 2] == pytest.approx(math.pi)
    for k in range(2, 30):                                  # bounded: old samples go, the newest stay exact
        hist.append(float(k), (float(k), 0.0, 0.0))
    assert hist(np.array([29.0]))[0, 0] == 29.0 and hist.last_t_s == 29.0
    with pytest.raises(ValueError):
        hist.append(3.0, (0.0, 0.0, 0.0))
