"""Settings of the simulated world and sensors (the ``[sim]`` tables of configs/sim.toml), with documented
defaults. Build them from TOML with ``runtime.config.from_dict(SimSensorConfig, table)``.

The range model (``RangeModel``: min/max range, noise, dropouts) and the mount pose are shared by both sensor
modes, so ``packets`` and ``scan2d`` see the same world from the same place through the same noise.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from drivers.vlp16.config import MountConfig   # one mount pose for the robot's lidar and the simulated one

from .raycast import RangeModel

__all__ = ["MountConfig", "RangeModel", "Scan2dConfig", "SimSensorConfig", "Vlp16SimConfig", "WorldConfig"]


SIM_EPOCH_S = 1_765_600_000.0     # sim time 0 as a Unix time, for recordings (2025-12-13T04:26:40Z)

@dataclass(frozen=True)
class WorldConfig:
    """Walls are prisms of this height on a flat floor; the paper's simulated walls are 2 m. A move into a wall is
    refused and the base stops; ``contact_odometry`` says whether its odometers count the refused wheel turns
    ("count": the wheels spin on the floor, as a skid steer's may, and the odometry drifts; "hold": they stall
    with the body; see drivers/sim/scout_base.py)."""
    wall_height_m: float = 2.0
    contact_odometry: Literal["count", "hold"] = "count"

    def __post_init__(self) -> None:
        if not self.wall_height_m > 0:
            raise ValueError(f"wall_height_m must be > 0 (got {self.wall_height_m})")
        if self.contact_odometry not in ("count", "hold"):
            raise ValueError(f"contact_odometry must be 'count' or 'hold' (got {self.contact_odometry!r})")


@dataclass(frozen=True)
class Vlp16SimConfig:
    """The simulated VLP-16 (``--sensor packets``).

    - ``return_mode``: "strongest" (0x37, ~754 packets/s) or "dual" (0x39, ~1508 packets/s; blocks 2k hold the
      last return, 2k+1 the strongest, identical when only one surface answered).
    - ``rpm``: spin rate (the packet rate does not depend on it, as on the real sensor). 600 rpm = 10 Hz.
    - ``start_azimuth_deg``: azimuth at the first firing.
    - ``wall_reflectivity`` / ``floor_reflectivity``: the calibrated reflectivity byte of each surface.
    - ``beam_divergence_rad``, ``dual_min_separation_m``: dual mode only. A second ray is cast at the beam's edge
      (3 mrad for the VLP-16); when it meets a surface farther than the first by at least the separation (a beam
      straddling a wall corner), the packet carries two returns, as a real sensor does at depth edges.
    """
    return_mode: Literal["strongest", "dual"] = "strongest"
    rpm: float = 600.0
    start_azimuth_deg: float = 0.0
    wall_reflectivity: int = 60
    floor_reflectivity: int = 20
    beam_divergence_rad: float = 0.003
    dual_min_separation_m: float = 0.3

    def __post_init__(self) -> None:
        if not 300.0 <= self.rpm <= 1200.0:
            raise ValueError(f"rpm must be within the VLP-16's 300..1200 (got {self.rpm})")
        for name in ("wall_reflectivity", "floor_reflectivity"):
            if not 0 <= getattr(self, name) <= 255:
                raise ValueError(f"{name} must be a byte (got {getattr(self, name)})")
        if self.beam_divergence_rad < 0 or self.dual_min_separation_m < 0:
            raise ValueError("beam_divergence_rad and dual_min_separation_m must be >= 0")


@dataclass(frozen=True)
class Scan2dConfig:
    """The faster ``--sensor scan2d`` mode: a planar scan at the mount height, swept like the lidar (one beam per
    bin, clockwise from ``start_azimuth_deg``, one revolution per 1/rate_hz), yielding ``PlanarScan`` directly.
    ``n_beams`` = 720 gives 0.5° bins. The beam plane is level at the mount's height (roll and pitch are ignored:
    a planar scan has no elevation); walls are taller than the mount, so every wall within range answers."""
    n_beams: int = 720
    rate_hz: float = 10.0
    start_azimuth_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.n_beams < 4:
            raise ValueError(f"n_beams must be >= 4 (got {self.n_beams})")
        if not 0 < self.rate_hz <= 100:
            raise ValueError(f"rate_hz must be in (0, 100] (got {self.rate_hz})")


@dataclass(frozen=True)
class SimSensorConfig:
    """Which sensor the simulator runs, and the settings of each.

    ``range``: effective range and noise of both modes; beyond ``max_range_m`` (or below ``min_range_m``, or
    dropped) the sensor reports nothing (VLP-16 distance 0; scan2d ``no_return``). The paper's 0.3-4 m by default;
    up to 100 m is meaningful for a VLP-16 (130 m is the packet field's ceiling)."""
    sensor: Literal["packets", "scan2d"] = "packets"
    range: RangeModel = field(default_factory=RangeModel)
    mount: MountConfig = field(default_factory=MountConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    vlp16: Vlp16SimConfig = field(default_factory=Vlp16SimConfig)
    scan2d: Scan2dConfig = field(default_factory=Scan2dConfig)

    def __post_init__(self) -> None:
        if not self.range.max_range_m <= 130.0:      # 65535 * 2 mm is the distance field's ceiling
            raise ValueError(f"range.max_range_m must be <= 130 m (got {self.range.max_range_m})")
        if not self.mount.z_m > 0:
            raise ValueError(f"mount.z_m must be > 0: the sensor stands above the floor (got {self.mount.z_m})")
        if not self.mount.z_m < self.world.wall_height_m:
            raise ValueError(f"mount.z_m ({self.mount.z_m}) must be below world.wall_height_m "
                             f"({self.world.wall_height_m}): beams from above the walls are not modelled")
