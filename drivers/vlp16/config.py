"""The ``[lidar]`` configuration table, with ``[lidar.mount]``, ``[lidar.self_filter]``, ``[lidar.clock]`` and
``[lidar.revolution]``. Every value has a documented default; ``runtime.config.from_dict`` validates a TOML table
into it (an unknown key or a wrong type is a one-line error naming the key)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from runtime.frames import Transform3D

from .lidar_clock import LidarClockConfig
from .revolution import RevolutionConfig


@dataclass(frozen=True)
class MountConfig:
    """Pose of the sensor (its optical origin, 37.7 mm above its base) in ``base_link``. Scout-Mini default: on
    the top plate, centred, 0.4 m above the floor, cable to the rear (no rotation)."""
    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.4
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0

    def transform(self) -> Transform3D:
        return Transform3D(self.x_m, self.y_m, self.z_m, math.radians(self.roll_deg),
                           math.radians(self.pitch_deg), math.radians(self.yaw_deg))


@dataclass(frozen=True)
class SelfFilterConfig:
    """A box in ``base_link`` whose returns are the robot itself (body, mast, sensor bracket) and are removed.
    Default: the Scout-Mini's 0.612 x 0.580 m footprint plus ~5 cm each side, from below the floor up to just
    above the sensor."""
    enabled: bool = True
    x_min_m: float = -0.36
    x_max_m: float = 0.36
    y_min_m: float = -0.34
    y_max_m: float = 0.34
    z_min_m: float = -0.2
    z_max_m: float = 0.5

    def __post_init__(self) -> None:
        for axis in "xyz":
            lo, hi = getattr(self, f"{axis}_min_m"), getattr(self, f"{axis}_max_m")
            if not lo < hi:
                raise ValueError(f"{axis}_min_m must be < {axis}_max_m (got {lo}, {hi})")


@dataclass(frozen=True)
class Vlp16Config:
    """The VLP-16 driver. ``bind_address`` defaults to loopback (safe for tests and the simulator); on the robot
    set it to "0.0.0.0" (the sensor broadcasts to 255.255.255.255, which a socket bound to one interface address
    does not receive)."""
    model: Literal["vlp16"] = "vlp16"        # decides the geometry; a disagreeing product byte is only reported
    bind_address: str = "127.0.0.1"
    data_port: int = 2368
    position_port: int = 8308
    rcvbuf_bytes: int = 8 << 20              # ~5.5 s of data packets; the kernel caps it at net.core.rmem_max
    min_range_m: float = 0.1                 # returns closer than this are dropped (velodyne_decoder's default)
    max_range_m: float = 200.0
    decoder: Literal["numba", "numpy"] = "numba"   # same output; numba is ~10x faster at one revolution a batch
    mount: MountConfig = field(default_factory=MountConfig)
    self_filter: SelfFilterConfig = field(default_factory=SelfFilterConfig)
    clock: LidarClockConfig = field(default_factory=LidarClockConfig)
    revolution: RevolutionConfig = field(default_factory=RevolutionConfig)

    def __post_init__(self) -> None:
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError(f"need 0 <= min_range_m < max_range_m (got {self.min_range_m}, {self.max_range_m})")
        for name in ("data_port", "position_port"):
            if not 0 <= getattr(self, name) <= 65535:
                raise ValueError(f"{name} must be 0..65535")
        if self.rcvbuf_bytes <= 0:
            raise ValueError("rcvbuf_bytes must be > 0")
