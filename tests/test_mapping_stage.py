"""The map stage end to end: revolutions + odometry -> snapshots; de-skew of a moving robot; bad input."""
from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from runtime.mapping.config import BoundaryConfig, MappingConfig
from runtime.mapping.mapio import FREE, OCCUPIED, UNKNOWN
from runtime.mapping.pose_buffer import PoseBuffer
from runtime.mapping.stage import MapStage
from runtime.messages import LIDAR, PlanarScan, Pose2D

from mapping_scenes import constant_velocity, odometry, planar_scan, revolution, room


def wall_distance_cells(snapshot, truth) -> np.ndarray:
    """Distance (cells) from each snapshot cell to the nearest true wall cell (same resolution, aligned)."""
    g = snapshot.geometry
    ox = int(round((truth.origin[0] - g.origin_x_m) / g.resolution_m))
    oy = int(round((truth.origin[1] - g.origin_y_m) / g.resolution_m))
    wall = np.zeros((g.height, g.width), dtype=bool)
    h, w = truth.occ.shape
    wall[oy:oy + h, ox:ox + w] = truth.occ
    return cv2.distanceTransform((~wall).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def drive(stage, truth, pose_at, n_revs, t0=0.0, deskew=True):
    """Feed odometry (50 Hz) and revolutions (10 Hz) in time order; returns the last update."""
    poses = PoseBuffer()
    odo = odometry(pose_at, t0, t0 + 0.1 * n_revs + 0.05)
    k = 0
    update = None
    for i in range(n_revs):
        rev = revolution(truth, pose_at, t0 + 0.1 * i, index=i)
        if not deskew:      # every point stamped with the revolution's end: placed by a single pose
            rev = dataclasses.replace(rev, t_host_s=np.full_like(rev.t_host_s, rev.end_s))
        while k < len(odo) and odo[k].stamp_s <= rev.end_s + 0.02:
            poses.add(odo[k])
            k += 1
        update = stage.step(rev, poses, rev.end_s)
        assert update.skipped is None
    return update


def test_moving_robot_does_not_smear_walls():
    truth = room(6.0)
    # 1 m/s forward while turning at 1.5 rad/s: in one 0.1 s sweep the robot turns 8.6 degrees
    pose_at = constant_velocity(-0.8, -0.6, 0.2, 1.0, 1.5)
    placed = drive(MapStage(), truth, pose_at, 5).snapshot
    naive = drive(MapStage(), truth, pose_at, 5, deskew=False).snapshot
    d_placed = wall_distance_cells(placed, truth)[placed.tri == OCCUPIED]
    d_naive = wall_distance_cells(naive, truth)[naive.tri == OCCUPIED]
    assert len(d_placed) > 300
    assert d_placed.max() <= 1.5                 # every wall cell within a cell and a half of the true wall
    assert np.mean(d_placed <= 1.0) > 0.97
    assert d_naive.max() > 5                     # placing the sweep by one pose smears walls by many cells
    assert np.mean(d_naive > 1.5) > 0.2


def test_snapshot_fills_every_field_consistently():
    truth = room(6.0)
    stage = MapStage(MappingConfig(boundary=BoundaryConfig(radius_m=2.5)))
    update = drive(stage, truth, constant_velocity(0.0, 0.0, 0.0, 0.3, 0.0), 4)
    s = update.snapshot
    g = s.geometry
    shape = (g.height, g.width)
    for name in ("tri", "logodds", "lethal", "cost", "reach_m", "boundary"):
        assert getattr(s, name).shape == shape, name
    assert set(np.unique(s.tri)) <= {FREE, UNKNOWN, OCCUPIED}
    assert s.logodds.dtype == np.float32 and s.reach_m.dtype == np.float32
    # robot pose: the odometry pose at the scan's time (the last revolution ends at t = 0.4)
    assert s.robot_xy_m == pytest.approx((0.3 * s.stamp_s, 0.0), abs=1e-6)
    assert s.stamp_s == pytest.approx(0.4, abs=1e-3)
    # reach: 0 at the robot, finite inside the room away from walls, inf on walls and their inflation
    iy, ix = s.robot_cell
    assert s.reach_m[iy, ix] <= 0.1
    jy, jx = g.cell_of(-2.0, 1.5)
    assert np.isfinite(s.reach_m[jy, jx])
    assert s.reach_m[jy, jx] == pytest.approx(math.hypot(-2.0 - 0.12, 1.5), rel=0.1)
    assert not np.isfinite(s.reach_m[s.lethal]).any()
    assert not np.isfinite(s.reach_m[s.tri != FREE]).any()
    # lethal within 0.31 m of the walls: the cell 0.2 m inside the right wall is lethal, 0.6 m inside is not
    assert s.lethal[g.cell_of(2.75, 0.0)] and not s.lethal[g.cell_of(2.35, 0.0)]
    assert s.cost[g.cell_of(2.75, 0.0)] == 254
    assert s.boundary[g.cell_of(0.0, 2.4)] and not s.boundary[g.cell_of(0.0, 2.6)]
    # the snapshot is a copy: later updates leave it untouched
    tri_before, reach_before = s.tri.copy(), s.reach_m.copy()
    drive(stage, truth, constant_velocity(0.12, 0.0, 1.0, 0.3, 0.5, t0=0.5), 3, t0=0.5)
    np.testing.assert_array_equal(s.tri, tri_before)
    np.testing.assert_array_equal(s.reach_m, reach_before)


def test_layers_stay_equal_to_a_full_recompute():
    from runtime.mapping.inflation import PlanningLayers
    truth = room(6.0)
    stage = MapStage()
    drive(stage, truth, constant_velocity(-1.0, -1.0, 0.7, 1.0, 0.4), 8)
    full = PlanningLayers(stage.grid.tri, 0.05, stage.radii)
    np.testing.assert_array_equal(stage.layers.lethal, full.lethal)
    np.testing.assert_array_equal(stage.layers.cost, full.cost)
    np.testing.assert_array_equal(stage.layers.passable, full.passable)


def test_semi_mapping_stage_ignores_no_return_bins():
    truth = room(30.0)                                   # walls out of range
    full = drive(MapStage(MappingConfig(mode="full")), truth, constant_velocity(0, 0, 0, 0, 0), 1)
    semi = drive(MapStage(MappingConfig(mode="semi")), truth, constant_velocity(0, 0, 0, 0, 0), 1)
    assert full.stats.beams_cleared > 600 and semi.stats.beams_cleared == 0
    assert full.stats.known_cells > 10_000
    assert semi.stats.known_cells == 0


def test_grid_grows_as_the_robot_drives_out():
    truth = room(30.0)
    stage = MapStage(MappingConfig(initial_size_m=8.0, grow_margin_m=2.0))
    first = drive(stage, truth, constant_velocity(0, 0, 0, 0, 0), 1)
    assert first.stats.grew is False or first.snapshot.geometry.width >= 160
    far = drive(stage, truth, constant_velocity(6.0, 0.0, 0.0, 1.0, 0.0, t0=1.0), 2, t0=1.0)
    g = far.snapshot.geometry
    assert g.origin_x_m + g.width * g.resolution_m >= 6.0 + 4.2
    # what was mapped at the start is still there, at the same place
    assert far.snapshot.tri[g.cell_of(-3.0, 0.0)] == FREE
    assert far.snapshot.tri[g.cell_of(9.5, 0.0)] == FREE
    assert far.snapshot.lethal.shape == (g.height, g.width)


def test_bad_input_is_counted_and_skipped():
    truth = room(6.0)
    stage = MapStage()
    scan = planar_scan(truth, (0.0, 0.0, 0.0), stamp_s=1.0)
    empty = PoseBuffer()
    assert stage.step(scan, empty, 1.0).skipped == "pose_unavailable"
    poses = PoseBuffer()
    poses.add(Pose2D(0.9, 0.0, 0.0, 0.0))
    poses.add(Pose2D(1.0, 0.0, 0.0, 0.0))
    broken = dataclasses.replace(scan, ranges_m=scan.ranges_m[:10])
    assert stage.step(broken, poses, 1.0).skipped == "bad_scan"
    rev = revolution(truth, constant_velocity(0, 0, 0, 0, 0), 0.9)
    lidar_rev = dataclasses.replace(rev, points=dataclasses.replace(rev.points, frame=LIDAR))
    assert stage.step(lidar_rev, poses, 1.0).skipped == "bad_revolution"
    assert stage.step("junk", poses, 1.0).skipped == "not_a_scan"
    late = dataclasses.replace(scan, stamp_s=5.0, t_s=np.full(scan.angles_rad.shape, 5.0))
    assert stage.step(late, poses, 5.0).skipped == "pose_unavailable"
    assert dict(stage.skipped) == {"pose_unavailable": 2, "bad_scan": 1, "bad_revolution": 1, "not_a_scan": 1}
    ok = stage.step(scan, poses, 1.0)
    assert ok.skipped is None and ok.snapshot is not None and ok.stats.known_cells > 0


def test_planar_scan_without_times_uses_its_stamp():
    truth = room(6.0)
    poses = PoseBuffer()
    poses.add(Pose2D(0.0, 0.0, 0.0, 0.0))
    poses.add(Pose2D(1.0, 1.0, 0.0, 0.0))
    scan = dataclasses.replace(planar_scan(truth, (0.5, 0.0, 0.0), stamp_s=0.5), t_s=None)
    update = MapStage().step(scan, poses, 0.5)
    assert update.snapshot.robot_xy_m == pytest.approx((0.5, 0.0))
    assert isinstance(scan, PlanarScan) and update.stats.beams_hit > 600


def test_config_limits_pose_extrapolation():
    truth = room(6.0)
    poses = PoseBuffer(max_extrapolation_s=1.0)      # the buffer would extrapolate a second ...
    poses.add(Pose2D(0.0, 0.0, 0.0, 0.0))
    poses.add(Pose2D(0.1, 0.0, 0.0, 0.0))
    stage = MapStage(MappingConfig(max_pose_extrapolation_s=0.15))    # ... the stage allows 0.15 s
    assert stage.step(planar_scan(truth, (0, 0, 0), stamp_s=0.2), poses, 0.2).skipped is None
    assert stage.step(planar_scan(truth, (0, 0, 0), stamp_s=0.3), poses, 0.3).skipped == "pose_unavailable"


def test_incremental_reach_equals_a_fresh_computation():
    from runtime.mapping.layers import reach_seeds
    from runtime.mapping.reachability import Reachability
    truth = room(6.0)
    stage = MapStage()
    update = drive(stage, truth, constant_velocity(-1.5, -1.0, 0.5, 1.0, 0.6), 8)
    s = update.snapshot
    seeds = reach_seeds(stage.layers.passable, s.geometry, s.robot_xy_m, 0.35)
    fresh = Reachability(2).field(stage.layers.passable.copy(), seeds, 0.05)
    np.testing.assert_array_equal(s.reach_m, fresh)
    assert np.isfinite(fresh).sum() > 2000


def wall_scans(n_scans: int, sigma_m: float, seed: int = 0):
    """Planar scans from the origin of a wall whose face is the cell edge x = 1.0 m, |bearing| < 30 deg, with
    Gaussian range noise; the other beams return nothing."""
    rng = np.random.default_rng(seed)
    angles = -math.pi + (np.arange(720) + 0.5) * (2 * math.pi / 720)
    on_wall = np.abs(angles) < math.radians(30)
    for i in range(n_scans):
        r = np.where(on_wall, 1.0 / np.cos(angles) + sigma_m * rng.standard_normal(720), np.nan)
        yield PlanarScan(stamp_s=0.1 * (i + 1), angles_rad=angles, ranges_m=r, no_return=~on_wall, max_range_m=4.0)


@pytest.mark.parametrize("offset_m, front_occupied", [(0.03, False), (0.0, True)])
def test_noise_does_not_thicken_walls_with_the_hit_offset(offset_m, front_occupied):
    stage = MapStage(MappingConfig(hit_offset_m=offset_m))
    poses = PoseBuffer()
    poses.add(Pose2D(0.0, 0.0, 0.0, 0.0))
    poses.add(Pose2D(10.0, 0.0, 0.0, 0.0))
    for scan in wall_scans(30, 0.015):
        stage.step(scan, poses, scan.stamp_s)
    g, tri = stage.grid.geometry, stage.grid.tri
    rows = slice(*(g.cell_of(0.0, y)[0] for y in (-0.4, 0.4)))
    face = g.cell_of(1.0 + 1e-6, 0.0)[1]                      # the wall's first cell: x in [1.00, 1.05)
    assert (tri[rows, face] == OCCUPIED).mean() > 0.95           # the wall is where the scan hit ...
    in_front = (tri[rows, face - 1] == OCCUPIED).mean()          # ... and the free cell before its face:
    assert (in_front < 0.1) if not front_occupied else (in_front > 0.5), in_front
    assert (tri[rows, face - 3] == FREE).all()
