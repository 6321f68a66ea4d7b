"""What the map stage hands to explorers, the planner and the controller.

Grid convention (every internal grid): ``array[iy, ix]`` with ``iy`` growing with y (so row 0 is the *bottom*,
unlike an image; writers flip). Cell (iy, ix) covers x in [origin_x_m + ix*res, origin_x_m + (ix+1)*res), the same
for y. All grids are in the ``odom`` frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .hits import HitPoints
from .mapio import FREE, OCCUPIED, UNKNOWN  # noqa: F401  (tri-state codes, re-exported)


@dataclass(frozen=True)
class GridGeometry:
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    height: int
    width: int

    def cell_of(self, x_m: float, y_m: float) -> tuple[int, int]:
        """(iy, ix) of a point; may be outside the grid (check ``contains``)."""
        return (int(math.floor((y_m - self.origin_y_m) / self.resolution_m)),
                int(math.floor((x_m - self.origin_x_m) / self.resolution_m)))

    def cells_of(self, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised ``cell_of`` for (N, 2) points: (iy, ix) int arrays."""
        xy = np.asarray(xy_m, dtype=np.float64)
        return (np.floor((xy[:, 1] - self.origin_y_m) / self.resolution_m).astype(np.int64),
                np.floor((xy[:, 0] - self.origin_x_m) / self.resolution_m).astype(np.int64))

    def xy_of(self, iy: int, ix: int) -> tuple[float, float]:
        """Centre of a cell."""
        return (self.origin_x_m + (ix + 0.5) * self.resolution_m, self.origin_y_m + (iy + 0.5) * self.resolution_m)

    def contains(self, iy: int, ix: int) -> bool:
        return 0 <= iy < self.height and 0 <= ix < self.width


@dataclass(frozen=True)
class MapSnapshot:
    """One consistent view of the map after an update. Arrays are (height, width) and read-only by contract.

    - ``tri``: uint8 FREE / UNKNOWN / OCCUPIED (mapio codes), from the log-odds grid's thresholds.
    - ``logodds``: float32 log-odds (0 = unknown prior p = 0.5), for entropy and information gain.
    - ``lethal``: bool, True where the robot's centre must not be: within the inscribed radius +
      ``inflation_margin_m`` of an occupied cell (and, if the planner treats unknown as blocked, unknown cells).
    - ``cost``: uint8 0..252, the ramp from the lethal edge out to the circumscribed radius (0 beyond), 254 where
      lethal, 255 unknown.
    - ``reach_m``: float32 path distance from the robot's cell over non-lethal known-free cells (inf where not
      reachable); a goal check is one lookup.
    - ``hits``: the latest revolutions' returns as points (mapping/hits.py), for the controller's sub-cell
      footprint test; None where the map did not come from scans (a loaded map, a test grid).
    """
    stamp_s: float
    geometry: GridGeometry
    tri: np.ndarray
    logodds: np.ndarray
    lethal: np.ndarray
    cost: np.ndarray
    reach_m: np.ndarray
    robot_xy_m: tuple[float, float]
    robot_yaw_rad: float
    boundary: np.ndarray | None = None    # bool mask of cells inside the exploration boundary, if one is set
    hits: HitPoints | None = None

    @property
    def robot_cell(self) -> tuple[int, int]:
        return self.geometry.cell_of(*self.robot_xy_m)
