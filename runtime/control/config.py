"""Controller settings (TOML table ``[controller]``, one sub-table per critic), validated on construction."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..config import positive
from .critics import (ForwardPreferenceConfig, GoalDistanceConfig, InflationConfig, ObstacleClearanceConfig,
                      OscillationConfig, PaddingEscapeConfig, PathAlignmentConfig)


@dataclass(frozen=True)
class ControllerConfig:
    """DWA: sample (v, omega) in the window reachable within one control period, roll each out at constant
    velocity for ``horizon_s``, veto the ones whose exact footprint touches an occupied cell, score the rest.

    Padding is nominal, not absolute: when the current pose already touches at ``footprint_padding_m`` (a map
    update, odometry, a cell that rasterised a wall a few cm into free space), the rollouts are checked at the
    largest padding the pose clears, in steps of ``padding_step_m`` down to ``-escape_depth_m`` (a shrunken
    rectangle), so the robot may move but never deeper; beyond that the start itself is in collision. Where only
    creeps clear that padding (a door as wide as the padded footprint in its points), they are checked again at
    ``squeeze_padding_m``, and the padding-escape critic charges what enters the nominal padding."""
    control_period_s: float = 0.05      # 20 Hz: the velocity window is what the accel limits allow in one period
    horizon_s: float = 1.5              # rollout length; at 1 m/s, 1.5 m of look-ahead for collisions
    target_window_s: float = 0.5        # targets are sampled over what the accel limits reach in this long;
                                        # each rollout ramps there at those limits (ramp.py)
    v_samples: int = 9                  # across the target window, plus 0 and the current v when inside it;
                                        # 9 x 15 drove the 15-map check as well as 11 x 21 at 0.7x the cost
    omega_samples: int = 15
    fine_omega_radps: tuple[float, ...] = (0.07, 0.14)   # extra targets at the current omega +- each: the grid's
                                        # step is 0.21 rad/s, and from omega = 0 at 0.3 m/s that first arc swings
                                        # the rear corner 3 cm towards a wall 4 cm away; these allow the 2-4 m
                                        # radius arcs that leave a wall the robot drives along (a corner door)
    sample_spacing_m: float = 0.0       # max footprint-corner travel between collision samples; 0 = map resolution
    verify_spacing_m: float = 0.01      # the chosen rollout is checked again at this corner travel before it is
                                        # sent (a wall's tip between two 5 cm samples; 0 = off)
    footprint_padding_m: float = 0.02   # added to each side of the 0.612 x 0.580 m rectangle
    padding_step_m: float = 0.01        # the ladder of paddings tried at the current pose when it touches
    squeeze_padding_m: float = 0.01     # where the cheapest legal target at this cycle's padding is a creep,
                                        # the rollouts are checked again at this padding (the passage check's
                                        # margin_m), the nominal padding beyond it a cost (controller.py, step 6)
    inside_padding_speed_mps: float = 0.3   # where the pose touches at slow_padding_m, targets moving the footprint
                                        # faster than this (|v| + |omega| x circumscribed radius) are vetoed
    slow_padding_m: float = 0.01        # ... i.e. where the cycle's padding is below this (and below the nominal
                                        # padding: never at it). Odometry drifts about 1 cm between scans
                                        # (he_448e9d32: 0.5 m/s at zero padding, then contact)
    creep_m: float = 0.05               # a target moving the footprint less than this in the horizon is a creep
    escape_depth_m: float = 0.05        # how far (one cell) a map obstacle may overlap the true rectangle at the
                                        # current pose and the robot still drive out; deeper = start_in_collision
    unknown_is_obstacle: bool = False   # footprint collides with UNKNOWN cells too (and the world beyond the map)
    in_place_v_mps: float = 0.02        # |v| at or below this with omega != 0 is a rotation in place: allowed only
                                        # where the circumscribed circle (+ padding) is clear
    lookahead_m: float = 1.5            # local path length; its end is the goal-distance carrot
    path_spacing_m: float = 0.05        # the global path is resampled at this spacing for the critics
    goal_tolerance_m: float = 0.15      # within this of the path's end: goal reached, zero command
    clearance: ObstacleClearanceConfig = field(default_factory=ObstacleClearanceConfig)
    path_alignment: PathAlignmentConfig = field(default_factory=PathAlignmentConfig)
    goal_distance: GoalDistanceConfig = field(default_factory=GoalDistanceConfig)
    forward_preference: ForwardPreferenceConfig = field(default_factory=ForwardPreferenceConfig)
    oscillation: OscillationConfig = field(default_factory=OscillationConfig)
    inflation: InflationConfig = field(default_factory=InflationConfig)
    padding_escape: PaddingEscapeConfig = field(default_factory=PaddingEscapeConfig)

    def __post_init__(self) -> None:
        for name in ("control_period_s", "horizon_s", "target_window_s", "lookahead_m", "path_spacing_m",
                     "goal_tolerance_m"):
            positive(name, getattr(self, name))
        if self.v_samples < 2 or self.omega_samples < 2:
            raise ValueError("v_samples and omega_samples must be >= 2")
        if not all(f > 0 for f in self.fine_omega_radps):
            raise ValueError(f"fine_omega_radps must be > 0 (got {self.fine_omega_radps})")
        if self.sample_spacing_m < 0 or self.footprint_padding_m < 0 or self.in_place_v_mps < 0 \
                or self.verify_spacing_m < 0:
            raise ValueError("sample_spacing_m, verify_spacing_m, footprint_padding_m and in_place_v_mps must be >= 0")
        positive("padding_step_m", self.padding_step_m)
        if not self.squeeze_padding_m >= -self.escape_depth_m:       # at or above the padding: never squeezes
            raise ValueError(f"squeeze_padding_m must be >= -escape_depth_m (got {self.squeeze_padding_m})")
        positive("creep_m", self.creep_m)
        positive("inside_padding_speed_mps", self.inside_padding_speed_mps)
        if not self.slow_padding_m >= -self.escape_depth_m:
            raise ValueError(f"slow_padding_m must be >= -escape_depth_m (got {self.slow_padding_m})")
        if self.escape_depth_m < 0:
            raise ValueError(f"escape_depth_m must be >= 0 (got {self.escape_depth_m})")

    def padding_levels_m(self) -> tuple[float, ...]:
        """Nominal padding first, then down in ``padding_step_m`` steps (0 always included) to -escape_depth_m."""
        levels, pad = [], self.footprint_padding_m
        while pad > -self.escape_depth_m - 1e-9:
            levels.append(round(pad, 6))
            pad -= self.padding_step_m
        levels += [0.0, -self.escape_depth_m]
        return tuple(sorted(set(levels), reverse=True))
