"""The last check before a velocity reaches the wire: finite, clamped to the robot's limits, acceleration-limited."""
from __future__ import annotations

import math

from runtime.robot import RobotGeometry


def _ramp(current: float, target: float, dt_s: float, accel: float, decel: float) -> float:
    """Move ``current`` toward ``target``: ``accel`` when speeding up away from zero, ``decel`` toward zero
    (a sign change stops at zero first: the next step speeds up the other way)."""
    if target == current:
        return target
    speeding_up = current * target >= 0 and abs(target) > abs(current)
    if speeding_up:
        step = accel * dt_s
        return current + max(-step, min(step, target - current))
    step = decel * dt_s
    toward = 0.0 if current * target < 0 else target
    return current + max(-step, min(step, toward - current))


class CommandGate:
    def __init__(self, geometry: RobotGeometry) -> None:
        self.geometry = geometry
        self.v_mps = 0.0             # what was last let through
        self.omega_radps = 0.0

    def clamp(self, v_mps: float, omega_radps: float) -> tuple[float, float, bool]:
        """Clamp to the exploration limits (never beyond the hardware's). Raises ValueError on a non-finite value."""
        if not (math.isfinite(v_mps) and math.isfinite(omega_radps)):
            raise ValueError(f"non-finite velocity command ({v_mps}, {omega_radps})")
        g = self.geometry
        v_max = min(g.max_v_mps, g.hardware_max_v_mps)
        v_min = -min(g.max_reverse_mps, g.hardware_max_v_mps)
        v = min(v_max, max(v_min, v_mps))
        w = min(g.max_omega_radps, max(-g.max_omega_radps, omega_radps))
        return v, w, (v != v_mps or w != omega_radps)

    def limit(self, v_mps: float, omega_radps: float, dt_s: float) -> tuple[float, float]:
        """The next command toward an already clamped target, at most ``dt_s`` of acceleration away."""
        g = self.geometry
        self.v_mps = _ramp(self.v_mps, v_mps, dt_s, g.max_accel_mps2, g.max_decel_mps2)
        self.omega_radps = _ramp(self.omega_radps, omega_radps, dt_s, g.max_alpha_radps2, g.max_alpha_radps2)
        return self.v_mps, self.omega_radps

    def hard_stop(self) -> None:
        """An explicit stop: zero now, no deceleration limit."""
        self.v_mps = 0.0
        self.omega_radps = 0.0
