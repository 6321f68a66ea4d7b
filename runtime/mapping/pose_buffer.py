"""Recent odometry poses, interpolated at any time: so each beam is placed by the pose at its firing time.

Linear in x, y; yaw is unwrapped as poses arrive so a turn through +-pi interpolates the short way. A time a
little past the newest pose (the revolution's last beams are often newer than the last 50 Hz odometry frame) is
extrapolated from the last two poses, up to ``max_extrapolation_s``; anything older than the oldest kept pose or
newer than that is refused with ``PoseUnavailable`` (the map stage counts and skips the scan).

Poses live in preallocated numpy columns (appending is O(1), a lookup is a few ``np.interp`` calls with no
per-call conversion), trimmed to ``horizon_s``.
"""
from __future__ import annotations

import math

import numpy as np

from ..frames import wrap_angle
from ..messages import Pose2D


class PoseUnavailable(LookupError):
    """No pose for the requested time (before the buffer or too far after it)."""


class PoseBuffer:
    def __init__(self, horizon_s: float = 5.0, max_extrapolation_s: float = 0.15, max_len: int = 4096) -> None:
        self.horizon_s = horizon_s
        self.max_extrapolation_s = max_extrapolation_s
        self.max_len = max(int(max_len), 2)
        self._cols = np.empty((4, min(self.max_len, 1024) * 2), dtype=np.float64)   # t, x, y, unwrapped yaw
        self._lo = 0
        self._hi = 0
        self._latest: Pose2D | None = None
        self.rejected_out_of_order = 0

    def __len__(self) -> int:
        return self._hi - self._lo

    @property
    def latest(self) -> Pose2D | None:
        return self._latest

    def add(self, pose: Pose2D) -> bool:
        """Append a pose; returns False (and counts it) for a stamp not after the newest one or a non-finite one."""
        values = (pose.stamp_s, pose.x_m, pose.y_m, pose.yaw_rad)
        if not all(math.isfinite(v) for v in values) or (self._latest and not pose.stamp_s > self._latest.stamp_s):
            self.rejected_out_of_order += 1
            return False
        if self._hi == self._cols.shape[1]:
            self._compact()
        yaw = pose.yaw_rad
        if self._hi > self._lo:
            prev = self._cols[3, self._hi - 1]
            yaw = prev + wrap_angle(pose.yaw_rad - prev)
        self._cols[:, self._hi] = (pose.stamp_s, pose.x_m, pose.y_m, yaw)
        self._hi += 1
        self._latest = pose
        t = self._cols[0]
        while self._hi - self._lo > 2 and (self._hi - self._lo > self.max_len
                                           or t[self._hi - 1] - t[self._lo + 1] > self.horizon_s):
            self._lo += 1
        return True

    def _compact(self) -> None:
        n = self._hi - self._lo
        if n * 2 > self._cols.shape[1]:
            grown = np.empty((4, self._cols.shape[1] * 2), dtype=np.float64)
            grown[:, :n] = self._cols[:, self._lo:self._hi]
            self._cols = grown
        else:
            self._cols[:, :n] = self._cols[:, self._lo:self._hi].copy()
        self._lo, self._hi = 0, n

    def at_many(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, yaw) arrays at each time (yaw unwrapped: fine for sin/cos, wrap it for display)."""
        if self._hi == self._lo:
            raise PoseUnavailable("no odometry pose yet")
        t_s = np.asarray(t_s, dtype=np.float64)
        if t_s.size == 0:
            return t_s.copy(), t_s.copy(), t_s.copy()
        t, x, y, yaw = self._cols[:, self._lo:self._hi]
        lo, hi = float(t_s.min()), float(t_s.max())
        if lo < t[0] - 1e-9:
            raise PoseUnavailable(f"time {lo:.3f} s is before the oldest pose ({t[0]:.3f} s)")
        if hi > t[-1] + self.max_extrapolation_s:
            raise PoseUnavailable(f"time {hi:.3f} s is {hi - t[-1]:.3f} s after the newest pose")
        if len(t) == 1:
            return (np.full(t_s.shape, x[0]), np.full(t_s.shape, y[0]), np.full(t_s.shape, yaw[0]))
        xs, ys, yaws = np.interp(t_s, t, x), np.interp(t_s, t, y), np.interp(t_s, t, yaw)
        if hi > t[-1]:      # constant-velocity extrapolation from the last two poses
            beyond = t_s > t[-1]
            rate = (t_s[beyond] - t[-1]) / (t[-1] - t[-2])
            xs[beyond] = x[-1] + (x[-1] - x[-2]) * rate
            ys[beyond] = y[-1] + (y[-1] - y[-2]) * rate
            yaws[beyond] = yaw[-1] + (yaw[-1] - yaw[-2]) * rate
        return xs, ys, yaws

    def at(self, t_s: float) -> Pose2D:
        xs, ys, yaws = self.at_many(np.array([t_s]))
        return Pose2D(stamp_s=float(t_s), x_m=float(xs[0]), y_m=float(ys[0]), yaw_rad=wrap_angle(float(yaws[0])))
