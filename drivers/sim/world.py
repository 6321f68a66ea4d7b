"""The simulated world: a ground-truth map (ROS map_server YAML + PNG), walls as ``wall_height_m`` high prisms
standing on a flat floor at z = 0, and the robot's true pose in ``map``.

Every cell that is not free in the truth (occupied, and unknown, which in our maps means "outside the building")
is wall, and so is the map's outermost ring of cells: neither the robot nor a ray leaves the map, whatever its
border holds. The robot's footprint is the exact rectangle of ``runtime.robot.RobotGeometry``; a move whose footprint
would overlap a wall cell is refused and recorded as a collision (the base stops where it was).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from runtime.mapping.mapio import FREE, MapFile, MapFileError, load_map
from runtime.robot import RobotGeometry

from .raycast import GridFrame, Raycaster


@dataclass(frozen=True)
class Collision:
    """A refused move: the pose the base tried to reach at sim time ``t_s``."""
    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float


class PoseHistory:
    """The true pose over time, kept for the sensors: a spinning lidar fires each beam at its own time, so it asks
    for the pose at many times within the last step. Linear interpolation (yaw unwrapped); held constant outside
    the recorded span. Bounded: only the last ``keep`` samples are kept."""

    def __init__(self, t_s: float, pose: tuple[float, float, float], keep: int = 4096) -> None:
        self._keep = max(2, int(keep))
        self._t = np.full(self._keep, np.nan)
        self._xyyaw = np.zeros((3, self._keep))      # one contiguous row per coordinate: np.interp reads it as is
        self._n = 0
        self.append(t_s, pose)

    def append(self, t_s: float, pose: tuple[float, float, float]) -> None:
        n = self._n
        if n and t_s < self._t[n - 1]:
            raise ValueError(f"pose history cannot go back in time ({t_s} < {self._t[n - 1]})")
        if n == self._keep:                  # drop the older half in one move, so appends stay O(1) amortised
            half = self._keep // 2
            self._t[:half] = self._t[self._keep - half:]
            self._xyyaw[:, :half] = self._xyyaw[:, self._keep - half:]
            n = self._n = half
        yaw = float(pose[2])
        if n:                                  # store yaw unwrapped so interpolation never spins the long way
            prev = float(self._xyyaw[2, n - 1])
            yaw = prev + math.remainder(yaw - prev, 2.0 * math.pi)
        self._t[n] = t_s
        self._xyyaw[0, n] = pose[0]
        self._xyyaw[1, n] = pose[1]
        self._xyyaw[2, n] = yaw
        self._n = n + 1

    @property
    def last_t_s(self) -> float:
        return float(self._t[self._n - 1])

    def __call__(self, t_s: np.ndarray) -> np.ndarray:
        """(N, 3) poses ``x_m, y_m, yaw_rad`` (yaw not wrapped) at the given times."""
        t = np.asarray(t_s, dtype=np.float64)
        n = self._n
        ts, p = self._t[:n], self._xyyaw[:, :n]
        return np.stack([np.interp(t, ts, p[k]) for k in range(3)], axis=-1)


class World:
    """Ground truth for one simulated run."""

    def __init__(self, truth: MapFile, start: tuple[float, float, float] | None = None, wall_height_m: float = 2.0,
                 robot: RobotGeometry | None = None, t0_s: float = 0.0) -> None:
        if not wall_height_m > 0:
            raise ValueError(f"wall_height_m must be > 0 (got {wall_height_m})")
        if abs(truth.origin[2]) > 1e-9:
            raise MapFileError(f"{truth.yaml_path}: rotated map origins are not supported")
        self.truth = truth
        self.wall_height_m = float(wall_height_m)
        self.robot = robot or RobotGeometry()
        # Internal grids are array[iy, ix] with iy growing with y: flip the image rows.
        blocked = border_walled(np.flipud(truth.tri != FREE))
        self.grid = GridFrame(truth.resolution_m, truth.origin[0], truth.origin[1])
        self.caster = Raycaster(blocked, self.grid)
        start = start if start is not None else truth.start
        if start is None:
            raise MapFileError(f"{truth.yaml_path}: no start pose (add 'start: [x, y, theta]' to the YAML)")
        self.start = tuple(float(v) for v in start)
        if not all(math.isfinite(v) for v in self.start):
            raise MapFileError(f"{truth.yaml_path}: the start pose {self.start} is not finite")
        if not self.free_at(self.start[0], self.start[1]):
            raise MapFileError(f"{truth.yaml_path}: the start ({self.start[0]:g}, {self.start[1]:g}) lies outside "
                               "the map's free cells (outside the map, in a wall, or on its edge)")
        if self.collides(*self.start):
            raise MapFileError(f"{truth.yaml_path}: the robot's footprint at the start pose {self.start} overlaps a "
                               "wall")
        self.pose = self.start
        self.history = PoseHistory(t0_s, self.start)
        self.collisions: list[Collision] = []

    @classmethod
    def from_yaml(cls, yaml_path: str | Path, **kwargs) -> "World":
        return cls(load_map(yaml_path), **kwargs)

    @property
    def blocked(self) -> np.ndarray:
        """bool[iy, ix] (iy grows with y): where walls stand."""
        return self.caster.blocked

    def free_at(self, x_m: float, y_m: float) -> bool:
        iy, ix = self._cell(x_m, y_m)
        h, w = self.blocked.shape
        return 0 <= iy < h and 0 <= ix < w and not self.blocked[iy, ix]

    def _cell(self, x_m: float, y_m: float) -> tuple[int, int]:
        g = self.grid
        return (int(math.floor((y_m - g.origin_y_m) / g.resolution_m)),
                int(math.floor((x_m - g.origin_x_m) / g.resolution_m)))

    def collides(self, x_m: float, y_m: float, yaw_rad: float) -> bool:
        """Whether the footprint rectangle at this pose overlaps any wall cell (or leaves the map). Exact:
        a separating-axis test of the rectangle against every wall cell near it."""
        g, res = self.grid, self.grid.resolution_m
        h, w = self.blocked.shape
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        half_l, half_w, half_c = 0.5 * self.robot.length_m, 0.5 * self.robot.width_m, 0.5 * res
        corner_dx = half_l * abs(c) + half_w * abs(s)           # the rectangle's axis-aligned half extents
        corner_dy = half_l * abs(s) + half_w * abs(c)
        ix0 = math.floor((x_m - corner_dx - g.origin_x_m) / res)
        iy0 = math.floor((y_m - corner_dy - g.origin_y_m) / res)
        ix1 = math.floor((x_m + corner_dx - g.origin_x_m) / res)
        iy1 = math.floor((y_m + corner_dy - g.origin_y_m) / res)
        if ix0 < 0 or iy0 < 0 or ix1 >= w or iy1 >= h:
            return True                       # the map's edge is as good as a wall: nothing is known beyond
        return bool(_overlaps(self.blocked, ix0, iy0, ix1, iy1, g.origin_x_m, g.origin_y_m, res, x_m, y_m, c, s,
                              half_l, half_w, half_c, corner_dx, corner_dy))

    def collides_reference(self, x_m: float, y_m: float, yaw_rad: float) -> bool:
        """``collides`` in numpy, as it was first written (the compiled test must agree with it everywhere)."""
        g, res = self.grid, self.grid.resolution_m
        h, w = self.blocked.shape
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        half_l, half_w, half_c = 0.5 * self.robot.length_m, 0.5 * self.robot.width_m, 0.5 * res
        corner_dx = half_l * abs(c) + half_w * abs(s)
        corner_dy = half_l * abs(s) + half_w * abs(c)
        ix0 = math.floor((x_m - corner_dx - g.origin_x_m) / res)
        iy0 = math.floor((y_m - corner_dy - g.origin_y_m) / res)
        ix1 = math.floor((x_m + corner_dx - g.origin_x_m) / res)
        iy1 = math.floor((y_m + corner_dy - g.origin_y_m) / res)
        if ix0 < 0 or iy0 < 0 or ix1 >= w or iy1 >= h:
            return True
        iy, ix = np.nonzero(self.blocked[iy0:iy1 + 1, ix0:ix1 + 1])
        if iy.size == 0:
            return False
        # Wall-cell centres relative to the robot's centre (map axes).
        cx = g.origin_x_m + (ix + ix0 + 0.5) * res - x_m
        cy = g.origin_y_m + (iy + iy0 + 0.5) * res - y_m
        # Axes of the rectangle: project the cell (a square of half-size half_c, axis-aligned in map) onto each.
        cell_r = half_c * (abs(c) + abs(s))
        sep_u = np.abs(c * cx + s * cy) > half_l + cell_r
        sep_v = np.abs(-s * cx + c * cy) > half_w + cell_r
        # Axes of the cell (map x and y): project the rectangle onto each.
        sep_x = np.abs(cx) > half_c + corner_dx
        sep_y = np.abs(cy) > half_c + corner_dy
        return bool(np.any(~(sep_u | sep_v | sep_x | sep_y)))

    def try_move(self, t_s: float, x_m: float, y_m: float, yaw_rad: float) -> bool:
        """Move the robot to a new true pose at sim time ``t_s``. A colliding move is refused and recorded: the
        robot stays where it was (the base stops) and False is returned."""
        if self.collides(x_m, y_m, yaw_rad):
            self.collisions.append(Collision(t_s, x_m, y_m, yaw_rad))
            self.history.append(t_s, self.pose)
            return False
        self.pose = (float(x_m), float(y_m), math.remainder(float(yaw_rad), 2.0 * math.pi))
        self.history.append(t_s, self.pose)
        return True


def border_walled(blocked: np.ndarray) -> np.ndarray:
    """A copy of ``blocked`` whose outermost rows and columns are walls: a map whose border holds free cells
    would otherwise let rays (and, but for ``collides``' bounds check, the robot) leave it."""
    out = np.array(blocked, dtype=np.bool_, copy=True)
    if out.size:
        out[0, :] = out[-1, :] = True
        out[:, 0] = out[:, -1] = True
    return out


@numba.njit(cache=True, nogil=True)
def _overlaps(blocked, ix0, iy0, ix1, iy1, ox, oy, res, x, y, c, s, half_l, half_w, half_c, corner_dx,
              corner_dy):  # pragma: no cover - compiled
    """The separating-axis test of ``World.collides`` cell by cell, with numpy's arithmetic per cell: True at
    the first wall cell no axis separates from the rectangle."""
    cell_r = half_c * (abs(c) + abs(s))
    for iy in range(iy0, iy1 + 1):
        cy = oy + (iy + 0.5) * res - y
        for ix in range(ix0, ix1 + 1):
            if not blocked[iy, ix]:
                continue
            cx = ox + (ix + 0.5) * res - x
            if not (abs(c * cx + s * cy) > half_l + cell_r or abs(-s * cx + c * cy) > half_w + cell_r
                    or abs(cx) > half_c + corner_dx or abs(cy) > half_c + corner_dy):
                return True
    return False
