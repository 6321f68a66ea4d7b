"""explore_lite: the numba port against a plain transcription of the C++, and the original's choices on
hand-made scenes (cost and its units quirk, size filter, 4-/8-neighbourhoods, blacklist, timer, progress)."""
from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from test_explore_support import grid, snapshot

from runtime.explore.config import ExploreConfig, ExploreLiteConfig
from runtime.explore.explore_lite import ExploreLiteExplorer, frontier_costs
from runtime.explore.explore_lite_search import FrontierSearch, costmap_lut
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN
from runtime.messages import Done, Goal

RES = 0.05


# --- an independent, line-by-line transcription of FrontierSearch::searchFrom -----------------------------

def reference_search(cm: np.ndarray, pos: int, res: float) -> list[dict]:
    h, w = cm.shape
    flat = cm.ravel()
    n = h * w

    def nhood4(i):
        out = []
        if i % w > 0:
            out.append(i - 1)
        if i % w < w - 1:
            out.append(i + 1)
        if i >= w:
            out.append(i - w)
        if i < w * (h - 1):
            out.append(i + w)
        return out

    def nhood8(i):
        out = nhood4(i)
        if i % w > 0 and i >= w:
            out.append(i - 1 - w)
        if i % w > 0 and i < w * (h - 1):
            out.append(i - 1 + w)
        if i % w < w - 1 and i >= w:
            out.append(i + 1 - w)
        if i % w < w - 1 and i < w * (h - 1):
            out.append(i + 1 + w)
        return out

    def world(i):
        return ((i % w) + 0.5) * res, ((i // w) + 0.5) * res

    def nearest_cell(start):
        seen = {start}
        q = deque([start])
        while q:
            i = q.popleft()
            if flat[i] == 0:
                return i
            for nb in nhood8(i):
                if nb not in seen:
                    seen.add(nb)
                    q.append(nb)
        return None

    frontier_flag = np.zeros(n, bool)
    visited = np.zeros(n, bool)

    def is_new(i):
        if flat[i] != 255 or frontier_flag[i]:
            return False
        return any(flat[nb] == 0 for nb in nhood4(i))

    def build(initial):
        out = {"size": 1, "cx": 0.0, "cy": 0.0, "min_distance": np.inf, "initial": world(initial),
               "cells": [initial]}
        rx, ry = world(pos)
        q = deque([initial])
        while q:
            i = q.popleft()
            for nb in nhood8(i):
                if is_new(nb):
                    frontier_flag[nb] = True
                    wx, wy = world(nb)
                    out["cells"].append(nb)
                    out["size"] += 1
                    out["cx"] += wx
                    out["cy"] += wy
                    d = np.hypot(rx - wx, ry - wy)
                    if d < out["min_distance"]:
                        out["min_distance"] = d
                        out["middle"] = (wx, wy)
                    q.append(nb)
        out["cx"] /= out["size"]
        out["cy"] /= out["size"]
        return out

    seed = nearest_cell(pos)
    seed = pos if seed is None else seed
    frontiers = []
    q = deque([seed])
    visited[seed] = True
    while q:
        i = q.popleft()
        for nb in nhood4(i):
            if flat[nb] <= flat[i] and not visited[nb]:
                visited[nb] = True
                q.append(nb)
            elif is_new(nb):
                frontier_flag[nb] = True
                frontiers.append(build(nb))
    return frontiers


@pytest.mark.parametrize("seed", range(5))
def test_port_matches_the_transcription_on_random_maps(seed):
    rng = np.random.default_rng(seed)
    tri = np.where(rng.random((45, 60)) < 0.06, OCCUPIED, FREE).astype(np.uint8)
    tri[rng.random((45, 60)) < 0.12] = UNKNOWN
    tri[:, :15] = UNKNOWN
    snap = snapshot(tri, (2.0 + rng.random(), 1.0 + rng.random()))
    iy, ix = snap.robot_cell
    ref = reference_search(costmap_lut()[tri], iy * 60 + ix, RES)
    stats, cells, starts = FrontierSearch().search(snap)
    assert len(ref) == stats.shape[0] > 3
    for k, f in enumerate(ref):
        assert stats[k, 0] == f["size"]
        np.testing.assert_allclose(stats[k, 1:4], [f["cx"], f["cy"], f["min_distance"]], atol=1e-9)
        np.testing.assert_allclose(stats[k, 6:8], f["initial"], atol=1e-12)
        if f["size"] > 1:
            np.testing.assert_allclose(stats[k, 4:6], f["middle"], atol=1e-12)
        assert cells[starts[k]:starts[k + 1]].tolist() == f["cells"]


# --- hand-made scenes ---------------------------------------------------------------------------------------

def room_with_openings(openings: list[tuple[int, int, int]], h: int = 120, w: int = 260) -> np.ndarray:
    """A walled free room; each opening (column, row0, row1) in the left or right wall leads to unknown space."""
    tri = grid(h, w, UNKNOWN)
    tri[10:h - 10, 10:w - 10] = FREE
    tri[8:10, 8:w - 8] = tri[h - 10:h - 8, 8:w - 8] = OCCUPIED
    tri[8:h - 8, 8:10] = tri[8:h - 8, w - 10:w - 8] = OCCUPIED
    for col, r0, r1 in openings:
        tri[r0:r1, col:col + 2] = FREE
    return tri


def test_cost_keeps_the_original_units_quirk_and_the_ablation_removes_it():
    # near: a 20-cell frontier ~1 m from the robot; far: a 60-cell one ~11 m away
    tri = room_with_openings([(8, 50, 70), (250, 30, 90)])
    snap = snapshot(tri, (1.5, 3.0))
    lite = ExploreLiteExplorer()
    goal = lite.step(snap, 0.0, 0.0)
    assert isinstance(goal, Goal) and goal.x_m > 11.0            # 3*11*0.05 - 60*0.05 < 3*1*0.05 - 20*0.05
    stats, _, _ = FrontierSearch().search(snap)
    cost = frontier_costs(stats, RES, 3.0, 1.0, True)
    np.testing.assert_allclose(cost, 3.0 * stats[:, 3] * RES - stats[:, 0] * RES)
    fixed = ExploreLiteExplorer(ExploreConfig(explore_lite=ExploreLiteConfig(distance_times_resolution=False)))
    goal = fixed.step(snap, 0.0, 0.0)
    assert isinstance(goal, Goal) and goal.x_m < 1.0              # 3*1 - 1.0 < 3*11 - 3.0


def test_frontiers_are_unknown_cells_and_the_goal_is_the_adapted_centroid():
    tri = room_with_openings([(8, 50, 70)])
    snap = snapshot(tri, (3.0, 3.0))
    lite = ExploreLiteExplorer()
    goal = lite.step(snap, 0.0, 0.0)
    cells = lite.last.frontier_cells
    assert np.all(tri[cells[:, 0], cells[:, 1]] == UNKNOWN)
    assert set(cells[:, 1].tolist()) == {7}                       # the unknown column beyond the opening
    centroid = lite.last.clusters_xy_m[0]
    # the centroid quirk: the first cell is counted in the size but left out of the sum
    xs, ys = (cells[:, 1] + 0.5) * RES, (cells[:, 0] + 0.5) * RES
    assert centroid[1] == pytest.approx((ys.sum() - ys[0]) / len(ys))
    # the centroid is in unknown space: the adapter moved it onto the nearest safe cell, inside 0.5 m
    assert tri[snap.geometry.cell_of(*centroid)] == UNKNOWN
    assert np.hypot(goal.x_m - centroid[0], goal.y_m - centroid[1]) <= 0.5
    assert goal.info_gain == pytest.approx(20 * RES)


def test_frontiers_under_the_minimum_size_are_dropped():
    small = room_with_openings([(8, 50, 64)])                     # 14 cells = 0.70 m < 0.75 m
    done = ExploreLiteExplorer().step(snapshot(small, (3.0, 3.0)), 0.0, 0.0)
    assert isinstance(done, Done) and done.reason == "no_frontier"
    ok = room_with_openings([(8, 50, 65)])                        # 15 cells = 0.75 m
    assert isinstance(ExploreLiteExplorer().step(snapshot(ok, (3.0, 3.0)), 0.0, 0.0), Goal)


def test_flood_is_four_connected_and_frontiers_grow_eight_connected():
    tri = grid(60, 60, OCCUPIED)
    tri[5:30, 5:30] = FREE                                        # robot's room
    tri[30:55, 30:55] = FREE                                      # touches it only at a corner
    tri[40:55, 55:60] = UNKNOWN                                   # frontier of the second room only
    snap = snapshot(tri, (0.8, 0.8))
    done = ExploreLiteExplorer().step(snap, 0.0, 0.0)
    assert isinstance(done, Done) and done.reason == "no_frontier"
    # a diagonal chain of unknown cells, each with a free 4-neighbour, is one frontier (8-connected growth)
    tri = grid(60, 60, OCCUPIED)
    tri[5:55, 5:55] = FREE
    for k in range(20):
        tri[30 + k, 10 + k] = UNKNOWN
    stats, _, _ = FrontierSearch().search(snapshot(tri, (2.0, 0.5)))
    assert stats.shape[0] == 1 and stats[0, 0] == 20


def test_blacklist_box_is_five_cells_and_a_failure_blacklists_the_centroid():
    tri = room_with_openings([(8, 50, 70), (250, 40, 80)])
    snap = snapshot(tri, (1.5, 3.0))
    lite = ExploreLiteExplorer(ExploreConfig(explore_lite=ExploreLiteConfig(distance_times_resolution=False)))
    first = lite.step(snap, 0.0, 0.0)
    assert first.x_m < 1.0
    lite.report(first, "failed")
    target = lite.last.clusters_xy_m[0]
    assert lite.blacklist.contains(target[0] + 0.24, target[1] - 0.24)
    assert not lite.blacklist.contains(target[0] + 0.26, target[1])
    second = lite.step(snap, 0.1, 0.0)                            # replans at once after a result
    assert isinstance(second, Goal) and second.x_m > 11.0
    lite.report(second, "failed")
    done = lite.step(snap, 0.2, 0.0)
    assert isinstance(done, Done) and done.reason == "all_blacklisted"
    assert lite.step(snap, 9.0, 0.0) is done


def test_a_preempted_goal_is_not_blacklisted_and_the_same_goal_is_not_resent():
    tri = room_with_openings([(8, 50, 70)])
    snap = snapshot(tri, (3.0, 3.0))
    lite = ExploreLiteExplorer()
    first = lite.step(snap, 0.0, 0.0)
    lite.report(first, "preempted")
    assert len(lite.blacklist) == 0
    assert lite.step(snap, 0.1, 0.0) is None and lite.last.status == "keep"   # replanned at once: same goal


def test_timer_replans_at_a_third_of_a_hertz_and_does_not_resend_the_same_goal():
    tri = room_with_openings([(8, 50, 70)])
    lite = ExploreLiteExplorer()
    snap = snapshot(tri, (3.0, 3.0))
    first = lite.step(snap, 0.0, 0.0)
    assert isinstance(first, Goal) and first.y_m < 4.0
    better = room_with_openings([(8, 50, 70), (8, 80, 110)])      # a bigger frontier appears
    nearer = snapshot(better, (3.0, 4.9))
    assert lite.step(nearer, 1.0, 0.0) is None and lite.step(nearer, 3.0, 0.0) is None    # not due before 3.03 s
    assert lite.last.status == "goal"                             # nothing was evaluated since t = 0
    second = lite.step(nearer, 3.1, 0.0)
    assert isinstance(second, Goal) and second.y_m > 4.0
    assert lite.step(nearer, 3.2, 0.0) is None                    # not due again ...
    assert lite.step(nearer, 6.1, 0.0) is None and lite.last.status == "keep"   # ... and then the same goal


def test_no_progress_for_thirty_seconds_blacklists_the_goal():
    tri = room_with_openings([(8, 50, 70), (250, 40, 80)])
    snap = snapshot(tri, (1.5, 3.0))
    lite = ExploreLiteExplorer(ExploreConfig(explore_lite=ExploreLiteConfig(distance_times_resolution=False)))
    first = lite.step(snap, 0.0, 0.0)
    t, out = 0.0, None
    while out is None and t < 60.0:
        t += 1.0
        out = lite.step(snap, t, 0.0)                             # the robot never gets nearer
    assert isinstance(out, Goal) and out.x_m > 11.0 and 30.0 < t <= 34.0
    assert lite.blacklist.contains(*lite.last.clusters_xy_m[np.argmin(lite.last.costs)])
    assert first.x_m < 1.0


def test_waits_for_a_map_and_has_no_stuck_rule_by_default():
    lite = ExploreLiteExplorer()
    empty = snapshot(grid(40, 40), (1.0, 1.0))
    assert lite.step(empty, 0.0, 0.0) is None and lite.last.status == "wait"
    assert "stuck" not in ExploreLiteConfig().ends_on
