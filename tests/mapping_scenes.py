"""Test scans for the mapping tests: a tiny 2-D raycaster into a hand-made truth grid, planar scans from it, and
VLP-16-like revolutions (16 lasers, walls 2 m high, a floor, the robot possibly moving during the sweep).

Deliberately independent of drivers/sim (another part, tested on its own): simple ray marching in numpy.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from runtime.messages import BASE_LINK, PlanarScan, PointCloud, Revolution

ELEVATIONS_DEG = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15], dtype=np.float64)
MOUNT_Z_M = 0.4
WALL_H_M = 2.0


class Truth:
    """A ground-truth occupancy grid ``occ[iy, ix]`` with its lower-left corner at ``origin``."""

    def __init__(self, occ: np.ndarray, resolution_m: float = 0.05, origin_xy: tuple[float, float] = (0.0, 0.0)):
        self.occ = occ.astype(bool)
        self.res = resolution_m
        self.origin = origin_xy

    def cast(self, x: np.ndarray, y: np.ndarray, theta: np.ndarray, max_range_m: float) -> np.ndarray:
        """Distance to the first occupied cell along each ray (per-ray origins), inf if none within range."""
        step = self.res / 4
        s = np.arange(step, max_range_m + step, step)
        px = x[:, None] + np.cos(theta)[:, None] * s[None, :]
        py = y[:, None] + np.sin(theta)[:, None] * s[None, :]
        ix = np.floor((px - self.origin[0]) / self.res).astype(int)
        iy = np.floor((py - self.origin[1]) / self.res).astype(int)
        h, w = self.occ.shape
        inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
        blocked = np.zeros(px.shape, dtype=bool)
        blocked[inside] = self.occ[iy[inside], ix[inside]]
        first = np.argmax(blocked, axis=1)
        found = blocked[np.arange(len(x)), first]
        return np.where(found, s[first], np.inf)


def room(size_m: float = 6.0, res: float = 0.05) -> Truth:
    """A square room with 1-cell walls, its lower-left corner at (-size/2, -size/2)."""
    n = int(round(size_m / res))
    occ = np.zeros((n, n), dtype=bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    return Truth(occ, res, (-size_m / 2, -size_m / 2))


def planar_scan(truth: Truth, pose: tuple[float, float, float], n_bins: int = 720, max_range_m: float = 4.0,
                stamp_s: float = 0.0) -> PlanarScan:
    """A static planar scan; beams with no hit within max range are no_return."""
    angles = -math.pi + (np.arange(n_bins) + 0.5) * (2 * math.pi / n_bins)
    x, y, yaw = pose
    d = truth.cast(np.full(n_bins, x), np.full(n_bins, y), angles + yaw, max_range_m)
    hit = np.isfinite(d)
    return PlanarScan(stamp_s=stamp_s, angles_rad=angles, ranges_m=np.where(hit, d, np.nan), no_return=~hit,
                      max_range_m=max_range_m, t_s=np.full(n_bins, stamp_s))


def revolution(truth: Truth, pose_at: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]],
               start_s: float, period_s: float = 0.1, columns: int = 1800, sensor_range_m: float = 8.0,
               index: int = 0) -> Revolution:
    """One sweep starting at azimuth -pi (sensor = base_link yaw, 0.4 m up). Each column fires at its own time
    with the pose ``pose_at(t)`` then; points are in base_link *at their firing time*, as a driver reports."""
    t_col = start_s + (np.arange(columns) + 0.5) * (period_s / columns)
    az = -math.pi + (np.arange(columns) + 0.5) * (2 * math.pi / columns)
    x, y, yaw = pose_at(t_col)
    d_wall = truth.cast(np.asarray(x, float), np.asarray(y, float), az + yaw, sensor_range_m)
    tan = np.tan(np.radians(ELEVATIONS_DEG))
    d = np.repeat(d_wall, 16)
    a = np.repeat(az, 16)
    tt = np.repeat(t_col, 16)
    tn = np.tile(tan, columns)
    z_wall = MOUNT_Z_M + d * tn
    on_wall = np.isfinite(d) & (z_wall >= 0) & (z_wall <= WALL_H_M)
    d_floor = np.where(tn < 0, MOUNT_Z_M / np.maximum(-tn, 1e-9), np.inf)
    on_floor = ~on_wall & (d_floor < np.minimum(d, sensor_range_m))
    rng = np.where(on_wall, d, np.where(on_floor, d_floor, np.nan))
    keep = np.isfinite(rng)
    rng, a, tt, tn = rng[keep], a[keep], tt[keep], tn[keep]
    z = np.where(on_wall[keep], MOUNT_Z_M + rng * tn, 0.0)
    n = rng.shape[0]
    pts = PointCloud(stamp_s=float(tt[-1]), x_m=(rng * np.cos(a)).astype(np.float32),
                     y_m=(rng * np.sin(a)).astype(np.float32), z_m=z.astype(np.float32),
                     intensity=np.zeros(n, np.uint8), ring=np.zeros(n, np.uint8), laser=np.zeros(n, np.uint8),
                     toh_s=tt.copy(), return_kind=np.ones(n, np.uint8), frame=BASE_LINK)
    return Revolution(stamp_s=float(tt[-1]), index=index, start_s=float(tt[0]), end_s=float(tt[-1]), points=pts,
                      t_host_s=tt)


def constant_velocity(x0: float, y0: float, yaw0: float, v_mps: float, omega_radps: float, t0: float = 0.0):
    """pose_at(t) for a unicycle at constant (v, omega) from (x0, y0, yaw0) at t0 (exact arcs)."""
    def pose_at(t):
        t = np.asarray(t, dtype=np.float64) - t0
        yaw = yaw0 + omega_radps * t
        if abs(omega_radps) < 1e-12:
            return x0 + v_mps * t * math.cos(yaw0), y0 + v_mps * t * math.sin(yaw0), yaw
        r = v_mps / omega_radps
        return x0 + r * (np.sin(yaw) - math.sin(yaw0)), y0 - r * (np.cos(yaw) - math.cos(yaw0)), yaw
    return pose_at


def odometry(pose_at, t0: float, t1: float, rate_hz: float = 50.0):
    """Pose2D samples of a trajectory (what the odometry would report)."""
    from runtime.messages import Pose2D
    ts = np.arange(t0, t1 + 1e-9, 1.0 / rate_hz)
    xs, ys, yaws = pose_at(ts)
    xs, ys, yaws = np.broadcast_to(xs, ts.shape), np.broadcast_to(ys, ts.shape), np.broadcast_to(yaws, ts.shape)
    return [Pose2D(float(t), float(x), float(y), float(w)) for t, x, y, w in zip(ts, xs, ys, yaws)]
