"""DwaController: one control cycle from (map, pose, velocity, path) to a velocity command.

``step(snapshot, pose, velocity, path, now) -> (VelocityCommand, DwaDebug)``. It never reads a clock (``now`` is
handed in) and keeps no state but the oscillation critic's. Per cycle:

1. the padding for this cycle: the nominal ``footprint_padding_m`` if the current pose clears it, else the largest
   level of ``ControllerConfig.padding_levels_m()`` it clears (never deeper than the robot already is, so a robot
   pushed inside its padding can still get out); if even ``-escape_depth_m`` touches, every candidate is vetoed
   "start_in_collision";
2. candidates: targets (v, omega) over the window the limits reach in ``target_window_s`` (dwa.py), each rolled
   out as the robot would drive it: ramping from the measured velocity at the limits, then holding (ramp.py);
3. exact footprint check of every rollout at that padding against OCCUPIED cells (footprint.py): a colliding
   rollout is vetoed "collision"; 4. a target that ends in a rotation in place (|v| <= ``in_place_v_mps``,
   omega != 0) is vetoed "rotation_blocked" unless the circumscribed circle (+ the padding, if positive) is clear
   where the rotation begins; 5. critics score (and may veto, by name);
6. squeeze: when the cheapest legal target is a creep (its footprint moves less than ``creep_m`` in the horizon),
   steps 3-5 run again at ``squeeze_padding_m`` (1 cm, the passage check's margin), where the padding-escape
   critic charges each rollout its poses inside the nominal padding. Why: a 0.66 m door's points lie about 2 cm
   inside its jambs, as far apart as the padded footprint is wide; at the mouth the only legal targets were
   creeps (v ~ 0.003 m/s, 5 mm in a horizon), the controller never drives itself inside its padding, so the
   ladder of step 1 never opened, and the robot crept until the stall recovery, passing only when sensor noise
   put its pose inside the padding (a coin toss that the command's 10 ms of timing decided). Only there: vetoing
   at 1 cm everywhere let a flank onto a blind wall corner in ``packets`` mode;
7. the cheapest legal target wins and the command is the first control period of its ramp (inside the
   one-period window ``DwaDebug.window``). With nothing legal the command is zero and ``DwaDebug.failure`` is a
   ``NoLegalTrajectory`` with the tally of veto reasons, unless the robot moves and that brake would not clear:
   then down the padding ladder to zero, the first level where the brake or a target clears (``_descend``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..mapping.snapshot import MapSnapshot
from ..frames import wrap_angle
from ..messages import Goal, MotionState, Path, Pose2D, VelocityCommand
from ..robot import RobotGeometry
from .config import ControllerConfig
from .critics import (CriticContext, ForwardPreferenceCritic, GoalDistanceCritic, InflationCritic,
                      ObstacleClearanceCritic, OscillationCritic, PaddingEscapeCritic, PathAlignmentCritic)
from .dwa import Rollouts, VelocityWindow, sample_velocities, velocity_window
from .footprint import ObstacleWindow, clear_padding, count_hits, scan_rollouts
from .local_path import DensePath, resample
from .ramp import RampedTrajectoryGenerator

COLLISION = "collision"
ROTATION_BLOCKED = "rotation_blocked"
START_IN_COLLISION = "start_in_collision"
TOO_FAST_INSIDE_PADDING = "too_fast_inside_padding"
WINDOW_MARGIN_M = 0.3       # the obstacle window reaches this much farther than a cycle needs, to be reused
INSIDE_MARGIN_M = 0.01      # returns deeper than this inside the body at the window's pose are no obstacle (an
                            # outlier: the robot cannot stand in a wall it does not touch; one such return shrank
                            # the whole footprint through the padding ladder, dm_train_img_1605_c10)


@dataclass(frozen=True)
class NoLegalTrajectory:
    """Every candidate was vetoed: the robot is boxed in (or the map says so). The command is zero."""
    stamp_s: float
    candidates: int
    tally: dict[str, int]            # veto reason -> number of candidates it rejected first

    def __str__(self) -> str:
        parts = ", ".join(f"{k} {v}" for k, v in sorted(self.tally.items()))
        return f"no legal trajectory among {self.candidates} ({parts})"


@dataclass(frozen=True)
class DwaDebug:
    """What one cycle considered and why it chose what it did (for telemetry and tests)."""
    stamp_s: float
    status: str                                  # "ok" | "goal_reached" | "no_path" | "no_legal_trajectory"
    failure: NoLegalTrajectory | None = None
    window: VelocityWindow | None = None         # what one control period reaches: where the command lies
    target_window: VelocityWindow | None = None  # where the targets were sampled
    v_mps: np.ndarray = field(default_factory=lambda: np.zeros(0))          # per candidate: target v
    omega_radps: np.ndarray = field(default_factory=lambda: np.zeros(0))    # ... and target omega
    total_cost: np.ndarray = field(default_factory=lambda: np.zeros(0))     # inf where vetoed
    veto_code: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))   # per candidate, into:
    veto_names: tuple[str, ...] = ("",)          # code 0 = legal ("")
    veto_tally: dict[str, int] = field(default_factory=dict)
    critic_costs: dict[str, np.ndarray] = field(default_factory=dict)       # scaled, per critic
    chosen: int | None = None
    chosen_xy_m: np.ndarray | None = None        # (T, 2) the chosen rollout, for display
    chosen_yaw_rad: np.ndarray | None = None     # (T,) its headings
    t_s: np.ndarray | None = None                # (T,) the rollouts' sample times
    first_hit: np.ndarray | None = None          # (K,) index of each rollout's first colliding pose, -1 if none
    padding_m: float | None = None               # the padding the rollouts were checked at (None: start collides)

    @property
    def veto(self) -> tuple[str, ...]:
        """Per candidate: "" if legal, else the first veto reason."""
        return tuple(self.veto_names[c] for c in self.veto_code)

    @property
    def n_candidates(self) -> int:
        return len(self.veto_code)

    @property
    def n_legal(self) -> int:
        return int(np.count_nonzero(self.veto_code == 0))

    def why(self, i: int) -> str:
        """Why candidate i was rejected ("" if it was legal)."""
        return self.veto_names[self.veto_code[i]]


def goal_reached(pose: Pose2D, goal: Goal | Path | tuple[float, float] | np.ndarray, tol_m: float) -> bool:
    """True when the robot's centre is within ``tol_m`` of the goal (a Goal, a Path's end or an (x, y))."""
    if isinstance(goal, Goal):
        gx, gy = goal.x_m, goal.y_m
    elif isinstance(goal, Path):
        gx, gy = (float(v) for v in np.asarray(goal.xy_m)[-1])
    else:
        gx, gy = float(goal[0]), float(goal[1])
    return math.hypot(pose.x_m - gx, pose.y_m - gy) <= tol_m


class DwaController:
    def __init__(self, robot: RobotGeometry = RobotGeometry(), config: ControllerConfig = ControllerConfig()) -> None:
        self.robot = robot
        self.config = config
        self.critics = [ObstacleClearanceCritic(config.clearance), PathAlignmentCritic(config.path_alignment),
                        GoalDistanceCritic(config.goal_distance), ForwardPreferenceCritic(config.forward_preference),
                        OscillationCritic(config.oscillation), InflationCritic(config.inflation),
                        PaddingEscapeCritic(config.padding_escape)]
        pad = config.footprint_padding_m
        self.padding_levels_m = config.padding_levels_m()
        self.veto_names = ("", COLLISION, ROTATION_BLOCKED, START_IN_COLLISION, TOO_FAST_INSIDE_PADDING) + \
            tuple(c.name for c in self.critics)
        self._dense: tuple[Path, DensePath] | None = None      # the resampled path, kept while it is the same
        self._window: tuple | None = None                       # (snapshot, x, y, radius, ObstacleWindow)
        self.half_length_m = 0.5 * robot.length_m + pad       # nominal padded half-extents
        self.half_width_m = 0.5 * robot.width_m + pad
        self.rotation_radius_m = robot.circumscribed_radius_m + pad

    def reset(self) -> None:
        """Forget the oscillation history (a new goal)."""
        for critic in self.critics:
            if hasattr(critic, "reset"):
                critic.reset()

    def step(self, snapshot: MapSnapshot, pose: Pose2D, velocity: tuple[float, float] | MotionState,
             path: Path | None, now: float, *, tolerance_m: float | None = None) -> tuple[VelocityCommand, DwaDebug]:
        """``tolerance_m``: the path's end counts as reached this close (default ``goal_tolerance_m``; the door
        entry's approach ends closer, control/entry.py)."""
        if isinstance(velocity, MotionState):
            velocity = (velocity.v_mps, velocity.omega_radps)
        v0, w0 = float(velocity[0]), float(velocity[1])
        zero = VelocityCommand(stamp_s=now, v_mps=0.0, omega_radps=0.0)
        if path is None or len(path.xy_m) == 0:
            return zero, DwaDebug(stamp_s=now, status="no_path")
        if goal_reached(pose, path, self.config.goal_tolerance_m if tolerance_m is None else tolerance_m):
            self._observe(0.0, 0.0, pose, now)
            return zero, DwaDebug(stamp_s=now, status="goal_reached")

        cfg = self.config
        window = velocity_window(self.robot, v0, w0, cfg.control_period_s)
        targets = velocity_window(self.robot, v0, w0, max(cfg.target_window_s, cfg.control_period_s))
        v, w = sample_velocities(targets, cfg.v_samples, cfg.omega_samples, (v0, w0), cfg.fine_omega_radps)
        spacing = cfg.sample_spacing_m or snapshot.geometry.resolution_m
        gen = RampedTrajectoryGenerator(self.robot, cfg.horizon_s, spacing)
        rollouts = gen.rollouts(pose, (v0, w0), v, w)
        reach = (max(float(np.abs(v).max()), abs(v0)) * cfg.horizon_s + self.rotation_radius_m
                 + 2 * snapshot.geometry.resolution_m)
        obstacles = self._obstacles(snapshot, pose, reach)
        a0, b0 = 0.5 * self.robot.length_m, 0.5 * self.robot.width_m
        pad = clear_padding(obstacles, pose.x_m, pose.y_m, pose.yaw_rad, a0, b0, self.padding_levels_m)
        scan, veto, total, scaled = self._evaluate(snapshot, pose, (v0, w0), path, rollouts, obstacles, pad, now)
        if pad is not None and cfg.squeeze_padding_m < pad and self._creeps(veto, total, v, w):
            pad = cfg.squeeze_padding_m        # nothing but a creep clears this padding: squeeze (see step 6)
            squeezed = self._evaluate(snapshot, pose, (v0, w0), path, rollouts, obstacles, pad, now)
            scan, veto, total, scaled = squeezed
        best = self._verified_best(obstacles, pose, (v0, w0), v, w, pad, veto, total)    # vetoes what fails
        if best is None and pad is not None and (v0 != 0.0 or w0 != 0.0):
            lower = self._descend(snapshot, pose, (v0, w0), path, gen, rollouts, obstacles, pad, now)
            if lower is not None:
                pad, scan, veto, total, scaled, best = lower
        legal = veto == 0
        counts = np.bincount(veto, minlength=len(self.veto_names))
        tally = {self.veto_names[c]: int(n) for c, n in enumerate(counts) if c and n}
        common = dict(stamp_s=now, window=window, target_window=targets, v_mps=v, omega_radps=w, total_cost=total,
                      veto_code=veto, veto_names=self.veto_names, veto_tally=tally, critic_costs=scaled,
                      first_hit=scan.first_hit, padding_m=pad, t_s=rollouts.t_s)
        if best is None:
            self._observe(0.0, 0.0, pose, now)
            failure = NoLegalTrajectory(stamp_s=now, candidates=len(v), tally=tally)
            return zero, DwaDebug(status="no_legal_trajectory", failure=failure, **common)
        self._observe(float(v[best]), float(w[best]), pose, now)
        xy = np.column_stack((rollouts.x_m[best], rollouts.y_m[best]))
        cv, cw = gen.first_command((v0, w0), float(v[best]), float(w[best]), cfg.control_period_s)
        cmd = VelocityCommand(stamp_s=now, v_mps=cv, omega_radps=cw)
        return cmd, DwaDebug(status="ok", chosen=best, chosen_xy_m=xy, chosen_yaw_rad=rollouts.yaw_rad[best].copy(),
                             **common)

    def _verified_best(self, obstacles: ObstacleWindow, pose: Pose2D, velocity: tuple[float, float], v: np.ndarray,
                       w: np.ndarray, pad: float | None, veto: np.ndarray, total: np.ndarray) -> int | None:
        """The cheapest legal rollout that also clears at ``verify_spacing_m``: the rollouts are sampled every
        map cell of corner travel, and a wall's tip can lie between two samples (he_06bc4317, ``frontier``,
        ``packets``: at 0.7 m/s and 1 rad/s the flank met a tip no sample touched, 9 contacts). Only the chosen
        rollout (and the next if it fails) is resampled: one short arc per cycle, not all of them. A rollout that
        fails is vetoed as a collision (``veto`` and ``total`` are updated in place)."""
        spacing = self.config.verify_spacing_m
        a, b = 0.5 * self.robot.length_m + (pad or 0.0), 0.5 * self.robot.width_m + (pad or 0.0)
        fine = RampedTrajectoryGenerator(self.robot, self.config.horizon_s, spacing) if spacing > 0 else None
        while np.isfinite(total).any():
            best = int(np.argmin(total))
            if fine is None:
                return best
            one = fine.rollouts(pose, velocity, v[best:best + 1], w[best:best + 1])
            if scan_rollouts(obstacles, one.x_m, one.y_m, one.yaw_rad, a, b).first_hit[0] < 0:
                return best
            veto[best], total[best] = 1, np.inf
        return None

    def _descend(self, snapshot: MapSnapshot, pose: Pose2D, velocity: tuple[float, float], path: Path,
                 gen: RampedTrajectoryGenerator, rollouts: Rollouts, obstacles: ObstacleWindow, pad: float,
                 now: float):
        """Nothing is legal at ``pad`` and the robot moves: the zero command brakes along a path nothing checked
        (v at ``max_decel``, omega at ``max_alpha``: the arc straightens). dm_train_img_4899, ``frontier``,
        ``scan2d``: at 0.78 m/s past a convex corner 2 cm off the flank's padding, every target collided at 2 cm
        padding, the zero command drove the front corner straight onto it. So down the padding ladder, level by
        level to zero (below it a target would be a contact the map predicts): where the braking path clears,
        brake (None: the zero command); else the cheapest legal target there drives (with the slow rule below
        ``slow_padding_m``); where neither clears at any level, brake.
        Returns (padding, scan, veto, total, scaled, best) of the level that drives, or None."""
        a0, b0 = 0.5 * self.robot.length_m, 0.5 * self.robot.width_m
        brake = gen.rollouts(pose, velocity, np.zeros(1), np.zeros(1))
        for level in (pad,) + tuple(x for x in self.padding_levels_m if 0.0 <= x < pad):
            if scan_rollouts(obstacles, brake.x_m, brake.y_m, brake.yaw_rad, a0 + level, b0 + level).first_hit[0] < 0:
                return None
            if level == pad:
                continue
            scan, veto, total, scaled = self._evaluate(snapshot, pose, velocity, path, rollouts, obstacles, level,
                                                       now)
            best = self._verified_best(obstacles, pose, velocity, rollouts.v_mps, rollouts.omega_radps, level,
                                       veto, total)
            if best is not None:
                return level, scan, veto, total, scaled, best
        return None

    def rotate_in_place(self, snapshot: MapSnapshot, pose: Pose2D, velocity: tuple[float, float] | MotionState,
                        yaw_rad: float, now: float) -> VelocityCommand | None:
        """One period of a turn in place onto ``yaw_rad``, or None where the circumscribed circle (+ the nominal
        padding) is not clear. Not DWA: its targets are held for the whole horizon, so the last tenth of a
        radian costs an overshoot at every sampled omega and the turn stalls short; here omega follows the
        braking curve sqrt(alpha |error|) (half the braking the limits allow, for the base's lag) and ramps at the
        limits; v brakes to 0."""
        if isinstance(velocity, MotionState):
            velocity = (velocity.v_mps, velocity.omega_radps)
        v0, w0 = float(velocity[0]), float(velocity[1])
        res = snapshot.geometry.resolution_m
        obstacles = self._obstacles(snapshot, pose, self.rotation_radius_m + 2 * res)
        if not obstacles.circle_clear(pose.x_m, pose.y_m, self.rotation_radius_m):
            return None
        r, dt = self.robot, self.config.control_period_s
        error = wrap_angle(yaw_rad - pose.yaw_rad)
        wanted = math.copysign(min(r.max_omega_radps, math.sqrt(r.max_alpha_radps2 * abs(error))), error)
        w = min(max(wanted, w0 - r.max_alpha_radps2 * dt), w0 + r.max_alpha_radps2 * dt)
        v = math.copysign(max(0.0, abs(v0) - r.max_decel_mps2 * dt), v0)
        self._observe(v, w, pose, now)
        return VelocityCommand(stamp_s=now, v_mps=v, omega_radps=w)

    def _evaluate(self, snapshot: MapSnapshot, pose: Pose2D, velocity: tuple[float, float], path: Path,
                  rollouts: Rollouts, obstacles: ObstacleWindow, pad: float | None, now: float):
        """Steps 3-5 at this padding: (scan, veto codes, total cost (inf where vetoed), scaled cost per critic)."""
        a0, b0 = 0.5 * self.robot.length_m, 0.5 * self.robot.width_m
        scan = scan_rollouts(obstacles, rollouts.x_m, rollouts.y_m, rollouts.yaw_rad, a0 + (pad or 0.0),
                             b0 + (pad or 0.0))
        n = len(rollouts)
        veto = np.zeros(n, dtype=np.int8)                 # codes into self.veto_names
        veto[scan.first_hit >= 0] = 1
        if pad is None:
            veto[:] = 3
        else:
            veto[self._rotation_blocked(obstacles, pose, velocity, rollouts, pad, veto == 0)] = 2
            if pad < min(self.config.slow_padding_m, self.config.footprint_padding_m):
                veto[(veto == 0) & self._too_fast(rollouts)] = 4
        ctx = self._context(snapshot, pose, velocity, path, rollouts, scan, obstacles, pad, veto == 0, now)
        total = np.zeros(n)
        scaled: dict[str, np.ndarray] = {}
        for code, critic in enumerate(self.critics, start=5):
            result = critic.evaluate(ctx)
            scaled[critic.name] = critic.scale * result.cost
            total += scaled[critic.name]
            if result.veto is not None:
                veto[(veto == 0) & result.veto] = code
        return scan, veto, np.where(veto == 0, total, np.inf), scaled

    def _too_fast(self, rollouts: Rollouts) -> np.ndarray:
        """Targets whose footprint moves faster than ``inside_padding_speed_mps`` (|v| + |omega| times the
        circumscribed radius). Checked only where the pose already touches at ``slow_padding_m``: the rollouts are
        then tested with no margin (or on a rectangle shrunk below the body), so a fast arc puts the body's corner
        on the wall with the odometry's centimetre of drift (he_448e9d32: 0.5 m/s at zero padding, 4 contacts) or
        on another obstacle up to that depth (dm_train_img_3064_s80: 0.7 m/s at 1.0 rad/s, 5 contacts)."""
        return self._footprint_speed(rollouts.v_mps, rollouts.omega_radps) > self.config.inside_padding_speed_mps

    def _footprint_speed(self, v, w):
        """How fast the footprint's farthest point moves, at most: |v| + |omega| times the circumscribed radius."""
        return np.abs(v) + np.abs(w) * self.robot.circumscribed_radius_m

    def _creeps(self, veto: np.ndarray, total: np.ndarray, v: np.ndarray, w: np.ndarray) -> bool:
        """The cheapest legal target moves the footprint less than ``creep_m`` over the horizon (|v| + |omega|
        times the circumscribed radius), or nothing is legal but such creeps: the robot stands at a gap the padding
        closes."""
        legal = veto == 0
        if not legal.any():
            return False
        best = int(np.argmin(total))
        reach = float(self._footprint_speed(v[best], w[best])) * self.config.horizon_s
        return reach < self.config.creep_m

    def _obstacles(self, snapshot: MapSnapshot, pose: Pose2D, reach_m: float) -> ObstacleWindow:
        """The obstacle window around the robot, reused while the snapshot is the same and the robot has not
        moved out of its margin (the map updates at 10 Hz, control runs at 20: the distance transform is built
        about every other cycle). A larger window only adds obstacles farther away: the collision answers are
        the same, the distance field is as exact or more."""
        cached = self._window
        if cached is not None:
            snap, x, y, radius, window = cached
            if snap is snapshot and math.hypot(pose.x_m - x, pose.y_m - y) + reach_m <= radius:
                return window
        radius = reach_m + WINDOW_MARGIN_M
        body = (0.5 * self.robot.length_m - INSIDE_MARGIN_M, 0.5 * self.robot.width_m - INSIDE_MARGIN_M, pose.yaw_rad)
        window = ObstacleWindow.around(snapshot, pose.x_m, pose.y_m, radius, self.config.unknown_is_obstacle,
                                       body=body)
        self._window = (snapshot, pose.x_m, pose.y_m, radius, window)
        return window

    def _rotation_blocked(self, obstacles: ObstacleWindow, pose: Pose2D, velocity: tuple[float, float],
                          rollouts: Rollouts, pad: float, candidates: np.ndarray) -> np.ndarray:
        """Targets among ``candidates`` that end in a rotation in place where the circumscribed circle is not
        clear. The rotation begins once v has ramped down to ``in_place_v_mps``: at once from (near) rest, else
        where the braking ends, which is the same time for every target (v's ramp does not depend on omega)."""
        cfg = self.config
        v, w = rollouts.v_mps, rollouts.omega_radps
        in_place = candidates & (np.abs(v) <= cfg.in_place_v_mps) & (w != 0.0)
        out = np.zeros(len(v), dtype=bool)
        if not in_place.any():
            return out
        radius = self.robot.circumscribed_radius_m + max(pad, 0.0)
        braking_s = max(0.0, abs(velocity[0]) - cfg.in_place_v_mps) / self.robot.max_decel_mps2
        if braking_s <= 0.0:
            out[in_place] = not obstacles.circle_clear(pose.x_m, pose.y_m, radius)
            return out
        j = min(int(np.searchsorted(rollouts.t_s, braking_s)), len(rollouts.t_s) - 1)
        rows = np.flatnonzero(in_place)
        out[rows] = obstacles.circles_blocked(rollouts.x_m[rows, j], rollouts.y_m[rows, j], radius)
        return out

    def _context(self, snapshot: MapSnapshot, pose: Pose2D, velocity: tuple[float, float], path: Path,
                 rollouts: Rollouts, scan, obstacles: ObstacleWindow, pad: float | None, legal: np.ndarray,
                 now: float) -> CriticContext:
        cfg = self.config
        padding_hits = None
        if pad is not None and pad < cfg.footprint_padding_m and legal.any():
            # inside the nominal padding: how long each legal rollout stays there (the escape critic's input)
            rows = np.flatnonzero(legal)
            padding_hits = np.zeros(len(legal))
            padding_hits[rows] = count_hits(obstacles, rollouts.x_m, rollouts.y_m, rollouts.yaw_rad, rows,
                                            self.half_length_m, self.half_width_m)
        if self._dense is None or self._dense[0] is not path:
            self._dense = (path, DensePath(resample(path.xy_m, cfg.path_spacing_m)))
        local = self._dense[1].local(pose.x_m, pose.y_m, cfg.lookahead_m, cfg.path_spacing_m)
        return CriticContext(rollouts=rollouts, pose=pose, velocity=velocity, obstacle_dist_m=scan.dist_m,
                             local_path=local, robot=self.robot, now_s=now, pose_cost=scan.cost,
                             padding_hits=padding_hits, start_dist_m=obstacles.distance_at(pose.x_m, pose.y_m))

    def _observe(self, v: float, w: float, pose: Pose2D, now: float) -> None:
        for critic in self.critics:
            critic.observe(v, w, pose, now)
