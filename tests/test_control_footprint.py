"""The exact rectangle check against occupied cells, compared with independent geometry."""
from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.control.footprint import ObstacleWindow, check_rollouts, pose_collides
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN, GridGeometry, MapSnapshot

RES = 0.05
A, B = 0.306, 0.290          # Scout-Mini half-extents


def snapshot_of(tri: np.ndarray, origin=(0.0, 0.0)) -> MapSnapshot:
    geo = GridGeometry(RES, origin[0], origin[1], *tri.shape)
    z = np.zeros(tri.shape, np.float32)
    return MapSnapshot(0.0, geo, tri, z, np.zeros(tri.shape, bool), np.zeros(tri.shape, np.uint8), z, (0, 0), 0)


def rect_corners(x, y, yaw, a=A, b=B):
    c, s = math.cos(yaw), math.sin(yaw)
    local = [(a, b), (-a, b), (-a, -b), (a, -b)]
    return [(x + c * u - s * v, y + s * u + c * v) for u, v in local]


def clip_area(square, rect):
    """Area of square ∩ convex polygon rect (CCW), by Sutherland-Hodgman: an independent exact test."""
    poly = list(square)
    for i in range(4):
        (x1, y1), (x2, y2) = rect[i], rect[(i + 1) % 4]

        def side(p):
            return (x2 - x1) * (p[1] - y1) - (y2 - y1) * (p[0] - x1)

        def inside(p):
            return side(p) >= 0

        def cross(p, q):
            u = side(p) / (side(p) - side(q))
            return (p[0] + u * (q[0] - p[0]), p[1] + u * (q[1] - p[1]))

        out = []
        for j in range(len(poly)):
            p, q = poly[j], poly[(j + 1) % len(poly)]
            if inside(q):
                if not inside(p):
                    out.append(cross(p, q))
                out.append(q)
            elif inside(p):
                out.append(cross(p, q))
        poly = out
        if not poly:
            return 0.0
    return 0.5 * abs(sum(poly[k][0] * poly[(k + 1) % len(poly)][1] - poly[(k + 1) % len(poly)][0] * poly[k][1]
                         for k in range(len(poly))))


def test_sat_matches_polygon_clipping_for_random_pose_cell_pairs():
    rng = np.random.default_rng(11)
    tri = np.full((40, 40), FREE, np.uint8)
    disagreements = hits = 0
    for _ in range(1500):
        iy, ix = rng.integers(10, 30, size=2)
        tri[:] = FREE
        tri[iy, ix] = OCCUPIED
        cx, cy = (ix + 0.5) * RES, (iy + 0.5) * RES
        x, y = cx + rng.uniform(-0.5, 0.5), cy + rng.uniform(-0.5, 0.5)
        yaw = rng.uniform(-math.pi, math.pi)
        window = ObstacleWindow.around(snapshot_of(tri), x, y, 0.6)
        h = RES / 2
        square = [(cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h)]
        area = clip_area(square, rect_corners(x, y, yaw))
        if 0.0 < area < 1e-9:            # grazing contact: either answer is within float noise
            continue
        got = pose_collides(window, x, y, yaw, A, B)
        hits += got
        disagreements += got != (area > 0.0)
    assert disagreements == 0
    assert 150 < hits < 1350             # both outcomes well represented


def first_hit_brute(window, xs, ys, yaws):
    out = []
    for k in range(xs.shape[0]):
        hit = -1
        for t in range(xs.shape[1]):
            if pose_collides(window, xs[k, t], ys[k, t], yaws[k, t], A, B):
                hit = t
                break
        out.append(hit)
    return np.array(out)


def test_distance_shortcuts_never_change_the_answer():
    rng = np.random.default_rng(5)
    tri = np.full((80, 80), FREE, np.uint8)
    tri[rng.random(tri.shape) < 0.01] = OCCUPIED
    tri[20:60, 50] = OCCUPIED
    tri[30:50, 30:50] = FREE                 # the rollouts start in a clear patch
    window = ObstacleWindow.around(snapshot_of(tri), 2.0, 2.0, 1.9)
    k, t = 60, 30
    xs = 2.0 + np.cumsum(rng.uniform(-0.05, 0.05, (k, t)), axis=1)
    ys = 2.0 + np.cumsum(rng.uniform(-0.05, 0.05, (k, t)), axis=1)
    yaws = rng.uniform(-math.pi, math.pi, (k, t))
    first_hit, dist = check_rollouts(window, xs, ys, yaws, A, B)
    assert np.array_equal(first_hit, first_hit_brute(window, xs, ys, yaws))
    assert (first_hit >= 0).any() and (first_hit < 0).any()
    # distances are the cell's distance transform up to the first hit, 0 from there on
    k0 = int(np.argmax(first_hit >= 0))
    assert np.all(dist[k0, first_hit[k0]:] == 0.0)


def test_rectangle_not_circle_rotation_matters():
    tri = np.full((40, 40), FREE, np.uint8)
    tri[20, 27] = OCCUPIED                     # cell centre 0.35 m ahead of (1.025, 1.025)
    window = ObstacleWindow.around(snapshot_of(tri), 1.0, 1.0, 0.9)
    x, y = 1.025, 1.025
    assert pose_collides(window, x, y, 0.0, A, B) is False          # 0.35 - 0.025 = 0.325 > 0.306
    assert pose_collides(window, x, y, math.pi / 4, A, B) is True   # the corner sweeps over it
    assert window.circle_clear(x, y, 0.30) and not window.circle_clear(x, y, 0.42)


def test_unknown_counts_only_when_asked_and_outside_map_follows():
    tri = np.full((30, 30), FREE, np.uint8)
    tri[15, 20] = UNKNOWN
    snap = snapshot_of(tri)
    assert not pose_collides(ObstacleWindow.around(snap, 0.775, 0.775, 0.8), 0.775, 0.775, 0.0, A, B)
    strict = ObstacleWindow.around(snap, 0.775, 0.775, 0.8, unknown_is_obstacle=True)
    assert pose_collides(strict, 0.775, 0.775, 0.0, A, B)
    # near the map's edge: beyond it is free by default, an obstacle when unknown is
    assert not pose_collides(ObstacleWindow.around(snap, 0.2, 0.8, 0.8), 0.2, 0.8, 0.0, A, B)
    assert pose_collides(ObstacleWindow.around(snap, 0.2, 0.8, 0.8, unknown_is_obstacle=True), 0.2, 0.8, 0.0, A, B)


def test_window_without_obstacles_reports_far():
    tri = np.full((30, 30), FREE, np.uint8)
    window = ObstacleWindow.around(snapshot_of(tri, origin=(-0.75, -0.75)), 0.0, 0.0, 0.6)
    assert window.dist_m.min() > 100.0
    xs = np.zeros((2, 3))
    first_hit, dist = check_rollouts(window, xs, xs, xs, A, B)
    assert np.all(first_hit == -1) and dist.min() > 100.0


@pytest.mark.parametrize("yaw", [0.0, 0.3, math.pi / 2, 2.5])
def test_pose_beyond_window_is_a_collision(yaw):
    tri = np.full((30, 30), FREE, np.uint8)
    window = ObstacleWindow.around(snapshot_of(tri), 0.75, 0.75, 0.2)
    xs = np.full((1, 1), 3.0)
    first_hit, _ = check_rollouts(window, xs, xs, np.full((1, 1), yaw), A, B)
    assert first_hit[0] == 0


def test_circle_clear_is_the_exact_point_to_square_distance():
    rng = np.random.default_rng(21)
    tri = np.full((40, 40), FREE, np.uint8)
    tri[rng.random(tri.shape) < 0.02] = OCCUPIED
    window = ObstacleWindow.around(snapshot_of(tri), 1.0, 1.0, 0.9)
    iy, ix = np.nonzero(window.occ)
    for _ in range(300):
        x, y, r = rng.uniform(0.3, 1.7), rng.uniform(0.3, 1.7), rng.uniform(0.05, 0.5)
        px, py = (x - window.origin_x_m) / RES, (y - window.origin_y_m) / RES
        dx = np.maximum(np.abs(ix + 0.5 - px) - 0.5, 0.0)
        dy = np.maximum(np.abs(iy + 0.5 - py) - 0.5, 0.0)
        d = np.hypot(dx, dy) * RES
        if abs(d.min() - r) < 1e-9:
            continue
        assert window.circle_clear(x, y, r) == bool(d.min() > r)


def _wall_points(rng, revs=5, x_face=1.0, n=40, sigma=0.004):
    """A wall face at x = x_face (y in [0.6, 1.4]) seen by ``revs`` revolutions: (xy, rev)."""
    xy, rev = [], []
    for r in range(revs):
        y = np.linspace(0.6, 1.4, n)
        xy.append(np.column_stack((x_face + rng.normal(0.0, sigma, n), y)))
        rev.append(np.full(n, r))
    return np.vstack(xy), np.concatenate(rev)


def _window_points(window):
    return np.column_stack((window.origin_x_m + window.point_uv[:, 0] * window.resolution_m,
                            window.origin_y_m + window.point_uv[:, 1] * window.resolution_m))


def test_a_lone_range_outlier_is_not_the_wall_but_a_new_obstacle_is_kept():
    from dataclasses import replace
    from runtime.mapping.hits import HitPoints
    rng = np.random.default_rng(3)
    tri = np.full((40, 40), FREE, np.uint8)
    tri[:, 20:] = OCCUPIED                                   # the grid's wall: cells from x = 1.0
    wall, rev = _wall_points(rng, n=160)                     # 5 mm apart: a VLP-16 bin at 1.4 m
    outlier = np.array([[0.955, 1.02]])                      # 4.5 cm short, newest revolution, a FREE cell
    new = np.array([[0.62, 0.41]])                           # a first sighting, in a cell the grid marked
    tri[8, 12] = OCCUPIED
    xy = np.vstack((wall, outlier, new))
    revs = np.concatenate((rev, [4, 4]))
    mark = xy + [0.03, 0.0]
    hits = HitPoints(xy, mark, revs, revs == 4, support_m=0.015, support_points=3)
    snap = replace(snapshot_of(tri), hits=hits)
    pts = _window_points(ObstacleWindow.around(snap, 0.8, 1.0, 0.6))
    assert not np.any(np.all(np.isclose(pts, outlier), axis=1))          # dropped ...
    assert np.any(np.all(np.isclose(pts, new), axis=1))                  # ... a lone point where the grid agrees: kept
    assert np.count_nonzero(pts[:, 0] > 0.98) >= 40                      # the wall's own points stay
    plain = _window_points(ObstacleWindow.around(replace(snap, hits=replace(hits, support_points=0)), 0.8, 1.0, 0.6))
    assert np.any(np.all(np.isclose(plain, outlier), axis=1))            # without the test it is the wall
    w = ObstacleWindow.around(snap, 0.8, 1.0, 0.6)
    assert w.circle_clear(0.665, 1.02, 0.30)                 # a disc reaching 1 cm past the outlier: clear now,
    assert not ObstacleWindow.around(replace(snap, hits=replace(hits, support_points=0)), 0.8, 1.0, 0.6
                                     ).circle_clear(0.665, 1.02, 0.30)          # blocked by it before


def test_a_short_range_among_many_revolutions_is_not_the_wall_though_the_noise_surrounds_it():
    """Where revolutions crowd (a jamb seen for 2 s at 0.4 m), the face's own noise tail fills a 1.5 cm disc
    round a range a few sigma short, so a disc test kept such points (a side door's far jamb measured 3.7 cm
    inside its face). Support must come from in front along the point's own beam: a short point has only the
    rarer, shorter ones there, a point on the face half its revolutions."""
    from dataclasses import replace
    from runtime.mapping.hits import HitPoints
    rng = np.random.default_rng(5)
    tri = np.full((40, 40), FREE, np.uint8)
    tri[:, 20:] = OCCUPIED
    wall, rev = _wall_points(rng, revs=20, n=160, sigma=0.01)          # the median of three's 1 cm
    short = np.array([[0.970, 0.85], [0.970, 1.02], [0.970, 1.2]])      # 3 cm (3 sigma) short, newest revolution
    xy = np.vstack((wall, short))
    revs = np.concatenate((rev, [19, 19, 19]))
    mark = xy + [0.03, 0.0]                                  # beams along +x: the sensor is to the left
    hits = HitPoints(xy, mark, revs, revs == 19, support_m=0.015, support_points=5)
    snap = replace(snapshot_of(tri), hits=hits)

    def kept_short(h):
        pts = _window_points(ObstacleWindow.around(replace(snap, hits=h), 0.8, 1.0, 0.6))
        return int(np.count_nonzero(np.isclose(pts[:, None, :], short[None]).all(axis=2).any(axis=1)))
    assert kept_short(hits) == 0
    assert kept_short(replace(hits, support_points=3, mark_xy_m=xy)) == 3   # the rule before: 3 in a disc
    face = _window_points(ObstacleWindow.around(snap, 0.8, 1.0, 0.6))
    assert np.count_nonzero(np.abs(face[:, 0] - 1.0) < 0.03) >= 100    # the face's own points stay


def test_a_stale_held_point_counts_its_margin_bigger_but_not_inside_the_body_nor_over_a_square():
    """mapping/hits.py, "Stale points": a last look older than ``stale_before_rev`` is ringed by 8 points at
    ``stale_margin_m``; a fresh one is the point alone."""
    from dataclasses import replace
    from runtime.mapping.hits import HitPoints
    tri = np.full((40, 40), FREE, np.uint8)
    tri[20, 22] = OCCUPIED                                   # a square no return explains: x 1.10-1.15, y 1.00-1.05
    xy = np.array([[1.0, 1.0], [1.08, 1.02], [0.2, 0.2]])    # two held last looks, and the newest revolution
    revs = np.array([50, 50, 200])
    hits = HitPoints(xy, xy.copy(), revs, np.array([True, True, True]), stale_before_rev=100, stale_margin_m=0.03)
    snap = replace(snapshot_of(tri), hits=hits)
    stale = ObstacleWindow.around(snap, 0.8, 1.0, 0.6)
    assert not stale.circle_clear(0.955, 1.0, 0.02)          # 1.5 cm from the ring's nearest point
    fresh = ObstacleWindow.around(replace(snap, hits=replace(hits, stale_before_rev=40)), 0.8, 1.0, 0.6)
    off = ObstacleWindow.around(replace(snap, hits=replace(hits, stale_margin_m=0.0)), 0.8, 1.0, 0.6)
    assert fresh.circle_clear(0.955, 1.0, 0.02) and off.circle_clear(0.955, 1.0, 0.02)   # 4.5 cm from the point
    assert not stale.circle_clear(1.17, 1.07, 0.03)          # the square's corner 2.8 cm off: still a square
    assert not stale.circle_clear(1.08, 1.07, 0.025)         # the second point's ring, 2 cm off (in a free cell)
    assert fresh.circle_clear(1.08, 1.07, 0.025)
    # The robot 1.4 cm short of the stale point: the ring points inside its body are no obstacle (it stands there
    # without touching anything), the rest still are.
    body = (A, B, 0.0)
    beside = ObstacleWindow.around(snap, 0.68, 1.0, 0.6, body=body)
    assert not pose_collides(beside, 0.68, 1.0, 0.0, A, B)
    assert pose_collides(ObstacleWindow.around(snap, 0.68, 1.0, 0.6), 0.68, 1.0, 0.0, A, B)
    pts = _window_points(beside)
    held = lambda q: bool(np.any(np.all(np.isclose(pts, q, atol=1e-9), axis=1)))   # noqa: E731
    assert held((1.0, 1.03)) and held((1.0, 0.97)) and held((1.03, 1.0)) and not held((0.97, 1.0))
