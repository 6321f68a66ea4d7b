"""The scan2d sensor mode: PlanarScan from the world with the lidar's range model, swept over the revolution."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.raycast import RangeModel
from drivers.sim.scan2d import SimScan2d
from drivers.sim.sim_config import MountConfig, Scan2dConfig, SimSensorConfig
from drivers.sim.world import World
from runtime.messages import PlanarScan
from tests.test_sim_world import room_map

INNER = (0.1, 7.9, 0.1, 5.9)


def wall_distance(x, y, heading, inner=INNER):
    """Analytic distance from (x, y) along ``heading`` to the inner faces of the room."""
    x0, x1, y0, y1 = inner
    c, s = np.cos(heading), np.sin(heading)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (x1 - x) / c, (x0 - x) / c)
        ty = np.where(s > 0, (y1 - y) / s, (y0 - y) / s)
    return np.minimum(np.where(tx > 0, tx, np.inf), np.where(ty > 0, ty, np.inf))


def scanner(seed=0, **cfg) -> SimScan2d:
    world = World(room_map(start=(3.0, 2.5, 0.4)))
    return SimScan2d.from_world(world, SimSensorConfig(**cfg), np.random.default_rng(seed))


def test_static_scan_matches_geometry_and_the_range_window():
    sim = scanner(range=RangeModel(min_range_m=0.3, max_range_m=4.0, noise_std_m=0.0))
    scan = sim.scan((3.0, 2.5, 0.4))
    assert isinstance(scan, PlanarScan) and scan.frame == "base_link"
    assert scan.angles_rad.shape == (720,) and scan.max_range_m == 4.0
    np.testing.assert_allclose(np.diff(scan.angles_rad), 2 * math.pi / 720)
    truth = wall_distance(3.0, 2.5, 0.4 + scan.angles_rad)
    hit = ~scan.no_return
    np.testing.assert_allclose(scan.ranges_m[hit], truth[hit], atol=1e-9)
    np.testing.assert_array_equal(scan.no_return, truth > 4.0)
    assert np.isnan(scan.ranges_m[scan.no_return]).all()
    assert 100 < scan.no_return.sum() < 620


def test_noise_has_the_configured_sigma_and_is_seeded():
    model = RangeModel(max_range_m=10.0, noise_std_m=0.02)
    scans = [scanner(seed=1, range=model).scan((3.0, 2.5, 0.4)) for _ in range(2)]
    np.testing.assert_array_equal(scans[0].ranges_m, scans[1].ranges_m)
    sim = scanner(seed=2, range=model)
    err = np.concatenate([sim.scan((3.0, 2.5, 0.4)).ranges_m for _ in range(20)]) - np.tile(
        wall_distance(3.0, 2.5, 0.4 + sim.angles_rad), 20)
    assert abs(err.mean()) < 0.002
    assert err.std() == pytest.approx(0.02, rel=0.05)


def test_stream_timing_and_moving_robot():
    sim = scanner(range=RangeModel(max_range_m=10.0, noise_std_m=0.0))
    def pose_at(t):
        t = np.asarray(t)
        return np.stack([3.0 + 1.0 * t, 2.5 + 0.0 * t, 0.4 + 1.0 * t], -1)
    scans = sim.scans_until(0.35, pose_at)
    assert [s.stamp_s for s in scans] == pytest.approx([0.1, 0.2, 0.3])
    assert sim.scans_until(0.39, pose_at) == []
    second = scans[1]
    assert second.t_s.min() >= 0.1 and second.t_s.max() < 0.2
    # Each beam was cast from the pose at its own time: ranges match the geometry at that time.
    p = pose_at(second.t_s)
    np.testing.assert_allclose(second.ranges_m, wall_distance(p[:, 0], p[:, 1], p[:, 2] + second.angles_rad),
                               atol=1e-9)
    # The sweep runs clockwise, like the VLP-16: a beam at a larger CCW angle fires earlier (mod the turn).
    order = np.argsort(second.t_s)
    steps = np.diff(second.angles_rad[order])
    assert np.sum(np.isclose(steps, -2 * math.pi / 720)) == 718


def test_dropouts_are_no_returns():
    sim = scanner(seed=3, range=RangeModel(max_range_m=10.0, noise_std_m=0.0, dropout_prob=0.25))
    scans = [sim.scan((3.0, 2.5, 0.4)) for _ in range(10)]
    share = np.mean([s.no_return.mean() for s in scans])
    assert share == pytest.approx(0.25, abs=0.03)


def test_off_centre_mount_rebins_by_direction_from_base_link():
    mount = MountConfig(x_m=0.2, y_m=0.0, z_m=0.4)
    sim = scanner(mount=mount, scan2d=Scan2dConfig(n_beams=360),
                  range=RangeModel(max_range_m=10.0, noise_std_m=0.0))
    scan = sim.scan((3.0, 2.5, 0.0))
    hit = np.isfinite(scan.ranges_m)
    assert hit.sum() > 340
    # Each range is measured from base_link's origin to a point on a wall, within its bin.
    x = 3.0 + scan.ranges_m[hit] * np.cos(scan.angles_rad[hit])
    y = 2.5 + scan.ranges_m[hit] * np.sin(scan.angles_rad[hit])
    on_wall = np.minimum.reduce([np.abs(x - 0.1), np.abs(x - 7.9), np.abs(y - 0.1), np.abs(y - 5.9)])
    # A point anywhere in a 1-degree bin is off the bin centre's ray by up to half a bin: allow that much.
    assert (on_wall < scan.ranges_m[hit] * math.radians(0.5) * 2.5).all()
    assert not (hit & scan.no_return).any()
