"""Inflation (lethal / cost / passable) on hand-made grids, and the windowed update against a full recompute."""
from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.mapping.config import MappingConfig
from runtime.mapping.inflation import (LETHAL_COST, MAX_RAMP_COST, UNKNOWN_COST, InflationRadii, PlanningLayers,
                                       obstacle_distance_m)
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.mapio import FREE, OCCUPIED, UNKNOWN
from runtime.mapping.snapshot import GridGeometry
from runtime.robot import RobotGeometry

RES = 0.05
RADII = InflationRadii.of(RobotGeometry(), 0.02)


def brute_distance_m(tri: np.ndarray) -> np.ndarray:
    oy, ox = np.nonzero(tri == OCCUPIED)
    yy, xx = np.mgrid[0:tri.shape[0], 0:tri.shape[1]]
    d = np.hypot(yy[..., None] - oy, xx[..., None] - ox).min(axis=-1)
    return d * RES


def test_radii_are_the_scout_minis():
    assert RADII.lethal_m == pytest.approx(0.31)
    assert RADII.ramp_m == pytest.approx(0.4216, abs=1e-4)


def test_distance_transform_matches_brute_force():
    rng = np.random.default_rng(3)
    tri = np.full((30, 40), FREE, dtype=np.uint8)
    tri[rng.random(tri.shape) < 0.02] = OCCUPIED
    np.testing.assert_allclose(obstacle_distance_m(tri, RES), brute_distance_m(tri), atol=1e-5)


def test_single_obstacle_lethal_disc_and_ramp():
    tri = np.full((41, 41), FREE, dtype=np.uint8)
    tri[20, 20] = OCCUPIED
    layers = PlanningLayers(tri, RES, RADII)
    d = brute_distance_m(tri)
    # lethal exactly where the centre is within 0.31 m (6.2 cells): e.g. (20, 26) lethal, (20, 27) not
    np.testing.assert_array_equal(layers.lethal, d <= 0.31 + 1e-9)
    assert layers.lethal[20, 26] and not layers.lethal[20, 27]
    assert layers.cost[20, 26] == LETHAL_COST
    # ramp: decreasing outward along a row, 0 at and beyond the circumscribed radius (8.43 cells)
    row = layers.cost[20, 27:32].astype(int)
    assert row[0] <= MAX_RAMP_COST and row[0] > 100
    assert all(a > b for a, b in zip(row[:2], row[1:3]))
    assert layers.cost[20, 29] == 0 and layers.cost[20, 35] == 0
    expected = round((RADII.ramp_m - 0.35) / (RADII.ramp_m - RADII.lethal_m) * MAX_RAMP_COST)
    assert abs(int(layers.cost[20, 27]) - expected) <= 1
    # passable = free and not lethal
    np.testing.assert_array_equal(layers.passable, (tri == FREE) & ~layers.lethal)


def test_unknown_cells_cost_255_and_lethal_only_if_configured():
    tri = np.full((20, 20), FREE, dtype=np.uint8)
    tri[:, 15:] = UNKNOWN
    plain = PlanningLayers(tri, RES, RADII, unknown_is_lethal=False)
    strict = PlanningLayers(tri, RES, RADII, unknown_is_lethal=True)
    assert (plain.cost[:, 15:] == UNKNOWN_COST).all()
    assert not plain.lethal.any()
    assert strict.lethal[:, 15:].all() and not strict.lethal[:, :15].any()
    assert not plain.passable[:, 15:].any()


def test_window_update_equals_full_recompute():
    rng = np.random.default_rng(7)
    tri = np.full((120, 150), FREE, dtype=np.uint8)
    tri[rng.random(tri.shape) < 0.01] = OCCUPIED
    tri[:10] = UNKNOWN
    layers = PlanningLayers(tri, RES, RADII)
    changed = tri.copy()
    box = (40, 70, 50, 90)
    patch = changed[box[0]:box[1], box[2]:box[3]]
    patch[rng.random(patch.shape) < 0.05] = OCCUPIED
    patch[rng.random(patch.shape) < 0.05] = FREE
    layers.update_window(changed, *box)
    full = PlanningLayers(changed, RES, RADII)
    np.testing.assert_array_equal(layers.lethal, full.lethal)
    np.testing.assert_array_equal(layers.cost, full.cost)
    np.testing.assert_array_equal(layers.passable, full.passable)


def test_snapshot_from_tri_fills_every_field():
    tri = np.full((60, 80), FREE, dtype=np.uint8)
    tri[:, 40] = OCCUPIED
    tri[:5, :] = UNKNOWN
    geo = GridGeometry(RES, -1.0, -1.5, 60, 80)
    cfg = MappingConfig()
    snap = snapshot_from_tri(tri, geo, (0.0, 0.0), 0.5, RobotGeometry(), cfg, stamp_s=3.0)
    assert snap.stamp_s == 3.0 and snap.robot_yaw_rad == 0.5
    assert snap.tri.shape == snap.logodds.shape == snap.lethal.shape == snap.cost.shape == snap.reach_m.shape
    assert snap.logodds.dtype == np.float32 and snap.reach_m.dtype == np.float32
    assert (snap.logodds[tri == OCCUPIED] > 0).all() and (snap.logodds[tri == FREE] < 0).all()
    assert (snap.logodds[tri == UNKNOWN] == 0).all()
    assert snap.boundary is None
    iy, ix = snap.robot_cell
    assert snap.reach_m[iy, ix] == 0.0
    # the wall at column 40 blocks the right half: not reachable, the left half's free cells are
    assert np.isinf(snap.reach_m[:, 41:]).all()
    assert np.isfinite(snap.reach_m[30, 10])
    assert math.isinf(snap.reach_m[30, 40 - 5])    # lethal, 5 cells (0.25 m) from the wall
    assert np.isfinite(snap.reach_m[30, 40 - 6])   # 0.30 m: open (lethal is 0.285 m, from passable_width_m)


def test_the_lethal_radius_keeps_the_passable_width_open():
    # passable_width_m 0.66 on 5 cm cells: lethal 0.33 - 0.045 m, below inscribed + margin (0.31 m); 0 = the old rule
    from runtime.mapping.inflation import InflationRadii, passable_lethal_m
    assert passable_lethal_m(0.66, 0.05) == pytest.approx(0.33 - 0.9 * 0.05)
    assert InflationRadii.of(RobotGeometry(), 0.02, 0.0, 0.05).lethal_m == pytest.approx(0.285)
    assert InflationRadii.of(RobotGeometry(passable_width_m=0.0), 0.02, 0.0, 0.05).lethal_m == pytest.approx(0.31)
    assert InflationRadii.of(RobotGeometry(passable_width_m=0.9), 0.02, 0.0, 0.05).lethal_m == pytest.approx(0.31)
    assert InflationRadii.of(RobotGeometry(), 0.02).lethal_m == pytest.approx(0.31)   # no grid given: the old rule


@pytest.mark.parametrize("unknown_is_lethal", [False, True])
def test_incremental_changes_equal_full_recompute(unknown_is_lethal):
    rng = np.random.default_rng(21)
    tri = np.full((90, 110), FREE, dtype=np.uint8)
    tri[rng.random(tri.shape) < 0.01] = OCCUPIED
    tri[:, :15] = UNKNOWN
    layers = PlanningLayers(tri, RES, RADII, unknown_is_lethal)
    for step in range(4):
        new = tri.copy()
        patch = new[20 + 10 * step:50 + 10 * step, 10:60]
        roll = rng.random(patch.shape)
        patch[roll < 0.03] = OCCUPIED                  # new obstacles
        patch[(roll > 0.5) & (patch == OCCUPIED)] = FREE  # and some that go away
        patch[(roll > 0.97)] = UNKNOWN
        cells = np.flatnonzero(new != tri)
        old = tri.ravel()[cells].copy()
        before_pass = layers.passable.copy()
        box = layers.apply_changes(new, cells, old, len(cells))
        tri = new
        full = PlanningLayers(tri, RES, RADII, unknown_is_lethal)
        np.testing.assert_array_equal(layers.lethal, full.lethal)
        np.testing.assert_array_equal(layers.cost, full.cost)
        np.testing.assert_array_equal(layers.passable, full.passable)
        ys, xs = np.nonzero(before_pass != layers.passable)
        assert len(ys) > 0
        assert ys.min() >= box[0] and ys.max() < box[1] and xs.min() >= box[2] and xs.max() < box[3]


def test_far_side_convention_adds_half_a_cell():
    tri = np.full((41, 41), FREE, dtype=np.uint8)
    tri[20, 20] = OCCUPIED
    centre = PlanningLayers(tri, RES, RADII)
    far = PlanningLayers(tri, RES, InflationRadii.of(RobotGeometry(), 0.02, slack_m=RES / 2))
    d = brute_distance_m(tri)
    np.testing.assert_array_equal(far.lethal, d + RES / 2 <= 0.31 + 1e-9)
    assert centre.lethal[20, 26] and not far.lethal[20, 26]        # 0.30 m: lethal from the centre, not from the far side
    assert far.lethal[20, 25]
    assert (far.lethal <= centre.lethal).all()
    from runtime.mapping.config import MappingConfig
    assert MappingConfig(lethal_from="far_side").lethal_slack_m == pytest.approx(0.025)
    with pytest.raises(ValueError):
        MappingConfig(lethal_from="edge")
