"""The training env's settings: episode rules, motion and sensing, and the reward's weights (eq. 7)."""
from __future__ import annotations

from dataclasses import dataclass, field, replace

from drivers.sim.sim_config import SimSensorConfig
from runtime.explore.config import ExploreConfig
from runtime.mapping.config import MappingConfig
from runtime.policy.config import PolicyConfig


@dataclass(frozen=True)
class RewardConfig:
    entropy_per_bit: float = 5e-5      # 0.02 per m^2 resolved (400 cells of 1 bit each)
    path_per_m: float = 0.05
    turn_per_rad: float = 0.01
    completion_bonus: float = 1.0
    invalid_penalty: float = 0.5
    collision_penalty: float = 1.0


@dataclass(frozen=True)
class EnvConfig:
    layout: str = "rings"                  # action layout (runtime/policy/actions.py)
    window_m: float = 12.6                 # observation window (runtime/policy/observation.py)
    scan_spacing_m: float = 0.4            # a scan every this much travel (and one at the goal)
    collision_step_m: float = 0.1          # footprint checks along the path
    lookahead_m: float = 1.0               # after each scan the path this far ahead must still be clear
    drop_explored_goals: bool = True       # a move ends where a scan leaves its goal uninformative (as the
                                           # closed loop's hybrid drops it); False: every goal driven to its end
    target_coverage: float = 0.95          # of the observable free cells: the episode is done
    max_path_m: float = 400.0              # truncation: travelled distance
    max_steps: int = 300                   # truncation: steps
    max_rescues_per_step: int = 4          # rescues chained inside one step before giving the policy a turn
    random_start: bool = True              # a random clear start pose per episode (False: the map's own start)
    start_clearance_m: float = 0.5         # random starts this far from walls (the robot can turn there)
    map_cache: int = 32                    # maps (with their observable masks) kept loaded
    episodes_per_map: int = 2              # consecutive episodes (other starts) on one map: a map's observable
                                           # mask costs about as much as an episode
    observable_rays: int = 360             # the mask's rays per lattice point (the benchmark's 720: 2x the cost
    observable_sample_m: float = 0.3       # for 0.1 % of the cells) and its lattice (the benchmark's 0.2 m)
    reward: RewardConfig = field(default_factory=RewardConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    sensor: SimSensorConfig = field(default_factory=lambda: SimSensorConfig(sensor="scan2d"))
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)

    def policy_config(self) -> PolicyConfig:
        return replace(self.policy, layout=self.layout, window_m=self.window_m)
