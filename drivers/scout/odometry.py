"""Dead reckoning in ``odom`` from the Scout's feedback.

``WheelOdometry`` integrates 0x311's cumulative left/right distances as a skid-steer with an effective track width
B_eff (ds = (dR + dL)/2, dyaw = (dR - dL)/B_eff, exact arcs between frames). The first 0x311 sets the reference
(the counters run from power-on); int32 wrap-around is unwrapped; a step no wheel could make (a power cycle) is a
counter reset: the pose holds and the next frame is the new reference.

``MotionOdometry`` integrates 0x221's v and omega (zero-order hold between frames), the stock scout_ros method, kept
as a cross-check. ``calibrate_track_width`` estimates B_eff from a spin in place of known total rotation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

from runtime.frames import wrap_angle
from runtime.messages import ODOM, Pose2D

_MOD_MM = 1 << 32
_MIN_PERIOD_S = 0.02          # 0x311's nominal period: a reset threshold never gets tighter than one period
_RESET_MARGIN_M = 0.05


def _arc(x: float, y: float, yaw: float, ds: float, dyaw: float) -> tuple[float, float]:
    """Advance along a constant-curvature arc of length ds turning by dyaw."""
    if abs(dyaw) < 1e-9:
        mid = yaw + 0.5 * dyaw
        return x + ds * math.cos(mid), y + ds * math.sin(mid)
    r = ds / dyaw
    return (x + r * (math.sin(yaw + dyaw) - math.sin(yaw)),
            y - r * (math.cos(yaw + dyaw) - math.cos(yaw)))


class CounterTracker:
    """Turns cumulative int32-mm counters into per-frame wheel steps; detects wrap-around and resets."""

    def __init__(self, max_speed_mps: float = 5.0) -> None:
        self.max_speed_mps = max_speed_mps
        self._prev: tuple[float, int, int] | None = None
        self.resets = 0

    @property
    def has_reference(self) -> bool:
        return self._prev is not None

    def step(self, stamp_s: float, left_m: float, right_m: float) -> tuple[float, float] | None:
        """(dL_m, dR_m) since the previous frame; None for the reference frame or after a reset."""
        cur = (stamp_s, round(left_m * 1000.0), round(right_m * 1000.0))
        prev, self._prev = self._prev, cur
        if prev is None:
            return None
        dl = ((cur[1] - prev[1] + (1 << 31)) % _MOD_MM - (1 << 31)) / 1000.0
        dr = ((cur[2] - prev[2] + (1 << 31)) % _MOD_MM - (1 << 31)) / 1000.0
        limit = self.max_speed_mps * max(stamp_s - prev[0], _MIN_PERIOD_S) + _RESET_MARGIN_M
        if abs(dl) > limit or abs(dr) > limit:
            self.resets += 1
            return None
        return dl, dr


class TravelCounter:
    """Distance travelled (sum of |ds|) along a 1-D path that is only known to whole mm.

    Summing |ds| frame by frame would also sum the counters' rounding: in a spin in place (dL = -dR) the centre
    jitters by half a millimetre every frame, which adds up to centimetres that were never driven. A play
    operator with ``deadband_m`` (1.5 quanta) removes that jitter; what it holds back is added in ``total_m``, so
    monotonic motion is counted exactly and each reversal of direction loses at most twice the deadband.
    """

    def __init__(self, deadband_m: float = 0.0015) -> None:
        self.deadband_m = deadband_m
        self._s = self._y = 0.0
        self._variation = 0.0

    def add(self, ds: float) -> None:
        self._s += ds
        h = self.deadband_m
        y = min(max(self._y, self._s - h), self._s + h)
        self._variation += abs(y - self._y)
        self._y = y

    @property
    def total_m(self) -> float:
        return self._variation + abs(self._s - self._y)


@dataclass(frozen=True)
class OdometryUpdate:
    pose: Pose2D
    reset: bool                  # this frame was a counter reset (the pose held)


class WheelOdometry:
    def __init__(self, track_width_m: float, max_speed_mps: float = 5.0) -> None:
        if not track_width_m > 0:
            raise ValueError("track_width_m must be > 0")
        self.track_width_m = track_width_m
        self._counters = CounterTracker(max_speed_mps)
        self.x_m = self.y_m = 0.0
        self.yaw_total_rad = 0.0     # unwrapped
        self._travel = TravelCounter()
        self.frames = 0
        self.stamp_s = math.nan

    @property
    def resets(self) -> int:
        return self._counters.resets

    @property
    def distance_m(self) -> float:
        """Sum of |ds| of the centre (rounding jitter of the mm counters removed, see TravelCounter)."""
        return self._travel.total_m

    @property
    def pose(self) -> Pose2D:
        return Pose2D(self.stamp_s, self.x_m, self.y_m, wrap_angle(self.yaw_total_rad), ODOM)

    def update(self, stamp_s: float, left_m: float, right_m: float) -> OdometryUpdate:
        had_reference = self._counters.has_reference
        resets_before = self._counters.resets
        step = self._counters.step(stamp_s, left_m, right_m)
        self.frames += 1
        self.stamp_s = stamp_s
        if step is not None:
            dl, dr = step
            ds = 0.5 * (dl + dr)
            dyaw = (dr - dl) / self.track_width_m
            self.x_m, self.y_m = _arc(self.x_m, self.y_m, self.yaw_total_rad, ds, dyaw)
            self.yaw_total_rad += dyaw
            self._travel.add(ds)
        return OdometryUpdate(self.pose, reset=had_reference and self._counters.resets > resets_before)


class MotionOdometry:
    """Integrates the base's reported (v, omega); a gap longer than ``max_gap_s`` is not bridged."""

    def __init__(self, max_gap_s: float = 0.5) -> None:
        self.max_gap_s = max_gap_s
        self.x_m = self.y_m = 0.0
        self.yaw_total_rad = 0.0
        self.distance_m = 0.0
        self.frames = 0
        self.gaps = 0
        self._prev: tuple[float, float, float] | None = None

    @property
    def pose(self) -> Pose2D:
        stamp = self._prev[0] if self._prev else math.nan
        return Pose2D(stamp, self.x_m, self.y_m, wrap_angle(self.yaw_total_rad), ODOM)

    def update(self, stamp_s: float, v_mps: float, omega_radps: float) -> None:
        self.frames += 1
        prev = self._prev
        if prev is not None and stamp_s < prev[0]:
            return                      # out of order: keep the newer sample
        self._prev = (stamp_s, v_mps, omega_radps)
        if prev is None:
            return
        dt = stamp_s - prev[0]
        if dt > self.max_gap_s:
            self.gaps += 1
            return
        ds, dyaw = prev[1] * dt, prev[2] * dt
        self.x_m, self.y_m = _arc(self.x_m, self.y_m, self.yaw_total_rad, ds, dyaw)
        self.yaw_total_rad += dyaw
        self.distance_m += abs(ds)


@dataclass(frozen=True)
class TrackCalibration:
    track_width_m: float
    yaw_rad: float               # the rotation the estimate assumes (given by the operator)
    left_m: float                # total wheel travel over the log
    right_m: float
    centre_m: float              # sum of |ds| of the centre: small for a good spin in place
    frames: int
    resets: int


def calibrate_track_width(samples: Iterable[tuple[float, float, float]], yaw_rad: float,
                          max_speed_mps: float = 5.0) -> TrackCalibration:
    """B_eff = sum(dR - dL) / total rotation, over (stamp_s, left_m, right_m) odometer samples of a spin in place
    (counter-clockwise positive). Raises ValueError when the log cannot give an estimate."""
    if not (math.isfinite(yaw_rad) and abs(yaw_rad) > 1e-6):
        raise ValueError("the total rotation must be non-zero")
    counters = CounterTracker(max_speed_mps)
    left = right = centre = 0.0
    frames = 0
    for stamp_s, left_m, right_m in samples:
        frames += 1
        step = counters.step(stamp_s, left_m, right_m)
        if step is None:
            continue
        left += step[0]
        right += step[1]
        centre += abs(0.5 * (step[0] + step[1]))
    if frames < 2:
        raise ValueError(f"need at least 2 odometry frames, got {frames}")
    track = (right - left) / yaw_rad
    if not track > 0:
        raise ValueError(f"the wheels turned the other way (right - left = {right - left:.3f} m for a rotation of "
                         f"{yaw_rad:.3f} rad): check the sign of the rotation")
    return TrackCalibration(track, yaw_rad, left, right, centre, frames, counters.resets)
