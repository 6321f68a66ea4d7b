"""The ``scan2d`` sensor mode: a planar scan swept like the lidar, yielding ``runtime.messages.PlanarScan``
directly. It replaces only the VLP-16 bytes and the runtime's 3-D -> 2-D projection; the range model (noise,
effective range, dropouts) and the mount pose are the lidar's.

The beam plane is level at the mount height; walls are taller than the mount, so every wall within range answers
and the floor never does. One beam per azimuth bin (bin centres -pi + (i + 0.5) * 2pi/n in ``base_link``), swept
clockwise as the VLP-16 turns, starting at the configured azimuth, one revolution per ``1 / rate_hz``; each beam is
cast from the sensor pose at its own firing time. A sensor mounted off the robot's centre casts from its mount
point; its hits are then re-binned by their direction from ``base_link``'s origin, nearest per bin, as the
projection does with 3-D points.

``no_return`` follows the lidar: a beam that reports nothing (nothing within the max range, a reading below the
min range, a dropout) is "no return", as a VLP-16 azimuth bin without a return is after projection. Because one
beam is one bin here, a dropout blanks its whole bin; the lidar's bins hold several beams.
"""
from __future__ import annotations

import math

import numpy as np

from runtime.messages import PlanarScan

from .raycast import Raycaster
from .sim_config import SimSensorConfig
from .vlp16 import PoseSource, pose_source


class SimScan2d:
    """Generates the scan stream of one planar sensor from sim time ``t0_s`` on."""

    def __init__(self, caster: Raycaster, config: SimSensorConfig, rng: np.random.Generator,
                 t0_s: float = 0.0) -> None:
        self.caster, self.config, self.rng = caster, config, rng
        self.cfg = config.scan2d
        self.range_model = config.range
        self.t0_s = float(t0_s)
        self.period_s = 1.0 / self.cfg.rate_hz
        n = self.cfg.n_beams
        self.bin_width_rad = 2.0 * math.pi / n
        self.angles_rad = -math.pi + (np.arange(n) + 0.5) * self.bin_width_rad
        mount = config.mount
        # The sweep passes each bin's direction at this fraction of the revolution (clockwise from the start).
        start = math.radians(mount.yaw_deg - self.cfg.start_azimuth_deg)
        self._sweep_fraction = ((start - self.angles_rad) % (2.0 * math.pi)) / (2.0 * math.pi)
        self._offset = (mount.x_m, mount.y_m)
        self._centred = mount.x_m == 0.0 and mount.y_m == 0.0
        self._reach_m = self.range_model.max_range_m + 6.0 * self.range_model.noise_std_m
        self.next_revolution = 0

    @classmethod
    def from_world(cls, world, config: SimSensorConfig, rng: np.random.Generator, **kwargs) -> "SimScan2d":
        return cls(world.caster, config, rng, **kwargs)

    def scans_until(self, t_end_s: float, pose_at: PoseSource) -> list[PlanarScan]:
        """Every revolution not yet emitted that ended at or before ``t_end_s``."""
        done = math.floor((t_end_s - self.t0_s) / self.period_s + 1e-9)
        return [self.scan(pose_at) for _ in range(max(0, done - self.next_revolution))]

    def scan(self, pose_at: PoseSource) -> PlanarScan:
        """The next revolution of the stream."""
        t_start = self.t0_s + self.next_revolution * self.period_s
        self.next_revolution += 1
        t_beam = t_start + self._sweep_fraction * self.period_s
        pose = np.asarray(pose_source(pose_at)(t_beam), dtype=np.float64)
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        mx, my = self._offset
        ox = pose[:, 0] + c * mx - s * my
        oy = pose[:, 1] + s * mx + c * my
        true_m = self.caster.distances(ox, oy, pose[:, 2] + self.angles_rad, self._reach_m)
        reading = self.range_model.measure(true_m, self.rng)
        if self._centred:
            ranges, no_return = reading.ranges_m, reading.no_return
        else:
            ranges, no_return = self._rebin(reading.ranges_m, reading.no_return)
        return PlanarScan(stamp_s=t_start + self.period_s, angles_rad=self.angles_rad.copy(), ranges_m=ranges,
                          no_return=no_return, max_range_m=self.range_model.max_range_m, t_s=t_beam)

    def _rebin(self, ranges_m: np.ndarray, silent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hits and silent beams of an off-centre sensor, binned by direction from ``base_link``'s origin."""
        mx, my = self._offset
        n = self.angles_rad.size
        reach = np.where(silent, self.range_model.max_range_m, ranges_m)
        px = mx + reach * np.cos(self.angles_rad)
        py = my + reach * np.sin(self.angles_rad)
        idx = np.floor((np.arctan2(py, px) + math.pi) / self.bin_width_rad).astype(np.int64) % n
        ranges = np.full(n, np.inf)
        np.minimum.at(ranges, idx[~silent], np.hypot(px, py)[~silent])
        hit = np.isfinite(ranges)
        no_return = np.zeros(n, dtype=bool)
        no_return[idx[silent]] = True
        no_return &= ~hit
        return np.where(hit, ranges, np.nan), no_return
