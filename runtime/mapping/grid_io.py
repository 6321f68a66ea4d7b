"""Grids on disk (ROS map_server YAML + PNG via ``mapio``: 0 occupied, 254 free, 205 unknown) and placing an odom
grid into another frame's image (the benchmark's ``map.png`` is the runtime's grid placed in ``map`` through the
start pose).

Internal grids are ``array[iy, ix]`` with iy growing with y; images have row 0 at the top, so writers flip rows.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..frames import Transform2D
from .mapio import UNKNOWN, MapFileError, load_map, save_map
from .snapshot import GridGeometry


def save_grid(yaml_path: str | Path, tri: np.ndarray, geometry: GridGeometry, extra: dict | None = None,
              image_name: str | None = None) -> Path:
    """Write an odom tri-state grid as map_server YAML + PNG (origin = the grid's lower-left corner, yaw 0)."""
    return save_map(yaml_path, np.ascontiguousarray(tri[::-1]), geometry.resolution_m,
                    origin=(geometry.origin_x_m, geometry.origin_y_m, 0.0), image_name=image_name, extra=extra)


def load_grid(yaml_path: str | Path) -> tuple[np.ndarray, GridGeometry]:
    """Read a map_server map back as (tri ``array[iy, ix]``, GridGeometry). Rotated origins are refused."""
    m = load_map(yaml_path)
    if abs(m.origin[2]) > 1e-9:
        raise MapFileError(f"{yaml_path}: origin yaw {m.origin[2]} is not supported (grids are axis-aligned)")
    tri = np.ascontiguousarray(m.tri[::-1])
    return tri, GridGeometry(m.resolution_m, m.origin[0], m.origin[1], m.height, m.width)


class FramePlacement:
    """Resamples odom grids into an image of another frame (row 0 at the top), nearest neighbour.

    ``grid_in_frame`` is the odom frame's pose in the target frame (for ``map``: the start pose). Output pixels
    whose centre falls outside the grid are UNKNOWN; values stay 0/205/254. The pixel centres in odom are computed
    once, and the cell indices once per grid geometry (a grid changes geometry only when it grows), so placing the
    same growing grid many times (the benchmark's coverage curve) costs one gather each."""

    def __init__(self, grid_in_frame: Transform2D, height: int, width: int, resolution_m: float,
                 origin_xy_m: tuple[float, float]) -> None:
        self.shape = (height, width)
        xm = origin_xy_m[0] + (np.arange(width) + 0.5) * resolution_m                   # (W,)
        ym = origin_xy_m[1] + (height - np.arange(height) - 0.5) * resolution_m         # (H,)
        c, s = math.cos(grid_in_frame.yaw_rad), math.sin(grid_in_frame.yaw_rad)
        dx = xm[None, :] - grid_in_frame.x_m
        dy = ym[:, None] - grid_in_frame.y_m
        self._xo = (c * dx + s * dy).ravel()                                             # odom = R^T (p - t)
        self._yo = (-s * dx + c * dy).ravel()
        self._geometry: GridGeometry | None = None
        self._index = self._inside = None

    def place(self, tri: np.ndarray, geometry: GridGeometry) -> np.ndarray:
        if geometry != self._geometry:
            ix = np.floor((self._xo - geometry.origin_x_m) / geometry.resolution_m).astype(np.int64)
            iy = np.floor((self._yo - geometry.origin_y_m) / geometry.resolution_m).astype(np.int64)
            self._inside = np.flatnonzero((ix >= 0) & (ix < geometry.width) & (iy >= 0) & (iy < geometry.height))
            self._index = iy[self._inside] * geometry.width + ix[self._inside]
            self._geometry = geometry
        out = np.full(self.shape[0] * self.shape[1], UNKNOWN, dtype=np.uint8)
        out[self._inside] = np.ascontiguousarray(tri).ravel()[self._index]
        return out.reshape(self.shape)


def place_in_frame(tri: np.ndarray, geometry: GridGeometry, grid_in_frame: Transform2D, height: int, width: int,
                   resolution_m: float, origin_xy_m: tuple[float, float]) -> np.ndarray:
    """One-shot ``FramePlacement(...).place(tri, geometry)``."""
    return FramePlacement(grid_in_frame, height, width, resolution_m, origin_xy_m).place(tri, geometry)
