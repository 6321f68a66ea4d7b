"""Settings of the map stage (TOML table ``[mapping]``), with documented defaults.

Probabilities are the inverse sensor model of the log-odds grid (Moravec/Elfes, as in paper §3.1). The defaults
are OctoMap's (hit 0.7, miss 0.4, clamp 0.12..0.97): one hit makes a cell occupied, one miss makes it free, a cell
seen as both is unknown until more evidence arrives, and saturation (4 hits / 5 misses) keeps the grid responsive
to change. Ranges are the paper's LiDAR model: min 0.3 m, effective 4 m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from ..config import positive
from .hits import HitMemoryConfig


def logit(p: float) -> float:
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class ProjectionConfig:
    """3-D -> 2-D: which returns of a revolution (points in ``base_link``, z = 0 on the floor) make the scan."""
    z_min_m: float = 0.10          # above the floor: floor returns (and floor noise) are dropped
    z_max_m: float = 1.00          # below this: the robot (~0.5 m with the lidar) fits under anything higher
    bin_width_deg: float = 0.5     # azimuth bin; 0.5 deg = 3.5 cm between beams at 4 m, finer than a 5 cm cell
    min_range_m: float = 0.30      # horizontal range; closer returns are unreliable (paper: min 0.3 m)
    max_range_m: float = 4.00      # effective range: nothing nearer -> the bin is a "no return" (full mapping)
    surface_window_m: float = 0.08  # a bin's range is the mean of its returns within this of the nearest one (the
                                    # nearest surface, denoised: ~5 sigma of the VLP-16's noise); 0 = the nearest
    cut_window_m: float = 0.03     # a bin whose nearest return lies less than this beyond the self box or the
                                   # minimum range is unknown: the lidar's self filter may have dropped the near
                                   # half of that surface's noise (2 sigma of the VLP-16's); 0 = off
    no_return_needs_floor: bool = True  # a bin without returns is "no return" only where the floor answered in
                                        # it (else something inside the self box blocked it: unknown)
    # The robot's own body in base_link (Scout-Mini 0.612 x 0.580 m plus a margin for cables and mounts). Returns
    # inside it are dropped; a bin whose in-band returns all hit the body is occluded (NaN), never "no return".
    self_x_m: tuple[float, float] = (-0.36, 0.36)
    self_y_m: tuple[float, float] = (-0.34, 0.34)
    self_z_max_m: float = 0.70

    def __post_init__(self) -> None:
        positive("bin_width_deg", self.bin_width_deg)
        positive("max_range_m", self.max_range_m)
        if not 0.0 <= self.min_range_m < self.max_range_m:
            raise ValueError("need 0 <= min_range_m < max_range_m")
        if not self.z_min_m < self.z_max_m:
            raise ValueError("need z_min_m < z_max_m")
        if self.surface_window_m < 0 or self.cut_window_m < 0:
            raise ValueError("surface_window_m and cut_window_m must be >= 0")
        if abs(360.0 / self.bin_width_deg - round(360.0 / self.bin_width_deg)) > 1e-9:
            raise ValueError("bin_width_deg must divide 360")

    @property
    def n_bins(self) -> int:
        return int(round(360.0 / self.bin_width_deg))


@dataclass(frozen=True)
class BoundaryConfig:
    """Optional exploration boundary in ``odom``: a polygon (>= 3 vertices) or a radius about the start (odom
    origin). Only with a boundary can an explorer terminate on coverage."""
    polygon_xy_m: tuple[tuple[float, float], ...] = ()
    radius_m: float = 0.0          # 0 = no radius boundary

    def __post_init__(self) -> None:
        if self.polygon_xy_m and len(self.polygon_xy_m) < 3:
            raise ValueError("polygon_xy_m needs at least 3 vertices")
        if self.polygon_xy_m and self.radius_m > 0:
            raise ValueError("set polygon_xy_m or radius_m, not both")
        if self.radius_m < 0:
            raise ValueError("radius_m must be >= 0")

    @property
    def enabled(self) -> bool:
        return bool(self.polygon_xy_m) or self.radius_m > 0


@dataclass(frozen=True)
class MappingConfig:
    """The map stage. Two settings place walls where they are rather than where noise and the grid put them:

    ``hit_offset_m`` (0.03, about 2 sigma of the range noise: the VLP-16's +-3 cm typical accuracy read as 2 sigma,
    the simulator's default): a return marks the cell this far beyond the measured point, along the beam, and the
    beam clears the cells before that. Every cell a scan's beam ends in is a hit for that scan (hit wins over the
    misses of other beams, OctoMap's rule), so with noise about half the returns of a wall whose face lies on a cell
    edge fell in the free cell in front of it, which then read occupied on nearly every scan: walls one cell thick
    too many on each side, doors and corridors 10 cm narrower than they are (a 0.65 m corridor closed, 0.70 m doors
    shut). Past the measured point by 2 sigma, a return falls short of the face about 2 % of the time; one that
    falls past the wall's first cell leaves it to the other beams of the scan. Measured on 16 dev maps (scan2d):
    maps explored to 95 % went from 9 to 11 of 16 for ``frontier`` and 8 to 11 for ``nearest``, false-free cells
    at most 0.4 % (the benchmark allows 3 %), no collision. 0 = the return's own cell.

    ``lethal_from``: inflation compares the distance between cell centres with inscribed radius + margin
    (costmap_2d's convention, ``"centre"``). ``"far_side"`` adds half a cell first, so a cell is lethal only when
    even its side away from the obstacle is within reach ("the centre anywhere in this cell collides"). In an
    aligned map whose walls lie on cell edges the centre convention already measures to half a cell behind the
    face; on the robot's odom grid, rotated against the walls, it does not, and doors 0.70 m wide stay closed
    that the ground truth calls passable. ``far_side`` opens them for the planner, but the controller, which checks
    the exact rectangle against whole occupied cells, then stalls at them (he_98740: 22 failed goals, no coverage
    gained), so the default stays ``"centre"`` until its footprint test is finer than a cell."""
    resolution_m: float = 0.05
    mode: Literal["full", "semi"] = "full"   # full: no-return beams clear to max range; semi: they are ignored
    # full mode: a no-return beam stops at the first cell already OCCUPIED (it cannot have passed through it), so
    # dropouts never clear space behind known walls; False = the paper's literal rule (clear to max range)
    no_return_stops_at_occupied: bool = True
    p_hit: float = 0.70
    p_miss: float = 0.40
    p_clamp_min: float = 0.12
    p_clamp_max: float = 0.97
    p_occupied: float = 0.65       # tri-state: p >= this is OCCUPIED (map_server's occupied_thresh)
    p_free: float = 0.45           # tri-state: p <= this is FREE (one miss, p = 0.4, is enough)
    initial_size_m: float = 20.0   # the grid starts as a square this wide centred on the odom origin ...
    grow_margin_m: float = 6.0     # ... and grows in steps of at least this much whenever a scan nears its edge
    inflation_margin_m: float = 0.02      # lethal = inscribed radius (0.29) + this
    lethal_from: Literal["centre", "far_side"] = "centre"   # where a cell's distance to an obstacle cell's centre
                                          # is measured from (see above)
    unknown_is_lethal: bool = False       # planners decide unknown themselves from tri/cost; True marks it lethal
    reach_seed_radius_m: float = 0.35     # if the robot's cell is not passable, seed reach from the nearest one
    reach_coarsen: int = 2                # reachability on 2x2 blocks (0.1 m): 4x faster, +-0.1 m; 1 = exact
                                          # distances (connectivity is exact either way; only 1 or 2)
    hit_offset_m: float = 0.03            # a return marks the cell this far beyond it along the beam (see above)
    max_pose_extrapolation_s: float = 0.15   # scans newer than the last odometry pose by more than this: skipped
    projection: ProjectionConfig = field(default_factory=ProjectionConfig)
    boundary: BoundaryConfig = field(default_factory=BoundaryConfig)
    hits: HitMemoryConfig = field(default_factory=HitMemoryConfig)   # the points the footprint test uses

    def __post_init__(self) -> None:
        for name in ("resolution_m", "initial_size_m", "grow_margin_m"):
            positive(name, getattr(self, name))
        # a grid must fit in memory and its cells must resolve the robot: 1 mm .. 1 m cells, at most 100k cells a
        # side (a finite but absurd value would otherwise reach the numba kernels)
        if not 0.001 <= self.resolution_m <= 1.0:
            raise ValueError(f"resolution_m must be in [0.001, 1.0] m (got {self.resolution_m})")
        for name in ("initial_size_m", "grow_margin_m"):
            if getattr(self, name) / self.resolution_m > 100_000:
                raise ValueError(f"{name} is more than 100,000 cells ({getattr(self, name)} m at {self.resolution_m} m)")
        if self.reach_coarsen not in (1, 2):
            raise ValueError("reach_coarsen must be 1 or 2")
        if self.inflation_margin_m < 0:
            raise ValueError("inflation_margin_m must be >= 0")
        if self.lethal_from not in ("centre", "far_side"):
            raise ValueError("lethal_from must be 'centre' or 'far_side'")
        if not 0.0 <= self.hit_offset_m <= self.resolution_m:
            raise ValueError("hit_offset_m must be in [0, resolution_m]")
        probs = (self.p_clamp_min, self.p_miss, self.p_free, self.p_occupied, self.p_hit, self.p_clamp_max)
        if not all(0.0 < p < 1.0 for p in probs):
            raise ValueError("probabilities must lie in (0, 1)")
        if not (self.p_clamp_min < self.p_miss < 0.5 < self.p_hit < self.p_clamp_max):
            raise ValueError("need p_clamp_min < p_miss < 0.5 < p_hit < p_clamp_max")
        if not (self.p_clamp_min < self.p_free < 0.5 < self.p_occupied < self.p_clamp_max):
            raise ValueError("need p_clamp_min < p_free < 0.5 < p_occupied < p_clamp_max")

    @property
    def lethal_slack_m(self) -> float:
        """What inflation adds to centre-to-centre distances (``lethal_from``)."""
        return 0.5 * self.resolution_m if self.lethal_from == "far_side" else 0.0

    # Log-odds forms used by the kernels (l = log(p / (1 - p)); prior p = 0.5 is l = 0).
    @property
    def l_hit(self) -> float:
        return logit(self.p_hit)

    @property
    def l_miss(self) -> float:
        return logit(self.p_miss)

    @property
    def l_min(self) -> float:
        return logit(self.p_clamp_min)

    @property
    def l_max(self) -> float:
        return logit(self.p_clamp_max)

    @property
    def l_occupied(self) -> float:
        return logit(self.p_occupied)

    @property
    def l_free(self) -> float:
        return logit(self.p_free)
