"""nearest (Yamauchi 1997): the nearest frontier region by path distance, regions at least the robot's size,
visited / inaccessible memory, replanning on arrival only."""
from __future__ import annotations

import numpy as np

from test_explore_frontier import behind_the_wall, corridor
from test_explore_support import snapshot

from runtime.explore.config import ExploreConfig, NearestConfig
from runtime.explore.nearest import NearestExplorer
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN
from runtime.messages import Done, Goal


def test_nearest_by_path_not_by_straight_line():
    snap = snapshot(behind_the_wall(), (4.5, 1.0))
    e = NearestExplorer()
    goal = e.step(snap, 0.0, 0.0)
    assert isinstance(goal, Goal) and goal.x_m < 1.5          # the strip 4 m down the room, not the pocket
    centroids = e.last.clusters_xy_m
    pocket = centroids[:, 0] > 5.0                            # the region just through the wall
    assert pocket.any()
    straight = np.hypot(*(centroids - [4.5, 1.0]).T)
    assert straight[pocket].min() < straight[e.last.chosen]   # nearer in a straight line ...
    assert e.last.costs[pocket].min() > 8.0 > e.last.costs[e.last.chosen]   # ... but not by path


def test_region_distance_is_the_smallest_path_distance_of_its_cells():
    snap = snapshot(corridor(), (6.0, 1.5))
    e = NearestExplorer()
    e.step(snap, 0.0, 0.0)
    cells = e.last.frontier_cells
    reach = snap.reach_m[cells[:, 0], cells[:, 1]]
    assert min(e.last.costs) == reach.min()
    left = e.last.candidates_xy_m[e.last.chosen]
    assert left[0] < 1.0


def test_regions_smaller_than_the_robot_are_ignored():
    tri = corridor()
    tri[10:50, :10] = OCCUPIED
    tri[10:50, -10:] = OCCUPIED
    tri[50:60, 150:158] = UNKNOWN                              # a gap in the side wall: 10 free cells (0.5 m)
                                                               # of the corridor touch it
    done = NearestExplorer().step(snapshot(tri, (7.2, 1.5)), 0.0, 0.0)
    assert isinstance(done, Done) and done.reason == "no_frontier"
    small = NearestExplorer(ExploreConfig(nearest=NearestConfig(min_region_m=0.2)))
    assert small.step(snapshot(tri, (7.2, 1.5)), 0.0, 0.0) is not None


def test_replans_only_on_arrival_and_remembers_visited_and_inaccessible_goals():
    snap = snapshot(corridor(), (6.0, 1.5))
    e = NearestExplorer()
    first = e.step(snap, 0.0, 0.0)
    assert first.x_m < 1.0
    assert e.step(snapshot(corridor(), (13.0, 1.5)), 5.0, 7.0) is None     # the right end is nearer now
    e.report(first, "reached")
    second = e.step(snapshot(corridor(), (6.0, 1.5)), 6.0, 7.0)
    assert isinstance(second, Goal) and second.x_m > 13.0                   # the left one was visited
    e.report(second, "failed")
    done = e.step(snap, 7.0, 7.0)
    assert isinstance(done, Done) and done.reason == "all_blacklisted"
    assert e.visited.contains(first.x_m, first.y_m) and e.blacklist.contains(second.x_m, second.y_m)


def test_the_goal_is_a_reachable_cell_near_the_regions_centroid():
    snap = snapshot(corridor(), (6.0, 1.5))
    e = NearestExplorer()
    goal = e.step(snap, 0.0, 0.0)
    iy, ix = snap.geometry.cell_of(goal.x_m, goal.y_m)
    assert snap.tri[iy, ix] == FREE and not snap.lethal[iy, ix] and np.isfinite(snap.reach_m[iy, ix])
    assert abs(goal.y_m - 1.5) < 0.1                           # the corridor's end is symmetric about y = 1.5


def test_a_ring_of_frontier_round_the_robot_is_gone_to_not_reached_where_the_robot_stands():
    """In a hall wider than the sensor's range the known disc's frontier is one ring whose centroid is the robot
    itself: the centroid goal was reached at once, marked visited, and the run ended all_blacklisted at 9 %
    coverage (he_84537130, 3.9 m travelled). The goal must lie on the ring."""
    res = 0.05
    n = 200
    yy, xx = np.mgrid[0:n, 0:n]
    tri = np.full((n, n), UNKNOWN, np.uint8)
    tri[(yy - 100) ** 2 + (xx - 100) ** 2 <= 60 ** 2] = FREE       # a known disc of 3 m round the robot
    robot = (100.5 * res, 100.5 * res)
    e = NearestExplorer()
    goal = e.step(snapshot(tri, robot, res), 0.0, 0.0)
    assert isinstance(goal, Goal)
    assert np.hypot(goal.x_m - robot[0], goal.y_m - robot[1]) > 2.0


def test_a_corridor_too_narrow_for_a_passable_region_is_gone_to_once_the_rest_is_blacklisted():
    # A 0.8 m corridor ends in a passable frontier four cells wide, under ``min_region_m``: only the free-cell
    # base sees it (he_e3fb5a6f). With the room's own frontier blacklisted, nearest must fall through to that base rather
    # than end ``all_blacklisted``.
    from test_explore_support import grid
    tri = grid(80, 160, OCCUPIED)
    tri[10:70, 10:90] = FREE
    tri[10:70, 10:30] = UNKNOWN                   # the unexplored left of the room: the region that fails
    tri[32:48, 90:120] = FREE                     # a 0.8 m corridor out of its right wall
    tri[32:48, 120:150] = UNKNOWN
    snap = snapshot(tri, (3.0, 2.0))
    e = NearestExplorer()
    first = e.step(snap, 0.0, 0.0)
    assert isinstance(first, Goal) and first.x_m < 2.0
    e.report(first, "failed")
    second = e.step(snap, 0.1, 0.0)
    assert isinstance(second, Goal) and second.x_m > 4.0
    e.report(second, "failed")
    done = e.step(snap, 0.2, 0.0)
    assert isinstance(done, Done) and done.reason == "all_blacklisted"
