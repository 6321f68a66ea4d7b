"""The log-odds grid: walls where scans hit, full vs semi clearing, entropy bookkeeping, growth."""
from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.mapping.config import MappingConfig
from runtime.mapping.entropy import entropy_bits, information_bits, total_entropy_bits
from runtime.mapping.grid import LogOddsGrid
from runtime.mapping.mapio import FREE, OCCUPIED, UNKNOWN
from runtime.mapping.snapshot import GridGeometry

from mapping_scenes import planar_scan, room


def beams_of(scan, pose=(0.0, 0.0, 0.0), mode="full"):
    """(origins, ends, hit) for a static scan, as the map stage builds them."""
    hit = np.isfinite(scan.ranges_m) & ~scan.no_return
    use = hit | scan.no_return if mode == "full" else hit
    r = np.where(hit, scan.ranges_m, scan.max_range_m)[use]
    a = scan.angles_rad[use] + pose[2]
    ox, oy = np.full(len(r), pose[0]), np.full(len(r), pose[1])
    return ox, oy, ox + r * np.cos(a), oy + r * np.sin(a), hit[use]


def truth_wall_cells(grid: LogOddsGrid, truth) -> np.ndarray:
    """Distance (cells) from every grid cell to the nearest truth wall cell."""
    import cv2
    g = grid.geometry
    xs = g.origin_x_m + (np.arange(g.width) + 0.5) * g.resolution_m
    ys = g.origin_y_m + (np.arange(g.height) + 0.5) * g.resolution_m
    ix = np.floor((xs - truth.origin[0]) / truth.res).astype(int)
    iy = np.floor((ys - truth.origin[1]) / truth.res).astype(int)
    inside_x = (ix >= 0) & (ix < truth.occ.shape[1])
    inside_y = (iy >= 0) & (iy < truth.occ.shape[0])
    wall = np.zeros((g.height, g.width), dtype=bool)
    wall[np.ix_(inside_y, inside_x)] = truth.occ[np.ix_(iy[inside_y], ix[inside_x])]
    return cv2.distanceTransform((~wall).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def test_wall_appears_where_the_scan_hit():
    truth = room(6.0)
    grid = LogOddsGrid(MappingConfig())
    scan = planar_scan(truth, (0.3, -0.2, 0.0))
    result = grid.integrate(*beams_of(scan, (0.3, -0.2, 0.0)))
    occupied = grid.tri == OCCUPIED
    assert occupied.sum() > 300                       # four walls, ~3 m away, seen within 4 m
    dist = truth_wall_cells(grid, truth)
    assert dist[occupied].max() <= 1.0                # every occupied cell is on (or touching) a true wall
    # the cell each hit beam ended in is occupied
    _, _, ex, ey, hit = beams_of(scan, (0.3, -0.2, 0.0))
    iy, ix = grid.geometry.cells_of(np.stack([ex[hit], ey[hit]], axis=1))
    assert (grid.tri[iy, ix] == OCCUPIED).all()
    # free space between robot and walls, none beyond them
    cy, cx = grid.geometry.cell_of(0.3, -0.2)
    assert grid.tri[cy, cx] == FREE and grid.tri[cy, cx + 40] == FREE
    assert (grid.tri[dist > 0][truth_outside(grid, truth)[dist > 0]] == UNKNOWN).all()
    assert result.known_delta == grid.known_cells == int((grid.tri != UNKNOWN).sum())


def truth_outside(grid: LogOddsGrid, truth) -> np.ndarray:
    g = grid.geometry
    xs = g.origin_x_m + (np.arange(g.width) + 0.5) * g.resolution_m
    ys = g.origin_y_m + (np.arange(g.height) + 0.5) * g.resolution_m
    half = truth.occ.shape[0] * truth.res / 2
    return (np.abs(ys)[:, None] > half) | (np.abs(xs)[None, :] > half)


def test_full_mapping_no_return_beam_clears_and_semi_does_not():
    open_space = room(40.0)                           # walls 20 m away: every beam is a no-return at 4 m
    scan = planar_scan(open_space, (0.0, 0.0, 0.0))
    assert scan.no_return.all()
    full = LogOddsGrid(MappingConfig(mode="full"))
    semi = LogOddsGrid(MappingConfig(mode="semi"))
    rf = full.integrate(*beams_of(scan, mode="full"))
    rs = semi.integrate(*beams_of(scan, mode="semi"))
    assert rs.cells_touched == 0 and semi.known_cells == 0 and (semi.tri == UNKNOWN).all()
    assert rf.cells_touched > 0 and rf.delta_entropy_bits < 0
    free = full.tri == FREE
    g = full.geometry
    for r in (0.5, 2.0, 3.9):                         # cleared along the beams, up to the effective range
        iy, ix = g.cell_of(r, 0.0)
        assert free[iy, ix]
    iy, ix = g.cell_of(4.3, 0.0)
    assert full.tri[iy, ix] == UNKNOWN
    assert (full.tri != OCCUPIED).all()               # a no-return never marks a wall
    area = free.sum() * g.resolution_m ** 2
    assert area == pytest.approx(math.pi * 4.0 ** 2, rel=0.05)


def test_entropy_change_is_exactly_zero_when_nothing_new_is_touched():
    truth = room(6.0)
    grid = LogOddsGrid(MappingConfig())
    beams = beams_of(planar_scan(truth, (0.0, 0.0, 0.0)))
    for _ in range(8):                                # saturate every touched cell at its clamp
        grid.integrate(*beams)
    lo_before = grid.logodds.copy()
    again = grid.integrate(*beams)
    assert again.cells_touched > 0
    assert again.cells_changed == 0
    assert again.delta_entropy_bits == 0.0
    np.testing.assert_array_equal(grid.logodds, lo_before)


def test_entropy_change_equals_the_grids_entropy_difference():
    truth = room(6.0)
    grid = LogOddsGrid(MappingConfig())
    for pose in ((0.0, 0.0, 0.0), (1.0, 0.5, 0.3), (1.2, 0.4, 0.1)):
        before = total_entropy_bits(grid.logodds)
        result = grid.integrate(*beams_of(planar_scan(truth, pose), pose))
        after = total_entropy_bits(grid.logodds)
        assert result.delta_entropy_bits == pytest.approx(after - before, rel=1e-5)
        assert result.delta_entropy_bits < 0


def test_entropy_is_in_bits():
    assert entropy_bits(np.array([0.0]))[0] == pytest.approx(1.0)
    p = 0.7
    expected = -(p * math.log2(p) + (1 - p) * math.log2(1 - p))
    assert entropy_bits(np.array([math.log(p / (1 - p))]))[0] == pytest.approx(expected)


def test_growth_keeps_values_and_entropy():
    cfg = MappingConfig(initial_size_m=6.0, grow_margin_m=2.0)
    grid = LogOddsGrid(cfg)
    truth = room(6.0)
    grid.integrate(*beams_of(planar_scan(truth, (0.0, 0.0, 0.0))))
    lo, tri, geo = grid.logodds.copy(), grid.tri.copy(), grid.geometry
    info, known = information_bits(grid.logodds), grid.known_cells
    grown = grid.ensure_contains(-10.0, -1.0, 1.0, 7.5)
    assert grown is not None
    g = grid.geometry
    assert g.height > geo.height and g.width > geo.width
    oy, ox = g.cell_of(geo.origin_x_m + 0.01, geo.origin_y_m + 0.01)
    np.testing.assert_array_equal(grid.logodds[oy:oy + geo.height, ox:ox + geo.width], lo)
    np.testing.assert_array_equal(grid.tri[oy:oy + geo.height, ox:ox + geo.width], tri)
    assert information_bits(grid.logodds) == pytest.approx(info)      # new cells carry no information
    assert grid.known_cells == known
    assert (grid.tri == UNKNOWN).sum() == grid.tri.size - known
    # the same cell keeps its world position
    assert g.xy_of(oy + 3, ox + 4) == pytest.approx(geo.xy_of(3, 4))


def test_growth_does_not_change_the_reward():
    truth = room(10.0)
    pose = (0.0, 0.0, 0.0)
    small = LogOddsGrid(MappingConfig(initial_size_m=6.0, grow_margin_m=1.0))
    big = LogOddsGrid(MappingConfig(initial_size_m=30.0))
    a = small.integrate(*beams_of(planar_scan(truth, pose), pose))   # grows: the beams reach 4 m
    b = big.integrate(*beams_of(planar_scan(truth, pose), pose))
    assert small.geometry.width > 120
    assert a.delta_entropy_bits == pytest.approx(b.delta_entropy_bits, rel=1e-9)
    assert a.cells_touched == b.cells_touched and small.known_cells == big.known_cells


def test_hit_wins_over_a_crossing_miss_in_one_scan():
    grid = LogOddsGrid(MappingConfig(initial_size_m=4.0))
    g = grid.geometry
    # beam A ends (hit) at (1.025, 0.025); beam B passes through that cell on its way to (2, 0) as a no-return
    o = np.full(2, 0.025)
    grid.integrate(o, o, np.array([1.025, 2.025]), np.array([0.025, 0.025]), np.array([True, False]))
    iy, ix = g.cell_of(1.025, 0.025)
    assert grid.tri[iy, ix] == OCCUPIED
    assert grid.logodds[iy, ix] == pytest.approx(MappingConfig().l_hit, rel=1e-6)
    iy2, ix2 = g.cell_of(1.525, 0.025)
    assert grid.tri[iy2, ix2] == FREE


def test_clamping_bounds_the_log_odds():
    cfg = MappingConfig(initial_size_m=4.0)
    grid = LogOddsGrid(cfg)
    o = np.array([0.025])
    for _ in range(30):
        grid.integrate(o, o, np.array([1.025]), o, np.array([True]))
    iy, ix = grid.geometry.cell_of(1.025, 0.025)
    assert grid.logodds[iy, ix] == np.float32(cfg.l_max)
    assert grid.logodds[iy, ix - 5] == np.float32(cfg.l_min)


def test_from_tri_round_trips_the_tri_state():
    tri = np.full((10, 12), UNKNOWN, dtype=np.uint8)
    tri[2:5, 3:7] = FREE
    tri[6, :] = OCCUPIED
    grid = LogOddsGrid.from_tri(tri, GridGeometry(0.05, 0.0, 0.0, 10, 12), MappingConfig())
    np.testing.assert_array_equal(grid.tri, tri)
    assert grid.known_cells == 12 + 12


@pytest.mark.parametrize("stop", [True, False])
def test_a_no_return_beam_does_not_clear_behind_a_known_wall(stop):
    grid = LogOddsGrid(MappingConfig(initial_size_m=12.0, no_return_stops_at_occupied=stop))
    o = np.array([0.025])
    wall_x = np.array([2.025])
    for _ in range(4):                                   # a wall cell 2 m ahead, well established
        grid.integrate(o, o, wall_x, o, np.array([True]))
    g = grid.geometry
    wall = g.cell_of(2.025, 0.025)
    behind = g.cell_of(3.025, 0.025)
    assert grid.tri[wall] == OCCUPIED
    # a dropout: the same direction reports nothing within 4 m
    grid.integrate(o, o, np.array([4.025]), o, np.array([False]))
    assert grid.tri[wall] == OCCUPIED                   # lowered once, still a wall
    assert grid.logodds[wall] < MappingConfig().l_max
    assert grid.tri[g.cell_of(1.0, 0.025)] == FREE      # the free space before it is still cleared
    assert grid.tri[behind] == (UNKNOWN if stop else FREE)


def test_a_wall_that_went_away_is_eroded_then_cleared_through():
    grid = LogOddsGrid(MappingConfig(initial_size_m=12.0))
    o = np.array([0.025])
    for _ in range(4):
        grid.integrate(o, o, np.array([2.025]), o, np.array([True]))
    g = grid.geometry
    for _ in range(10):                                  # the wall is gone: nothing returns any more
        grid.integrate(o, o, np.array([4.025]), o, np.array([False]))
    assert grid.tri[g.cell_of(2.025, 0.025)] == FREE
    assert grid.tri[g.cell_of(3.025, 0.025)] == FREE
