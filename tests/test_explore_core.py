"""What every explorer shares: the goal adapter, the blacklists, termination, the config and the registry."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import REPO
from test_explore_support import grid, snapshot

from runtime.config import ConfigError
from runtime.explore import base, make_explorer
from runtime.explore.blacklist import BoxBlacklist, RadiusBlacklist
from runtime.explore.config import (AdapterConfig, ExploreConfig, FrontierConfig, TerminationConfig,
                                    explore_config_from_toml, load_explore_config)
from runtime.explore.goal_adapter import GoalAdapter
from runtime.explore.termination import TerminationMonitor
from runtime.mapping.config import MappingConfig
from runtime.mapping.inflation import InflationRadii
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN
from runtime.messages import DONE_REASONS, Done, Goal
from runtime.robot import RobotGeometry


def walled_room(h: int = 80, w: int = 120) -> np.ndarray:
    """A free room with a 2-cell wall all round and an inner wall segment in the middle."""
    tri = grid(h, w, FREE)
    tri[:2, :] = tri[-2:, :] = tri[:, :2] = tri[:, -2:] = OCCUPIED
    tri[20:60, 58:62] = OCCUPIED
    return tri


# --- goal adapter ------------------------------------------------------------------------------------------

def test_adapter_moves_a_goal_out_of_a_wall_to_the_nearest_safe_cell():
    snap = snapshot(walled_room(), (1.0, 2.0))
    adapter = GoalAdapter()
    goal = adapter.snap(snap, 3.0, 2.0)                 # the middle of the inner wall
    assert goal is not None
    iy, ix = snap.geometry.cell_of(*goal)
    assert not snap.lethal[iy, ix] and np.isfinite(snap.reach_m[iy, ix])
    # nearest: the lethal band (the planner's lethal radius, 0.285 m with the 0.66 m passable width, measured from
    # the wall's outer cell centres, 0.075 m off its middle) runs either side of the 0.2 m wall, so the snap lands
    # on the first cell centre past it
    lethal_m = InflationRadii.of(RobotGeometry(), MappingConfig().inflation_margin_m, 0.0, 0.05).lethal_m
    assert 0.075 + lethal_m < abs(goal[0] - 3.0) <= 0.075 + lethal_m + 0.05 and abs(goal[1] - 2.0) < 0.05


def test_adapter_rejects_when_nothing_safe_is_within_the_radius():
    snap = snapshot(walled_room(), (1.0, 2.0))
    assert GoalAdapter(AdapterConfig(snap_radius_m=0.3)).snap(snap, 3.0, 2.0) is None
    assert GoalAdapter().snap(snap, -5.0, -5.0) is None             # off the grid
    assert GoalAdapter().snap(snap, float("nan"), 1.0) is None


def test_adapter_keeps_a_goal_that_is_already_safe_on_its_cell_centre():
    snap = snapshot(walled_room(), (1.0, 2.0))
    assert GoalAdapter().snap(snap, 1.51, 2.02) == pytest.approx((1.525, 2.025))


def test_adapter_never_returns_an_unsafe_cell_in_random_scenes():
    rng = np.random.default_rng(5)
    adapter = GoalAdapter()
    for trial in range(4):
        tri = np.where(rng.random((90, 90)) < 0.02, OCCUPIED, FREE).astype(np.uint8)
        tri[rng.random((90, 90)) < 0.2] = UNKNOWN
        snap = snapshot(tri, (2.2, 2.2))
        for x, y in rng.uniform(0.0, 4.5, (40, 2)):
            out = adapter.snap(snap, x, y)
            if out is None:
                continue
            iy, ix = snap.geometry.cell_of(*out)
            assert snap.tri[iy, ix] == FREE and not snap.lethal[iy, ix] and np.isfinite(snap.reach_m[iy, ix])
            assert np.hypot(out[0] - x, out[1] - y) <= 0.5


def test_unreachable_free_space_is_not_safe():
    tri = walled_room()
    tri[:, 58:62] = OCCUPIED                              # the inner wall now splits the room in two
    snap = snapshot(tri, (1.0, 2.0))
    assert GoalAdapter().snap(snap, 4.5, 2.0) is None     # free, outside the inflation, but on the far side


# --- blacklists -------------------------------------------------------------------------------------------

def test_radius_and_box_blacklists():
    r = RadiusBlacklist(0.5)
    r.add(1.0, 1.0)
    assert r.contains(1.3, 1.3) and not r.contains(1.4, 1.4)
    np.testing.assert_array_equal(r.mask(np.array([[1.0, 1.49], [1.0, 1.51]])), [True, False])
    box = BoxBlacklist(0.25)                              # explore_lite: |dx| and |dy| both under 5 cells
    box.add(0.0, 0.0)
    assert box.contains(0.24, -0.24) and not box.contains(0.25, 0.0) and not box.contains(0.0, -0.3)
    assert len(box) == 1 and RadiusBlacklist(1.0).mask(np.zeros((3, 2))).tolist() == [False] * 3


# --- termination ------------------------------------------------------------------------------------------

def test_stuck_after_thirty_metres_without_new_cells_and_not_before():
    snap = snapshot(walled_room(), (1.0, 2.0))
    mon = TerminationMonitor(TerminationConfig(stuck_time_s=0.0), ("stuck",))
    assert mon.check(snap, 0.0, 0.0) is None
    assert mon.check(snap, 10.0, 29.9) is None
    fired = mon.check(snap, 20.0, 30.0)
    assert fired is not None and fired[0] == "stuck"


def test_new_known_cells_reset_the_stuck_distance():
    tri = walled_room()
    tri[40:, :] = UNKNOWN
    mon = TerminationMonitor(TerminationConfig(stuck_time_s=0.0), ("stuck",))
    assert mon.check(snapshot(tri, (1.0, 1.0)), 0.0, 0.0) is None
    tri2 = tri.copy()
    tri2[40:50, :] = FREE                                 # the robot saw more
    assert mon.check(snapshot(tri2, (1.0, 1.0)), 1.0, 25.0) is None
    assert mon.check(snapshot(tri2, (1.0, 1.0)), 2.0, 54.0) is None     # 29 m since the news
    assert mon.check(snapshot(tri2, (1.0, 1.0)), 3.0, 55.0)[0] == "stuck"


def test_stuck_in_time_budget_and_coverage_rules():
    tri = walled_room()
    snap = snapshot(tri, (1.0, 2.0))
    mon = TerminationMonitor(TerminationConfig(stuck_time_s=60.0), ("stuck",))
    assert mon.check(snap, 0.0, 0.0) is None and mon.check(snap, 59.0, 0.0) is None
    assert mon.check(snap, 60.0, 0.0)[0] == "stuck"
    mon = TerminationMonitor(TerminationConfig(budget_distance_m=100.0, budget_time_s=50.0), ("budget",))
    assert mon.check(snap, 0.0, 99.0) is None
    assert mon.check(snap, 1.0, 100.0)[0] == "budget"
    mon = TerminationMonitor(TerminationConfig(budget_distance_m=0.0, budget_time_s=50.0), ("budget",))
    assert mon.check(snap, 10.0, 1e6) is None and mon.check(snap, 60.0, 0.0)[0] == "budget"
    # coverage needs a boundary (or a known area): without one it never fires
    half = tri.copy()
    half[:, 60:] = UNKNOWN
    inside = np.zeros(tri.shape, bool)
    inside[:, :70] = True
    mon = TerminationMonitor(TerminationConfig(coverage_target=0.9), ("coverage",))
    assert mon.check(snapshot(half, (1.0, 2.0)), 0.0, 0.0) is None
    assert mon.check(snapshot(half, (1.0, 2.0), boundary=inside), 0.0, 0.0) is None       # 60/70 known
    inside[:, 60:] = False
    assert mon.check(snapshot(half, (1.0, 2.0), boundary=inside), 0.0, 0.0)[0] == "coverage"
    known = TerminationMonitor(TerminationConfig(coverage_target=0.9, known_area_m2=10.0), ("coverage",))
    assert known.check(snapshot(half, (1.0, 2.0)), 0.0, 0.0)[0] == "coverage"     # ~11 m^2 free seen


def test_rules_an_explorer_does_not_list_never_fire():
    snap = snapshot(walled_room(), (1.0, 2.0))
    mon = TerminationMonitor(TerminationConfig(), ("budget",))
    assert mon.check(snap, 0.0, 0.0) is None and mon.check(snap, 1e4, 1000.0) is None


# --- config -----------------------------------------------------------------------------------------------

def test_bench_toml_holds_the_documented_ros_values():
    cfg = load_explore_config(REPO / "configs" / "bench.toml")
    lite, rrt = cfg.explore_lite, cfg.rrt
    assert (lite.planner_frequency_hz, lite.progress_timeout_s, lite.potential_scale, lite.gain_scale,
            lite.min_frontier_size_m, lite.blacklist_tolerance_cells) == (0.33, 30.0, 3.0, 1.0, 0.75, 5)
    assert lite.distance_times_resolution and lite.centroid_excludes_initial and lite.ends_on == ("budget",)
    assert (rrt.global_eta_m, rrt.local_eta_m, rrt.meanshift_bandwidth_m, rrt.info_radius_m,
            rrt.info_multiplier, rrt.hysteresis_radius_m, rrt.hysteresis_gain, rrt.costmap_clearing_threshold,
            rrt.delay_after_assignment_s) == (15.0, 1.0, 0.3, 1.0, 3.0, 3.0, 2.0, 70, 0.5)
    assert "coverage" not in rrt.ends_on and not rrt.blacklist_failed
    assert cfg.adapter.snap_radius_m == 0.5 and cfg.termination.stuck_distance_m == 30.0
    assert cfg == ExploreConfig()                         # the file and the dataclass defaults agree


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="explore.frontier.bandwith_m: unknown key"):
        explore_config_from_toml({"explore": {"frontier": {"bandwith_m": 1.0}}})
    with pytest.raises(ConfigError, match="explore.rrt.global_eta_m: expected float"):
        explore_config_from_toml({"explore": {"rrt": {"global_eta_m": "far"}}})
    with pytest.raises(ConfigError, match="ends_on"):
        explore_config_from_toml({"explore": {"nearest": {"ends_on": ["stuck", "bored"]}}})
    with pytest.raises(ConfigError, match="denoise_cells"):
        explore_config_from_toml({"explore": {"frontier": {"denoise_cells": 4}}})
    assert explore_config_from_toml({"other": {"x": 1}}) == ExploreConfig()
    assert FrontierConfig(bandwidth_m=2.0).bandwidth_m == 2.0


# --- registry ---------------------------------------------------------------------------------------------

def test_registry_builds_every_explorer_and_explains_unknown_names():
    for name in ("frontier", "explore-lite", "nearest", "rrt"):
        e = make_explorer(name, ExploreConfig(), 3)
        assert e.name == name and e.last is None
    with pytest.raises(base.UnknownExplorer, match="unknown explorer 'dqn-v9' .*dqn.*explore-lite.*frontier.*hybrid"):
        make_explorer("dqn-v9")                  # (dqn / hybrid are registered: runtime/policy/explorer.py)


def test_registry_is_open(monkeypatch):
    class Idle:
        name = "idle"
        last = None

        def __init__(self, config, seed):
            self.seed = seed

        def step(self, snapshot, now_s, travelled_m):
            return Done(now_s, "no_frontier")

        def report(self, goal, outcome):
            pass

    monkeypatch.setitem(base.BUILTIN, "idle", f"{__name__}:Idle")
    globals()["Idle"] = Idle
    e = make_explorer("idle", None, 7)
    assert e.seed == 7 and "idle" in base.explorer_names()


def test_reports_reject_unknown_outcomes_and_done_is_sticky():
    e = make_explorer("frontier")
    snap = snapshot(walled_room(), (1.0, 2.0))            # fully known: nothing to explore
    done = e.step(snap, 0.0, 0.0)
    assert isinstance(done, Done) and done.reason == "no_frontier" and done.reason in DONE_REASONS
    assert e.step(snap, 5.0, 0.0) is done
    with pytest.raises(ValueError, match="outcome"):
        e.report(Goal(0.0, 1.0, 1.0, "frontier"), "gave_up")


def test_adapter_prefers_a_cell_clear_of_the_cost_ramp():
    snap = snapshot(walled_room(), (1.0, 2.0))
    # 0.33 m right of the inner wall: outside the lethal band (0.31 m) but inside the ramp (to 0.42 m)
    x = 3.1 + 0.33
    iy, ix = snap.geometry.cell_of(x, 2.0)
    assert 0 < snap.cost[iy, ix] < 254
    goal = GoalAdapter().snap(snap, x, 2.0)
    gy, gx = snap.geometry.cell_of(*goal)
    assert snap.cost[gy, gx] == 0 and goal[0] > x and goal[0] - x <= 0.5
    # with nothing clear in reach, the nearest ramp cell will do
    tight = GoalAdapter(AdapterConfig(snap_radius_m=0.05)).snap(snap, x, 2.0)
    assert tight is not None and snap.cost[snap.geometry.cell_of(*tight)] > 0
