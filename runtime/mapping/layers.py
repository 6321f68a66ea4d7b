"""Building a ``MapSnapshot`` from a tri-state grid: the helper explorers, planners and their tests use, and the
reach seeding the map stage shares with it."""
from __future__ import annotations

import math

import numpy as np

from ..robot import RobotGeometry
from .boundary import boundary_mask
from .config import MappingConfig
from .inflation import InflationRadii, PlanningLayers
from .mapio import FREE, OCCUPIED
from .reachability import Reachability
from .snapshot import GridGeometry, MapSnapshot


def reach_seeds(passable: np.ndarray, geometry: GridGeometry, robot_xy: tuple[float, float],
                radius_m: float) -> list[tuple[int, int, float]]:
    """Where reachability starts: the robot's cell if passable, else the nearest passable cell within
    ``radius_m`` (odometry noise can put the centre a cell into the inflation), at its straight-line distance.
    Empty when there is none: then nothing is reachable."""
    iy, ix = geometry.cell_of(*robot_xy)
    h, w = passable.shape
    if 0 <= iy < h and 0 <= ix < w and passable[iy, ix]:
        return [(iy, ix, 0.0)]
    r = int(math.ceil(radius_m / geometry.resolution_m))
    y0, y1, x0, x1 = max(iy - r, 0), min(iy + r + 1, h), max(ix - r, 0), min(ix + r + 1, w)
    if y0 >= y1 or x0 >= x1:
        return []
    ys, xs = np.nonzero(passable[y0:y1, x0:x1])
    if ys.size == 0:
        return []
    cy = geometry.origin_y_m + (ys + y0 + 0.5) * geometry.resolution_m
    cx = geometry.origin_x_m + (xs + x0 + 0.5) * geometry.resolution_m
    d = np.hypot(cx - robot_xy[0], cy - robot_xy[1])
    k = int(np.argmin(d))
    if d[k] > radius_m:
        return []
    return [(int(ys[k] + y0), int(xs[k] + x0), float(d[k]))]


def logodds_from_tri(tri: np.ndarray, config: MappingConfig) -> np.ndarray:
    """Saturated log-odds for a tri-state map: occupied at the upper clamp, free at the lower, unknown 0."""
    lo = np.zeros(tri.shape, dtype=np.float32)
    lo[tri == OCCUPIED] = np.float32(config.l_max)
    lo[tri == FREE] = np.float32(config.l_min)
    return lo


def snapshot_from_tri(tri: np.ndarray, geometry: GridGeometry, robot_xy: tuple[float, float], robot_yaw: float,
                      robot: RobotGeometry | None = None, config: MappingConfig | None = None,
                      stamp_s: float = 0.0) -> MapSnapshot:
    """Every MapSnapshot field from a tri-state grid (``array[iy, ix]``, iy grows with y, odom frame): lethal and
    cost by inflation, reach_m from the robot (coarsened as the map stage does, ``config.reach_coarsen``; pass
    ``MappingConfig(reach_coarsen=1)`` for exact distances), the boundary from ``config.boundary``. Whole-grid
    work (no windows): for tests, loaded maps and offline tools."""
    robot = robot or RobotGeometry()
    config = config or MappingConfig()
    tri = np.ascontiguousarray(tri, dtype=np.uint8)
    if tri.shape != (geometry.height, geometry.width):
        raise ValueError(f"tri shape {tri.shape} does not match geometry {(geometry.height, geometry.width)}")
    layers = PlanningLayers(tri, geometry.resolution_m,
                            InflationRadii.of(robot, config.inflation_margin_m, config.lethal_slack_m, geometry.resolution_m),
                            config.unknown_is_lethal)
    seeds = reach_seeds(layers.passable, geometry, robot_xy, config.reach_seed_radius_m)
    reach = Reachability(config.reach_coarsen).field(layers.passable, seeds, geometry.resolution_m)
    return MapSnapshot(stamp_s=stamp_s, geometry=geometry, tri=tri, logodds=logodds_from_tri(tri, config),
                       lethal=layers.lethal, cost=layers.cost, reach_m=reach,
                       robot_xy_m=(float(robot_xy[0]), float(robot_xy[1])), robot_yaw_rad=float(robot_yaw),
                       boundary=boundary_mask(config.boundary, geometry))
