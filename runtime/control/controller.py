"""DwaController: one control cycle from (map, pose, velocity, path) to a velocity command.

``step(snapshot, pose, velocity, path, now) -> (VelocityCommand, DwaDebug)``. It never reads a clock (``now`` is
handed in) and keeps no state but the oscillation critic's. Per cycle:

1. window + rollouts (dwa.py); 2. exact footprint check of every rollout against OCCUPIED cells (footprint.py):
   a colliding rollout is vetoed "collision"; 3. a rotation in place (|v| <= ``in_place_v_mps``, omega != 0) is
   vetoed "rotation_blocked" unless the circumscribed circle is clear; 4. critics score (and may veto, by name);
5. the cheapest legal rollout's (v, omega) is the command. With nothing legal the command is zero and
   ``DwaDebug.failure`` is a ``NoLegalTrajectory`` with the tally of veto reasons.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..mapping.snapshot import MapSnapshot
from ..messages import Goal, MotionState, Path, Pose2D, VelocityCommand
from ..robot import RobotGeometry
from .config import ControllerConfig
from .critics import (CriticContext, ForwardPreferenceCritic, GoalDistanceCritic, ObstacleClearanceCritic,
                      OscillationCritic, PathAlignmentCritic)
from .dwa import TrajectoryGenerator, VelocityWindow, sample_velocities, velocity_window
from .footprint import ObstacleWindow, check_rollouts
from .local_path import LocalPath

COLLISION = "collision"
ROTATION_BLOCKED = "rotation_blocked"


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
    window: VelocityWindow | None = None
    v_mps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    omega_radps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    total_cost: np.ndarray = field(default_factory=lambda: np.zeros(0))     # inf where vetoed
    veto: tuple[str, ...] = ()                   # per candidate: "" if legal, else the first veto reason
    veto_tally: dict[str, int] = field(default_factory=dict)
    critic_costs: dict[str, np.ndarray] = field(default_factory=dict)       # scaled, per critic
    chosen: int | None = None
    chosen_xy_m: np.ndarray | None = None        # (T, 2) the chosen rollout, for display
    first_hit: np.ndarray | None = None          # (K,) index of each rollout's first colliding pose, -1 if none

    @property
    def n_candidates(self) -> int:
        return len(self.veto)

    @property
    def n_legal(self) -> int:
        return sum(1 for r in self.veto if not r)

    def why(self, i: int) -> str:
        """Why candidate i was rejected ("" if it was legal)."""
        return self.veto[i]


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
                        OscillationCritic(config.oscillation)]
        pad = config.footprint_padding_m
        self.half_length_m = 0.5 * robot.length_m + pad
        self.half_width_m = 0.5 * robot.width_m + pad
        self.rotation_radius_m = robot.circumscribed_radius_m + pad

    def reset(self) -> None:
        """Forget the oscillation history (a new goal)."""
        for critic in self.critics:
            if hasattr(critic, "reset"):
                critic.reset()

    def step(self, snapshot: MapSnapshot, pose: Pose2D, velocity: tuple[float, float] | MotionState,
             path: Path | None, now: float) -> tuple[VelocityCommand, DwaDebug]:
        if isinstance(velocity, MotionState):
            velocity = (velocity.v_mps, velocity.omega_radps)
        v0, w0 = float(velocity[0]), float(velocity[1])
        zero = VelocityCommand(stamp_s=now, v_mps=0.0, omega_radps=0.0)
        if path is None or len(path.xy_m) == 0:
            return zero, DwaDebug(stamp_s=now, status="no_path")
        if goal_reached(pose, path, self.config.goal_tolerance_m):
            self._observe(0.0, 0.0, pose, now)
            return zero, DwaDebug(stamp_s=now, status="goal_reached")

        cfg = self.config
        window = velocity_window(self.robot, v0, w0, cfg.control_period_s)
        v, w = sample_velocities(window, cfg.v_samples, cfg.omega_samples, (v0, w0))
        spacing = cfg.sample_spacing_m or snapshot.geometry.resolution_m
        rollouts = TrajectoryGenerator(self.robot, cfg.horizon_s, spacing).rollouts(pose, v, w)
        reach = float(np.abs(v).max()) * cfg.horizon_s + self.rotation_radius_m + 2 * snapshot.geometry.resolution_m
        obstacles = ObstacleWindow.around(snapshot, pose.x_m, pose.y_m, reach, cfg.unknown_is_obstacle)
        first_hit, pose_dist = check_rollouts(obstacles, rollouts.x_m, rollouts.y_m, rollouts.yaw_rad,
                                             self.half_length_m, self.half_width_m)

        veto = np.full(len(v), "", dtype=object)
        veto[first_hit >= 0] = COLLISION
        in_place = (np.abs(v) <= cfg.in_place_v_mps) & (w != 0.0) & (veto == "")
        if in_place.any() and not obstacles.circle_clear(pose.x_m, pose.y_m, self.rotation_radius_m):
            veto[in_place] = ROTATION_BLOCKED

        local = LocalPath.of(path.xy_m, pose.x_m, pose.y_m, cfg.lookahead_m, cfg.path_spacing_m)
        ctx = CriticContext(rollouts=rollouts, pose=pose, velocity=(v0, w0), obstacle_dist_m=pose_dist,
                            local_path=local, robot=self.robot, now_s=now)
        total = np.zeros(len(v))
        scaled: dict[str, np.ndarray] = {}
        for critic in self.critics:
            result = critic.evaluate(ctx)
            scaled[critic.name] = critic.scale * result.cost
            total += scaled[critic.name]
            if result.veto is not None:
                veto[(veto == "") & result.veto] = critic.name
        legal = veto == ""
        total = np.where(legal, total, np.inf)
        tally: dict[str, int] = {}
        for reason in veto[~legal]:
            tally[reason] = tally.get(reason, 0) + 1
        common = dict(stamp_s=now, window=window, v_mps=v, omega_radps=w, total_cost=total, veto=tuple(veto),
                      veto_tally=tally, critic_costs=scaled, first_hit=first_hit)
        if not legal.any():
            self._observe(0.0, 0.0, pose, now)
            failure = NoLegalTrajectory(stamp_s=now, candidates=len(v), tally=tally)
            return zero, DwaDebug(status="no_legal_trajectory", failure=failure, **common)
        best = int(np.argmin(total))
        self._observe(float(v[best]), float(w[best]), pose, now)
        xy = np.column_stack((rollouts.x_m[best], rollouts.y_m[best]))
        cmd = VelocityCommand(stamp_s=now, v_mps=float(v[best]), omega_radps=float(w[best]))
        return cmd, DwaDebug(status="ok", chosen=best, chosen_xy_m=xy, **common)

    def _observe(self, v: float, w: float, pose: Pose2D, now: float) -> None:
        for critic in self.critics:
            critic.observe(v, w, pose, now)
