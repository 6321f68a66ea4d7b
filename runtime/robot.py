"""The robot's body and limits, shared by inflation, planning, DWA, the command gate and the simulator."""
from __future__ import annotations

import math
from dataclasses import dataclass

from .config import positive


@dataclass(frozen=True)
class RobotGeometry:
    """Scout-Mini: 612 x 580 mm footprint centred on base_link (inscribed radius 0.29 m, circumscribed 0.42 m).
    Exploration limits are the paper's (1.0 m/s, 1.5 rad/s); the hardware allows 3 m/s."""
    length_m: float = 0.612            # along x
    width_m: float = 0.580             # along y
    max_v_mps: float = 1.0             # exploration limit, forward
    max_reverse_mps: float = 0.3       # reversing is allowed, slowly (no rear sensing beyond the lidar)
    max_omega_radps: float = 1.5
    max_accel_mps2: float = 1.0
    max_decel_mps2: float = 2.0
    max_alpha_radps2: float = 3.0
    hardware_max_v_mps: float = 3.0    # the base's own limit; nothing may command more
    passable_width_m: float = 0.66     # the openings the robot is built for: every opening at least this wide (the
                                       # widest disc that passes, to the walls' faces) is open to the planner,
                                       # reachability, the goal adapter and the benchmark's observable fraction
                                       # (4 cm a side; narrower ones may be refused by the footprint test)

    def __post_init__(self) -> None:
        for name in ("length_m", "width_m", "max_v_mps", "max_omega_radps", "max_accel_mps2", "max_decel_mps2",
                     "max_alpha_radps2", "hardware_max_v_mps"):
            positive(name, getattr(self, name))
        if self.passable_width_m < 0:
            raise ValueError(f"passable_width_m must be >= 0 (got {self.passable_width_m}; 0 = inscribed + margin)")
        if self.max_v_mps > self.hardware_max_v_mps:
            raise ValueError("max_v_mps exceeds hardware_max_v_mps")

    @property
    def inscribed_radius_m(self) -> float:
        return 0.5 * min(self.length_m, self.width_m)

    @property
    def circumscribed_radius_m(self) -> float:
        return 0.5 * math.hypot(self.length_m, self.width_m)
