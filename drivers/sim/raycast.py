"""A 2-D raycaster into a ground-truth occupancy grid, and the range-measurement model every simulated sensor shares.

Grid convention (as ``runtime.mapping.snapshot``): ``blocked[iy, ix]``, ``iy`` grows with y; cell (iy, ix) covers
x in [origin_x + ix*res, origin_x + (ix+1)*res), the same for y. A ray's distance is the exact Euclidean distance
from its origin to the boundary of the first blocked cell it enters (Amanatides-Woo grid traversal, numba).
Outside the grid is open space: a ray that leaves the grid has no hit. A ray that starts inside a blocked cell has
distance 0.

``RangeModel`` turns true distances into what a sensor reports: Gaussian range noise, the effective range window
(a measurement outside [min, max] is "no return", as the simulated VLP-16 reports distance 0) and random dropouts,
all from a caller-owned seeded ``numpy.random.Generator`` so a run is reproducible.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from runtime.config import positive

NO_HIT = math.inf          # raw distance of a ray that meets nothing within its max range

# Measurement status codes (``RangeReading.status``).
HIT = 0                    # a return within the effective range
NO_RETURN_FAR = 1          # nothing within max range (or the noisy reading fell beyond it)
NO_RETURN_NEAR = 2         # the reading fell below min range: the sensor reports nothing
DROPOUT = 3                # a random dropout: the sensor reports nothing


_SQRT2 = math.sqrt(2.0)


@numba.njit(cache=True, nogil=True, inline="always")
def traverse(blocked, clearance, px, py, theta, max_t):  # pragma: no cover - compiled
    """Walk the grid from (px, py) (in cell units, relative to the grid origin) along heading ``theta`` until the
    first blocked cell within ``max_t`` cells. Returns (t, ix, iy, axis): the distance in cells to where the ray
    enters that cell (inf if none, 0 if it starts inside one), the cell, and the face it came through (0: a face
    of constant x, 1: of constant y, -1: none).

    Grid traversal (Amanatides-Woo), with every face time computed from the origin (no drift), sped up by
    ``clearance`` (each cell's centre-to-centre distance to the nearest blocked cell, in cells): from any point
    of a cell, a jump of clearance - sqrt(2) cannot reach a wall, so open space is crossed in a few jumps."""
    h, w = blocked.shape
    ix = int(math.floor(px))
    iy = int(math.floor(py))
    if not (0 <= ix < w and 0 <= iy < h):
        return math.inf, ix, iy, -1          # origins outside the grid see nothing (the world is open beyond it)
    if blocked[iy, ix]:
        return 0.0, ix, iy, -1
    dx = math.cos(theta)
    dy = math.sin(theta)
    bx = 1 if dx > 0.0 else 0                # which face of the current cell the ray leaves through
    by = 1 if dy > 0.0 else 0
    t = 0.0
    while True:
        jump = clearance[iy, ix] - _SQRT2 - 0.01
        if jump >= 1.0:
            t += jump
            if t > max_t:
                return math.inf, ix, iy, -1
            ix = int(math.floor(px + t * dx))
            iy = int(math.floor(py + t * dy))
            if not (0 <= ix < w and 0 <= iy < h):
                return math.inf, ix, iy, -1
            continue
        t_x = (ix + bx - px) / dx if dx != 0.0 else math.inf
        t_y = (iy + by - py) / dy if dy != 0.0 else math.inf
        if t_x < t_y:
            t = t_x
            ix += 1 if dx > 0.0 else -1
            axis = 0
        else:
            t = t_y
            iy += 1 if dy > 0.0 else -1
            axis = 1
        if t > max_t or not (0 <= ix < w and 0 <= iy < h):
            return math.inf, ix, iy, -1
        if blocked[iy, ix]:
            return t, ix, iy, axis


@numba.njit(cache=True, nogil=True)
def _cast_kernel(blocked, clearance, res, ox, oy, xs, ys, thetas, max_ranges, out):  # pragma: no cover
    for k in range(thetas.shape[0]):
        t, _, _, _ = traverse(blocked, clearance, (xs[k] - ox) / res, (ys[k] - oy) / res, thetas[k], max_ranges[k] / res)
        out[k] = t * res


@dataclass(frozen=True)
class GridFrame:
    """Where a ``blocked[iy, ix]`` grid sits in its frame."""
    resolution_m: float
    origin_x_m: float = 0.0
    origin_y_m: float = 0.0


class Raycaster:
    """Casts rays into a fixed boolean obstacle grid (``blocked[iy, ix]``, iy grows with y)."""

    def __init__(self, blocked: np.ndarray, frame: GridFrame) -> None:
        blocked = np.asarray(blocked)
        if blocked.ndim != 2:
            raise ValueError(f"blocked grid must be 2-D, got shape {blocked.shape}")
        positive("resolution_m", frame.resolution_m)
        self._blocked = np.ascontiguousarray(blocked.astype(np.bool_))
        self._blocked.setflags(write=False)
        # Distance from each cell centre to the nearest blocked cell centre, in cells (0 on walls); the grid's
        # outside counts as open, as it does for the rays.
        free = np.pad((~self._blocked).astype(np.uint8), 1, constant_values=1)
        self._clearance = np.ascontiguousarray(
            cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1], dtype=np.float64)
        self._clearance.setflags(write=False)
        self.frame = frame

    @property
    def blocked(self) -> np.ndarray:
        return self._blocked

    @property
    def clearance(self) -> np.ndarray:
        return self._clearance

    def distances(self, x_m, y_m, angles_rad, max_range_m) -> np.ndarray:
        """Exact distance (m) along each ray to the first blocked cell, ``NO_HIT`` (inf) where there is none
        within ``max_range_m``. ``x_m``, ``y_m`` and ``max_range_m`` are scalars or arrays broadcast against
        ``angles_rad`` (map-frame headings, CCW from +x), so every ray may start elsewhere (a moving sensor) and
        stop at its own reach."""
        angles = np.asarray(angles_rad, dtype=np.float64)
        theta = np.ascontiguousarray(angles.ravel())
        xs = np.ascontiguousarray(np.broadcast_to(np.asarray(x_m, dtype=np.float64), angles.shape).ravel())
        ys = np.ascontiguousarray(np.broadcast_to(np.asarray(y_m, dtype=np.float64), angles.shape).ravel())
        reach = np.ascontiguousarray(np.broadcast_to(np.asarray(max_range_m, dtype=np.float64),
                                                     angles.shape).ravel())
        out = np.empty(theta.shape, dtype=np.float64)
        f = self.frame
        _cast_kernel(self._blocked, self._clearance, float(f.resolution_m), float(f.origin_x_m), float(f.origin_y_m),
                     xs, ys, theta, reach, out)
        return out.reshape(angles.shape)


@dataclass(frozen=True)
class RangeModel:
    """What a range sensor makes of a true distance. Defaults are the paper's simulated LiDAR (min 0.3 m, max
    effective range 4 m, Gaussian noise) with the VLP-16 datasheet's ±3 cm typical accuracy read as 2σ."""
    min_range_m: float = 0.3
    max_range_m: float = 4.0
    noise_std_m: float = 0.015
    dropout_prob: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_range_m < self.max_range_m:
            raise ValueError(f"need 0 <= min_range_m < max_range_m (got {self.min_range_m}, {self.max_range_m})")
        if not self.noise_std_m >= 0.0:
            raise ValueError(f"noise_std_m must be >= 0 (got {self.noise_std_m})")
        if not 0.0 <= self.dropout_prob <= 1.0:
            raise ValueError(f"dropout_prob must be in [0, 1] (got {self.dropout_prob})")

    def measure(self, true_m: np.ndarray, rng: np.random.Generator) -> "RangeReading":
        """Noisy readings of true distances (inf = no hit). The noise and dropout draws are made for every ray,
        hit or not, in array order, so a seed reproduces a scan whatever the scene."""
        true_m = np.ascontiguousarray(true_m, dtype=np.float64)
        # float32 draws: half the cost, and 7 significant digits are plenty for a centimetre-scale noise.
        noise = (rng.standard_normal(true_m.shape, dtype=np.float32) if self.noise_std_m > 0
                 else np.zeros(true_m.shape, dtype=np.float32))
        dropped = (rng.random(true_m.shape, dtype=np.float32) < self.dropout_prob if self.dropout_prob > 0
                   else np.zeros(true_m.shape, dtype=np.bool_))
        ranges = np.empty(true_m.shape, dtype=np.float64)
        status = np.empty(true_m.shape, dtype=np.uint8)
        _measure_kernel(true_m.ravel(), noise.ravel(), dropped.ravel(), float(self.noise_std_m),
                        float(self.min_range_m), float(self.max_range_m), ranges.reshape(-1), status.reshape(-1))
        return RangeReading(ranges_m=ranges, status=status)


@numba.njit(cache=True, nogil=True)
def _measure_kernel(true_m, noise, dropped, sigma, lo, hi, ranges, status):  # pragma: no cover - compiled
    for k in range(true_m.shape[0]):
        r = true_m[k] + sigma * noise[k]
        if dropped[k]:
            status[k] = DROPOUT
        elif r < lo:
            status[k] = NO_RETURN_NEAR
        elif r <= hi:
            status[k] = HIT
        else:
            status[k] = NO_RETURN_FAR          # also inf (no hit)
        ranges[k] = r if status[k] == HIT else math.nan


@dataclass(frozen=True)
class RangeReading:
    """Per-ray result: ``ranges_m`` (NaN unless ``status == HIT``) and the status code."""
    ranges_m: np.ndarray
    status: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return self.status == HIT

    @property
    def no_return(self) -> np.ndarray:
        """Every ray the sensor reports nothing for (beyond range, too close, dropped)."""
        return self.status != HIT


def beam_angles(n_beams: int, first_rad: float = -math.pi) -> np.ndarray:
    """``n_beams`` evenly spaced angles over a full turn, starting at ``first_rad`` (sensor frame, CCW)."""
    if n_beams < 1:
        raise ValueError(f"n_beams must be >= 1 (got {n_beams})")
    return first_rad + (2.0 * math.pi / n_beams) * np.arange(n_beams)


def scan_from_pose(caster: Raycaster, x_m: float, y_m: float, yaw_rad: float, n_beams: int, model: RangeModel,
                   rng: np.random.Generator) -> tuple[np.ndarray, RangeReading]:
    """A planar scan from a sensor pose: (sensor-frame angles, readings). Rays are cast slightly past the max
    range so noise can push a reading either side of it."""
    angles = beam_angles(n_beams)
    reach = model.max_range_m + 6.0 * model.noise_std_m
    true_m = caster.distances(x_m, y_m, angles + yaw_rad, reach)
    return angles, model.measure(true_m, rng)
