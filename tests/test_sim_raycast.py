"""The 2-D raycaster: exact ranges on hand-made maps, range-window handling, seeded noise."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.raycast import (DROPOUT, HIT, NO_HIT, NO_RETURN_FAR, NO_RETURN_NEAR, GridFrame, RangeModel,
                                 Raycaster, beam_angles, scan_from_pose)


def box_room(n: int = 100, res: float = 0.05) -> Raycaster:
    """An n x n grid whose one-cell border is wall: free interior from res to (n-1)*res."""
    blocked = np.zeros((n, n), dtype=bool)
    blocked[0, :] = blocked[-1, :] = blocked[:, 0] = blocked[:, -1] = True
    return Raycaster(blocked, GridFrame(res, 0.0, 0.0))


def test_axis_aligned_ranges_are_exact():
    rc = box_room()                        # walls' inner faces at x = 0.05, x = 4.95, same for y
    d = rc.distances(1.0, 2.0, np.array([0.0, math.pi / 2, math.pi, -math.pi / 2]), 10.0)
    np.testing.assert_allclose(d, [3.95, 2.95, 0.95, 1.95], atol=1e-9)


def test_oblique_ranges_match_geometry():
    rc = box_room()
    rng = np.random.default_rng(1)
    x, y = 1.7, 2.3
    theta = rng.uniform(-math.pi, math.pi, 500)
    d = rc.distances(x, y, theta, 10.0)
    # Distance to the inner face of the square room [0.05, 4.95]^2 along each direction, by plane intersection.
    c, s = np.cos(theta), np.sin(theta)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (4.95 - x) / c, (0.05 - x) / c)
        ty = np.where(s > 0, (4.95 - y) / s, (0.05 - y) / s)
    expected = np.minimum(np.where(tx > 0, tx, np.inf), np.where(ty > 0, ty, np.inf))
    np.testing.assert_allclose(d, expected, atol=1e-9)


def test_single_pillar_and_a_diagonal():
    blocked = np.zeros((40, 40), dtype=bool)
    blocked[20, 30] = True                 # a 0.1 m cell covering x in [3.0, 3.1), y in [2.0, 2.1)
    rc = Raycaster(blocked, GridFrame(0.1, 0.0, 0.0))
    d = rc.distances(1.05, 2.05, np.array([0.0, 0.01, 0.2]), 10.0)
    assert d[0] == pytest.approx(1.95)
    assert d[1] == pytest.approx(1.95 / math.cos(0.01))
    assert d[2] == NO_HIT                 # passes above the pillar
    # A ray aimed at the pillar's corner from below-left hits at the corner distance.
    d = rc.distances(2.0, 1.0, np.array([math.atan2(1.0, 1.0)]), 10.0)
    assert d[0] == pytest.approx(math.hypot(1.0, 1.0))


def test_origin_offset_and_per_ray_origins():
    blocked = np.zeros((10, 10), dtype=bool)
    blocked[:, 9] = True                   # wall column at x in [origin + 0.9, origin + 1.0)
    rc = Raycaster(blocked, GridFrame(0.1, -5.0, 3.0))
    xs = np.array([-4.95, -4.55, -4.25])
    d = rc.distances(xs, 3.5, np.zeros(3), 10.0)
    np.testing.assert_allclose(d, -4.1 - xs, atol=1e-9)


def test_max_range_outside_grid_and_inside_wall():
    rc = box_room()
    assert rc.distances(1.0, 2.0, np.array([0.0]), 3.9)[0] == NO_HIT      # wall at 3.95 is beyond 3.9
    assert rc.distances(1.0, 2.0, np.array([0.0]), 3.96)[0] == pytest.approx(3.95)
    assert rc.distances(0.02, 2.0, np.array([0.0]), 10.0)[0] == 0.0        # origin inside the wall
    assert rc.distances(-1.0, 2.0, np.array([0.0]), 10.0)[0] == NO_HIT     # origin outside the grid
    open_grid = Raycaster(np.zeros((10, 10), dtype=bool), GridFrame(0.1))
    assert np.all(open_grid.distances(0.5, 0.5, beam_angles(16), 100.0) == NO_HIT)


def test_range_model_window_and_status():
    model = RangeModel(min_range_m=0.3, max_range_m=4.0, noise_std_m=0.0)
    r = model.measure(np.array([0.1, 0.3, 2.0, 4.0, 4.01, NO_HIT]), np.random.default_rng(0))
    assert r.status.tolist() == [NO_RETURN_NEAR, HIT, HIT, HIT, NO_RETURN_FAR, NO_RETURN_FAR]
    np.testing.assert_allclose(r.ranges_m[1:4], [0.3, 2.0, 4.0])
    assert np.isnan(r.ranges_m[[0, 4, 5]]).all()
    assert r.no_return.tolist() == [True, False, False, False, True, True]


def test_noise_is_gaussian_with_configured_sigma_and_seeded():
    model = RangeModel(noise_std_m=0.02)
    true = np.full(20000, 2.0)
    a = model.measure(true, np.random.default_rng(7))
    b = model.measure(true, np.random.default_rng(7))
    c = model.measure(true, np.random.default_rng(8))
    np.testing.assert_array_equal(a.ranges_m, b.ranges_m)
    assert not np.array_equal(a.ranges_m, c.ranges_m)
    err = a.ranges_m - 2.0
    assert abs(err.mean()) < 0.02 * 4 / math.sqrt(err.size)
    assert err.std() == pytest.approx(0.02, rel=0.03)
    assert np.mean(np.abs(err) < 0.02) == pytest.approx(0.6827, abs=0.015)   # one-sigma share of a Gaussian


def test_dropouts_are_seeded_and_at_the_configured_rate():
    model = RangeModel(noise_std_m=0.0, dropout_prob=0.1)
    r = model.measure(np.full(20000, 1.0), np.random.default_rng(3))
    share = np.mean(r.status == DROPOUT)
    assert share == pytest.approx(0.1, abs=0.01)
    again = model.measure(np.full(20000, 1.0), np.random.default_rng(3))
    np.testing.assert_array_equal(r.status, again.status)


def test_scan_from_pose_rotates_with_yaw():
    rc = box_room()
    model = RangeModel(max_range_m=10.0, noise_std_m=0.0)
    angles, r0 = scan_from_pose(rc, 1.0, 2.0, 0.0, 360, model, np.random.default_rng(0))
    _, r90 = scan_from_pose(rc, 1.0, 2.0, math.pi / 2, 360, model, np.random.default_rng(0))
    assert angles[0] == pytest.approx(-math.pi) and len(angles) == 360
    np.testing.assert_allclose(np.roll(r0.ranges_m, -90), r90.ranges_m, atol=1e-9)
    assert r0.ranges_m[180] == pytest.approx(3.95)    # angle 0 in the sensor frame faces +x


@pytest.mark.parametrize("kwargs", [dict(min_range_m=5.0, max_range_m=4.0), dict(noise_std_m=-1.0),
                                    dict(dropout_prob=1.5)])
def test_range_model_rejects_nonsense(kwargs):
    with pytest.raises(ValueError):
        RangeModel(**kwargs)


def reference_distance(blocked: np.ndarray, res: float, x: float, y: float, theta: float, max_range: float) -> float:
    """Independent oracle: list every grid-line crossing along the ray, in order, and test the cell entered."""
    h, w = blocked.shape
    px, py, dx, dy = x / res, y / res, math.cos(theta), math.sin(theta)
    ix, iy = math.floor(px), math.floor(py)
    if blocked[iy, ix]:
        return 0.0
    events = []
    for k in range(w + 1):
        if dx != 0 and (k - px) / dx > 0:
            events.append(((k - px) / dx, 0))
    for k in range(h + 1):
        if dy != 0 and (k - py) / dy > 0:
            events.append(((k - py) / dy, 1))
    for t, axis in sorted(events):
        if t * res > max_range:
            return NO_HIT
        # The cell just past the crossing: evaluate the ray a hair further on.
        cx, cy = math.floor(px + (t + 1e-9) * dx), math.floor(py + (t + 1e-9) * dy)
        if not (0 <= cx < w and 0 <= cy < h):
            return NO_HIT
        if blocked[cy, cx]:
            return t * res
    return NO_HIT


def test_random_maps_match_an_independent_oracle():
    """The clearance jumps must never skip a wall: compare with a crossing-list oracle on cluttered maps."""
    rng = np.random.default_rng(11)
    for density in (0.001, 0.004, 0.02, 0.05, 0.1, 0.2):      # sparse maps make the rays jump
        blocked = rng.random((90, 110)) < density
        blocked[45, 55] = False
        rc = Raycaster(blocked, GridFrame(0.1))
        theta = rng.uniform(-math.pi, math.pi, 60)
        got = rc.distances(5.53, 4.54, theta, 8.0)
        want = [reference_distance(blocked, 0.1, 5.53, 4.54, th, 8.0) for th in theta]
        np.testing.assert_allclose(got, want, atol=1e-9)


def test_clearance_is_distance_to_walls_in_cells():
    rc = box_room(20, 0.1)
    assert rc.clearance[0, 5] == 0.0
    assert rc.clearance[10, 1] == pytest.approx(1.0)
    assert rc.clearance[10, 10] == pytest.approx(9.0)
