"""Settings of the explorers (TOML tables ``[explore.*]``, e.g. in ``configs/bench.toml``).

The baselines' defaults are the values their originals ship (explore_lite's ``explore.launch``, rrt_exploration's
``single.launch``; see ``exploration-baselines.md``): changing one is an ablation and must be reported as such.
Ours (``[explore.frontier]``) are our own choices, each explained where it is defined.

``ends_on`` lists the termination rules (besides the frontier-derived ``no_frontier`` / ``all_blacklisted``) an
explorer applies: ``coverage`` (only with a boundary or a known area), ``stuck`` and ``budget``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..config import ConfigError, from_dict, positive, read_toml
from ..policy.config import PolicyConfig

END_RULES = ("coverage", "stuck", "budget")


def _check_ends_on(ends_on: tuple[str, ...]) -> None:
    for rule in ends_on:
        if rule not in END_RULES:
            raise ValueError(f"ends_on: unknown rule {rule!r} (expected some of {', '.join(END_RULES)})")


@dataclass(frozen=True)
class TerminationConfig:
    """When an explorer gives up or is finished, beyond "nothing left to explore"."""
    stuck_distance_m: float = 30.0     # "stuck": no new known cells over this much travel (the 30 m)
    stuck_min_new_cells: int = 10      # fewer new known cells than this is "none" (a few cells flicker at walls)
    stuck_time_s: float = 120.0        # also "stuck" when nothing new is known for this long, moving or not
                                       # (an explorer idling with no reachable goal); 0 = off
    budget_distance_m: float = 1500.0  # "budget": travelled distance (the exploration benchmark's default); 0 = off
    budget_time_s: float = 0.0         # "budget": seconds since the first step; 0 = off
    coverage_target: float = 0.95      # "coverage": known fraction of the boundary (or of known_area_m2) to stop at
    known_area_m2: float = 0.0         # free area the site is known to have; 0 = unknown (coverage needs a boundary)

    def __post_init__(self) -> None:
        positive("stuck_distance_m", self.stuck_distance_m)
        if not 0.0 < self.coverage_target <= 1.0:
            raise ValueError("coverage_target must be in (0, 1]")
        for name in ("stuck_time_s", "budget_distance_m", "budget_time_s", "known_area_m2"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")


@dataclass(frozen=True)
class AdapterConfig:
    """The goal adapter every explorer shares (``goal_adapter.py``)."""
    snap_radius_m: float = 0.5         # a goal moves to the nearest reachable safe cell within this, or is rejected

    def __post_init__(self) -> None:
        positive("snap_radius_m", self.snap_radius_m)


@dataclass(frozen=True)
class FrontierConfig:
    """Ours: the paper's frontier rescue (``rescue.py``) and the explorer around it (``frontier.py``)."""
    denoise_cells: int = 3             # opening kernel (cells) for the free and unknown masks: removes beams-wide
                                       # free spurs and unknown specks between beams (3 = 15 cm); 0 = off
    narrow_fallback: bool = True       # with no reachable frontier on the inflated grid, look for frontiers on
                                       # every free cell (behind openings narrower than the robot)
    wall_gap_cells: int = 2            # (fallback) free cells this near (cells) an occupied one are no frontier:
                                       # a gap in a wall's hits is not a way out (2 = 10 cm)
    min_group_m: float = 0.25          # frontier edges (connected groups) shorter than this are noise
    bandwidth_m: float = 1.0           # Mean-Shift flat-kernel radius: a quarter of the 4 m effective range, so a
                                       # robot standing at a centre sees its whole cluster
    block_m: float = 0.25              # per-group downsampling block (a quarter of the bandwidth)
    max_iter: int = 300                # Mean-Shift iterations per seed (scikit-learn's default)
    merge_m: float = 0.5               # converged modes closer than this to a stronger one merge (scikit-learn
                                       # merges within a bandwidth; see rescue.py for why we use half of it)
    gain_weight: float = 0.5           # metres of path one metre of frontier is worth in the greedy cost
    view_radius_m: float = 2.0         # a frontier the robot cannot stand at is looked at from the nearest
                                       # reachable cell that sees it within this (half the 4 m effective range)
    replan_period_s: float = 1.0       # re-check the goal this often (and at once after a report)
    hysteresis_m: float = 1.0          # a new goal must be cheaper than the current one by this much
    goal_valid_m: float = 1.0          # the current goal stays valid while frontier cells remain within this of
                                       # the cluster centre it was chosen for (one bandwidth)
    blacklist_radius_m: float = 0.5    # candidates this close to a failed goal are skipped
    visited_radius_m: float = 0.5      # ... and this close to a reached one (its pocket could not be seen)
    ends_on: tuple[str, ...] = ("coverage", "stuck", "budget")

    def __post_init__(self) -> None:
        for name in ("bandwidth_m", "block_m", "merge_m", "view_radius_m", "blacklist_radius_m", "visited_radius_m",
                     "goal_valid_m"):
            positive(name, getattr(self, name))
        if self.denoise_cells < 0 or (self.denoise_cells > 1 and self.denoise_cells % 2 == 0):
            raise ValueError("denoise_cells must be 0, 1 or an odd kernel size")
        if self.max_iter < 1 or self.wall_gap_cells < 0:
            raise ValueError("max_iter must be >= 1 and wall_gap_cells >= 0")
        if self.block_m > self.bandwidth_m or self.merge_m > self.bandwidth_m:
            raise ValueError("block_m and merge_m must not exceed bandwidth_m")
        _check_ends_on(self.ends_on)


@dataclass(frozen=True)
class ExploreLiteConfig:
    """hrnr/m-explore ``explore.launch`` (ROS1, v2.1.4)."""
    planner_frequency_hz: float = 0.33     # replanning timer
    progress_timeout_s: float = 30.0       # blacklist the goal after this long without progress
    potential_scale: float = 3.0           # weight of the distance to the frontier
    gain_scale: float = 1.0                # weight of the frontier size
    orientation_scale: float = 0.0         # read by the original and used nowhere ("does currently nothing")
    min_frontier_size_m: float = 0.75      # frontiers with size * resolution below this are dropped
    blacklist_tolerance_cells: int = 5     # blacklisted if |dx| and |dy| are both under this many cells
    same_goal_tolerance_m: float = 0.01    # a goal within this of the previous one is "the same goal"
    # The original's quirks, kept (set false only as a reported ablation):
    distance_times_resolution: bool = True  # cost multiplies the (metric) distance by the resolution again
    centroid_excludes_initial: bool = True  # the first cell counts in size but not in the centroid's sum
    ends_on: tuple[str, ...] = ("budget",)  # the original stops only on no / all-blacklisted frontiers

    def __post_init__(self) -> None:
        for name in ("planner_frequency_hz", "progress_timeout_s", "min_frontier_size_m"):
            positive(name, getattr(self, name))
        if self.blacklist_tolerance_cells < 1:
            raise ValueError("blacklist_tolerance_cells must be >= 1")
        _check_ends_on(self.ends_on)


@dataclass(frozen=True)
class NearestConfig:
    """Yamauchi 1997: go to the nearest accessible, unvisited frontier region (by path distance)."""
    min_region_m: float = 0.58             # regions smaller than the robot (Scout-Mini width) are ignored
    blacklist_radius_m: float = 0.5        # a region whose goal failed is "inaccessible" within this radius
    visited_radius_m: float = 0.5          # a reached goal makes its surroundings "visited"
    replan_period_s: float = 0.0           # 0: replan only on arrival or failure, as the original
    narrow_fallback: bool = True           # as ours: with nothing accessible, frontiers on every free cell
    wall_gap_cells: int = 2                # (fallback) free cells this near an occupied one are no frontier
    ends_on: tuple[str, ...] = ("stuck", "budget")

    def __post_init__(self) -> None:
        for name in ("min_region_m", "blacklist_radius_m", "visited_radius_m"):
            positive(name, getattr(self, name))
        if self.replan_period_s < 0:
            raise ValueError("replan_period_s must be >= 0")
        _check_ends_on(self.ends_on)


@dataclass(frozen=True)
class RrtConfig:
    """hasauino/rrt_exploration ``single.launch`` (global + local detectors, filter, assigner)."""
    global_eta_m: float = 15.0             # global tree steer length (launch "Geta")
    local_eta_m: float = 1.0               # local tree steer length (launch "eta")
    detector_rate_hz: float = 100.0        # iterations per second of each detector (ros::Rate(100))
    max_iterations_per_step: int = 1000    # cap when a step covers a long gap (ours; keeps a step bounded)
    collision_step_fraction: float = 0.2   # ObstacleFree walks the segment in steps of this x resolution
    meanshift_bandwidth_m: float = 0.3     # filter.py: MeanShift(bandwidth=0.3)
    costmap_clearing_threshold: int = 70   # filter: drop centres whose costmap value (0..100) exceeds this
    info_radius_m: float = 1.0             # information gain = unknown area within this radius
    filter_min_gain_m2: float = 0.2        # filter: drop centres with gain(info_radius / 2) below this
    info_multiplier: float = 3.0           # revenue = info_multiplier * gain - distance
    hysteresis_radius_m: float = 3.0
    hysteresis_gain: float = 2.0
    delay_after_assignment_s: float = 0.5  # the assigner sleeps this long after every assignment
    discount_in_cells: bool = True         # the original's quirk: discount() subtracts cell counts from m^2 gains
    blacklist_failed: bool = False         # the original has no blacklist; true is an ablation
    blacklist_radius_m: float = 0.5
    ends_on: tuple[str, ...] = ("stuck", "budget")   # the original never terminates

    def __post_init__(self) -> None:
        for name in ("global_eta_m", "local_eta_m", "detector_rate_hz", "collision_step_fraction",
                     "meanshift_bandwidth_m", "info_radius_m", "hysteresis_radius_m", "blacklist_radius_m"):
            positive(name, getattr(self, name))
        if self.max_iterations_per_step < 1:
            raise ValueError("max_iterations_per_step must be >= 1")
        _check_ends_on(self.ends_on)


@dataclass(frozen=True)
class ExploreConfig:
    termination: TerminationConfig = field(default_factory=TerminationConfig)
    adapter: AdapterConfig = field(default_factory=AdapterConfig)
    frontier: FrontierConfig = field(default_factory=FrontierConfig)
    explore_lite: ExploreLiteConfig = field(default_factory=ExploreLiteConfig)
    nearest: NearestConfig = field(default_factory=NearestConfig)
    rrt: RrtConfig = field(default_factory=RrtConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)    # dqn / hybrid (runtime/policy/config.py)


def explore_config_from_toml(data: dict) -> ExploreConfig:
    """The ``[explore]`` table of a parsed TOML document (other tables are someone else's)."""
    table = data.get("explore", {})
    if not isinstance(table, dict):
        raise ConfigError("explore: expected a table")
    return from_dict(ExploreConfig, table, "explore")


def load_explore_config(path: str | Path) -> ExploreConfig:
    try:
        return explore_config_from_toml(read_toml(path))
    except ConfigError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ConfigError(f"{Path(path).name}: {exc}") from None
