"""Recovery motions for when DWA is boxed in or stalled (nav2's BackUp and Spin behaviours).

DWA vetoes any rollout that touches within its whole horizon (1.5 s at constant velocity), and from rest its
window allows only a few cm/s: a robot nosed into a corner, or facing a wall stub in a doorway where it may not
rotate in place, can have nothing legal, or only a creep towards the wall, even though a short, slow motion would
free it. A recovery is exactly that: one short constant-(v, omega) motion, chosen from

    back / forward, straight or arcing either way at each of ``arc_radps``, over each of ``distances_m``;
    spin left / right by ``spin_rad``

and checked over its *own* length (plus the distance to stop) with the exact rectangle, at the padding the
current pose clears (``clear_padding`` over the controller's ladder: never deeper into the padding than the robot
already is). A spin is a rotation in place, so it also needs the circumscribed circle clear (the DWA rule). Among
the clear motions the best gains the most footprint clearance (the largest padding, to ``CLEARANCE_CAP_M``, that
the rectangle clears at the end, minus the same now: a rectangle measure, since a centre distance cannot tell a
wall at the bumper from one alongside) plus ``heading_weight_m_per_rad`` times how much it turns the robot towards
``desired_yaw_rad`` (the path's direction ahead, when there is one: a direction, not a point, so that a mere
translation earns nothing), plus ``turn_room_bonus_m`` when the robot must still turn a lot (more than
``turn_room_rad`` off that heading) and the motion ends where it may rotate in place (the circumscribed circle
clear): in a doorway it cannot turn in, the way out is to back off to where it can; ties go to the order above
(backing out the way it came first). While it runs, each cycle re-checks what is left of the motion from the
pose it reached, against the newest map, and stops at the first sign of contact.

``choose`` and ``step`` take the map, the pose and ``now``; nothing here reads a clock.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import positive
from ..frames import wrap_angle
from ..mapping.snapshot import MapSnapshot
from ..messages import Pose2D, VelocityCommand
from ..robot import RobotGeometry
from .config import ControllerConfig
from .dwa import TrajectoryGenerator
from .footprint import ObstacleWindow, check_rollouts, clear_padding, pose_collides

CLEARANCE_CAP_M = 0.15     # footprint clearance is measured up to this (beyond it, nothing to gain)
CLEARANCE_STEP_M = 0.005


@dataclass(frozen=True)
class RecoveryConfig:
    """Shapes of the recovery motions (TOML ``[autonomy.recovery]``)."""
    distances_m: tuple[float, ...] = (0.5, 0.25, 0.12)   # back up (or creep forward) this far, longest first
    speed_mps: float = 0.15                          # at this speed (within the reverse limit)
    arc_radps: tuple[float, ...] = (0.4, 0.8)        # turn rates of the arcs (0.375 m and 0.19 m radius)
    spin_rad: float = 0.8                            # turn in place this far
    spin_radps: float = 0.6
    heading_weight_m_per_rad: float = 0.2            # a radian turned towards the path is worth this clearance
    turn_room_rad: float = 1.0                       # still this far off the path's heading at the end ...
    turn_room_bonus_m: float = 0.1                   # ... ending where it may spin is worth this clearance
    stop_margin_m: float = 0.05                      # checked this much longer, for the base to stop in
    time_slack: float = 2.0                          # abandoned after slack x its nominal duration
    repeat_radius_m: float = 0.10                    # a motion already started from within this of the pose ...
    repeat_angle_rad: float = 0.2                    # ... and this of its heading ...
    repeat_memory_s: float = 60.0                    # ... this recently is not tried again (0 = no memory)

    def __post_init__(self) -> None:
        for name in ("speed_mps", "spin_rad", "spin_radps", "time_slack"):
            positive(name, getattr(self, name))
        if not self.distances_m or min(self.distances_m) <= 0 or any(w <= 0 for w in self.arc_radps):
            raise ValueError("distances_m must be non-empty and > 0, arc_radps > 0")
        if min(self.repeat_radius_m, self.repeat_angle_rad, self.repeat_memory_s) < 0:
            raise ValueError("repeat_radius_m, repeat_angle_rad and repeat_memory_s must be >= 0")
        if min(self.stop_margin_m, self.heading_weight_m_per_rad, self.turn_room_rad, self.turn_room_bonus_m) < 0:
            raise ValueError("stop_margin_m, heading_weight_m_per_rad and the turn-room values must be >= 0")


@dataclass(frozen=True)
class RecoveryMotion:
    name: str
    v_mps: float
    omega_radps: float
    duration_s: float
    start: Pose2D
    started_s: float
    clearance_gain_m: float        # footprint clearance at the end minus now (see clearance())
    heading_gain_rad: float = 0.0  # how much closer the heading ends to ``desired_yaw_rad``


class Recovery:
    def __init__(self, robot: RobotGeometry = RobotGeometry(), controller: ControllerConfig = ControllerConfig(),
                 config: RecoveryConfig = RecoveryConfig()) -> None:
        self.robot = robot
        self.controller = controller
        self.config = config
        self.active: RecoveryMotion | None = None
        self._started: list[RecoveryMotion] = []     # recent motions (``repeat_memory_s``): none is repeated

    def candidates(self) -> list[tuple[str, float, float, float]]:
        """(name, v, omega, duration) of every motion, in tie-break order."""
        c = self.config
        out = []
        for direction, speed in (("back", -min(c.speed_mps, self.robot.max_reverse_mps)),
                                 ("forward", min(c.speed_mps, self.robot.max_v_mps))):
            for d in c.distances_m:
                t = d / abs(speed)
                out.append((f"{direction}_{d:.2f}m", speed, 0.0, t))
                for w in c.arc_radps:
                    out += [(f"{direction}_left_{d:.2f}m", speed, w, t), (f"{direction}_right_{d:.2f}m", speed, -w, t)]
        t_spin = c.spin_rad / c.spin_radps
        return out + [("spin_left", 0.0, c.spin_radps, t_spin), ("spin_right", 0.0, -c.spin_radps, t_spin)]

    def choose(self, snapshot: MapSnapshot, pose: Pose2D, now: float,
               desired_yaw_rad: float | None = None) -> RecoveryMotion | None:
        """Start the best clear motion from ``pose`` (and return it), or None when every one touches."""
        self.active = None
        window, pad = self._window(snapshot, pose)
        if pad is None:
            return None
        start_d = self.clearance(window, pose.x_m, pose.y_m, pose.yaw_rad)
        start_err = _heading_error(pose.yaw_rad, desired_yaw_rad)
        spin_radius = self.robot.circumscribed_radius_m + max(pad, 0.0)
        best: tuple[float, int, RecoveryMotion] | None = None
        tried = self._tried_here(pose, now)
        for order, (name, v, w, duration) in enumerate(self.candidates()):
            if name in tried:
                continue
            end = self._clear_end(window, pad, pose, v, w, duration)
            if end is None:
                continue
            gain = self.clearance(window, *end) - start_d
            end_err = _heading_error(end[2], desired_yaw_rad)
            turn = start_err - end_err
            score = gain + self.config.heading_weight_m_per_rad * turn
            if end_err > self.config.turn_room_rad and window.circle_clear(end[0], end[1], spin_radius):
                score += self.config.turn_room_bonus_m
            key = (round(score, 3), -order)
            if best is None or key > best[:2]:
                best = (*key, RecoveryMotion(name, v, w, duration, pose, now, gain, turn))
        self.active = best[2] if best is not None else None
        if self.active is not None:
            self._started.append(self.active)
        return self.active

    def _tried_here(self, pose: Pose2D, now: float) -> set[str]:
        """Names of the motions started from about this pose within ``repeat_memory_s``: the same motion from
        the same pose would end where the last one did, and the robot would come back the same way (a robot
        nose-in to a wall backing straight out and driving straight back in, again and again)."""
        c = self.config
        self._started = [m for m in self._started if now - m.started_s < c.repeat_memory_s]
        return {m.name for m in self._started
                if math.hypot(pose.x_m - m.start.x_m, pose.y_m - m.start.y_m) <= c.repeat_radius_m
                and abs(wrap_angle(pose.yaw_rad - m.start.yaw_rad)) <= c.repeat_angle_rad}

    def step(self, snapshot: MapSnapshot, pose: Pose2D, now: float) -> VelocityCommand | None:
        """The command for the running motion, or None when it has finished, timed out or would touch (it is
        then no longer active)."""
        m = self.active
        if m is None:
            return None
        left = self._left_s(m, pose)
        if left <= 0.0 or now - m.started_s > self.config.time_slack * m.duration_s:
            self.active = None
            return None
        window, pad = self._window(snapshot, pose)
        if pad is None or self._clear_end(window, pad, pose, m.v_mps, m.omega_radps, left) is None:
            self.active = None
            return None
        return VelocityCommand(stamp_s=now, v_mps=m.v_mps, omega_radps=m.omega_radps)

    def cancel(self) -> None:
        self.active = None

    def clearance(self, window: ObstacleWindow, x: float, y: float, yaw: float) -> float:
        """The largest padding (a multiple of CLEARANCE_STEP_M, from -escape_depth_m to CLEARANCE_CAP_M) the
        rectangle clears at this pose, by bisection (the test is monotone in the padding)."""
        a0, b0 = 0.5 * self.robot.length_m, 0.5 * self.robot.width_m
        lo = -int(round(self.controller.escape_depth_m / CLEARANCE_STEP_M))
        hi = int(round(CLEARANCE_CAP_M / CLEARANCE_STEP_M))
        if not pose_collides(window, x, y, yaw, a0 + hi * CLEARANCE_STEP_M, b0 + hi * CLEARANCE_STEP_M):
            return hi * CLEARANCE_STEP_M
        while hi - lo > 1:                       # invariant: clear at lo (or lo is the floor), touching at hi
            mid = (lo + hi) // 2
            pad = mid * CLEARANCE_STEP_M
            lo, hi = (mid, hi) if not pose_collides(window, x, y, yaw, a0 + pad, b0 + pad) else (lo, mid)
        return lo * CLEARANCE_STEP_M

    # ------------------------------------------------------------------ geometry
    def _window(self, snapshot: MapSnapshot, pose: Pose2D) -> tuple[ObstacleWindow, float | None]:
        c = self.config
        reach = (max(c.distances_m) + c.stop_margin_m + self.robot.circumscribed_radius_m + CLEARANCE_CAP_M
                 + self.controller.footprint_padding_m + 2 * snapshot.geometry.resolution_m)
        window = ObstacleWindow.around(snapshot, pose.x_m, pose.y_m, reach, self.controller.unknown_is_obstacle)
        a0, b0 = 0.5 * self.robot.length_m, 0.5 * self.robot.width_m
        return window, clear_padding(window, pose.x_m, pose.y_m, pose.yaw_rad, a0, b0,
                                     self.controller.padding_levels_m())

    def _clear_end(self, window: ObstacleWindow, pad: float, pose: Pose2D, v: float, w: float,
                   duration_s: float) -> tuple[float, float, float] | None:
        """Where the motion ends (x, y, yaw), if its whole length (plus the stop margin) is clear at ``pad``."""
        if v == 0.0 and not window.circle_clear(pose.x_m, pose.y_m,
                                                self.robot.circumscribed_radius_m + max(pad, 0.0)):
            return None
        extra = self.config.stop_margin_m / abs(v) if v != 0.0 else 0.0
        spacing = self.controller.sample_spacing_m or window.resolution_m
        r = TrajectoryGenerator(self.robot, duration_s + extra, spacing).rollouts(pose, np.array([v]),
                                                                                  np.array([w]))
        first_hit, _ = check_rollouts(window, r.x_m, r.y_m, r.yaw_rad, 0.5 * self.robot.length_m + pad,
                                      0.5 * self.robot.width_m + pad)
        if first_hit[0] >= 0:
            return None
        k = min(int(np.searchsorted(r.t_s, duration_s)), len(r.t_s) - 1)
        return float(r.x_m[0, k]), float(r.y_m[0, k]), float(r.yaw_rad[0, k])

    def _left_s(self, m: RecoveryMotion, pose: Pose2D) -> float:
        """Seconds of the motion still to go, from how far the robot has moved (or turned) since it began."""
        if m.v_mps != 0.0:
            done = math.hypot(pose.x_m - m.start.x_m, pose.y_m - m.start.y_m) / abs(m.v_mps)
        else:
            done = abs(wrap_angle(pose.yaw_rad - m.start.yaw_rad)) / abs(m.omega_radps)
        return m.duration_s - done


def _heading_error(yaw: float, desired_yaw_rad: float | None) -> float:
    """|angle| between the heading and the desired one (0 when there is none)."""
    return 0.0 if desired_yaw_rad is None else abs(wrap_angle(yaw - desired_yaw_rad))
