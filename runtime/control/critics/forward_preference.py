"""Forward preference: drive forwards, at the speed the situation wants.

The wanted speed is ``max_v`` regulated down (as nav2's Regulated Pure Pursuit does) by three things, the lowest
winning:
- the goal: within ``slowdown_radius_m`` (path length) it falls in proportion to the remaining distance;
- the turn ahead: the largest heading change between the robot and the path over the next ``turn_lookahead_m``,
  falling linearly to ``min_speed_fraction`` at ``turn_slowdown_rad``. DWA's window changes omega by only
  alpha * dt per cycle, so a robot that reaches a corner at full speed cannot turn inside the planner's corridor
  and its padded footprint ends up against the wall;
- the clearance now: centre-to-obstacle distance minus the inscribed radius, falling linearly to
  ``min_speed_fraction`` at zero clearance from ``clearance_slowdown_m``.
A forward trajectory costs its speed error over ``max_v``; a reversing one costs ``reverse_penalty`` plus its
speed error against the wanted speed capped at ``max_reverse`` (the Scout-Mini has no rear sensing beyond the
lidar, so reversing is a last resort, not forbidden; measuring a reversing speed against the forward one, as this
critic first did, charged backing out of a dead end twice and the robot crept on into it instead).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ...config import positive
from ...frames import wrap_angle
from .base import CriticContext, CriticResult

ROTATE_CLEARANCE_M = 0.05   # beyond the circumscribed radius: the padding, and a cell of the distance's rounding


@dataclass(frozen=True)
class ForwardPreferenceConfig:
    scale: float = 0.4
    slowdown_radius_m: float = 0.8
    reverse_penalty: float = 0.5         # less and DWA reverses round corners; more and it creeps nose-first
    turn_lookahead_m: float = 1.0        # how far along the path a turn slows the robot (0 = off)
    turn_slowdown_rad: float = 1.57      # heading change ahead at which the wanted speed is at its floor
    clearance_slowdown_m: float = 0.25   # clearance below which the wanted speed falls (0 = off)
    min_speed_fraction: float = 0.4      # floor of the turn and clearance regulation, times max_v: 0.4 m/s
                                         # turns on a 0.27 m radius at 1.5 rad/s
    rotate_to_heading_rad: float = 0.6   # facing farther than this from the path's direction just ahead, the
                                         # wanted speed is 0: turn (in place where it may) before driving; 0 = off
    heading_ahead_m: float = 0.3         # ... that direction: of the path this far ahead

    def __post_init__(self) -> None:
        positive("slowdown_radius_m", self.slowdown_radius_m)
        positive("turn_slowdown_rad", self.turn_slowdown_rad)
        if min(self.scale, self.reverse_penalty, self.clearance_slowdown_m, self.turn_lookahead_m,
               self.rotate_to_heading_rad, self.heading_ahead_m) < 0:
            raise ValueError("scale, reverse_penalty, clearance_slowdown_m, turn_lookahead_m, rotate_to_heading_rad "
                             "and heading_ahead_m must be >= 0")
        if not 0.0 < self.min_speed_fraction <= 1.0:
            raise ValueError(f"min_speed_fraction must be in (0, 1] (got {self.min_speed_fraction})")


class ForwardPreferenceCritic:
    name = "forward_preference"

    def __init__(self, config: ForwardPreferenceConfig = ForwardPreferenceConfig()) -> None:
        self.config = config
        self.scale = config.scale

    def wanted_speed(self, ctx: CriticContext) -> float:
        c = self.config
        remaining = ctx.local_path.remaining_m + ctx.local_path.offset_m
        factor = min(1.0, remaining / c.slowdown_radius_m)
        n_turn = int(math.ceil(c.turn_lookahead_m / ctx.local_path.spacing_m)) + 1 if c.turn_lookahead_m > 0 else 0
        headings = ctx.local_path.headings[:n_turn]
        if len(headings):
            turn = _largest_turn(np.ascontiguousarray(headings, dtype=np.float64), float(ctx.pose.yaw_rad))
            factor = min(factor, 1.0 - (1.0 - c.min_speed_fraction) * min(1.0, turn / c.turn_slowdown_rad))
        if c.clearance_slowdown_m > 0 and math.isfinite(ctx.start_dist_m):
            clearance = ctx.start_dist_m - ctx.robot.inscribed_radius_m
            factor = min(factor, 1.0 - (1.0 - c.min_speed_fraction) * min(1.0, max(0.0, 1.0 - clearance
                                                                                      / c.clearance_slowdown_m)))
        factor = min(factor, self._heading_factor(ctx))
        return ctx.robot.max_v_mps * factor

    def _heading_factor(self, ctx: CriticContext) -> float:
        """Nav2 RPP's rotate-to-heading: a robot facing farther than ``rotate_to_heading_rad`` from its path turns
        before it drives (0, else 1). A ramp down from 0.2 rad instead did worse on the door scenes. Driving
        off while turning, it swings a body width off the path and comes back onto it at an angle, and a door a
        few centimetres wider than the body cannot be entered at an angle (a 45-degree start on a 0.66 m door's
        axis stalled at its jambs 17 degrees off). Only where it may rotate in place: nosed into a corner, a robot
        told to stand still and turn would creep there for good."""
        c = self.config
        headings = ctx.local_path.headings
        if c.rotate_to_heading_rad <= 0 or len(headings) == 0:
            return 1.0
        if not ctx.start_dist_m >= ctx.robot.circumscribed_radius_m + ROTATE_CLEARANCE_M:
            return 1.0              # it may not rotate in place here (controller step 4): drive out first
        i = min(len(headings) - 1, int(round(c.heading_ahead_m / ctx.local_path.spacing_m)))
        return 0.0 if abs(wrap_angle(float(headings[i]) - ctx.pose.yaw_rad)) > c.rotate_to_heading_rad else 1.0

    def evaluate(self, ctx: CriticContext) -> CriticResult:
        v = np.ascontiguousarray(ctx.rollouts.v_mps, dtype=np.float64)
        wanted = self.wanted_speed(ctx)
        out = np.empty(v.shape[0])
        _speed_error(v, float(wanted), float(min(wanted, ctx.robot.max_reverse_mps)), float(ctx.robot.max_v_mps),
                     float(self.config.reverse_penalty), out)
        return CriticResult(out)

    def reference(self, ctx: CriticContext) -> np.ndarray:
        """The same cost in plain numpy, ``wanted_speed`` included (the kernels must equal it bit for bit)."""
        c = self.config
        remaining = ctx.local_path.remaining_m + ctx.local_path.offset_m
        factor = min(1.0, remaining / c.slowdown_radius_m)
        n_turn = int(math.ceil(c.turn_lookahead_m / ctx.local_path.spacing_m)) + 1 if c.turn_lookahead_m > 0 else 0
        headings = ctx.local_path.headings[:n_turn]
        if len(headings):
            turn = float(np.abs(wrap_angle(headings - ctx.pose.yaw_rad)).max())
            factor = min(factor, 1.0 - (1.0 - c.min_speed_fraction) * min(1.0, turn / c.turn_slowdown_rad))
        if c.clearance_slowdown_m > 0 and math.isfinite(ctx.start_dist_m):
            clearance = ctx.start_dist_m - ctx.robot.inscribed_radius_m
            factor = min(factor, 1.0 - (1.0 - c.min_speed_fraction) * min(1.0, max(0.0, 1.0 - clearance
                                                                                      / c.clearance_slowdown_m)))
        factor = min(factor, self._heading_factor(ctx))
        wanted = ctx.robot.max_v_mps * factor
        v = ctx.rollouts.v_mps
        max_v = ctx.robot.max_v_mps
        forward = np.abs(v - wanted) / max_v
        reverse = self.config.reverse_penalty + np.abs(-v - min(wanted, ctx.robot.max_reverse_mps)) / max_v
        return np.where(v < 0.0, reverse, forward)

    def observe(self, chosen_v_mps, chosen_omega_radps, pose, now_s) -> None:
        pass


@numba.njit(cache=True, nogil=True)
def _largest_turn(headings, yaw):  # pragma: no cover - compiled
    """max |wrap_angle(heading - yaw)| (numpy's floor modulo, as wrap_angle computes it on arrays)."""
    turn = 0.0
    for i in range(headings.shape[0]):
        a = abs((headings[i] - yaw + math.pi) % (2.0 * math.pi) - math.pi)
        if a > turn or a != a:
            turn = a
    return turn


@numba.njit(cache=True, nogil=True)
def _speed_error(v, wanted, wanted_reverse, max_v, reverse_penalty, out):  # pragma: no cover - compiled
    """|v - wanted| / max_v forwards; reverse_penalty + |-v - wanted_reverse| / max_v reversing."""
    for k in range(v.shape[0]):
        if v[k] < 0.0:
            out[k] = reverse_penalty + abs(-v[k] - wanted_reverse) / max_v
        else:
            out[k] = abs(v[k] - wanted) / max_v
