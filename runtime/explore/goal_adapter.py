"""The goal adapter every explorer shares: a goal moves to the nearest reachable, safe cell within
``snap_radius_m`` (0.5 m), or is rejected, so no explorer loses to a centroid inside a wall or in unknown space.

"Reachable and safe" is one lookup per cell: FREE, not lethal (outside the inflation) and a finite path distance
in the snapshot's ``reach_m``. Cells clear of the cost ramp (cost 0: farther than the circumscribed radius from
any obstacle, so the robot can turn there) are preferred; among the preferred kind the one nearest the requested
point wins (cell centres; ties go to the shorter path). The adapted goal is that cell's centre. A goal on the
lethal edge is legal for the planner but one the controller, which checks the exact footprint, often cannot
settle on.
"""
from __future__ import annotations

import math

import numpy as np

from ..mapping.snapshot import FREE, MapSnapshot
from .config import AdapterConfig


def safe_cells(snapshot: MapSnapshot, y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
    """bool window [y0:y1, x0:x1] of cells a goal may be placed on."""
    win = (slice(y0, y1), slice(x0, x1))
    return (snapshot.tri[win] == FREE) & ~snapshot.lethal[win] & np.isfinite(snapshot.reach_m[win])


class GoalAdapter:
    def __init__(self, config: AdapterConfig | None = None) -> None:
        self.config = config or AdapterConfig()

    def snap(self, snapshot: MapSnapshot, x_m: float, y_m: float) -> tuple[float, float] | None:
        """The adapted goal (x, y) in the snapshot's frame, or None when no safe reachable cell is near enough."""
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            return None
        geo = snapshot.geometry
        r_m = self.config.snap_radius_m
        r = int(math.ceil(r_m / geo.resolution_m)) + 1
        iy, ix = geo.cell_of(x_m, y_m)
        if (geo.contains(iy, ix) and snapshot.cost[iy, ix] == 0
                and safe_cells(snapshot, iy, iy + 1, ix, ix + 1)[0, 0]):
            cx, cy = geo.xy_of(iy, ix)
            if (cx - x_m) ** 2 + (cy - y_m) ** 2 <= 0.5 * geo.resolution_m ** 2:
                return cx, cy            # its own cell is clear and no other cell centre can be nearer
        y0, y1 = max(iy - r, 0), min(iy + r + 1, geo.height)
        x0, x1 = max(ix - r, 0), min(ix + r + 1, geo.width)
        if y0 >= y1 or x0 >= x1:
            return None
        ok = safe_cells(snapshot, y0, y1, x0, x1)
        ys, xs = np.nonzero(ok)
        if ys.size == 0:
            return None
        cx = geo.origin_x_m + (xs + x0 + 0.5) * geo.resolution_m
        cy = geo.origin_y_m + (ys + y0 + 0.5) * geo.resolution_m
        d2 = (cx - x_m) ** 2 + (cy - y_m) ** 2
        reach = snapshot.reach_m[ys + y0, xs + x0]
        kind = np.where(d2 <= r_m * r_m, snapshot.cost[ys + y0, xs + x0] > 0, 2)   # 0 clear, 1 ramp, 2 too far
        k = int(np.lexsort((reach, d2, kind))[0])
        if d2[k] > r_m * r_m:
            return None
        return float(cx[k]), float(cy[k])

    def is_safe(self, snapshot: MapSnapshot, x_m: float, y_m: float) -> bool:
        iy, ix = snapshot.geometry.cell_of(x_m, y_m)
        if not snapshot.geometry.contains(iy, ix):
            return False
        return bool(safe_cells(snapshot, iy, iy + 1, ix, ix + 1)[0, 0])
