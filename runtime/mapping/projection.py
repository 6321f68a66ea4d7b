"""3-D -> 2-D: one VLP-16 revolution (points in ``base_link``, z = 0 on the floor) to a ``PlanarScan``.

Per point (vectorised numpy, no Python loop over points):
- the robot's own body (a box in base_link) is dropped;
- only returns inside the height band [z_min, z_max] above the floor count: floor returns and anything the robot
  passes under are not obstacles;
- horizontal range r = hypot(x, y); a return with min_range <= r <= max_range is valid.

Per azimuth bin (``bin_width_deg``, bin b covers [-pi + b*w, -pi + (b+1)*w), reported at its centre):
- range = the nearest surface: the mean of the valid returns within ``surface_window_m`` of the nearest one. A
  bin holds ~40 returns of one wall (16 lasers, 2-3 firings); the minimum of 40 noisy ranges lies ~2 sigma short
  of the wall (3.3 cm measured in the simulator at sigma 1.5 cm), which marked the free cell in front of every
  wall occupied. The mean of the nearest cluster is the wall, and a farther surface (more than the window behind)
  never mixes in. ``surface_window_m = 0`` keeps the bare nearest return;
- no valid return, but an in-band return on the body or closer than min_range: the beams were blocked, the bin
  is unknown (NaN, ``no_return`` False) -- clearing through the body would invent free space;
- a surface the filters may cut (its nearest valid return less than ``cut_window_m`` beyond where the bin's rays
  leave the self box or the minimum range): unknown too. A wall a few cm beside the body straddles the box's edge,
  the lidar driver's self filter (the same box) drops its near noise, and the mean of what is left lay ~1-2 cm
  behind the wall, the footprint test's points with it: the robot, 1 cm from what it measured, met the wall
  (dm_train_img_37_s140, ``frontier``, ``packets``: tests/test_collision_regressions_cut.py). The dropped returns
  never reach this stage, so the test is geometric. Unknown, the bin marks and clears nothing, and the points the
  hit memory holds from before stand in (mapping/hits.py);
- no return at all, not even from the floor beyond the body (``no_return_needs_floor``): unknown too. The lidar
  driver's self filter drops the returns inside its box before they get here, so a wall within ~5 cm of the body
  leaves its bins empty, and as "no return" they cleared the grid through the wall and told the hit memory the
  wall's held points had been seen again: a convex corner's tip beside the flank vanished 2 s later and DWA
  turned the flank onto it (dm_train_img_2584_c10, ``rrt``, ``packets``: the same test file). The downward
  lasers reach the floor from 1.5 m (at the 0.4 m mount): a bin whose floor returns came back had nothing nearer
  in the way;
- otherwise ``no_return`` (nothing within the effective range: the full-mapping input).

Per-bin time: the mean host time of the in-band points in the bin, interpolated (periodically, over bin index)
for bins without any, so each beam can be placed by the pose at its firing time.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..frames import Transform3D
from ..messages import BASE_LINK, PlanarScan, Revolution
from .config import ProjectionConfig


class ProjectionError(ValueError):
    """A revolution that cannot be projected (wrong frame, mismatched arrays); one line."""


class Projector:
    def __init__(self, config: ProjectionConfig | None = None, mount: Transform3D | None = None) -> None:
        self.config = config or ProjectionConfig()
        self.mount = mount          # applied only to clouds still in the lidar frame
        self.n_bins = self.config.n_bins
        self.bin_width_rad = math.radians(self.config.bin_width_deg)
        self.angles_rad = -math.pi + (np.arange(self.n_bins) + 0.5) * self.bin_width_rad
        self._blind_edge_m = blind_edge(self.config, self.bin_width_rad)

    def project(self, rev: Revolution) -> PlanarScan:
        pts = rev.points
        x, y, z = pts.x_m, pts.y_m, pts.z_m
        if pts.frame != BASE_LINK:
            if self.mount is None:
                raise ProjectionError(f"points are in '{pts.frame}', expected '{BASE_LINK}' (no mount configured)")
            x, y, z = self.mount.apply(x, y, z)
        t = rev.t_host_s
        if not (len(x) == len(y) == len(z) == len(t)):
            raise ProjectionError(f"point arrays differ in length ({len(x)}, {len(y)}, {len(z)}, {len(t)})")
        return self.project_points(x, y, z, t, rev.stamp_s, rev.start_s, rev.end_s)

    def project_points(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, t: np.ndarray, stamp_s: float,
                       start_s: float, end_s: float) -> PlanarScan:
        c = self.config
        n = self.n_bins
        idx = np.flatnonzero((z >= c.z_min_m) & (z <= c.z_max_m))
        xb, yb, zb = x[idx], y[idx], z[idx]
        r2 = xb * xb + yb * yb                      # squared ranges: sqrt only for the returns a bin averages
        with np.errstate(invalid="ignore"):          # NaN points cast to some int, clipped, never valid
            b = ((np.arctan2(yb, xb) + math.pi) * (1.0 / self.bin_width_rad)).astype(np.int64)
        np.clip(b, 0, n - 1, out=b)                 # arctan2 == pi lands on the last bin; NaN points anywhere
        body = ((xb >= c.self_x_m[0]) & (xb <= c.self_x_m[1]) & (yb >= c.self_y_m[0]) & (yb <= c.self_y_m[1])
                & (zb <= c.self_z_max_m))
        near = r2 < c.min_range_m ** 2
        valid = ~body & ~near & (r2 <= c.max_range_m ** 2)      # NaN compares False: never valid
        ranges = _surface_ranges(b, r2.astype(np.float64), valid, n, float(c.surface_window_m))
        occluded = np.zeros(n, dtype=bool)
        occluded[b[body | near]] = True
        if c.cut_window_m > 0:
            cut = ranges < self._blind_edge_m + c.cut_window_m     # NaN compares False
            ranges[cut] = np.nan
            occluded |= cut
        has_range = np.isfinite(ranges)
        if c.no_return_needs_floor and (~has_range & ~occluded).any():
            occluded |= ~has_range & ~self._floor_seen(x, y, z)
        no_return = ~has_range & ~occluded
        bin_t = self._bin_times(b, t[idx], start_s, end_s)
        return PlanarScan(stamp_s=stamp_s, angles_rad=self.angles_rad, ranges_m=ranges, no_return=no_return,
                          max_range_m=c.max_range_m, t_s=bin_t)

    def _floor_seen(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Per bin: whether any return below the height band (the floor) came back in it."""
        seen = np.zeros(self.n_bins, dtype=np.bool_)
        _mark_floor_bins(np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64),
                         np.ascontiguousarray(z, dtype=np.float64), float(self.config.z_min_m),
                         1.0 / self.bin_width_rad, seen)
        return seen

    def _bin_times(self, b: np.ndarray, t: np.ndarray, start_s: float, end_s: float) -> np.ndarray | None:
        """Firing time per bin: the time of an in-band point in it (points of one bin fire within ~0.14 ms of
        each other), interpolated over bin index for bins without one."""
        bin_t = np.full(self.n_bins, np.nan)
        bin_t[b] = t
        have = np.isfinite(bin_t)
        if have.all():
            return bin_t
        if not have.any():
            if math.isfinite(start_s) and math.isfinite(end_s):
                return np.linspace(start_s, end_s, self.n_bins)
            return None
        # periodic interpolation across the gaps (one sweep wraps once, at the cut angle)
        idx = np.arange(self.n_bins)
        bin_t[~have] = np.interp(idx[~have], idx[have], bin_t[have], period=self.n_bins)
        return bin_t


def blind_edge(config: ProjectionConfig, bin_width_rad: float) -> np.ndarray:
    """Per bin: the farthest horizontal range at which a ray of the bin (its two edges) is still inside the self
    box or the minimum range, i.e. where a surface begins to be seen whole."""
    n = config.n_bins
    edges = -math.pi + np.arange(n + 1) * bin_width_rad
    c, s = np.cos(edges), np.sin(edges)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, config.self_x_m[1] / c, np.where(c < 0, config.self_x_m[0] / c, np.inf))
        ty = np.where(s > 0, config.self_y_m[1] / s, np.where(s < 0, config.self_y_m[0] / s, np.inf))
    exit_m = np.maximum(np.minimum(tx, ty), 0.0)        # where the edge ray leaves the box (0: origin outside)
    edge = np.maximum(exit_m[:-1], exit_m[1:])
    return np.maximum(edge, config.min_range_m)


@numba.njit(cache=True, nogil=True)
def _mark_floor_bins(x, y, z, z_min, inv_width, seen):  # pragma: no cover - compiled
    """``seen[b] = True`` for each bin b holding a return below ``z_min`` (NaN points never match). The azimuth
    is a polynomial atan2 (error < 0.002 rad, a quarter of a 0.5 deg bin): a floor point near a bin's edge may
    count for its neighbour, which sees the same floor; math.atan2 was most of this pass's 0.25 ms."""
    n = seen.shape[0]
    for i in range(x.shape[0]):
        if z[i] < z_min:
            b = int((_atan2_approx(y[i], x[i]) + math.pi) * inv_width)
            if b >= n:
                b = n - 1
            if b >= 0:
                seen[b] = True


@numba.njit(cache=True, nogil=True)
def _atan2_approx(y, x):  # pragma: no cover - compiled
    ax, ay = abs(x), abs(y)
    if ax == 0.0 and ay == 0.0:
        return 0.0
    if ax >= ay:
        q = ay / ax
        a = 0.7853981633974483 * q - q * (q - 1.0) * (0.2447 + 0.0663 * q)
    else:
        q = ax / ay
        a = 1.5707963267948966 - (0.7853981633974483 * q - q * (q - 1.0) * (0.2447 + 0.0663 * q))
    if x < 0.0:
        a = math.pi - a
    return -a if y < 0.0 else a


@numba.njit(cache=True, nogil=True)
def _surface_ranges(bins, r2, valid, n, window):  # pragma: no cover - compiled
    """Per bin: the mean range of its valid returns within ``window`` of its nearest one (the nearest return
    itself when ``window`` is 0); NaN for bins without a valid return. Two passes over the points in numba: the
    per-bin minimum as ``np.minimum.at`` would find it (which costs more than both passes together)."""
    nearest2 = np.full(n, np.inf)
    for i in range(bins.shape[0]):
        if valid[i] and r2[i] < nearest2[bins[i]]:
            nearest2[bins[i]] = r2[i]
    out = np.full(n, np.nan)
    if window <= 0.0:
        for k in range(n):
            if nearest2[k] < np.inf:
                out[k] = math.sqrt(nearest2[k])
        return out
    limit2 = np.empty(n)
    for k in range(n):
        limit2[k] = (math.sqrt(nearest2[k]) + window) ** 2 if nearest2[k] < np.inf else -1.0
    total = np.zeros(n)
    count = np.zeros(n, dtype=np.int64)
    for i in range(bins.shape[0]):
        k = bins[i]
        if valid[i] and r2[i] <= limit2[k]:
            total[k] += math.sqrt(r2[i])
            count[k] += 1
    for k in range(n):
        if count[k] > 0:
            out[k] = total[k] / count[k]
    return out
