"""Ours: frontier cells, Algorithm 1, the rescue's greedy path-cost choice, blacklist, hysteresis, termination."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from test_explore_support import grid, snapshot

from runtime.explore import make_explorer
from runtime.explore.config import ExploreConfig, FrontierConfig
from runtime.explore.frontier import FrontierExplorer
from runtime.explore.frontier_cells import frontier_mask, group_cells
from runtime.explore.rescue import rescue
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN
from runtime.messages import Done, Goal

RES = 0.05


def corridor(w: int = 300) -> np.ndarray:
    """A 2 m wide, walled corridor open to unknown space at both ends (x < 0.5 m and x > w*5cm - 0.5 m)."""
    tri = grid(60, w, OCCUPIED)
    tri[10:50, :] = FREE
    tri[10:50, :10] = UNKNOWN
    tri[10:50, w - 10:] = UNKNOWN
    return tri


def behind_the_wall() -> np.ndarray:
    """Robot's room on the left; a frontier straight through the wall (1 m away, 9 m by path) and one down the
    room (4 m by path)."""
    tri = grid(140, 220, OCCUPIED)
    tri[5:135, 5:215] = FREE
    tri[5:110, 100:106] = OCCUPIED              # the dividing wall, door at the top (y > 5.5 m)
    tri[5:40, 110:140] = UNKNOWN                # pocket just right of the wall
    tri[5:40, 5:12] = UNKNOWN                   # strip at the far left
    return tri


def test_frontier_cells_are_cells_on_the_inflated_grid_next_to_unknown():
    snap = snapshot(corridor(), (7.5, 1.5))
    mask = frontier_mask(snap, 0) > 0
    ys, xs = np.nonzero(mask)
    assert ys.size > 0 and np.all(snap.tri[ys, xs] == FREE) and not snap.lethal[ys, xs].any()
    near_unknown = cv2.dilate((snap.tri == UNKNOWN).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert np.all(near_unknown[ys, xs])
    assert set(np.unique(xs)) == {10, 289}      # the first free column at each end
    # the fallback base takes every free cell, inside the inflation too, but not those hugging a wall
    wide = frontier_mask(snap, 0, base="free", wall_gap_cells=2) > 0
    ys, xs = np.nonzero(wide)
    assert mask[wide].sum() == mask.sum() and snap.lethal[ys, xs].any()
    assert not wide[10:12, :].any() and not wide[48:50, :].any()   # within 2 cells of the corridor walls
    assert wide[12:48, 10].all()


def test_denoise_drops_a_one_cell_spur_and_an_unknown_speck():
    tri = corridor()
    tri[30, 150] = UNKNOWN                       # a speck between beams in the middle of known space
    tri[50:60, 170:230] = UNKNOWN                # an unexplored side opening ...
    tri[50:60, 200] = FREE                       # ... with a beam-wide free spur poking into it
    snap = snapshot(tri, (7.5, 1.5))
    raw = frontier_mask(snap, 0) > 0
    clean = frontier_mask(snap, 3) > 0
    assert raw[29:32, 149:152].any() and not clean[29:32, 149:152].any()
    assert raw[50:60, 200].any() and not clean[50:60, 200].any()
    assert clean[:, 10].any() and clean[:, 289].any()             # the real frontiers survive


def test_cropped_mask_equals_the_whole_grid_computation():
    rng = np.random.default_rng(3)
    tri = np.where(rng.random((120, 150)) < 0.03, OCCUPIED, FREE).astype(np.uint8)
    tri[rng.random((120, 150)) < 0.25] = UNKNOWN
    tri[:, :40] = UNKNOWN
    snap = snapshot(tri, (4.0, 3.0))
    k3 = np.ones((3, 3), np.uint8)
    unk = (snap.tri == UNKNOWN).astype(np.uint8) * 255
    for base, cells in (("passable", (snap.tri == FREE) & ~snap.lethal), ("free", snap.tri == FREE)):
        ok = cells.astype(np.uint8) * 255
        want = cv2.morphologyEx(ok, cv2.MORPH_OPEN, k3) & cv2.dilate(cv2.morphologyEx(unk, cv2.MORPH_OPEN, k3), k3)
        np.testing.assert_array_equal(frontier_mask(snap, 3, base), want)
        np.testing.assert_array_equal(frontier_mask(snap, 0, base), ok & cv2.dilate(unk, k3))
    walls = cv2.dilate((snap.tri == OCCUPIED).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    np.testing.assert_array_equal(frontier_mask(snap, 3, "free", 2), np.where(walls, 0, frontier_mask(snap, 3, "free")))


@pytest.mark.parametrize("seed", range(4))
def test_algorithm_1_gives_the_partition_of_connected_components(seed):
    rng = np.random.default_rng(seed)
    mask = (rng.random((70, 90)) < 0.3).astype(np.uint8) * 255
    cells, labels, sizes = group_cells(mask)
    n, ref = cv2.connectedComponents(mask, connectivity=8)
    assert sizes.shape[0] == n - 1 and cells.shape[0] == np.count_nonzero(mask)
    theirs = ref[cells[:, 0], cells[:, 1]]
    pairs = set(zip(labels.tolist(), theirs.tolist()))
    assert len(pairs) == n - 1                                   # a bijection between the two labellings
    np.testing.assert_array_equal(np.bincount(labels), sizes)
    big = group_cells(mask, min_cells=5)[2]
    np.testing.assert_array_equal(np.sort(big), np.sort(sizes[sizes >= 5]))


def test_rescue_chooses_by_path_distance_not_straight_line():
    snap = snapshot(behind_the_wall(), (4.5, 1.0))
    result = rescue(snap)
    best = result.goals_xy_m[result.order[0]]
    assert best[0] < 1.5                                          # the far-left strip, 4 m down the room
    pocket = result.goals_xy_m[:, 0] > 5.0
    assert pocket.any()                                           # the pocket is a candidate ...
    straight = np.hypot(*(result.goals_xy_m - [4.5, 1.0]).T)
    assert straight[pocket].min() < straight[result.order[0]]     # ... nearer in a straight line ...
    assert result.path_m[pocket].min() > 8.0                      # ... but 9 m away through the door


def test_rescue_goal_is_reachable_and_outside_the_inflation():
    snap = snapshot(behind_the_wall(), (4.5, 1.0))
    goal = FrontierExplorer().step(snap, 0.0, 0.0)
    assert isinstance(goal, Goal)
    iy, ix = snap.geometry.cell_of(goal.x_m, goal.y_m)
    assert np.isfinite(snap.reach_m[iy, ix]) and not snap.lethal[iy, ix] and snap.tri[iy, ix] == FREE


def test_a_failed_goal_is_blacklisted_and_a_preempted_one_is_not():
    snap = snapshot(corridor(), (6.0, 1.5))                      # left end nearer
    e = FrontierExplorer()
    first = e.step(snap, 0.0, 0.0)
    assert first.x_m < 2.0
    e.report(first, "preempted")
    again = e.step(snap, 0.1, 0.0)
    assert isinstance(again, Goal) and np.hypot(again.x_m - first.x_m, again.y_m - first.y_m) < 0.5
    e.report(again, "failed")
    other = e.step(snap, 0.2, 0.0)
    assert isinstance(other, Goal)
    assert np.hypot(other.x_m - first.x_m, other.y_m - first.y_m) > 0.5
    assert e.blacklist.contains(first.x_m, first.y_m) and len(e.blacklist) == 1


def test_reaching_a_goal_marks_it_visited():
    snap = snapshot(corridor(), (6.0, 1.5))
    e = FrontierExplorer()
    first = e.step(snap, 0.0, 0.0)
    e.report(first, "reached")
    nxt = e.step(snap, 0.1, 0.0)
    assert isinstance(nxt, Goal) and np.hypot(nxt.x_m - first.x_m, nxt.y_m - first.y_m) > 0.5
    assert e.visited.contains(first.x_m, first.y_m)


def test_hysteresis_keeps_the_goal_against_a_slightly_cheaper_one_and_switches_for_a_clearly_cheaper_one():
    tri = corridor()
    e = FrontierExplorer()
    first = e.step(snapshot(tri, (7.2, 1.5)), 0.0, 0.0)          # 15 m corridor: left end 0.3 m nearer
    assert first.x_m < 2.0
    # the robot drifts right: the right end becomes cheaper by 0.5 m (< hysteresis 1 m): keep
    assert e.step(snapshot(tri, (7.75, 1.5)), 1.5, 0.5) is None
    assert e.last.status == "keep"
    # further right: the right end is now 2 m cheaper: switch
    switched = e.step(snapshot(tri, (8.5, 1.5)), 3.0, 1.3)
    assert isinstance(switched, Goal) and switched.x_m > 13.0
    # no re-check before the replan period, even though the left end is now much cheaper
    assert e.step(snapshot(tri, (3.0, 1.5)), 3.5, 1.5) is None


def test_the_goal_is_dropped_once_its_frontier_is_explored():
    tri = corridor()
    e = FrontierExplorer()
    first = e.step(snapshot(tri, (7.2, 1.5)), 0.0, 0.0)
    assert first.x_m < 2.0
    explored = tri.copy()
    explored[10:50, :10] = OCCUPIED                               # the left end turned out to be a wall
    nxt = e.step(snapshot(explored, (7.2, 1.5)), 1.5, 0.5)
    assert isinstance(nxt, Goal) and nxt.x_m > 13.0


def test_replanning_waits_for_the_period_unless_a_report_came():
    tri = corridor()
    e = FrontierExplorer(ExploreConfig(frontier=FrontierConfig(replan_period_s=5.0)))
    first = e.step(snapshot(tri, (7.2, 1.5)), 0.0, 0.0)
    assert e.step(snapshot(tri, (12.0, 1.5)), 1.0, 5.0) is None   # clearly better elsewhere, but not due
    assert e.last.status == "goal"                                 # (nothing was evaluated)
    e.report(first, "preempted")
    assert isinstance(e.step(snapshot(tri, (12.0, 1.5)), 1.1, 5.0), Goal)


def test_no_frontier_all_blacklisted_and_waiting():
    closed = corridor()
    closed[10:50, :10] = OCCUPIED
    closed[10:50, -10:] = OCCUPIED
    done = make_explorer("frontier").step(snapshot(closed, (7.2, 1.5)), 0.0, 0.0)
    assert isinstance(done, Done) and done.reason == "no_frontier"

    e = FrontierExplorer()
    snap = snapshot(corridor(), (7.2, 1.5))
    out = e.step(snap, 0.0, 0.0)
    steps = 0
    while isinstance(out, Goal):
        e.report(out, "failed")
        out = e.step(snap, 0.1 * steps, 0.0)
        steps += 1
        assert steps < 50
    assert isinstance(out, Done) and out.reason == "all_blacklisted" and steps >= 2

    boxed = corridor()
    boxed[25:35, 140:160] = FREE
    boxed[10:50, 130:170] = OCCUPIED
    boxed[29:31, 149:151] = FREE                                  # the robot's cell, deep in the inflation
    e = FrontierExplorer()
    assert e.step(snapshot(boxed, (7.5, 1.5)), 0.0, 0.0) is None and e.last.status == "wait"


def test_coverage_ends_exploration_only_with_a_boundary():
    tri = corridor()
    inside = np.zeros(tri.shape, bool)
    inside[:, 20:280] = True                                      # the site ends short of the open ends
    e = make_explorer("frontier")
    done = e.step(snapshot(tri, (7.2, 1.5), boundary=inside), 0.0, 0.0)
    assert isinstance(done, Done) and done.reason == "coverage"
    assert isinstance(make_explorer("frontier").step(snapshot(tri, (7.2, 1.5)), 0.0, 0.0), Goal)


def test_frontiers_outside_the_boundary_are_ignored():
    tri = corridor()
    inside = np.zeros(tri.shape, bool)
    inside[:, 150:] = True                                        # only the right half is the site
    tri2 = tri.copy()
    tri2[10:50, 150:] = UNKNOWN
    tri2[10:50, 150:160] = FREE
    e = FrontierExplorer(ExploreConfig())
    goal = e.step(snapshot(tri2, (7.2, 1.5), boundary=inside), 0.0, 0.0)
    assert isinstance(goal, Goal) and goal.x_m > 7.4              # not the nearer left end


def test_passable_cost_is_free_and_outside_the_inflation():
    """The masks rely on the cost layer's contract: cost <= 252 exactly where FREE and not lethal."""
    for tri in (corridor(), behind_the_wall()):
        snap = snapshot(tri, (4.5, 1.0))
        np.testing.assert_array_equal(snap.cost <= 252, (snap.tri == FREE) & ~snap.lethal)


def test_frontiers_out_of_reach_are_candidates_marked_unreachable():
    tri = behind_the_wall()
    tri[105:135, 100:106] = OCCUPIED                              # close the door: the pocket is cut off
    snap = snapshot(tri, (4.5, 1.0))
    result = rescue(snap)
    pocket = result.centres_xy_m[:, 0] > 5.0
    assert pocket.any() and not result.reachable[pocket].any() and np.isinf(result.cost[pocket]).all()
    assert np.isnan(result.goals_xy_m[pocket]).all() and (result.goal_cells[pocket] == -1).all()
    best = result.order[0]
    assert result.reachable[best] and result.goals_xy_m[best][0] < 1.5
    goal = FrontierExplorer().step(snap, 0.0, 0.0)
    assert isinstance(goal, Goal) and goal.x_m < 1.5


def test_a_frontier_behind_an_opening_narrower_than_the_robot_is_reached_from_its_mouth():
    tri = grid(100, 160, OCCUPIED)
    tri[5:95, 5:100] = FREE                                       # the robot's room
    tri[40:50, 100:150] = FREE                                    # a 0.5 m passage (the robot is 0.58 m wide)
    tri[40:50, 130:150] = UNKNOWN                                 # ... not seen to its end
    snap = snapshot(tri, (2.0, 2.0))
    assert not np.isfinite(snap.reach_m[40:50, 100:130]).any()    # nothing in the passage is reachable
    goal = FrontierExplorer().step(snap, 0.0, 0.0)
    assert isinstance(goal, Goal)
    iy, ix = snap.geometry.cell_of(goal.x_m, goal.y_m)
    assert np.isfinite(snap.reach_m[iy, ix]) and not snap.lethal[iy, ix]
    done = FrontierExplorer().step(snapshot(np.where(tri == UNKNOWN, FREE, tri).astype(np.uint8), (2.0, 2.0)),
                                   0.0, 0.0)
    assert isinstance(done, Done) and done.reason == "no_frontier"


def test_viewpoints_see_their_frontier_through_no_wall():
    from runtime.explore.frontier_cells import NO_AVOID, snap_to_reach
    tri = grid(100, 120, OCCUPIED)
    tri[5:95, 5:115] = FREE
    tri[5:60, 60:62] = OCCUPIED                                   # a thin wall (the way round is at the top) ...
    tri[20:40, 62:70] = UNKNOWN                                   # ... with unknown right behind it
    snap = snapshot(tri, (1.0, 1.0))
    cells = np.array([[30, 62]], np.int32)                        # an unknown-side cell hugging the wall
    out, path = snap_to_reach(cells, snap.reach_m, snap.tri, snap.cost, 40, NO_AVOID, 0.0)
    assert out[0, 1] >= 70 and np.isfinite(path[0])              # on its own side, not 0.5 m away through the wall
    assert snap.cost[out[0, 0], out[0, 1]] == 0                   # and clear of the cost ramp
    out, path = snap_to_reach(cells, snap.reach_m, snap.tri, snap.cost, 5, NO_AVOID, 0.0)
    assert out[0, 0] == -1 and np.isinf(path[0])                  # nothing that sees it within 0.25 m


def test_the_goal_is_kept_while_its_frontier_remains_when_the_frontier_changes_shape():
    tri = corridor()
    e = FrontierExplorer()
    first = e.step(snapshot(tri, (7.2, 1.5)), 0.0, 0.0)
    assert first.x_m < 2.0
    longer = tri.copy()
    longer[40:50, 10:16] = UNKNOWN                                # the left frontier changes shape: its centre moves
    assert e.step(snapshot(longer, (7.2, 1.5)), 1.5, 0.5) is None and e.last.status == "keep"


def test_a_frontier_only_the_raw_mask_sees_is_explored_not_declared_done():
    # The end of a fan of beams, as on a rotated grid: the known room ends in a one-cell unknown sliver, a
    # one-cell free fringe beyond it, then unknown space. The opening removes both the sliver and the fringe, so the
    # denoised pipeline sees no frontier at all; the explorer must retry without the opening, not stop.
    tri = grid(80, 200, OCCUPIED)
    tri[5:75, 5:195] = FREE
    tri[5:75, 120] = UNKNOWN                     # the sliver between diverging beams
    tri[5:75, 122:195] = UNKNOWN                 # the unexplored rest, beyond the one-cell fringe at column 121
    snap = snapshot(tri, (2.0, 2.0))
    assert not rescue(snap, FrontierConfig()).reachable.any()
    assert not rescue(snap, FrontierConfig(), base="free").reachable.any()
    step = FrontierExplorer(ExploreConfig()).step(snap, 0.0, 0.0)
    assert isinstance(step, Goal)
    assert step.x_m > 5.0                        # towards the sliver (x = 6 m), not anywhere in the room


def test_a_corridor_too_narrow_for_a_passable_frontier_is_explored_once_the_rest_is_blacklisted():
    # A 0.7 m corridor leaves a passable channel two cells wide: its end is a frontier under ``min_group_m`` on
    # the inflated grid, denoised or not, and only the free-cell base sees it. With the room's own frontier
    # blacklisted the explorer must fall through to that base, not end ``all_blacklisted`` (he_e3fb5a6f: 58 %).
    tri = grid(80, 160, OCCUPIED)
    tri[10:70, 10:90] = FREE                      # the room, 4 x 3 m
    tri[10:70, 10:30] = UNKNOWN                   # the unexplored left of it: the frontier that fails
    tri[33:47, 90:120] = FREE                     # a 0.7 m corridor out of its right wall, 1.5 m long
    tri[33:47, 120:150] = UNKNOWN                 # ... into unknown space
    snap = snapshot(tri, (3.0, 2.0))
    assert rescue(snap, FrontierConfig(denoise_cells=0)).goals_xy_m.shape[0] == 1     # the room's frontier only
    e = FrontierExplorer()
    first = e.step(snap, 0.0, 0.0)
    assert isinstance(first, Goal) and first.x_m < 2.0
    e.report(first, "failed")
    second = e.step(snap, 0.1, 0.0)
    assert isinstance(second, Goal) and second.x_m > 4.0                              # towards the corridor
    assert e.last.extra["base"] == "free"
    e.report(second, "failed")
    done = e.step(snap, 0.2, 0.0)
    assert isinstance(done, Done) and done.reason == "all_blacklisted"


def _pocket_behind_a_slot() -> np.ndarray:
    """A room whose right wall has a 0.45 m slot (narrower than the robot) into an unseen pocket: its frontier
    is looked at from the room (the fallback base), never stood at."""
    tri = grid(100, 120, OCCUPIED)
    tri[5:95, 5:115] = FREE
    tri[5:95, 60:64] = OCCUPIED
    tri[40:49, 60:64] = FREE                                      # the slot, 9 cells
    tri[20:70, 64:90] = UNKNOWN                                   # the pocket behind it
    return tri


def test_a_view_point_is_placed_nowhere_near_a_given_point():
    from runtime.explore.frontier_cells import NO_AVOID, snap_to_reach
    snap = snapshot(_pocket_behind_a_slot(), (1.5, 2.2))
    cells = np.array([[44, 63]], np.int32)                        # the slot's last cell, beside the pocket
    first, path = snap_to_reach(cells, snap.reach_m, snap.tri, snap.cost, 40, NO_AVOID, 0.0)
    assert first[0, 0] >= 0 and np.isfinite(path[0])
    again, path = snap_to_reach(cells, snap.reach_m, snap.tri, snap.cost, 40, first.astype(float), 100.0)
    assert again[0, 0] >= 0 and np.isfinite(path[0])
    assert np.hypot(*(again[0] - first[0]).astype(float)) > 10.0  # outside the 10-cell circle
    everywhere, path = snap_to_reach(cells, snap.reach_m, snap.tri, snap.cost, 40, first.astype(float), 1e6)
    assert everywhere[0, 0] == -1 and np.isinf(path[0])


def test_a_pocket_still_unseen_from_a_reached_view_point_is_looked_at_from_another():
    """dm_train_484_c14 and he_1605d751: the robot stood at the view point of a pocket behind an opening narrower
    than itself, saw part of it, and the run ended ``all_blacklisted`` with the rest unseen (the cluster's one
    view point was visited). Now the next view point lies outside the visited circle."""
    snap = snapshot(_pocket_behind_a_slot(), (1.5, 2.2))
    e = FrontierExplorer()
    first = e.step(snap, 0.0, 0.0)
    assert isinstance(first, Goal) and first.x_m < 3.0            # in the room, looking through the slot
    e.report(first, "reached")
    second = e.step(snap, 0.1, 0.0)
    assert isinstance(second, Goal), second
    assert np.hypot(second.x_m - first.x_m, second.y_m - first.y_m) > e._cfg.visited_radius_m
    assert second.x_m < 3.0


def test_frontier_scan2d_seed7_looks_into_a_slot_from_one_place_after_another():
    """dm_train_484_c14: a 0.35 m slot 3.7 m long runs on from a room's corner, flush with its wall, seen only
    along its length from its mouth. The one view point of its frontier was reached and visited, the run ended
    ``all_blacklisted`` at 0.943 (of 0.987 observable). Now each next view point lies outside the visited circles,
    along the wall, each seeing deeper: 0.950 (when this was written) by 32 s."""
    from drivers.sim.harness.lockstep import LockstepSim, RunSpec
    from drivers.sim.harness.runs import consistent, load_config
    slot_map = Path(__file__).resolve().parent / "fixtures" / "maps" / "collisions" / "dm_train_484_c14.yaml"
    settings, sim = consistent(*load_config(None), "scan2d")
    result = LockstepSim(RunSpec(map_yaml=slot_map, explorer="frontier", seed=7, max_sim_s=60.0), settings,
                         sim).run()
    assert result.collisions == 0
    assert result.curve[-1][1] >= 0.95
