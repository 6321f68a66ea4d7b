"""The training env's motion and sensing (a mixin of ``ExploreEnv``): A* to the goal, the path followed with a scan
every ``scan_spacing_m``, the footprint checked against the truth, and the two early ends of a move (a wall seen
ahead, the goal explored on the way). Split from ``env.py`` to keep each file about one thing; it reads the
episode (``self._ep``), the planner and the config the env owns.
"""
from __future__ import annotations

import math
import time

import numpy as np

from runtime.frames import Transform2D
from runtime.messages import Pose2D
from runtime.planning.failures import PlanningFailure
from runtime.policy.validity import info_gain_on, keep_level_m2

from .env_geometry import body_hits, densify


class EnvMotion:
    def _travel(self, goal_odom) -> tuple[float, float, float, bool] | None:
        """Plan and follow; (path m, turning rad, entropy change bits, collided) or None when A* refuses."""
        ep = self._ep
        x, y = ep.snapshot.robot_xy_m
        t0 = time.perf_counter()
        try:
            path = self.planner.plan(ep.snapshot, (x, y), tuple(goal_odom)).xy_m
        except PlanningFailure:
            return None
        finally:
            self.times.add("astar", time.perf_counter() - t0)
        t0 = time.perf_counter()
        result = self._follow(path, self._keep_gain(goal_odom))
        self.times.add("follow (motion, footprint, sensing)", time.perf_counter() - t0)
        ep.path_m += result[0]
        self._refresh()
        return result

    def _keep_gain(self, goal_odom) -> tuple[np.ndarray, float] | None:
        """(goal, gain below which it is dropped) as the closed-loop hybrid keeps a goal: while its information
        gain stays at least min(min_info_gain_m2, half its gain when chosen). None: goals are driven to the end."""
        if not self.config.drop_explored_goals:
            return None
        goal = np.asarray(goal_odom, np.float64).reshape(1, 2)
        gain = float(info_gain_on(self._ep.snapshot.tri, self._ep.snapshot.geometry, goal, self.policy)[0])
        return goal, keep_level_m2(gain, self.policy)

    def _explored(self, keep: tuple[np.ndarray, float] | None) -> bool:
        """Whether the goal's information gain on the live grid has fallen below its keep level."""
        if keep is None:
            return False
        grid = self._ep.stage.grid
        return float(info_gain_on(grid.tri, grid.geometry, keep[0], self.policy)[0]) < keep[1]

    def _follow(self, path_odom: np.ndarray, keep=None) -> tuple[float, float, float, bool]:
        """Drive the path: (path m, turning rad, entropy change bits, collided). After every scan the next
        ``lookahead_m`` of the path is checked against the updated inflation (as the runtime replans on each map
        update): a wall just seen ends the move there, with a final scan, instead of driving into it. A goal that
        a scan on the way leaves uninformative (``_keep_gain``) ends the move there too: the closed loop drops
        such a goal at its next replan and decides afresh, so a step must not charge the rest of the path."""
        ep, cfg = self._ep, self.config
        dense = densify(np.asarray(path_odom, np.float64), cfg.collision_step_m)
        pts = ep.odom_of_map.inverse().apply(dense)
        x, y, yaw = ep.pose_map
        travelled = turned = d_entropy = 0.0
        since_scan = 0.0
        for k in range(1, len(pts)):
            dx, dy = pts[k, 0] - x, pts[k, 1] - y
            length = math.hypot(dx, dy)
            if length < 1e-9:
                continue
            heading = math.atan2(dy, dx)
            turn = math.remainder(heading - yaw, 2.0 * math.pi)
            if abs(turn) > 1e-6:
                if ep.world.collides(x, y, heading) or not (
                        self._turn_clear(x, y, yaw, turn)
                        or self._turn_clear(x, y, yaw, turn - math.copysign(2.0 * math.pi, turn))):
                    ep.turn_contacts += 1      # DWA would arc here instead of spinning: counted, not a collision
                turned += abs(turn)
                yaw = heading
            if ep.world.collides(pts[k, 0], pts[k, 1], yaw):
                if body_hits(ep.world, pts[k, 0], pts[k, 1], self._body_radius_m):
                    ep.pose_map = (x, y, yaw)
                    d_entropy += self._scan(final=True)
                    return travelled, turned, d_entropy, True
                ep.scrapes += 1        # a corner, at a heading DWA would not hold here: counted, not a collision
            x, y = float(pts[k, 0]), float(pts[k, 1])
            travelled += length
            since_scan += length
            if since_scan >= cfg.scan_spacing_m - 1e-9 and k < len(pts) - 1:
                ep.pose_map = (x, y, yaw)
                d_entropy += self._scan(final=False)
                since_scan = 0.0
                if self._blocked_ahead(dense[k + 1:k + 1 + int(cfg.lookahead_m / cfg.collision_step_m)]):
                    break
                if self._explored(keep):
                    ep.dropped += 1
                    break
        ep.pose_map = (x, y, yaw)
        d_entropy += self._scan(final=True)
        return travelled, turned, d_entropy, False

    def _blocked_ahead(self, ahead_odom: np.ndarray) -> bool:
        """Whether any of these odom points is now inside the (live) inflation."""
        if ahead_odom.shape[0] == 0:
            return False
        stage = self._ep.stage
        geo = stage.grid.geometry
        iy, ix = geo.cells_of(ahead_odom)
        inside = (iy >= 0) & (ix >= 0) & (iy < geo.height) & (ix < geo.width)
        return bool(np.any(stage.layers.lethal[iy[inside], ix[inside]]))

    def _turn_clear(self, x: float, y: float, yaw: float, turn: float) -> bool:
        """Whether spinning in place by ``turn`` (sampled every 15 deg) keeps the footprint off the walls."""
        world = self._ep.world
        n = int(abs(turn) / math.radians(15.0))
        return not any(world.collides(x, y, yaw + math.copysign(math.radians(15.0) * j, turn))
                       for j in range(1, n + 1))

    def _scan(self, final: bool) -> float:
        """One revolution from the current true pose (the robot holds still while it turns); returns dH bits."""
        ep = self._ep
        sc = ep.scanner
        t_start = sc.t0_s + sc.next_revolution * sc.period_s
        t_end = t_start + sc.period_s
        odom = ep.odom_of_map.compose(Transform2D(*ep.pose_map))
        for t in (t_start + 1e-6, t_end):
            ep.poses.add(Pose2D(t, odom.x_m, odom.y_m, odom.yaw_rad))
        t0 = time.perf_counter()
        scan = sc.scan(ep.pose_map)
        t1 = time.perf_counter()
        ep.stage.make_snapshots = final
        update = ep.stage.step(scan, ep.poses, t_end)
        self.times.add("follow: scan2d sensor", t1 - t0)
        self.times.add("follow: map update", time.perf_counter() - t1)
        ep.t_s = t_end
        if final:
            ep.snapshot = update.snapshot
        return update.stats.delta_entropy_bits if update.stats is not None else 0.0
