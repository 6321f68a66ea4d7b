"""The latest revolutions' planar returns, kept as points in ``odom`` for the controller's footprint test.

Why: the 5 cm grid puts a wall at a cell edge up to a cell away from where the returns say it is, and a 0.58 m wide
robot has only 4 cm a side in a 0.66 m door. The grid stays the map (planning, exploration, memory); near the
robot the footprint test uses these points instead of the whole cells they explain (control/footprint.py), as
Nav2's collision monitor works on raw points.

What is kept: for each of the last ``memory_revolutions`` scans, every hit as its measured point (``xy_m``) and as
the point the grid marked (``mark_xy_m``: ``hit_offset_m`` farther along the beam, whose cell the grid set
occupied), with the scan's sequence number (``rev``). A window uses, per cell, only the newest revolution that
put points in it, so the noise of many revolutions does not pile up into a thicker wall; older revolutions stand
in where the newest sees nothing (a jamb inside the self filter or the 0.3 m minimum range as the robot passes).

The blind region (``BlindRegion``: the self-filter box and the minimum-range disk, in ``base_link``): no later
revolution can confirm or clear a point while its position stays inside the blind region of every revolution
since its own. Such a point is its position's last look (``last_look``): the window uses it whatever newer
revolutions put in the rest of its cell, and it outlives the ring while it stays blind (dropped once a revolution
could see its position again, or once it lies inside the body itself). Without this, a wall corner beside the
robot (inside the box, which reaches ~5 cm beyond the body) vanished from the footprint test 2 s after its last
sighting, in a grid cell that is free (the corner's tip is a sliver of it): DWA then turned the body into it
(dm_train_img_1605_c10, ``packets``, tests/test_collision_regressions.py).

Outliers: a range a few sigma short puts a point in front of its surface, and on a face the beam meets nearly
head-on that is a point inside the opening: a side door's far jamb, seen from the corridor, measured 5 cm inside its
face in the window's points, the side door 0.59 m, and the passage check refused a 0.66 m door. A surface is seen
by every revolution, a range outlier once, so a point counts only where ``support_points`` points of other
revolutions lie in front of it along its own beam (nearer the sensor, within ``support_m`` of the beam's line; the
window's build, control/window_build.py: ``_supported``). A point on the face has about half the revolutions there,
a short one only the rarer, shorter ones. (A disc of ``support_m``, the first rule, let the face's own noise tail
support a point 3 cm short where revolutions crowd, at a jamb seen for 2 s from 0.4 m: the door still measured
0.59 m.) Where no point of a cell passes, the cell keeps its newest revolution's points as before (an obstacle seen
for the first time is not dropped), and a point held because its position went blind always counts.

Stale points: a point held as its position's last look for ``stale_revolutions`` scans was seen once, long ago,
from wherever the robot was then, and nothing since has shown what lies beyond it. A convex wall tip seen from one
revolution ended 3 cm short of the truth on one face and 6 cm on the other; 37 s later the robot, backing along it
inside the self box, turned its rear corner onto the unseen 3 cm (dm_train_img_37_s140, ``rrt``, ``packets``). So
the window counts a stale point ``stale_margin_m`` bigger: it rings it with 8 points at that radius
(control/footprint.py, ``ObstacleWindow.around``). A point held only for a door's passage (seconds) is not stale.

Noise: with ``median_beams`` = 3 a hit's range is the median of its own and its two azimuth neighbours' when all
three are hits within ``median_window_m`` of each other (one surface): exact on a straight wall, about two thirds
of the per-beam noise, and a convex corner's tip moves back by at most one bin's worth of range.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import positive


@dataclass(frozen=True)
class HitMemoryConfig:
    """TOML ``[mapping.hits]``."""
    memory_revolutions: int = 20        # 2 s at 10 Hz: covers a jamb while the robot's body passes it
    keep_radius_m: float = 3.0          # returns farther than this from where they were seen are not kept
    median_beams: int = 3               # 1 = raw ranges; 3 = median of each hit and its azimuth neighbours
    median_window_m: float = 0.05       # ... only when the three ranges lie within this of each other
    support_m: float = 0.015            # a point counts where ``support_points`` points of other revolutions lie
    support_points: int = 5             # in front of it along its beam, this near its line; 0 = every point counts
    stale_revolutions: int = 100        # a held point no revolution has seen for this many scans (10 s) ...
    stale_margin_m: float = 0.03        # ... counts this much bigger (see "Stale points"); 0 = never

    def __post_init__(self) -> None:
        if self.memory_revolutions < 0:
            raise ValueError("memory_revolutions must be >= 0 (0 = no points: the footprint test uses the grid)")
        positive("keep_radius_m", self.keep_radius_m)
        if self.median_beams not in (1, 3):
            raise ValueError("median_beams must be 1 or 3")
        if self.median_window_m < 0 or not 0 <= self.support_m <= 0.05 or self.support_points < 0:
            raise ValueError("median_window_m must be >= 0, support_m in [0, 0.05] (a cell), support_points >= 0")
        if self.stale_revolutions < 1 or not 0 <= self.stale_margin_m <= 0.05:
            raise ValueError("stale_revolutions must be >= 1 and stale_margin_m in [0, 0.05] (a cell)")


@dataclass(frozen=True)
class BlindRegion:
    """Where the lidar returns nothing, in ``base_link`` (the robot centre on the floor): a box (the self filter,
    the body plus a margin) and a disk (the minimum range, about the origin); and the body itself (half extents
    about the origin), where nothing but the robot can be."""
    box_x_m: tuple[float, float] | None = None      # None: no box (a planar scan's own sensor has none)
    box_y_m: tuple[float, float] | None = None
    min_range_m: float = 0.0
    body_half_length_m: float = 0.0
    body_half_width_m: float = 0.0

    def contains(self, qx: np.ndarray, qy: np.ndarray, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
        """Which odom points (qx, qy) lie inside the region of a robot at (x, y, yaw)."""
        u, v = _body_frame(qx, qy, x_m, y_m, yaw_rad)
        out = u * u + v * v < self.min_range_m * self.min_range_m
        if self.box_x_m is not None and self.box_y_m is not None:
            out |= ((u >= self.box_x_m[0]) & (u <= self.box_x_m[1]) & (v >= self.box_y_m[0])
                    & (v <= self.box_y_m[1]))
        return out

    def in_body(self, qx: np.ndarray, qy: np.ndarray, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
        u, v = _body_frame(qx, qy, x_m, y_m, yaw_rad)
        return (np.abs(u) < self.body_half_length_m) & (np.abs(v) < self.body_half_width_m)


def _in_unknown_bins(qx: np.ndarray, qy: np.ndarray, pose: np.ndarray, angles_rad: np.ndarray,
                     unknown: np.ndarray) -> np.ndarray:
    """Which points' bearings from ``pose`` (x, y, yaw) fall in (nearest to) an unknown bin of the scan."""
    u, v = _body_frame(qx, qy, *pose)
    bearing = np.arctan2(v, u)
    n = angles_rad.shape[0]
    width = 2.0 * math.pi / n
    regular = n > 1 and abs(angles_rad[0] + math.pi - 0.5 * width) < 1e-9 \
        and abs(angles_rad[-1] - math.pi + 0.5 * width) < 1e-9
    if regular:                                          # the projection's bins: the index is arithmetic
        return unknown[np.floor((bearing + math.pi) / width).astype(np.int64) % n]
    j = np.searchsorted(angles_rad, bearing) % n
    i = (j - 1) % n
    di = np.abs(np.remainder(bearing - angles_rad[i] + np.pi, 2 * np.pi) - np.pi)
    dj = np.abs(np.remainder(bearing - angles_rad[j] + np.pi, 2 * np.pi) - np.pi)
    return unknown[np.where(di <= dj, i, j)]


def _body_frame(qx: np.ndarray, qy: np.ndarray, x_m: float, y_m: float, yaw_rad: float):
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    dx, dy = qx - x_m, qy - y_m
    return c * dx + s * dy, -s * dx + c * dy


@dataclass(frozen=True)
class HitPoints:
    """Points of the kept revolutions, oldest first: (N, 2) float64 measured and marked positions in ``odom``,
    (N,) int64 revolution sequence numbers, (N,) bool ``last_look``: no later revolution could see the point's
    position (the newest revolution's points, and older ones that stayed in the blind region since)."""
    xy_m: np.ndarray
    mark_xy_m: np.ndarray
    rev: np.ndarray
    last_look: np.ndarray | None = None      # None: as the newest revolution only (every rev's newest is)
    support_m: float = 0.0                   # HitMemoryConfig.support_m / support_points (the window's outlier test)
    support_points: int = 0
    stale_before_rev: int = -1               # last looks of revolutions older than this are stale ...
    stale_margin_m: float = 0.0              # ... and count this much bigger (HitMemoryConfig.stale_*)

    def __post_init__(self) -> None:
        if self.last_look is None:
            newest = self.rev.max() if self.rev.shape[0] else 0
            object.__setattr__(self, "last_look", self.rev == newest)

    @classmethod
    def empty(cls) -> "HitPoints":
        return cls(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0, bool))

    def __len__(self) -> int:
        return int(self.rev.shape[0])

    @property
    def stale(self) -> np.ndarray:
        """(N,) bool: the last looks older than ``stale_before_rev`` (see "Stale points")."""
        return self.last_look & (self.rev < self.stale_before_rev)


def median_ranges(ranges_m: np.ndarray, hit: np.ndarray, window_m: float) -> np.ndarray:
    """Median of three along the scan (circular) where a hit and both neighbours are hits within ``window_m``."""
    r = np.asarray(ranges_m, dtype=np.float64)
    if r.shape[0] < 3:
        return r.copy()
    prev, nxt = np.roll(r, 1), np.roll(r, -1)
    lo, hi = np.minimum(prev, nxt), np.maximum(prev, nxt)
    median = np.maximum(lo, np.minimum(hi, r))             # the median of three, without sorting
    spread = np.maximum(hi, r) - np.minimum(lo, r)
    ok = hit & np.roll(hit, 1) & np.roll(hit, -1) & (spread <= window_m)
    return np.where(ok, median, r)


class HitMemory:
    """The ring of the last revolutions' points, and the older points still blind. ``add`` takes one scan's hits
    (beam origins, headings, ranges, in odom) with the robot's poses over the scan and the scan's blind region;
    ``points(x, y)`` is what a snapshot carries."""

    def __init__(self, config: HitMemoryConfig = HitMemoryConfig(), hit_offset_m: float = 0.0) -> None:
        self.config = config
        self.hit_offset_m = float(hit_offset_m)
        self._seq = 0
        # The kept points stacked once per add (oldest first), so a snapshot's lookup is one distance test.
        self._xy, self._mark, self._rev = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64)
        self._last = np.zeros(0, bool)

    def add(self, ox: np.ndarray, oy: np.ndarray, heading: np.ndarray, ranges_m: np.ndarray,
            hit: np.ndarray, poses: np.ndarray | None = None, blind: BlindRegion | None = None,
            unknown: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """One scan, its beams in scan (azimuth) order: origins, headings (odom), measured ranges, hit flags.
        ``poses`` (K, 3): the robot's (x, y, yaw) in odom over the scan (its first and last beams', say) and
        ``blind`` its sensor's blind region: a kept point inside the region at any of them was not seen by this
        scan. Without them, this scan could see every kept point (the ring alone). ``unknown``: the scan's bin
        angles (base_link, ascending) and which bins measured nothing (blocked or cut, mapping/projection.py): a
        kept point whose bearing from the last pose falls in such a bin was not seen either (the tip of a wall
        corner at the self box's edge: its bins are cut, and its points must outlive the ring)."""
        if self.config.memory_revolutions == 0:
            return
        r = median_ranges(ranges_m, hit, self.config.median_window_m) if self.config.median_beams == 3 else ranges_m
        # only returns within keep_radius_m of where they were seen from: a far one is no footprint matter
        h = np.asarray(hit, dtype=bool) & (np.asarray(r, dtype=np.float64) <= self.config.keep_radius_m)
        c, s = np.cos(heading[h]), np.sin(heading[h])
        rr = np.asarray(r, dtype=np.float64)[h]
        xy = np.column_stack((ox[h] + rr * c, oy[h] + rr * s))
        mark = np.column_stack((ox[h] + (rr + self.hit_offset_m) * c, oy[h] + (rr + self.hit_offset_m) * s))
        last = self._last
        expired = self._rev <= self._seq - self.config.memory_revolutions    # out of the ring after this add
        if len(last):
            if poses is None or blind is None or len(poses) == 0:
                last = np.zeros(len(last), bool)                     # this scan saw every kept position
            else:
                qx, qy = self._xy[:, 0], self._xy[:, 1]
                poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
                unseen = np.zeros(len(last), bool)
                for x, y, yaw in poses:
                    unseen |= blind.contains(qx, qy, x, y, yaw)
                if unknown is not None and np.any(unknown[1]):
                    ask = np.flatnonzero(last & ~unseen)     # only a last look can stay one
                    if ask.size:
                        unseen[ask] = _in_unknown_bins(qx[ask], qy[ask], poses[-1], *unknown)
                last = last & unseen
                # a blind point inside the body is no obstacle (the robot stands there): not held beyond the ring
                held = expired & last
                if held.any():
                    last = last & ~(held & blind.in_body(qx, qy, *poses[-1]))
                    # nor one farther than keep_radius_m (no footprint matter; a fixed unknown sector, say behind
                    # a mast, would otherwise hold what passes into it for as long as the robot drives straight)
                    h = np.flatnonzero(held & last)          # only the held are asked (the ring is most)
                    far = (qx[h] - poses[-1][0]) ** 2 + (qy[h] - poses[-1][1]) ** 2 > self.config.keep_radius_m ** 2
                    last[h[far]] = False
        keep = ~expired | last
        self._xy = np.concatenate((self._xy[keep], xy))
        self._mark = np.concatenate((self._mark[keep], mark))
        self._rev = np.concatenate((self._rev[keep], np.full(len(xy), self._seq, np.int64)))
        self._last = np.concatenate((last[keep], np.ones(len(xy), bool)))
        self._seq += 1

    @property
    def held(self) -> int:
        """How many points outlive the ring because their positions stayed blind."""
        return int(np.count_nonzero(self._rev <= self._seq - 1 - self.config.memory_revolutions))

    def points(self, x_m: float, y_m: float) -> HitPoints:
        """The kept points (each within ``keep_radius_m`` of where it was seen from; the controller's window
        crops them). No copy: the stacks are replaced, never written, so a snapshot's arrays stay as they were."""
        if self._seq == 0:
            return HitPoints.empty()
        return HitPoints(self._xy, self._mark, self._rev, self._last, self.config.support_m,
                         self.config.support_points, self._seq - 1 - self.config.stale_revolutions,
                         self.config.stale_margin_m)
