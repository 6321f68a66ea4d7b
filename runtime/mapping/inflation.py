"""The inflated planning grid: where the robot's centre may go, and what it costs to go near obstacles.

Distances are centre-to-centre from a cell to the nearest OCCUPIED cell (costmap_2d's convention), plus
``InflationRadii.slack_m`` (0 by default; half a cell with ``MappingConfig.lethal_from = "far_side"``).

- ``lethal``: distance <= inscribed radius + ``inflation_margin_m`` (0.29 + 0.02 m for the Scout-Mini); with
  ``unknown_is_lethal`` also every UNKNOWN cell.
- ``cost``: 254 lethal; 255 unknown (not lethal by an obstacle); otherwise a linear ramp from 252 just outside
  ``InflationRadii.ramp_from_m`` (the lethal radius, or with a passable width the old one, 0.295 m: the cells
  between, the pinch band, cost 252) down to 0 at the circumscribed radius (0.42 m) and 0 beyond.
- ``passable``: FREE and not lethal: the cells reachability expands over.

Kept incrementally per scan (``PlanningLayers.apply_changes``, numba), because a scan changes only a few hundred
cells' tri state. The state is the squared distance in cells to the nearest obstacle, capped just past the ramp
radius (~220 cells in a disc):
- a new obstacle stamps its disc, lowering distances only;
- a vanished obstacle re-measures just the cells of its disc it was nearest to, each scanning outward (offsets
  sorted by distance, early exit) to its nearest remaining obstacle;
- every changed cell refreshes its own layers from lookup tables indexed by the squared distance, so the
  incremental path and a full recompute agree bit for bit (tested, with obstacles appearing and vanishing).
OpenCV's exact Euclidean distance transform (``DIST_MASK_PRECISE``) does the whole-grid builds (start, growth,
loaded maps: 0.7 ms for 800x800 here) and ``update_window``; numba does the per-cell stamping and re-measuring,
which no library does and which is hot and simple. (A padded OpenCV window per scan cost 0.3 ms here, because
vanishing cells are scattered over the whole scan; the numba path costs ~0.05 ms.)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numba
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
    slack_m: float = 0.0    # added to every centre-to-centre distance first: 0 measures from the cell's centre,
                            # half a cell from its far side (``MappingConfig.lethal_from``)
    ramp_from_m: float | None = None    # the ramp falls from its top (252) here; None = at ``lethal_m``. Between
                                        # the two (the pinch band) cells pass at the top cost (``of``)

    @classmethod
    def of(cls, robot: RobotGeometry, margin_m: float, slack_m: float = 0.0,
           resolution_m: float | None = None) -> "InflationRadii":
        """Lethal at inscribed + margin, or less where ``robot.passable_width_m`` needs it (``passable_lethal_m``,
        given the grid's ``resolution_m``).

        The ramp keeps falling from half the passable width less half a cell diagonal (the lethal radius before the
        lattice's pinch was measured), so every cell outside that radius costs what it did: A* hugs no wall and cuts
        no corner closer than before. The cells between it and the lethal radius (the pinch band) cost the ramp's
        top: a path crosses them only where nothing else gets through, as in a door at 18-33 degrees to the grid.
        (With the ramp from the lower radius, paths turned around a corner door's jamb 1 cm tighter and the robot,
        beside the wall, could not follow: 154 -> 199 recoveries over the sweep's 64 corner doors >= 0.66 m.)"""
        lethal = robot.inscribed_radius_m + margin_m
        ramp_from = None
        if resolution_m is not None and robot.passable_width_m > 0:
            pinch = passable_lethal_m(robot.passable_width_m, resolution_m) - slack_m
            if pinch < lethal:
                ramp_from = min(lethal, pinch_band_top_m(robot.passable_width_m, resolution_m) - slack_m)
                lethal = pinch
        return cls(lethal_m=lethal, ramp_m=max(robot.circumscribed_radius_m, lethal), slack_m=slack_m,
                   ramp_from_m=ramp_from)

    def pad_cells(self, resolution_m: float) -> int:
        """How far (cells) a changed cell's influence on lethal/cost reaches."""
        return int(math.ceil(self.ramp_m / resolution_m)) + 1


def passable_lethal_m(passable_width_m: float, resolution_m: float) -> float:
    """The lethal radius (centre to an occupied cell's centre) that keeps every opening ``passable_width_m`` wide
    open to the planner on a grid of ``resolution_m``, at 0-33 degrees to the grid and any sub-cell offset, even
    where every cell holding any of the wall is occupied (the strictest marking); 0.5 * width - 0.9 * resolution.

    Why 0.9 cells off half the width: an occupied cell's centre can lie up to half a cell diagonal in front of the
    face it stands for, and the path's cells are a lattice that crosses a door at an angle. Measured on a straight
    wall with a 0.66 m door on 5 cm cells (tests/test_planning_passable_doors.py): the best 8-connected path's
    cells lie 0.30 m from the occupied centres at 0-15 degrees, 0.2915 m at 18-33 and 0.2828 m at 36-45. The old
    radius, half a cell diagonal off (0.2946 m), closed such doors from 18 degrees on (a 0.66 m side door at 27
    degrees was given up in 5 s); 0.285 m opens them up to 33 degrees. At 36-45 degrees a lidar's marking is
    kinder than the strictest (the door sweep passes them). Going lower (0.282 m, below 0.2828) would open
    0.56-0.58 m doors at 45 degrees; 0.285 m opens no opening narrower than 0.62 m that 0.2946 m kept closed
    (same test). Openings down to about 0.58 m at 0-10 degrees look open to the planner either way: the controller's
    exact footprint test (on the returns themselves) is the judge of the last centimetres, and the autonomy fails
    such a goal quickly (autonomy.py, control/passage.py)."""
    return 0.5 * passable_width_m - 0.9 * resolution_m


def pinch_band_top_m(passable_width_m: float, resolution_m: float) -> float:
    """Where the cost ramp starts falling with a passable width: half of it less half a cell diagonal (the lethal
    radius before the lattice's pinch was measured, 0.2946 m for 0.66 m on 5 cm cells)."""
    return 0.5 * passable_width_m - resolution_m * math.sqrt(0.5)


def obstacle_distance_m(tri: np.ndarray, resolution_m: float) -> np.ndarray:
    """float32 centre-to-centre distance (m) from each cell to the nearest OCCUPIED cell (large where none)."""
    src = np.where(tri == OCCUPIED, 0, 1).astype(np.uint8)
    dist = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist * np.float32(resolution_m)


def _square_cells(tri: np.ndarray, far: int) -> np.ndarray:
    """int32 squared distance in cells to the nearest OCCUPIED cell, capped at ``far``. Distances between cell
    centres are square roots of integers, so rounding the square of the (float32) transform is exact."""
    src = np.where(tri == OCCUPIED, 0, 1).astype(np.uint8)
    d = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.minimum(np.rint(np.minimum(d, far) ** 2), far).astype(np.int32)


@numba.njit(cache=True, nogil=True, inline="always")
def _refresh(trif, d2f, lethalf, costf, passf, c, lethal_lut, ramp_lut, unknown_is_lethal):  # pragma: no cover
    """Recompute one cell's layers from its tri state and squared distance; True if ``passable`` changed."""
    d2 = d2f[c]
    t = trif[c]
    near = lethal_lut[d2]
    unknown = t == UNKNOWN
    lethal = near or (unknown and unknown_is_lethal)
    if near:
        cost = LETHAL_COST
    elif unknown:
        cost = UNKNOWN_COST
    else:
        cost = ramp_lut[d2]
    lethalf[c] = lethal
    costf[c] = cost
    passable = t == FREE and not lethal
    if passable != passf[c]:
        passf[c] = passable
        return True
    return False


@numba.njit(cache=True, nogil=True)
def _nearest_d2(trif, h, w, y, x, off_dy, off_dx, off_d2, far):  # pragma: no cover - compiled
    """Squared distance from (y, x) to the nearest OCCUPIED cell within the disc (offsets sorted by d2), else far."""
    for j in range(off_d2.shape[0]):
        yy = y + off_dy[j]
        xx = x + off_dx[j]
        if 0 <= yy < h and 0 <= xx < w and trif[yy * w + xx] == OCCUPIED:
            return off_d2[j]
    return far


@numba.njit(cache=True, nogil=True)
def _apply_changes(trif, d2f, lethalf, costf, passf, h, w, cells, old, n, off_dy, off_dx, off_d2, far, lethal_lut,
                   ramp_lut, unknown_is_lethal, box_pass):  # pragma: no cover - compiled
    """Cells whose tri state changed (``trif`` already holds the new states):
    - a new obstacle stamps its disc, lowering squared distances;
    - a vanished obstacle re-measures the cells of its disc that it was nearest to (d2 equal to their offset),
      scanning outward from each to its nearest remaining obstacle (early exit; other cells are unaffected:
      their nearest obstacle is another one, re-measured in its own turn if it vanished too);
    - every changed cell refreshes its own layers. ``box_pass`` grows to hold each cell whose passable flag
      changed."""
    for i in range(n):
        c = cells[i]
        y = c // w
        x = c - y * w
        now_occ = trif[c] == OCCUPIED
        was_occ = old[i] == OCCUPIED
        if now_occ != was_occ:
            for j in range(off_d2.shape[0]):
                yy = y + off_dy[j]
                xx = x + off_dx[j]
                if not (0 <= yy < h and 0 <= xx < w):
                    continue
                nb = yy * w + xx
                if now_occ:
                    if off_d2[j] >= d2f[nb]:
                        continue
                    d2f[nb] = off_d2[j]
                else:
                    if d2f[nb] != off_d2[j]:
                        continue
                    fresh = _nearest_d2(trif, h, w, yy, xx, off_dy, off_dx, off_d2, far)
                    if fresh == d2f[nb]:
                        continue
                    d2f[nb] = fresh
                if _refresh(trif, d2f, lethalf, costf, passf, nb, lethal_lut, ramp_lut, unknown_is_lethal):
                    box_pass[0] = min(box_pass[0], yy)
                    box_pass[1] = max(box_pass[1], yy + 1)
                    box_pass[2] = min(box_pass[2], xx)
                    box_pass[3] = max(box_pass[3], xx + 1)
        if _refresh(trif, d2f, lethalf, costf, passf, c, lethal_lut, ramp_lut, unknown_is_lethal):
            box_pass[0] = min(box_pass[0], y)
            box_pass[1] = max(box_pass[1], y + 1)
            box_pass[2] = min(box_pass[2], x)
            box_pass[3] = max(box_pass[3], x + 1)


class PlanningLayers:
    """lethal / cost / passable for a whole grid, kept up to date incrementally (see the module docstring)."""

    def __init__(self, tri: np.ndarray, resolution_m: float, radii: InflationRadii,
                 unknown_is_lethal: bool = False) -> None:
        self.resolution_m = resolution_m
        self.radii = radii
        self.unknown_is_lethal = unknown_is_lethal
        self._far = int(math.floor((radii.ramp_m / resolution_m) ** 2)) + 1
        d = np.sqrt(np.arange(self._far + 1, dtype=np.float64)) * resolution_m + radii.slack_m
        self._lethal_lut = d <= radii.lethal_m
        ramp_from = radii.lethal_m if radii.ramp_from_m is None else radii.ramp_from_m
        span = max(radii.ramp_m - ramp_from, 1e-9)
        ramp = np.rint(np.clip((radii.ramp_m - d) * (MAX_RAMP_COST / span), 0, MAX_RAMP_COST)).astype(np.uint8)
        ramp[self._far] = 0
        self._ramp_lut = ramp
        r = int(math.ceil(radii.ramp_m / resolution_m))
        dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
        d2 = dy * dy + dx * dx
        keep = d2 < self._far
        order = np.argsort(d2[keep], kind="stable")          # nearest first: re-measuring exits early
        self._off = (dy[keep][order].astype(np.int64), dx[keep][order].astype(np.int64),
                     d2[keep][order].astype(np.int32))
        self.rebuild(tri)

    @property
    def shape(self) -> tuple[int, int]:
        return self.lethal.shape

    def _layers(self, tri: np.ndarray, d2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        near = self._lethal_lut[d2]
        unknown = tri == UNKNOWN
        lethal = near | unknown if self.unknown_is_lethal else near
        cost = self._ramp_lut[d2]
        cost[unknown] = UNKNOWN_COST
        cost[near] = LETHAL_COST
        return lethal, cost, (tri == FREE) & ~lethal

    def rebuild(self, tri: np.ndarray) -> None:
        """Recompute everything (at start, and after the grid grew: new edge cells may lie near old obstacles)."""
        self._d2 = _square_cells(tri, self._far)
        self.lethal, self.cost, self.passable = self._layers(tri, self._d2)

    def update_window(self, tri: np.ndarray, y0: int, y1: int, x0: int, x1: int) -> tuple[int, int, int, int]:
        """Recompute around cells in [y0, y1) x [x0, x1) whose tri state changed. Returns the written box."""
        if y1 <= y0 or x1 <= x0:
            return y0, y0, x0, x0
        h, w = tri.shape
        pad = self.radii.pad_cells(self.resolution_m)
        iy0, iy1, ix0, ix1 = max(y0 - pad, 0), min(y1 + pad, h), max(x0 - pad, 0), min(x1 + pad, w)
        cy0, cy1, cx0, cx1 = max(iy0 - pad, 0), min(iy1 + pad, h), max(ix0 - pad, 0), min(ix1 + pad, w)
        d2 = _square_cells(tri[cy0:cy1, cx0:cx1], self._far)[iy0 - cy0:iy1 - cy0, ix0 - cx0:ix1 - cx0]
        self._d2[iy0:iy1, ix0:ix1] = d2
        lethal, cost, passable = self._layers(tri[iy0:iy1, ix0:ix1], d2)
        self.lethal[iy0:iy1, ix0:ix1] = lethal
        self.cost[iy0:iy1, ix0:ix1] = cost
        self.passable[iy0:iy1, ix0:ix1] = passable
        return iy0, iy1, ix0, ix1

    def apply_changes(self, tri: np.ndarray, cells: np.ndarray, old_states: np.ndarray,
                      n: int) -> tuple[int, int, int, int]:
        """The first ``n`` flat ``cells`` changed tri state (from ``old_states``; ``tri`` holds the new ones).
        Returns a box holding every cell whose ``passable`` changed (for reachability)."""
        h, w = tri.shape
        big = np.iinfo(np.int64).max
        box = np.array([big, -1, big, -1], dtype=np.int64)
        _apply_changes(tri.ravel(), self._d2.ravel(), self.lethal.ravel(), self.cost.ravel(), self.passable.ravel(),
                       h, w, cells, old_states, n, *self._off, np.int32(self._far), self._lethal_lut, self._ramp_lut,
                       self.unknown_is_lethal, box)
        return (int(box[0]), int(box[1]), int(box[2]), int(box[3])) if box[1] >= 0 else (0, 0, 0, 0)
