"""Revolution assembly: a stream of decoded points -> one ``Revolution`` per turn of the sensor.

A revolution ends where the firing azimuth, measured from the cut angle, wraps (drops by more than half a turn
from one point to the next). It also ends, flagged partial on both sides, at a gap in the stream (lost packets,
a stalled sensor) longer than ``max_gap_s`` or when it has run ``max_duration_s`` without wrapping (the motor
stopped). The first revolution of a stream is ``partial_start``; the one ``finish`` returns is ``partial_end``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from runtime.messages import PointCloud, Revolution

_UNITS = 36000


def slice_cloud(cloud: PointCloud, index: slice | np.ndarray) -> PointCloud:
    """The points ``index`` selects (a slice or a boolean/integer array), same stamp and frame."""
    arrays = {f.name: getattr(cloud, f.name)[index] for f in fields(cloud) if f.name not in ("stamp_s", "frame")}
    return PointCloud(stamp_s=cloud.stamp_s, frame=cloud.frame, **arrays)


def concat_clouds(clouds: list[PointCloud], stamp_s: float) -> PointCloud:
    names = [f.name for f in fields(PointCloud) if f.name not in ("stamp_s", "frame")]
    arrays = {n: np.concatenate([getattr(c, n) for c in clouds]) for n in names}
    return PointCloud(stamp_s=stamp_s, frame=clouds[0].frame, **arrays)


@dataclass(frozen=True)
class RevolutionConfig:
    cut_angle_deg: float = 0.0        # azimuth where one revolution ends and the next begins (0 = straight ahead)
    max_gap_s: float = 0.05           # a longer silence splits the revolution (both halves flagged partial)
    max_duration_s: float = 0.5       # a "revolution" longer than this (the VLP-16 turns at >= 5 Hz) is cut

    def __post_init__(self) -> None:
        if not (self.max_gap_s > 0 and self.max_duration_s > 0):
            raise ValueError("max_gap_s and max_duration_s must be > 0")


class RevolutionAssembler:
    """Stage: ``push(cloud, azimuth_cdeg, t_host_s)`` per decoded batch -> completed revolutions; ``finish()`` at
    the end of the stream returns the last, partial one."""

    def __init__(self, config: RevolutionConfig | None = None) -> None:
        self.config = config or RevolutionConfig()
        self._cut = int(round(self.config.cut_angle_deg * 100)) % _UNITS
        self._parts: list[tuple[PointCloud, np.ndarray]] = []
        self._last_rel = -1               # relative azimuth of the last point pushed (-1: none yet)
        self._last_t = math.nan
        self._start_t = math.nan
        self._partial_start = True
        self.count = 0                    # revolutions emitted

    def push(self, cloud: PointCloud, azimuth_cdeg: np.ndarray, t_host_s: np.ndarray) -> list[Revolution]:
        n = len(cloud)
        if n == 0:
            return []
        rel = (azimuth_cdeg.astype(np.int32) - self._cut) % _UNITS
        t = np.asarray(t_host_s, dtype=np.float64)
        prev_rel = np.empty(n, np.int32)
        prev_rel[0], prev_rel[1:] = self._last_rel, rel[:-1]
        prev_t = np.empty(n)
        prev_t[0], prev_t[1:] = self._last_t, t[:-1]
        wrap = (rel < prev_rel - _UNITS // 2) & (prev_rel >= 0)
        gap = (t - prev_t) > self.config.max_gap_s           # NaN (no previous point) compares False
        out: list[Revolution] = []
        start = 0
        for b in np.flatnonzero(wrap | gap):
            self._add(cloud, t, start, int(b))
            rev = self._close(partial_end=bool(gap[b]))
            if rev is not None:
                out.append(rev)
            self._partial_start = bool(gap[b])
            start = int(b)
        self._add(cloud, t, start, n)
        self._last_rel, self._last_t = int(rel[-1]), float(t[-1])
        if self._parts and self._last_t - self._start_t > self.config.max_duration_s:
            rev = self._close(partial_end=True)
            if rev is not None:
                out.append(rev)
            self._partial_start = True
        return out

    def finish(self) -> Revolution | None:
        """The points still held, as a revolution flagged ``partial_end`` (None when there are none)."""
        rev = self._close(partial_end=True)
        self._last_rel, self._last_t, self._partial_start = -1, math.nan, True
        return rev

    def _add(self, cloud: PointCloud, t: np.ndarray, a: int, b: int) -> None:
        if b <= a:
            return
        if not self._parts:
            self._start_t = float(t[a])
        whole = a == 0 and b == len(cloud)
        self._parts.append((cloud if whole else slice_cloud(cloud, slice(a, b)), t if whole else t[a:b]))

    def _close(self, partial_end: bool) -> Revolution | None:
        if not self._parts:
            return None
        clouds = [c for c, _ in self._parts]
        t = self._parts[0][1] if len(self._parts) == 1 else np.concatenate([tt for _, tt in self._parts])
        end = float(t[-1])
        points = replace(clouds[0], stamp_s=end) if len(clouds) == 1 else concat_clouds(clouds, end)
        rev = Revolution(stamp_s=end, index=self.count, start_s=float(t[0]), end_s=end, points=points,
                         t_host_s=t, partial_start=self._partial_start, partial_end=partial_end)
        self.count += 1
        self._parts = []
        self._start_t = math.nan
        return rev
