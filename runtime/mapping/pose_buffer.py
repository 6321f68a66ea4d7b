"""Recent odometry poses, interpolated at any time: so each beam is placed by the pose at its firing time.

Linear in x, y; yaw is unwrapped before interpolation so a turn through +-pi interpolates the short way. A
time a little past the newest pose (the revolution's last beams are often newer than the last 50 Hz odometry
frame) is extrapolated from the last two poses, up to ``max_extrapolation_s``; anything older than the oldest
kept pose or newer than that is refused with ``PoseUnavailable`` (the map stage counts and skips the scan).
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from ..frames import wrap_angle
from ..messages import Pose2D


class PoseUnavailable(LookupError):
    """No pose for the requested time (before the buffer or too far after it)."""


class PoseBuffer:
    def __init__(self, horizon_s: float = 5.0, max_extrapolation_s: float = 0.15, max_len: int = 4096) -> None:
        self.horizon_s = horizon_s
        self.max_extrapolation_s = max_extrapolation_s
        self._poses: deque[Pose2D] = deque(maxlen=max_len)
        self._arrays: tuple[np.ndarray, ...] | None = None
        self.rejected_out_of_order = 0

    def __len__(self) -> int:
        return len(self._poses)

    @property
    def latest(self) -> Pose2D | None:
        return self._poses[-1] if self._poses else None

    def add(self, pose: Pose2D) -> bool:
        """Append a pose; returns False (and counts it) for a stamp not after the newest one."""
        if self._poses and not pose.stamp_s > self._poses[-1].stamp_s:
            self.rejected_out_of_order += 1
            return False
        if not all(math.isfinite(v) for v in (pose.stamp_s, pose.x_m, pose.y_m, pose.yaw_rad)):
            self.rejected_out_of_order += 1
            return False
        self._poses.append(pose)
        while len(self._poses) > 2 and self._poses[-1].stamp_s - self._poses[1].stamp_s > self.horizon_s:
            self._poses.popleft()
        self._arrays = None
        return True

    def _columns(self) -> tuple[np.ndarray, ...]:
        if self._arrays is None:
            t = np.fromiter((p.stamp_s for p in self._poses), dtype=np.float64, count=len(self._poses))
            x = np.fromiter((p.x_m for p in self._poses), dtype=np.float64, count=len(self._poses))
            y = np.fromiter((p.y_m for p in self._poses), dtype=np.float64, count=len(self._poses))
            yaw = np.unwrap(np.fromiter((p.yaw_rad for p in self._poses), dtype=np.float64,
                                        count=len(self._poses)))
            self._arrays = (t, x, y, yaw)
        return self._arrays

    def at_many(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, yaw) arrays at each time (yaw unwrapped: fine for sin/cos, wrap it for display)."""
        if not self._poses:
            raise PoseUnavailable("no odometry pose yet")
        t_s = np.asarray(t_s, dtype=np.float64)
        if t_s.size == 0:
            return t_s.copy(), t_s.copy(), t_s.copy()
        t, x, y, yaw = self._columns()
        lo, hi = float(np.min(t_s)), float(np.max(t_s))
        if lo < t[0] - 1e-9:
            raise PoseUnavailable(f"time {lo:.3f} s is before the oldest pose ({t[0]:.3f} s)")
        if hi > t[-1] + self.max_extrapolation_s:
            raise PoseUnavailable(f"time {hi:.3f} s is {hi - t[-1]:.3f} s after the newest pose")
        if len(t) == 1:
            return (np.full(t_s.shape, x[0]), np.full(t_s.shape, y[0]), np.full(t_s.shape, yaw[0]))
        xs, ys, yaws = np.interp(t_s, t, x), np.interp(t_s, t, y), np.interp(t_s, t, yaw)
        beyond = t_s > t[-1]
        if beyond.any():     # constant-velocity extrapolation from the last two poses
            dt = t_s[beyond] - t[-1]
            span = t[-1] - t[-2]
            xs[beyond] = x[-1] + (x[-1] - x[-2]) / span * dt
            ys[beyond] = y[-1] + (y[-1] - y[-2]) / span * dt
            yaws[beyond] = yaw[-1] + (yaw[-1] - yaw[-2]) / span * dt
        return xs, ys, yaws

    def at(self, t_s: float) -> Pose2D:
        xs, ys, yaws = self.at_many(np.array([t_s]))
        return Pose2D(stamp_s=float(t_s), x_m=float(xs[0]), y_m=float(ys[0]), yaw_rad=wrap_angle(float(yaws[0])))
