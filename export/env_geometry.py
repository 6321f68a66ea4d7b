"""Geometry helpers of the training env: the body test, path densification, start poses."""
from __future__ import annotations

import math

import cv2
import numpy as np

from drivers.sim.harness.observable import reachable_centres
from drivers.sim.world import World
from runtime.mapping.mapio import FREE, MapFile


def body_hits(world: World, x_m: float, y_m: float, radius_m: float) -> bool:
    """Whether a wall cell (as a square) comes within ``radius_m`` of the point: the robot's inscribed disc, the
    body whatever its heading."""
    g, res = world.grid, world.grid.resolution_m
    r = int(math.ceil(radius_m / res)) + 1
    iy0 = int(math.floor((y_m - g.origin_y_m) / res))
    ix0 = int(math.floor((x_m - g.origin_x_m) / res))
    h, w = world.blocked.shape
    if iy0 - r < 0 or ix0 - r < 0 or iy0 + r >= h or ix0 + r >= w:
        return True
    iy, ix = np.nonzero(world.blocked[iy0 - r:iy0 + r + 1, ix0 - r:ix0 + r + 1])
    if iy.size == 0:
        return False
    lo_x = g.origin_x_m + (ix + ix0 - r) * res
    lo_y = g.origin_y_m + (iy + iy0 - r) * res
    dx = np.maximum(np.maximum(lo_x - x_m, 0.0), x_m - (lo_x + res))
    dy = np.maximum(np.maximum(lo_y - y_m, 0.0), y_m - (lo_y + res))
    return bool(np.any(dx * dx + dy * dy < radius_m * radius_m))


def densify(path: np.ndarray, step_m: float) -> np.ndarray:
    out = [path[0]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(1, int(math.ceil(math.hypot(*(b - a)) / step_m)))
        out.extend(a + (b - a) * (k / n) for k in range(1, n + 1))
    return np.asarray(out)


def clear_cells(truth: MapFile, clearance_m: float) -> np.ndarray:
    """(N, 2) (row, col) truth cells at least ``clearance_m`` from any wall, connected to the map's start."""
    reach = reachable_centres(truth, clearance_m) if truth.start is not None else None
    free = (truth.tri == FREE).astype(np.uint8)
    dist = cv2.distanceTransform(free, cv2.DIST_L2, 5) * truth.resolution_m
    ok = dist >= clearance_m
    if reach is not None and (ok & reach).any():
        ok &= reach
    return np.argwhere(ok)


def open_start(truth: MapFile, clearance_m: float) -> tuple[float, float, float]:
    """The most open free cell, for a map without a start pose."""
    free = (truth.tri == FREE).astype(np.uint8)
    dist = cv2.distanceTransform(free, cv2.DIST_L2, 5)
    row, col = np.unravel_index(int(np.argmax(dist)), dist.shape)
    x, y = truth.xy_of(int(row), int(col))
    return (x, y, 0.0)
