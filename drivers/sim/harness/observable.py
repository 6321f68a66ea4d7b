"""The best coverage any explorer can reach on a map: ``observable_fraction``.

A free cell is observable when some pose the robot can reach from the start sees it within the sensor's range.
Reachable centres are truth-free cells at least ``passable_clearance_m`` from any wall's edge (half of
``RobotGeometry.passable_width_m``, the one value that also sets the planner's lethal radius: the benchmark's
ceiling counts exactly the openings the robot is built for), 8-connected to the start; they are sampled on a ``sample_m`` lattice and from
each sample ``n_rays`` rays are walked (numba) up to the first wall or ``max_range_m``. The sensor's mount offset
is ignored (a centred lidar), which is what the default robot has.
"""
from __future__ import annotations

import math

import cv2
import numba
import numpy as np

from runtime.mapping.mapio import FREE, MapFile
from runtime.robot import RobotGeometry

UPSAMPLE = 2     # reachable_centres measures clearance on half cells (why: its docstring)


def passable_clearance_m(robot: RobotGeometry, inflation_margin_m: float) -> float:
    """The ``clearance_m`` of ``reachable_centres`` for this robot: half its ``passable_width_m`` (inscribed +
    margin where that is 0), the radius of the widest disc that passes, to the occupied cells' edges."""
    if robot.passable_width_m > 0:
        return 0.5 * robot.passable_width_m
    return robot.inscribed_radius_m + inflation_margin_m


@numba.njit(cache=True, nogil=True)
def _mark(free, visible, sy, sx, n_rays, max_cells):  # pragma: no cover - compiled
    h, w = free.shape
    step = 0.5
    n_steps = int(max_cells / step) + 1
    for k in range(sy.shape[0]):
        y0 = sy[k] + 0.5
        x0 = sx[k] + 0.5
        for r in range(n_rays):
            a = 2.0 * math.pi * r / n_rays
            dy = math.sin(a) * step
            dx = math.cos(a) * step
            y, x = y0, x0
            for _ in range(n_steps):
                iy = int(y)
                ix = int(x)
                if iy < 0 or ix < 0 or iy >= h or ix >= w or not free[iy, ix]:
                    break
                visible[iy, ix] = True
                y += dy
                x += dx


def reachable_centres(truth: MapFile, clearance_m: float) -> np.ndarray:
    """bool (H, W), image rows: cells the robot's centre can reach from the start keeping ``clearance_m`` to the
    occupied cells' edges (a cell counts where any of its half cells does).

    Measured on a lattice of half cells (``UPSAMPLE``): there the distance from a half cell's centre to the nearest
    occupied half cell's centre is exactly the half width, to the edges, of an opening along the grid (W cells:
    the middle half cell is W half cells from the nearer wall's). On the map's own cells it is half a cell more
    for an odd W: a 0.65 m corridor of a 5 cm map (13 cells) measured 0.35 m, so the benchmark's ceiling counted
    the room behind it, which the robot is not built for (``passable_width_m`` 0.66)."""
    free = np.repeat(np.repeat((truth.tri == FREE).astype(np.uint8), UPSAMPLE, axis=0), UPSAMPLE, axis=1)
    dist_m = cv2.distanceTransform(free, cv2.DIST_L2, 5) * (truth.resolution_m / UPSAMPLE)
    ok = (dist_m >= clearance_m - 1e-6).astype(np.uint8)     # 66 half cells x 0.005 m in float32 is 0.32999998
    _, labels = cv2.connectedComponents(ok, connectivity=8)
    row, col = truth.cell_of(*truth.start[:2])
    block = ok[row * UPSAMPLE:(row + 1) * UPSAMPLE, col * UPSAMPLE:(col + 1) * UPSAMPLE]
    if block.any():
        dy, dx = np.argwhere(block)[0]
        row, col = row * UPSAMPLE + int(dy), col * UPSAMPLE + int(dx)
    else:
        # the start itself is tighter than the planner likes: take the component of the nearest passable cell
        ys, xs = np.nonzero(ok)
        if len(ys) == 0:
            return np.zeros(truth.tri.shape, dtype=bool)
        cy, cx = (row + 0.5) * UPSAMPLE - 0.5, (col + 0.5) * UPSAMPLE - 0.5
        k = int(np.argmin((ys - cy) ** 2 + (xs - cx) ** 2))
        row, col = int(ys[k]), int(xs[k])
    fine = labels == labels[row, col]
    h, w = truth.tri.shape
    return fine.reshape(h, UPSAMPLE, w, UPSAMPLE).any(axis=(1, 3))


def observable_mask(truth: MapFile, clearance_m: float, max_range_m: float, sample_m: float = 0.2,
                    n_rays: int = 720) -> np.ndarray:
    """bool (H, W), image rows: the free cells some reachable pose sees within range (the training env's 95 %
    target counts these)."""
    free = truth.tri == FREE
    reach = reachable_centres(truth, clearance_m)
    step = max(1, int(round(sample_m / truth.resolution_m)))
    lattice = np.zeros_like(reach)
    lattice[::step, ::step] = True
    sy, sx = np.nonzero(reach & lattice)
    row, col = truth.cell_of(*truth.start[:2])
    sy = np.append(sy, row).astype(np.float64)
    sx = np.append(sx, col).astype(np.float64)
    visible = np.zeros_like(free)
    _mark(free, visible, sy, sx, n_rays, max_range_m / truth.resolution_m)
    return visible & free


def observable_fraction(truth: MapFile, clearance_m: float, max_range_m: float, sample_m: float = 0.2,
                        n_rays: int = 720) -> float:
    n_free = int(np.sum(truth.tri == FREE))
    visible = observable_mask(truth, clearance_m, max_range_m, sample_m, n_rays)
    return float(np.sum(visible)) / n_free if n_free else 0.0
