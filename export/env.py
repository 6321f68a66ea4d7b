"""The training environment: a Gymnasium ``Env`` in which one step is one goal action (Yan et al. 2023, eq. 7).

Everything the robot runs is the runtime's own code, driven faster than real time:
- the map is ``runtime.mapping.MapStage`` (full mapping, inflation, reachability) in ``odom`` (the start pose),
  fed by the simulator's ``scan2d`` ray caster with its range noise (``drivers.sim.scan2d.SimScan2d``);
- the observation is ``runtime.policy.observation`` and the 81-action validity mask ``runtime.policy.validity``
  (returned with every observation as ``mask``: the learner's target max runs over valid actions only);
- a valid action's goal goes through the shared goal adapter and ``runtime.planning.AStarPlanner``; the robot then
  moves along the path (turning in place at its vertices), with a scan every ``scan_spacing_m`` and one at the goal.
  The exact footprint is checked against the truth every ``collision_step_m`` and at every 15 deg of a turn: a
  contact is a collision (penalty, the episode ends, the robot stays at its last free pose);
- when no action is valid (a dead end, everything seen), the runtime's frontier rescue (``FrontierExplorer``) picks
  the goal; its path and turning are charged to the step that led there, its entropy gain is not rewarded (the
  paper excludes rescue rewards; a free rescue is a reward hack).

Reward: ``entropy_per_bit * (-dH) - path_per_m * path - turn_per_rad * |dheading| (+ completion_bonus)``, with
``dH`` the log-odds grid's entropy change in bits over the step's own scans. An invalid action costs
``invalid_penalty`` and does not move the robot. Termination: ``target_coverage`` of the observable free cells
(``drivers.sim.harness.observable``) known free, or no frontier left; truncation at ``max_path_m`` travelled or
``max_steps`` steps. Deterministic for a seed: the map, the start pose and the sensor noise all come from it.

The motion (``env_motion.EnvMotion``) is idealised (the path is followed exactly; no DWA): the env's fast moves are
for training only, and every closed-loop benchmark runs the real controller in the simulator.
"""
from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from drivers.sim.harness.observable import observable_mask, passable_clearance_m
from drivers.sim.scan2d import SimScan2d
from drivers.sim.world import World
from runtime.app import StageTimes
from runtime.explore.base import make_explorer
from runtime.explore.frontier import FrontierExplorer
from runtime.explore.goal_adapter import GoalAdapter
from runtime.frames import Transform2D
from runtime.mapping.mapio import FREE, OCCUPIED, UNKNOWN, MapFile, load_map
from runtime.mapping.pose_buffer import PoseBuffer
from runtime.mapping.snapshot import MapSnapshot
from runtime.mapping.stage import MapStage
from runtime.messages import Done, Goal
from runtime.planning.astar import AStarPlanner
from runtime.planning.failures import PlanningFailure
from runtime.policy.actions import N_ACTIONS, action_table
from runtime.policy.observation import ObservationBuilder, ObservationSpec
from runtime.policy.validity import Validity, action_validity, info_gain_on
from runtime.robot import RobotGeometry

from .env_config import EnvConfig, RewardConfig  # noqa: F401  (re-exported)
from .env_geometry import clear_cells, densify, open_start
from .env_motion import EnvMotion
from .env_maps import map_splits  # noqa: F401  (re-exported: the trainer's entry point for the splits)


@dataclass
class _Episode:
    truth: MapFile
    world: World
    scanner: SimScan2d
    stage: MapStage
    poses: PoseBuffer
    odom_of_map: Transform2D
    observable_rc: tuple[np.ndarray, np.ndarray]   # truth image (rows, cols) of the observable free cells
    rescuer: FrontierExplorer
    experts: dict
    pose_map: tuple[float, float, float]
    snapshot: MapSnapshot | None = None
    validity: Validity | None = None
    cov_index: tuple | None = None                  # (geometry, iy, ix, inside) for the coverage lookup
    t_s: float = 0.0
    steps: int = 0
    path_m: float = 0.0
    rescues: int = 0
    scrapes: int = 0                                # footprint corners on a wall while the body is clear
    turn_contacts: int = 0                          # spins in place the footprint could not make (see _follow)
    dropped: int = 0                                # moves ended early: the goal became uninformative on the way
    coverage: float = 0.0
    dist_to_target_m: float | None = None
    done: bool = False


class ExploreEnv(EnvMotion, gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, maps: list[Path] | list[str], config: EnvConfig | None = None, seed: int = 0) -> None:
        if not maps:
            raise ValueError("ExploreEnv needs at least one map")
        self.maps = [Path(m) for m in maps]
        self.config = config or EnvConfig()
        self.robot = RobotGeometry()
        # The body test's radius: the inscribed radius less half a cell, the slack of the 5 cm grid (A* keeps the
        # centre 0.31 m from map cell centres, which can be 0.285 m from the edge of the truth's wall cell).
        self._body_radius_m = self.robot.inscribed_radius_m - 0.5 * self.config.mapping.resolution_m
        self.table = action_table(self.config.layout)
        self.policy = self.config.policy_config()
        self.builder = ObservationBuilder(ObservationSpec(window_m=self.config.window_m))
        self.planner = AStarPlanner()
        self.adapter = GoalAdapter(self.config.explore.adapter)
        size = self.builder.spec.size
        self.observation_space = gym.spaces.Dict({
            "frame": gym.spaces.Box(0, 255, (1, size, size), np.uint8),
            "mask": gym.spaces.Box(0, 1, (N_ACTIONS,), np.int8)})
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self._cache: OrderedDict[Path, tuple[MapFile, tuple[np.ndarray, np.ndarray], np.ndarray]] = OrderedDict()
        self._ep: _Episode | None = None
        self._base_seed = int(seed)
        self._step_turn = 0.0
        self._current_map: Path | None = None
        self._episodes_on_map = 0
        self.times = StageTimes()               # wall time per part (perf_counter; profiling only)
        self.reset(seed=seed)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        rng = self.np_random
        if "map" in options:
            path = Path(options["map"])
        elif self._current_map is None or self._episodes_on_map >= self.config.episodes_per_map:
            path = self.maps[int(rng.integers(len(self.maps)))]
        else:
            path = self._current_map
        self._episodes_on_map = self._episodes_on_map + 1 if path == self._current_map else 1
        self._current_map = path
        truth, observable_rc, clear = self._load(path)
        start = self._start(truth, clear, rng, options.get("start"))
        world = World(truth, start=start, robot=self.robot)
        sensor_rng = np.random.default_rng(int(rng.integers(2 ** 63)))
        scanner = SimScan2d.from_world(world, self.config.sensor, sensor_rng)
        stage = MapStage(self.config.mapping, self.robot)
        stage.make_snapshots = False
        explore_seed = int(rng.integers(2 ** 31))
        self._ep = _Episode(truth=truth, world=world, scanner=scanner, stage=stage, poses=PoseBuffer(),
                            odom_of_map=Transform2D(*start).inverse(), observable_rc=observable_rc,
                            rescuer=FrontierExplorer(self.config.explore, explore_seed),
                            experts={"seed": explore_seed}, pose_map=start)
        self._step_turn = 0.0
        self._scan(final=True)
        self._refresh()
        obs = self._obs()
        return obs, self._info(0.0, False, False, False)

    def step(self, action):
        ep = self._ep
        if ep is None or ep.done:
            raise RuntimeError("step() after the episode ended: call reset()")
        action = int(action)
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f"action {action} outside 0..{N_ACTIONS - 1}")
        return self._step_to(None if not ep.validity.mask[action] else ep.validity.goals_xy_m[action])

    def step_goal(self, goal_xy: tuple[float, float]):
        """One step to a goal point (odom frame) instead of an action: the experts' own goals, to measure what the
        action window costs them (``hexplore bench env-ceiling``). Same rules, rewards and rescue as ``step``."""
        ep = self._ep
        if ep is None or ep.done:
            raise RuntimeError("step_goal() after the episode ended: call reset()")
        return self._step_to(np.asarray(goal_xy, np.float64))

    def _step_to(self, goal_xy):
        ep, w = self._ep, self.config.reward
        ep.steps += 1
        if not ep.validity.mask.any():             # nothing valid: this step is a rescue, charged to it
            return self._after_move(0.0, 0.0, 0.0)
        self._step_turn = 0.0
        if goal_xy is None:
            return self._finish_step(-w.invalid_penalty, invalid=True)
        goal = self.adapter.snap(ep.snapshot, *goal_xy)
        moved = self._travel(goal) if goal is not None else None
        if moved is None:                      # the planner refused a goal the mask allowed: treat as invalid
            return self._finish_step(-w.invalid_penalty, invalid=True)
        path_m, turn_rad, d_entropy, collided = moved
        reward = -w.entropy_per_bit * d_entropy - w.path_per_m * path_m - w.turn_per_rad * turn_rad
        if collided:
            self._step_turn = turn_rad
            return self._finish_step(reward - w.collision_penalty, collision=True, path_m=path_m)
        return self._after_move(reward, path_m, turn_rad)

    # ------------------------------------------------------------------ what the trainer reads
    @property
    def snapshot(self) -> MapSnapshot:
        return self._ep.snapshot

    @property
    def mask(self) -> np.ndarray:
        return self._ep.validity.mask.copy()

    @property
    def coverage(self) -> float:
        return self._coverage()

    def expert_action(self, name: str) -> int | None:
        """The valid action nearest to where the expert explorer ``name`` would go now: its goal when within the
        action window, else the point where its A* path leaves the window. None when nothing is valid or the
        expert has nothing to say."""
        if name == "oracle":
            return self.oracle_action()
        ep = self._ep
        valid = ep.validity.mask
        target = self.expert_goal(name)
        if target is None:
            return None
        x, y = ep.snapshot.robot_xy_m
        yaw = ep.snapshot.robot_yaw_rad
        radius = float(np.hypot(self.table.offsets_m[:, 0], self.table.offsets_m[:, 1]).max())
        if math.hypot(target[0] - x, target[1] - y) > radius:
            try:
                path = self.planner.plan(ep.snapshot, (x, y), target).xy_m
            except PlanningFailure:
                path = None
            if path is not None:
                dense = densify(path, 0.1)
                out = np.nonzero(np.hypot(dense[:, 0] - x, dense[:, 1] - y) > radius)[0]
                if out.size:
                    target = tuple(dense[max(out[0] - 1, 0)])
        return self.table.nearest(x, y, yaw, target, allowed=valid)

    def oracle_action(self) -> int | None:
        """A privileged teacher (it reads the truth, which no policy sees): the valid action whose goal would reveal
        the most truly free, not yet known cells per metre of path, ``true gain / (path + 1 m)`` (the informed
        greedy of ``../shared/tools/oracle_tour.py``, restricted to the action window). Rays stop at the truth's
        walls, so a goal facing unknown space that is really a wall scores nothing. None when nothing is valid."""
        ep = self._ep
        valid = ep.validity.mask
        if not valid.any():
            return None
        snap = ep.snapshot
        goals = ep.validity.goals_xy_m[valid]
        gain = info_gain_on(self._truth_unknown(snap), snap.geometry, goals, self.policy)
        iy, ix = snap.geometry.cells_of(goals)
        score = gain / (snap.reach_m[iy, ix] + 1.0)
        return int(np.flatnonzero(valid)[int(np.argmax(score))])

    def _truth_unknown(self, snap: MapSnapshot) -> np.ndarray:
        """The belief grid's cells as the truth has them, with the truly free cells not yet known free UNKNOWN:
        what a goal could still reveal (outside the truth, occupied)."""
        geo = snap.geometry
        ys, xs = np.mgrid[0:geo.height, 0:geo.width]
        odom = np.stack([geo.origin_x_m + (xs.ravel() + 0.5) * geo.resolution_m,
                         geo.origin_y_m + (ys.ravel() + 0.5) * geo.resolution_m], axis=1)
        t = self._ep.truth
        xy = self._ep.odom_of_map.inverse().apply(odom)
        col = np.floor((xy[:, 0] - t.origin[0]) / t.resolution_m).astype(np.int64)
        row = t.height - 1 - np.floor((xy[:, 1] - t.origin[1]) / t.resolution_m).astype(np.int64)
        inside = (row >= 0) & (col >= 0) & (row < t.height) & (col < t.width)
        truth_free = np.zeros(row.shape, bool)
        truth_free[inside] = t.tri[row[inside], col[inside]] == FREE
        truth_free = truth_free.reshape(geo.height, geo.width)
        return np.where(truth_free, np.where(snap.tri == FREE, FREE, UNKNOWN), OCCUPIED).astype(np.uint8)

    def expert_goal(self, name: str) -> tuple[float, float] | None:
        """Where the expert explorer ``name`` would go now (odom frame); None when no action is valid (the step
        is a rescue) or the expert has nothing to say. The expert decides afresh at every call."""
        ep = self._ep
        if not ep.validity.mask.any():
            return None
        expert = ep.experts.get(name)
        if expert is None:
            expert = ep.experts[name] = make_explorer(name, self.config.explore, ep.experts["seed"])
        result = expert.step(ep.snapshot, ep.t_s, ep.path_m)
        if not isinstance(result, Goal):
            return None
        expert.report(result, "preempted")          # decide afresh next time: the policy, not the expert, moved
        return (result.x_m, result.y_m)

    # ------------------------------------------------------------------ internals
    def _load(self, path: Path):
        hit = self._cache.get(path)
        if hit is not None:
            self._cache.move_to_end(path)
            return hit
        truth = load_map(path)
        if truth.start is None:
            truth = MapFile(truth.tri, truth.resolution_m, truth.origin, open_start(truth, 0.35),
                            truth.yaml_path, truth.image_path)
        clearance = passable_clearance_m(self.robot, self.config.mapping.inflation_margin_m)   # the benchmark's rule
        visible = observable_mask(truth, clearance, self.config.sensor.range.max_range_m,
                                  sample_m=self.config.observable_sample_m, n_rays=self.config.observable_rays)
        rows, cols = np.nonzero(visible)
        clear = clear_cells(truth, self.config.start_clearance_m)
        entry = (truth, (rows, cols), clear)
        self._cache[path] = entry
        while len(self._cache) > self.config.map_cache:
            self._cache.popitem(last=False)
        return entry

    def _start(self, truth: MapFile, clear: np.ndarray, rng, option) -> tuple[float, float, float]:
        if option is not None:
            return tuple(float(v) for v in option)
        if not self.config.random_start or clear.shape[0] == 0:
            return truth.start
        row, col = clear[int(rng.integers(clear.shape[0]))]
        x, y = truth.xy_of(int(row), int(col))
        return (x, y, float(rng.uniform(-math.pi, math.pi)))

    def _after_move(self, reward: float, path_m: float, turn_rad: float):
        ep, w = self._ep, self.config.reward
        rescue_path = 0.0
        self._step_turn = turn_rad
        for _ in range(self.config.max_rescues_per_step):
            if self._target_reached() or ep.validity.mask.any():
                break
            t0 = time.perf_counter()
            result = ep.rescuer.decide(ep.snapshot, ep.t_s)
            self.times.add("rescue", time.perf_counter() - t0)
            if isinstance(result, Done) or result is None:
                return self._finish_step(reward, path_m=path_m + rescue_path, no_frontier=True)
            moved = self._travel((result.x_m, result.y_m))
            ep.rescues += 1
            if moved is None:
                ep.rescuer.report(result, "failed")
                continue
            r_path, r_turn, _, collided = moved
            ep.rescuer.report(result, "reached")
            rescue_path += r_path
            self._step_turn += r_turn
            reward -= w.path_per_m * r_path + w.turn_per_rad * r_turn
            if collided:
                return self._finish_step(reward - w.collision_penalty, collision=True, path_m=path_m + rescue_path)
        if self._target_reached():
            return self._finish_step(reward + w.completion_bonus, path_m=path_m + rescue_path, complete=True)
        if not ep.validity.mask.any():
            return self._finish_step(reward, path_m=path_m + rescue_path, no_frontier=True)
        return self._finish_step(reward, path_m=path_m + rescue_path, rescued=rescue_path > 0)

    def _finish_step(self, reward: float, *, invalid=False, collision=False, complete=False, no_frontier=False,
                     rescued=False, path_m: float = 0.0):
        ep = self._ep
        terminated = collision or complete or no_frontier
        truncated = not terminated and (ep.path_m >= self.config.max_path_m or ep.steps >= self.config.max_steps)
        ep.done = terminated or truncated
        info = self._info(path_m, invalid, collision, rescued)
        info["termination"] = ("collision" if collision else "coverage" if complete else
                               "no_frontier" if no_frontier else "truncated" if truncated else None)
        return self._obs(), float(reward), bool(terminated), bool(truncated), info

    def _info(self, path_m: float, invalid: bool, collision: bool, rescued: bool) -> dict:
        ep = self._ep
        return {"coverage": self._coverage(), "path_m": float(path_m), "turn_rad": float(self._step_turn),
                "total_path_m": float(ep.path_m),
                "rescue": bool(rescued), "rescues": ep.rescues, "collision": bool(collision),
                "invalid": bool(invalid), "map": ep.truth.yaml_path.stem if ep.truth.yaml_path else "",
                "dist_to_95": ep.dist_to_target_m, "steps": ep.steps, "turn_contacts": ep.turn_contacts,
                "scrapes": ep.scrapes, "dropped": ep.dropped}

    def _obs(self) -> dict:
        ep = self._ep
        t0 = time.perf_counter()
        frame = self.builder.from_snapshot(ep.snapshot)[None]
        self.times.add("observation", time.perf_counter() - t0)
        return {"frame": frame, "mask": ep.validity.mask.astype(np.int8)}

    def _refresh(self) -> None:
        ep = self._ep
        t0 = time.perf_counter()
        ep.validity = action_validity(ep.snapshot, self.table, self.policy)
        t1 = time.perf_counter()
        cov = ep.coverage = self._measure_coverage()
        self.times.add("validity", t1 - t0)
        self.times.add("coverage", time.perf_counter() - t1)
        if ep.dist_to_target_m is None and cov >= self.config.target_coverage:
            ep.dist_to_target_m = ep.path_m

    def _target_reached(self) -> bool:
        return self._ep.coverage >= self.config.target_coverage

    def _coverage(self) -> float:
        return self._ep.coverage

    def _measure_coverage(self) -> float:
        ep = self._ep
        geo = ep.stage.grid.geometry
        if ep.cov_index is None or ep.cov_index[0] != geo:
            rows, cols = ep.observable_rc
            t = ep.truth
            xs = t.origin[0] + (cols + 0.5) * t.resolution_m
            ys = t.origin[1] + (t.height - rows - 0.5) * t.resolution_m
            odom = ep.odom_of_map.apply(np.stack([xs, ys], axis=1))
            iy, ix = geo.cells_of(odom)
            inside = (iy >= 0) & (ix >= 0) & (iy < geo.height) & (ix < geo.width)
            ep.cov_index = (geo, iy[inside], ix[inside], max(1, rows.size))
        _, iy, ix, n = ep.cov_index
        return float(np.count_nonzero(ep.stage.grid.tri[iy, ix] == FREE)) / n
