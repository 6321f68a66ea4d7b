"""The goal life cycle: reached, preempted, failed only after recoveries; boxed in, stalled, start in lethal.

The real Autonomy, planner, controller and recovery drive a unicycle through the real command gate on a known map;
the map stage is a fixed map (its snapshot is the test's ground truth) and the explorer is scripted, so what is
asserted is the life cycle itself.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from drivers.scout.command_gate import CommandGate
from runtime.autonomy import Autonomy, AutonomyConfig
from runtime.control import DwaController
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, GridGeometry, MapSnapshot
from runtime.mapping.stage import MapUpdate, MapUpdateStats
from runtime.messages import Done, Goal, Pose2D
from runtime.planning import AStarPlanner
from runtime.robot import RobotGeometry

RES = 0.05
ROBOT = RobotGeometry()
A, B = 0.5 * ROBOT.length_m, 0.5 * ROBOT.width_m


class FixedMap:
    """A map stage that already knows the whole map."""

    def __init__(self, snapshot: MapSnapshot) -> None:
        self.snapshot = snapshot

    def step(self, scan, poses, now: float) -> MapUpdate:
        stats = MapUpdateStats(now, 0.0, 0, 0, int((self.snapshot.tri != 205).sum()), 0, 0, 0, False)
        return MapUpdate(dataclasses.replace(self.snapshot, stamp_s=now), stats)


class ScriptedExplorer:
    """Hands out its goals one at a time (a new one when told what became of the last), then Done."""
    name = "scripted"
    last = None

    def __init__(self, goals, switch_at_s: float | None = None) -> None:
        self.goals = list(goals)
        self.current: Goal | None = None
        self.reports: list[tuple[tuple[float, float], str]] = []
        self.switch_at_s = switch_at_s

    def step(self, snapshot, now_s, travelled_m):
        if self.switch_at_s is not None and now_s >= self.switch_at_s and self.current is not None:
            self.switch_at_s = None
            self.current = None                     # change its mind: the active goal is preempted
        if self.current is None:
            if not self.goals:
                return Done(now_s, "no_frontier", "script finished")
            x, y = self.goals.pop(0)
            self.current = Goal(now_s, x, y, "scripted")
            return self.current
        return None

    def report(self, goal, outcome) -> None:
        self.reports.append(((goal.x_m, goal.y_m), outcome))
        if self.current is not None and (goal.x_m, goal.y_m) == (self.current.x_m, self.current.y_m):
            self.current = None


def touches(tri: np.ndarray, x: float, y: float, yaw: float) -> bool:
    """Dense points (5 mm) on and inside the true rectangle against OCCUPIED cells (independent of the code)."""
    u, v = np.meshgrid(np.linspace(-A, A, 123), np.linspace(-B, B, 117))
    c, s = math.cos(yaw), math.sin(yaw)
    ix = np.floor((x + c * u - s * v) / RES).astype(int)
    iy = np.floor((y + s * u + c * v) / RES).astype(int)
    ok = (ix >= 0) & (iy >= 0) & (ix < tri.shape[1]) & (iy < tri.shape[0])
    return bool((tri[iy[ok], ix[ok]] == OCCUPIED).any())


def run(tri, start: Pose2D, explorer, seconds: float, config: AutonomyConfig = AutonomyConfig(), res=RES,
        robot: RobotGeometry | None = None):
    """20 Hz control, 10 Hz map updates, a unicycle behind the real gate. Returns (autonomy, true poses)."""
    snapshot = snapshot_from_tri(tri, GridGeometry(res, 0.0, 0.0, *tri.shape), (start.x_m, start.y_m), 0.0, robot)
    aut = Autonomy(FixedMap(snapshot), explorer, AStarPlanner(), DwaController(), config)
    gate = CommandGate(ROBOT)
    x, y, yaw = start.x_m, start.y_m, start.yaw_rad
    poses = []
    for k in range(1, int(seconds / 0.05) + 1):
        now = 0.05 * k
        aut.add_pose(Pose2D(now, x, y, yaw))
        if k % 2 == 0:
            aut.add_scan(None, now)
        cmd = aut.control(now, (gate.v_mps, gate.omega_radps))
        for _ in range(5):
            v, w = gate.limit(cmd.v_mps, cmd.omega_radps, 0.01)
            x += v * 0.01 * math.cos(yaw + 0.5 * w * 0.01)
            y += v * 0.01 * math.sin(yaw + 0.5 * w * 0.01)
            yaw += w * 0.01
        poses.append((x, y, yaw))
        if aut.done is not None:
            break
    return aut, poses


def room(n: int = 80) -> np.ndarray:
    tri = np.full((n, n), FREE, np.uint8)
    tri[:10, :] = tri[-2:, :] = OCCUPIED
    tri[:, :10] = tri[:, -2:] = OCCUPIED
    return tri


def kinds(aut: Autonomy) -> list[str]:
    return [e.kind for e in aut.take_events()]


def test_goals_are_reached_in_turn_and_the_run_ends_done():
    tri = room()
    explorer = ScriptedExplorer([(3.0, 3.0), (1.2, 3.0)])
    aut, poses = run(tri, Pose2D(0.0, 1.2, 1.2, 0.0), explorer, 40.0)
    assert [o for _, o in explorer.reports] == ["reached", "reached"]
    assert aut.done is not None and aut.done.reason == "no_frontier"
    assert not any(touches(tri, *p) for p in poses[::2])
    assert math.hypot(poses[-1][0] - 1.2, poses[-1][1] - 3.0) < 0.5


def test_a_goal_the_explorer_replaces_is_preempted_not_failed():
    explorer = ScriptedExplorer([(3.2, 3.2), (3.2, 1.2)], switch_at_s=1.0)
    aut, _ = run(room(), Pose2D(0.0, 1.2, 1.2, 0.0), explorer, 30.0)
    outcomes = [o for _, o in explorer.reports]
    assert outcomes[0] == "preempted" and "failed" not in outcomes and aut.outcomes["preempted"] >= 1


class SwitchingMap(FixedMap):
    """A fixed map that becomes another one at ``at_s`` (a map update that moves a wall)."""

    def __init__(self, snapshot: MapSnapshot, later: MapSnapshot, at_s: float) -> None:
        super().__init__(snapshot)
        self.later, self.at_s = later, at_s

    def step(self, scan, poses, now: float) -> MapUpdate:
        if now >= self.at_s:
            self.snapshot = self.later
        return super().step(scan, poses, now)


def test_a_goal_the_map_puts_in_a_wall_after_it_had_a_path_goes_back_to_the_explorer_not_failed():
    """dm_train_img_390_s80 (nearest, scan2d, seed 7): a map update turned the goal's cell lethal; failing it
    blacklisted the only frontier region left (coverage 0.233). Re-chosen at the same place, it fails at once."""
    tri, walled = room(), room()
    walled[56:66, 56:66] = OCCUPIED                           # a block over the goal (3.05, 3.05)
    geometry = GridGeometry(RES, 0.0, 0.0, *tri.shape)
    first, later = (snapshot_from_tri(t, geometry, (1.2, 1.2), 0.0) for t in (tri, walled))
    explorer = ScriptedExplorer([(3.05, 3.05), (3.05, 3.05), (1.2, 3.0)])
    aut = Autonomy(SwitchingMap(first, later, at_s=1.0), explorer, AStarPlanner(), DwaController(), AutonomyConfig())
    gate, (x, y, yaw), events = CommandGate(ROBOT), (1.2, 1.2, 0.0), []
    for k in range(1, 600):
        now = 0.05 * k
        aut.add_pose(Pose2D(now, x, y, yaw))
        if k % 2 == 0:
            aut.add_scan(None, now)
        cmd = aut.control(now, (gate.v_mps, gate.omega_radps))
        v, w = gate.limit(cmd.v_mps, cmd.omega_radps, 0.05)
        x, y, yaw = x + v * 0.05 * math.cos(yaw), y + v * 0.05 * math.sin(yaw), yaw + w * 0.05
        events += kinds(aut)
        if aut.done is not None:
            break
    assert explorer.reports == [((3.05, 3.05), "preempted"), ((3.05, 3.05), "failed"), ((1.2, 3.0), "reached")]
    assert "goal_occupied" in events and events.count("plan_failed") == 1
    assert aut.outcomes == {"preempted": 1, "failed": 1, "reached": 1}


def _stall_kinds(yaw_at, seconds: float = 12.0) -> list[str]:
    """The robot, whatever it is told, stands at (1.5, 1.5) facing ``yaw_at(t)``; its goal (3, 3) lies at 45 deg."""
    tri = room()
    snapshot = snapshot_from_tri(tri, GridGeometry(RES, 0.0, 0.0, *tri.shape), (1.5, 1.5), 0.0)
    aut = Autonomy(FixedMap(snapshot), ScriptedExplorer([(3.0, 3.0)]), AStarPlanner(), DwaController(),
                   AutonomyConfig())
    events = []
    for k in range(1, int(seconds / 0.05) + 1):
        now = 0.05 * k
        aut.add_pose(Pose2D(now, 1.5, 1.5, yaw_at(now)))
        if k % 2 == 0:
            aut.add_scan(None, now)
        aut.control(now, (0.0, 0.0))
        events += kinds(aut)
    return events


def test_turning_in_place_onto_the_path_is_no_stall_but_standing_still_or_swinging_is():
    """he_616b8b90 (nearest, scan2d, seed 7): DWA's 3 rad turn onto the path, slow at its end, took 5.5 s; the stall
    recovery that followed backed the robot off the door and the goal failed. A turn of stall_turn_rad towards the
    path restarts the stall clock; standing still, or swinging to and fro (he_5a5ec7bd, at a jamb), does not."""
    recovered = {"recovery", "recovery_blocked"}
    away = math.pi / 4 + math.pi - 0.1                               # facing almost away from the path
    assert not recovered & set(_stall_kinds(lambda t: away - 0.15 * t))    # 1.8 rad onto it in 12 s
    assert recovered & set(_stall_kinds(lambda t: away))
    assert recovered & set(_stall_kinds(lambda t: away - 0.8 * math.sin(t)))
    assert recovered & set(_stall_kinds(lambda t: math.pi / 4 + 0.3 + 0.15 * t))   # turning off the path


def test_corner_inside_the_padding_is_driven_out_not_blacklisted():
    tri = room()
    yaw = -3 * math.pi / 4                       # nosed into the bottom-left corner, the brief's trap
    p = 0.5 + 0.575 / math.sqrt(2.0)
    while touches(tri, p, p, yaw):
        p += 0.002
    p += 0.006
    assert not touches(tri, p, p, yaw)
    explorer = ScriptedExplorer([(3.0, 3.0)])
    aut, poses = run(tri, Pose2D(0.0, p, p, yaw), explorer, 30.0)
    assert explorer.reports == [((3.0, 3.0), "reached")]
    assert not any(touches(tri, *q) for q in poses)


def test_start_overlapping_the_map_in_the_lethal_band_recovers_and_keeps_the_goal():
    # the wall's cells reach 1.5 cm into the true rectangle's nose (a rotated grid rasterises walls a few cm into
    # free space): A* cannot start (lethal), DWA works at the padding the pose clears (-2 cm), and the goal is
    # behind the robot, so a recovery (backing off, which makes clearance) comes before the replanned path
    tri = room()
    start = Pose2D(0.0, 0.475 + 0.30, 2.0, math.pi)           # nose 3.1 cm into the left wall's cells
    assert touches(tri, start.x_m, start.y_m, start.yaw_rad)
    pad = -0.04                                               # the ladder level this pose clears (1 cm steps)
    explorer = ScriptedExplorer([(3.0, 2.0)])
    # the lethal band of inscribed + margin (0.31 m; passable_width_m = 0): with the default 0.66 m passable
    # width the planner's lethal radius is 0.285 m and this start is outside it
    aut, poses = run(tri, start, explorer, 30.0, robot=RobotGeometry(passable_width_m=0.0))
    assert explorer.reports == [((3.0, 2.0), "reached")]
    assert aut.recoveries >= 1 and aut.outcomes == {"reached": 1}
    # never deeper than that level: the padded rectangle's left extent stays off the wall face (x = 0.5)
    assert all(q[0] - (A + pad) * abs(math.cos(q[2])) - (B + pad) * abs(math.sin(q[2])) > 0.5 for q in poses)


def test_a_phantom_obstacle_inside_the_footprint_fails_the_goal_only_after_the_recoveries():
    tri = room()
    tri[30, 34] = OCCUPIED                                   # 0.2 m ahead of the centre: inside the rectangle
    explorer = ScriptedExplorer([(3.0, 3.0)])
    cfg = AutonomyConfig(max_recoveries=2)
    snapshot = snapshot_from_tri(tri, GridGeometry(RES, 0.0, 0.0, *tri.shape), (1.5, 1.5), 0.0)
    aut = Autonomy(FixedMap(snapshot), explorer, AStarPlanner(), DwaController(), cfg)
    events = []
    for k in range(1, 120):
        now = 0.05 * k
        aut.add_pose(Pose2D(now, 1.5, 1.5, 0.0))
        if k % 2 == 0:
            aut.add_scan(None, now)
        cmd = aut.control(now, (0.0, 0.0))
        assert (cmd.v_mps, cmd.omega_radps) == (0.0, 0.0)
        events += kinds(aut)
        if explorer.reports:
            break
    assert explorer.reports == [((3.0, 3.0), "failed")]
    assert events.count("recovery_blocked") == cfg.max_recoveries and events[-2:] == ["goal_blocked", "exploration_done"]
    assert aut.recoveries == 0 and aut.outcomes == {"failed": 1}


def test_autonomy_config_from_toml_tables_and_checks():
    import pytest

    from runtime.config import ConfigError, from_dict
    cfg = from_dict(AutonomyConfig, {"stall_timeout_s": 4, "recovery": {"distances_m": [0.3, 0.1]}})
    assert cfg.stall_timeout_s == 4.0 and cfg.recovery.distances_m == (0.3, 0.1)
    with pytest.raises(ConfigError, match="recovery.distances_m"):
        from_dict(AutonomyConfig, {"recovery": {"distances_m": "far"}})
    with pytest.raises(ConfigError, match="max_recoveries"):
        from_dict(AutonomyConfig, {"max_recoveries": 0})
