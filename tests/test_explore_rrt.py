"""rrt_exploration: the compiled functions against transcriptions of the originals, the detectors, the filter
and the assigner's revenue with hysteresis, seeded determinism, and termination only on stuck / budget."""
from __future__ import annotations

import numpy as np
import pytest

from test_explore_support import grid, snapshot

from runtime.explore.config import ExploreConfig, RrtConfig, TerminationConfig
from runtime.explore.rrt import RrtExplorer, occupancy_value
from runtime.explore.rrt_kernels import discount, grow, information_gain, obstacle_free
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN
from runtime.messages import Done, Goal

RES = 0.05


def occupancy(tri: np.ndarray) -> np.ndarray:
    """The OccupancyGrid data the original reads: 100 occupied, -1 unknown, 0 free, row-major from the origin."""
    return np.where(tri == OCCUPIED, 100, np.where(tri == UNKNOWN, -1, 0)).ravel()


def reference_gain(data, w, point, r, res=RES):
    """functions.py informationGain (Python 2 integer division written as //)."""
    gain = 0
    index = int(np.floor(point[1] / res) * w + np.floor(point[0] / res))
    rr = int(r / res)
    init = index - rr * (w + 1)
    for n in range(2 * rr + 1):
        start = n * w + init
        end = start + 2 * rr
        limit = ((start // w) + 2) * w
        for i in range(start, end + 1):
            if 0 <= i < limit and i < len(data):
                corner = np.array([(i - (i // w) * w) * res, (i // w) * res])
                if data[i] == -1 and np.linalg.norm(np.array(point) - corner) <= r:
                    gain += 1
    return gain * res ** 2


def reference_discount(data, w, assigned, centroids, gains, r, res=RES):
    index = int(np.floor(assigned[1] / res) * w + np.floor(assigned[0] / res))
    rr = int(r / res)
    init = index - rr * (w + 1)
    gains = list(gains)
    for n in range(2 * rr + 1):
        start = n * w + init
        end = start + 2 * rr
        limit = ((start // w) + 2) * w
        for i in range(start, end + 1):
            if 0 <= i < limit and i < len(data):
                corner = np.array([(i - (i // w) * w) * res, (i // w) * res])
                for j, c in enumerate(centroids):
                    if (data[i] == -1 and np.linalg.norm(corner - c) <= r
                            and np.linalg.norm(corner - np.array(assigned)) <= r):
                        gains[j] -= 1
    return np.array(gains)


def random_map(seed: int, h: int = 60, w: int = 70) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tri = np.where(rng.random((h, w)) < 0.1, OCCUPIED, FREE).astype(np.uint8)
    tri[rng.random((h, w)) < 0.4] = UNKNOWN
    return tri


@pytest.mark.parametrize("seed", range(3))
def test_information_gain_and_discount_match_the_originals(seed):
    tri = random_map(seed)
    data = occupancy(tri)
    rng = np.random.default_rng(seed + 10)
    points = rng.uniform(0.0, 3.4, (6, 2))
    points[0] = (3.45, 1.0)                                   # near the right edge: the row-wrap quirk
    for p in points:
        assert information_gain(tri, RES, 0.0, 0.0, p[0], p[1], 1.0) == pytest.approx(
            reference_gain(data, 70, p, 1.0))
    gains = np.array([information_gain(tri, RES, 0.0, 0.0, x, y, 1.0) for x, y in points])
    want = reference_discount(data, 70, points[1], points, gains, 1.0)
    got = discount(tri, RES, 0.0, 0.0, points[1][0], points[1][1], points.copy(), gains.copy(), 1.0, 1.0)
    np.testing.assert_allclose(got, want)
    assert (got < gains).any()                                # it did discount something


def test_obstacle_free_stops_at_unknown_and_an_obstacle_wins():
    tri = grid(20, 100, FREE)
    tri[:, 40] = OCCUPIED
    tri[:, 60:] = UNKNOWN
    y = 0.5
    assert obstacle_free(tri, RES, 0.0, 0.0, 0.2, y, 1.5, y, 0.01)[0] == 1          # free all the way
    status, x, _ = obstacle_free(tri, RES, 0.0, 0.0, 2.2, y, 4.0, y, 0.01)
    assert status == -1 and 3.0 <= x < 3.02                                         # the first unknown point
    assert obstacle_free(tri, RES, 0.0, 0.0, 0.2, y, 4.0, y, 0.01)[0] == 0          # wall, then unknown: wall


def test_local_tree_restarts_at_the_robot_after_each_frontier_point():
    tri = grid(40, 40, FREE)
    tri[:, 30:] = UNKNOWN
    rng = np.random.default_rng(0)
    samples = rng.uniform(0.0, 2.0, (200, 2))
    tree = np.zeros((400, 2))
    tree[0] = (0.5, 1.0)
    found = np.zeros((200, 2))
    count, nf, done = grow(tree, 1, samples, 1.0, tri, RES, 0.0, 0.0, 0.01, True, 0.5, 1.0, found)
    assert done == 200 and nf > 0
    assert np.all(found[:nf, 0] >= 1.5) and np.all(found[:nf, 0] < 1.52)          # on the unknown boundary
    tree2 = np.zeros((400, 2))
    tree2[0] = (0.5, 1.0)
    count2, nf2, _ = grow(tree2, 1, samples, 1.0, tri, RES, 0.0, 0.0, 0.01, False, 0.5, 1.0, found)
    assert count2 > count                                      # the global tree keeps every vertex
    assert np.all(tree2[1:count2, 0] < 1.5)                    # vertices only in free space


def test_occupancy_translation_and_the_filter_threshold():
    np.testing.assert_array_equal(occupancy_value(np.array([0, 1, 252, 253, 254, 255])), [0, 1, 98, 99, 100, -1])
    assert occupancy_value(np.array([182]))[0] <= 70 < occupancy_value(np.array([183]))[0]


def two_frontiers() -> np.ndarray:
    """A known strip with unknown space at both ends (x < 1 m and x > 9 m)."""
    tri = grid(80, 200, OCCUPIED)
    tri[10:70, :] = FREE
    tri[10:70, :20] = UNKNOWN
    tri[10:70, 180:] = UNKNOWN
    return tri


def assign_only(points: np.ndarray, robot_xy, config: RrtConfig | None = None) -> tuple[RrtExplorer, object]:
    """An rrt explorer whose detectors never run (no time passes), fed ``points`` as the filter's input."""
    e = RrtExplorer(ExploreConfig(rrt=config or RrtConfig()), 0)
    snap = snapshot(two_frontiers(), robot_xy)
    assert e.step(snap, 0.0, 0.0) is None                      # initialises: no points yet
    e._points = np.asarray(points, dtype=float)
    return e, e.step(snap, 0.0, 0.0)


def test_revenue_with_hysteresis_picks_what_the_original_would():
    left, right = (1.1, 2.0), (8.9, 2.0)
    # robot nearer the left: both gains alike, so the left wins on distance and its x2 hysteresis (within 3 m)
    e, goal = assign_only([left, right], (2.5, 2.0))
    assert isinstance(goal, Goal) and goal.x_m < 2.0
    snap = snapshot(two_frontiers(), (2.5, 2.0))
    gain = [information_gain(snap.tri, RES, 0.0, 0.0, x, y, 1.0) for x, y in (left, right)]
    revenue = {left: 3.0 * 2.0 * gain[0] - 1.4, right: 3.0 * gain[1] - 6.4}   # the left one is within 3 m
    got = {tuple(np.round(xy, 6)): -c for xy, c in zip(e.last.candidates_xy_m, e.last.costs)}
    assert got == pytest.approx({k: v for k, v in revenue.items()}, abs=1e-6)
    # in the middle, neither is within 3 m: the larger gain wins
    e, goal = assign_only([left, right], (5.0, 2.0), RrtConfig(hysteresis_radius_m=3.0))
    assert isinstance(goal, Goal)
    assert np.argmin(e.last.costs) == e.last.chosen


def test_the_filter_drops_centres_in_the_inflation_and_in_known_space():
    e, _ = assign_only([(1.1, 2.0), (5.0, 2.0), (5.0, 0.55)], (2.5, 2.0))
    kept = e.filtered
    assert kept.shape[0] == 1 and kept[0, 0] == pytest.approx(1.1)   # known middle, wall-side both dropped


def test_points_closer_than_the_bandwidth_merge():
    e, _ = assign_only([(1.1, 2.0), (1.2, 2.0), (1.15, 2.1)], (2.5, 2.0))
    assert e._points.shape[0] == 1


def test_same_seed_same_run_and_the_trees_grow():
    snap = snapshot(two_frontiers(), (5.0, 2.0))

    def run(seed):
        e = RrtExplorer(None, seed)
        goals = [e.step(snap, 0.1 * k, 0.0) for k in range(25)]
        return e, [(g.x_m, g.y_m) for g in goals if isinstance(g, Goal)]

    a, ga = run(4)
    b, gb = run(4)
    assert ga and ga == gb and a.tree_sizes == b.tree_sizes
    assert a.tree_sizes[1] >= 1 and a.last.extra["points"] >= 1


def test_rrt_never_ends_on_no_frontier_only_on_stuck_or_budget():
    closed = grid(60, 60, OCCUPIED)
    closed[5:55, 5:55] = FREE
    snap = snapshot(closed, (1.5, 1.5))
    e = RrtExplorer(ExploreConfig(termination=TerminationConfig(stuck_time_s=20.0)), 0)
    outs = [e.step(snap, 1.0 * k, 0.0) for k in range(25)]
    assert all(o is None for o in outs[:20])
    done = next(o for o in outs if o is not None)
    assert isinstance(done, Done) and done.reason == "stuck"
    e = RrtExplorer(ExploreConfig(termination=TerminationConfig(budget_distance_m=10.0)), 0)
    assert e.step(snap, 0.0, 0.0) is None
    assert e.step(snap, 1.0, 10.0).reason == "budget"


def test_failures_are_not_blacklisted_unless_asked():
    snap = snapshot(two_frontiers(), (2.5, 2.0))
    e, goal = assign_only([(1.1, 2.0), (8.9, 2.0)], (2.5, 2.0))
    e.report(goal, "failed")
    assert len(e.blacklist) == 0
    e, goal = assign_only([(1.1, 2.0), (8.9, 2.0)], (2.5, 2.0), RrtConfig(blacklist_failed=True))
    e.report(goal, "failed")
    nxt = e.step(snap, 1.0, 0.0)
    assert isinstance(nxt, Goal) and nxt.x_m > 8.0
