"""The map stage: one revolution (or planar scan) + odometry -> an updated grid and a ``MapSnapshot``.

Per step, everything sized by what the scan touched, not by the grid:
1. projection (numpy, vectorised) of a Revolution to a PlanarScan (skipped for planar input);
2. pose lookup: each beam's origin and heading from the odometry pose interpolated at the beam's time;
3. ray update (numba): log-odds with clamping, tri-state, known count, and the entropy change over the cells the
   scan touched; it lists the cells whose tri state changed;
4. inflation from those cells only (numba disc stamping; OpenCV distance transform where obstacles vanished);
5. reachability (numba Dijkstra on 2x2 blocks) from the robot over the passable cells of the whole grid;
6. the snapshot: copies of the grid layers, so a consumer holding it never sees the next update.

numba vs OpenCV: numba for the per-cell loops that no library does (Bresenham with once-per-scan hit-wins
updates and entropy bookkeeping; disc stamping; two-weight Dijkstra) -- hot, simple, and JIT-compiled once at
start-up by ``runtime.mapping.warm.warm_up`` (cached on disk); OpenCV for whole-window image operations it does
well (exact Euclidean distance transform, polygon fill of the boundary); numpy for the projection.

Bad input never raises out of ``step``: it is counted in ``skipped`` by reason and the previous snapshot stays.
Time is injected (``now``); nothing here reads a clock.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from ..frames import Transform3D
from ..messages import PlanarScan, Revolution
from ..robot import RobotGeometry
from .boundary import boundary_mask
from .config import MappingConfig
from .grid import LogOddsGrid
from .grid_io import load_grid, save_grid
from .hits import BlindRegion, HitMemory
from .inflation import InflationRadii, PlanningLayers
from .layers import reach_seeds
from .mapio import MapFileError
from .pose_buffer import PoseBuffer, PoseUnavailable
from .projection import ProjectionError, Projector
from .reachability import Reachability
from .snapshot import GridGeometry, MapSnapshot


@dataclass(frozen=True)
class MapUpdateStats:
    stamp_s: float
    delta_entropy_bits: float      # the reward's R1 is -delta (entropy reduction); exactly 0 if nothing changed
    cells_touched: int
    cells_changed: int
    known_cells: int               # FREE + OCCUPIED after the update
    known_delta: int
    beams_hit: int
    beams_cleared: int             # no-return beams cleared to the effective range (0 in semi mode)
    grew: bool


@dataclass(frozen=True)
class MapUpdate:
    snapshot: MapSnapshot | None   # the latest snapshot (the previous one when this input was skipped)
    stats: MapUpdateStats | None   # None when skipped
    skipped: str | None = None     # reason, when the input was not used


class MapStage:
    def __init__(self, config: MappingConfig | None = None, robot: RobotGeometry | None = None,
                 mount: Transform3D | None = None, make_snapshots: bool = True,
                 geometry: GridGeometry | None = None) -> None:
        self.config = config or MappingConfig()
        self.robot = robot or RobotGeometry()
        self.projector = Projector(self.config.projection, mount)
        self.grid = LogOddsGrid(self.config, geometry)     # default: initial_size_m square about the odom origin
        self.radii = InflationRadii.of(self.robot, self.config.inflation_margin_m, self.config.lethal_slack_m,
                                        self.config.resolution_m)
        self.layers = PlanningLayers(self.grid.tri, self.config.resolution_m, self.radii,
                                     self.config.unknown_is_lethal)
        self._reach = Reachability(self.config.reach_coarsen)
        self._reach.rebuild(self.layers.passable)
        self._boundary = boundary_mask(self.config.boundary, self.grid.geometry)
        self.hits = HitMemory(self.config.hits, self.config.hit_offset_m)   # points for the footprint test
        # where a scan cannot see (hits.py): a revolution projected here, the projection's body box and minimum
        # range (the box the lidar's self filter also drops); a planar scan, its minimum range only
        proj = self.config.projection
        body = dict(body_half_length_m=0.5 * self.robot.length_m, body_half_width_m=0.5 * self.robot.width_m)
        self._blind_projected = BlindRegion(tuple(proj.self_x_m), tuple(proj.self_y_m), proj.min_range_m, **body)
        self._blind_planar = BlindRegion(None, None, proj.min_range_m, **body)
        self.make_snapshots = make_snapshots    # False: update only (offline information-gain runs)
        self.snapshot: MapSnapshot | None = None
        self.skipped: Counter[str] = Counter()
        self.updates = 0

    # ---------------------------------------------------------------- the step
    def step(self, scan: Revolution | PlanarScan, poses: PoseBuffer, now: float) -> MapUpdate:
        blind = self._blind_planar
        if isinstance(scan, Revolution):
            blind = self._blind_projected
            try:
                scan = self.projector.project(scan)
            except ProjectionError:
                return self._skip("bad_revolution")
        if not isinstance(scan, PlanarScan):
            return self._skip("not_a_scan")
        beams = self._select_beams(scan)
        if beams is None:
            return self._skip("bad_scan")
        angles, ranges, hit, times = beams
        latest = poses.latest
        newest = max(float(times.max()) if times.size else scan.stamp_s, scan.stamp_s)
        if latest is None or newest > latest.stamp_s + self.config.max_pose_extrapolation_s:
            return self._skip("pose_unavailable")
        try:
            px, py, pyaw = poses.at_many(times)
            robot = poses.at(scan.stamp_s)       # the snapshot is the map as of the scan
        except PoseUnavailable:
            return self._skip("pose_unavailable")
        heading = pyaw + angles
        ends = [int(np.argmin(times)), int(np.argmax(times))] if times.size else []
        over = np.array([(px[k], py[k], pyaw[k]) for k in ends] + [(robot.x_m, robot.y_m, robot.yaw_rad)])
        unknown = (scan.angles_rad, ~np.isfinite(scan.ranges_m) & ~scan.no_return)
        if np.any(np.diff(unknown[0]) < 0):              # a planar scan from elsewhere: bins in any order
            order = np.argsort(unknown[0])
            unknown = (unknown[0][order], unknown[1][order])
        self.hits.add(px, py, heading, ranges, hit, over, blind, unknown)
        if self.config.hit_offset_m > 0:
            ranges = np.where(hit, ranges + self.config.hit_offset_m, ranges)
        ex = px + ranges * np.cos(heading)
        ey = py + ranges * np.sin(heading)
        before = self.grid.shape
        result = self.grid.integrate(px, py, ex, ey, hit)
        grew = self.grid.shape != before
        if grew:
            self.layers.rebuild(self.grid.tri)
            self._reach.rebuild(self.layers.passable)
            self._boundary = boundary_mask(self.config.boundary, self.grid.geometry)
        else:
            cells, old_states = self.grid.tri_changes()
            box = self.layers.apply_changes(self.grid.tri, cells, old_states, len(cells))
            self._reach.update(self.layers.passable, *box)
        self.updates += 1
        stats = MapUpdateStats(stamp_s=scan.stamp_s, delta_entropy_bits=result.delta_entropy_bits,
                               cells_touched=result.cells_touched, cells_changed=result.cells_changed,
                               known_cells=self.grid.known_cells, known_delta=result.known_delta,
                               beams_hit=int(hit.sum()), beams_cleared=int((~hit).sum()), grew=grew)
        if self.make_snapshots:
            self.snapshot = self._snapshot(scan.stamp_s, (robot.x_m, robot.y_m), robot.yaw_rad)
        return MapUpdate(self.snapshot, stats)

    def _select_beams(self, scan: PlanarScan):
        """(angles, ranges, hit, times) of the beams to integrate, or None for a malformed scan."""
        n = scan.angles_rad.shape[0]
        if scan.ranges_m.shape != (n,) or scan.no_return.shape != (n,) or not scan.max_range_m > 0:
            return None
        if scan.t_s is not None and np.shape(scan.t_s) != (n,):
            return None
        r = scan.ranges_m
        hit = np.isfinite(r) & ~scan.no_return & (r > 0) & (r <= scan.max_range_m)
        # a finite range beyond max_range is "nothing within the effective range", like a flagged no-return
        clear = (scan.no_return | (np.isfinite(r) & (r > scan.max_range_m))) & ~hit
        use = hit | clear if self.config.mode == "full" else hit
        ranges = np.where(hit, r, scan.max_range_m)[use]
        times = np.full(n, scan.stamp_s) if scan.t_s is None else np.asarray(scan.t_s, dtype=np.float64)
        times = np.where(np.isfinite(times), times, scan.stamp_s)
        return scan.angles_rad[use], ranges, hit[use], times[use]

    def _skip(self, reason: str) -> MapUpdate:
        self.skipped[reason] += 1
        return MapUpdate(self.snapshot, None, reason)

    def _snapshot(self, stamp_s: float, robot_xy: tuple[float, float], robot_yaw: float) -> MapSnapshot:
        g = self.grid.geometry
        seeds = reach_seeds(self.layers.passable, g, robot_xy, self.config.reach_seed_radius_m)
        reach = self._reach.field(self.layers.passable, seeds, g.resolution_m)
        return MapSnapshot(stamp_s=stamp_s, geometry=g, tri=self.grid.tri.copy(), logodds=self.grid.logodds.copy(),
                           lethal=self.layers.lethal.copy(), cost=self.layers.cost.copy(), reach_m=reach,
                           robot_xy_m=(float(robot_xy[0]), float(robot_xy[1])), robot_yaw_rad=float(robot_yaw),
                           boundary=self._boundary, hits=self.hits.points(*robot_xy))

    # ---------------------------------------------------------------- persistence
    def save(self, yaml_path) -> None:
        """The current grid as map_server YAML + PNG in odom."""
        save_grid(yaml_path, self.grid.tri, self.grid.geometry)

    def load(self, yaml_path) -> None:
        """Continue from a saved odom map (known cells enter at their clamps). Raises MapFileError."""
        tri, geometry = load_grid(yaml_path)
        if abs(geometry.resolution_m - self.config.resolution_m) > 1e-9:
            raise MapFileError(f"{yaml_path}: resolution {geometry.resolution_m} differs from mapping.resolution_m "
                               f"{self.config.resolution_m}")
        self.grid = LogOddsGrid.from_tri(tri, geometry, self.config)
        self.layers.rebuild(self.grid.tri)
        self._reach.rebuild(self.layers.passable)
        self._boundary = boundary_mask(self.config.boundary, geometry)
        self.snapshot = None
