"""The inflated planning grid: where the robot's centre may go, and what it costs to go near obstacles.

Distances are centre-to-centre from a cell to the nearest OCCUPIED cell (costmap_2d's convention), computed with
OpenCV's exact Euclidean distance transform (``DIST_MASK_PRECISE``): it is a well-kept, vectorised library op
(0.7 ms for a whole 800x800 grid here, ~0.05 ms for the window one scan touches), so there is nothing to gain from
hand-writing it.

- ``lethal``: distance <= inscribed radius + ``inflation_margin_m`` (0.29 + 0.02 m for the Scout-Mini); with
  ``unknown_is_lethal`` also every UNKNOWN cell.
- ``cost``: 254 lethal; 255 unknown (not lethal by an obstacle); otherwise a linear ramp from 252 just outside
  the lethal radius down to 0 at the circumscribed radius (0.42 m) and 0 beyond.
- ``passable``: FREE and not lethal: the cells reachability expands over.

``PlanningLayers.update_window`` recomputes only a window around what an update changed: a change of one cell
affects distances (that matter) no farther than the circumscribed radius, so the distance transform runs on the
changed box padded twice by that radius and the inner box (padded once) is written back.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..robot import RobotGeometry
from .mapio import FREE, OCCUPIED, UNKNOWN

LETHAL_COST = 254
UNKNOWN_COST = 255
MAX_RAMP_COST = 252


@dataclass(frozen=True)
class InflationRadii:
    lethal_m: float     # robot centre closer than this to an obstacle collides (inscribed radius + margin)
    ramp_m: float       # cost falls to 0 here (circumscribed radius)

    @classmethod
    def of(cls, robot: RobotGeometry, margin_m: float) -> "InflationRadii":
        lethal = robot.inscribed_radius_m + margin_m
        return cls(lethal_m=lethal, ramp_m=max(robot.circumscribed_radius_m, lethal))

    def pad_cells(self, resolution_m: float) -> int:
        """How far (cells) a changed cell's influence on lethal/cost reaches."""
        return int(math.ceil(self.ramp_m / resolution_m)) + 1


def obstacle_distance_m(tri: np.ndarray, resolution_m: float) -> np.ndarray:
    """float32 centre-to-centre distance (m) from each cell to the nearest OCCUPIED cell (large where none)."""
    src = np.where(tri == OCCUPIED, 0, 1).astype(np.uint8)
    dist = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist * np.float32(resolution_m)


def layers_from_distance(tri: np.ndarray, dist_m: np.ndarray, radii: InflationRadii,
                         unknown_is_lethal: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lethal, cost, passable) for cells with known distances; all arrays shaped like ``tri``."""
    near = dist_m <= np.float32(radii.lethal_m)
    unknown = tri == UNKNOWN
    lethal = near | unknown if unknown_is_lethal else near
    span = max(radii.ramp_m - radii.lethal_m, 1e-9)
    ramp = np.clip((np.float32(radii.ramp_m) - dist_m) * np.float32(MAX_RAMP_COST / span), 0, MAX_RAMP_COST)
    cost = np.rint(ramp).astype(np.uint8)
    cost[unknown] = UNKNOWN_COST
    cost[near] = LETHAL_COST
    passable = (tri == FREE) & ~lethal
    return lethal, cost, passable


class PlanningLayers:
    """lethal / cost / passable for a whole grid, kept up to date window by window."""

    def __init__(self, tri: np.ndarray, resolution_m: float, radii: InflationRadii,
                 unknown_is_lethal: bool = False) -> None:
        self.resolution_m = resolution_m
        self.radii = radii
        self.unknown_is_lethal = unknown_is_lethal
        self.rebuild(tri)

    @property
    def shape(self) -> tuple[int, int]:
        return self.lethal.shape

    def update_window(self, tri: np.ndarray, y0: int, y1: int, x0: int, x1: int) -> tuple[int, int, int, int]:
        """Refresh after cells in [y0, y1) x [x0, x1) changed their tri state. Returns the written box."""
        if y1 <= y0 or x1 <= x0:
            return y0, y0, x0, x0
        h, w = tri.shape
        pad = self.radii.pad_cells(self.resolution_m)
        iy0, iy1, ix0, ix1 = max(y0 - pad, 0), min(y1 + pad, h), max(x0 - pad, 0), min(x1 + pad, w)
        cy0, cy1, cx0, cx1 = max(iy0 - pad, 0), min(iy1 + pad, h), max(ix0 - pad, 0), min(ix1 + pad, w)
        dist = obstacle_distance_m(tri[cy0:cy1, cx0:cx1], self.resolution_m)
        inner = (slice(iy0 - cy0, iy1 - cy0), slice(ix0 - cx0, ix1 - cx0))
        lethal, cost, passable = layers_from_distance(tri[iy0:iy1, ix0:ix1], dist[inner], self.radii,
                                                      self.unknown_is_lethal)
        self.lethal[iy0:iy1, ix0:ix1] = lethal
        self.cost[iy0:iy1, ix0:ix1] = cost
        self.passable[iy0:iy1, ix0:ix1] = passable
        return iy0, iy1, ix0, ix1

    def rebuild(self, tri: np.ndarray) -> None:
        """Recompute everything (after the grid grew: rare, and new edge cells may lie near old obstacles)."""
        dist = obstacle_distance_m(tri, self.resolution_m)
        self.lethal, self.cost, self.passable = layers_from_distance(tri, dist, self.radii, self.unknown_is_lethal)
