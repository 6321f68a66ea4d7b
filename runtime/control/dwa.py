"""The trajectory generator: the dynamic window and constant-velocity rollouts, vectorised in numpy.

Window: the (v, omega) reachable from the measured velocity within one control period under the RobotGeometry
accel/decel limits, intersected with the exploration limits (max_v, max_reverse, max_omega). Rollouts: for each
sampled pair, poses along the arc at T times up to the horizon, in closed form (chord = v t sinc(omega t / 2) along
yaw0 + omega t / 2, exact for any omega including 0). T is chosen so no point of the footprint moves more than
``spacing_m`` between samples (|v| + |omega| * circumscribed radius), which makes the sampled collision test as good
as a swept one at map resolution. The arcs are written by a numba kernel in one pass (a cycle makes ~12,000 poses;
numpy's temporaries cost more than the arithmetic).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ..messages import Pose2D
from ..robot import RobotGeometry
from .critics.base import Rollouts


@dataclass(frozen=True)
class VelocityWindow:
    v_min_mps: float
    v_max_mps: float
    omega_min_radps: float
    omega_max_radps: float

    def contains(self, v_mps: float, omega_radps: float) -> bool:
        return (self.v_min_mps - 1e-12 <= v_mps <= self.v_max_mps + 1e-12
                and self.omega_min_radps - 1e-12 <= omega_radps <= self.omega_max_radps + 1e-12)


def velocity_window(robot: RobotGeometry, v_mps: float, omega_radps: float, dt_s: float) -> VelocityWindow:
    """What one control period can reach from (v, omega). A measured velocity outside the limits is clipped first,
    so the window is never empty."""
    v = min(max(v_mps, -robot.max_reverse_mps), robot.max_v_mps)
    w = min(max(omega_radps, -robot.max_omega_radps), robot.max_omega_radps)
    if v >= 0.0:       # slowing down forward uses the braking limit, speeding up the acceleration limit
        lo, hi = v - robot.max_decel_mps2 * dt_s, v + robot.max_accel_mps2 * dt_s
    else:
        lo, hi = v - robot.max_accel_mps2 * dt_s, v + robot.max_decel_mps2 * dt_s
    dw = robot.max_alpha_radps2 * dt_s
    return VelocityWindow(max(lo, -robot.max_reverse_mps), min(hi, robot.max_v_mps),
                          max(w - dw, -robot.max_omega_radps), min(w + dw, robot.max_omega_radps))


ZERO_SNAP = 1e-9          # a sample this close to 0 is 0: linspace leaves 1e-17 residues that are "moving"


def _axis(lo: float, hi: float, n: int, current: float, fine: tuple[float, ...] = ()) -> np.ndarray:
    values = [lo + (hi - lo) * k / (n - 1) for k in range(n)]       # linspace, without its call overhead
    values += [x for f in fine for x in (current - f, current + f) if lo <= x <= hi]
    values += [x for x in (0.0, current) if lo <= x <= hi]
    return np.unique(np.array([0.0 if abs(x) < ZERO_SNAP else x for x in values]))


@numba.njit(cache=True, nogil=True)
def _axis_compiled(lo, hi, n, current, fine):  # pragma: no cover - compiled
    """``_axis`` for finite inputs: the same sums and quotients, sorted and de-duplicated."""
    values = np.empty(n + 2 + 2 * fine.size)
    m = 0
    for k in range(n):
        values[m] = lo + (hi - lo) * k / (n - 1)
        m += 1
    for f in fine:
        for x in (current - f, current + f):
            if lo <= x <= hi:
                values[m] = x
                m += 1
    if lo <= 0.0 <= hi:
        values[m] = 0.0
        m += 1
    if lo <= current <= hi:
        values[m] = current
        m += 1
    for i in range(m):
        if abs(values[i]) < ZERO_SNAP:
            values[i] = 0.0
    return np.unique(values[:m])


@numba.njit(cache=True, nogil=True)
def _grid(v_lo, v_hi, n_v, v_now, w_lo, w_hi, n_w, w_now, w_fine):  # pragma: no cover - compiled
    vs = _axis_compiled(v_lo, v_hi, n_v, v_now, np.empty(0))
    ws = _axis_compiled(w_lo, w_hi, n_w, w_now, w_fine)
    v = np.empty(vs.size * ws.size)
    w = np.empty(vs.size * ws.size)
    m = 0
    for a in vs:                          # v-major, as meshgrid(vs, ws, indexing="ij").ravel()
        for b in ws:
            if a != 0.0 or b != 0.0:
                v[m] = a
                w[m] = b
                m += 1
    return v[:m].copy(), w[:m].copy()


def sample_velocities(window: VelocityWindow, n_v: int, n_omega: int, current: tuple[float, float],
                      fine_omega: tuple[float, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """A grid over the window; exact 0 (straight, rotate in place) and the current velocity are added when inside
    it, so holding course is always a candidate, and so is the current omega +- each of ``fine_omega`` (gentle
    changes of course finer than the grid's step). Standing still is not a candidate: it is what the controller
    does when no trajectory is legal, and it must say so (NoLegalTrajectory) rather than "choose" it. Candidates
    are v-major (the order of ``meshgrid(vs, ws, indexing="ij").ravel()``)."""
    args = (window.v_min_mps, window.v_max_mps, window.omega_min_radps, window.omega_max_radps, *current)
    if all(math.isfinite(x) for x in args):
        return _grid(float(window.v_min_mps), float(window.v_max_mps), int(n_v), float(current[0]),
                     float(window.omega_min_radps), float(window.omega_max_radps), int(n_omega), float(current[1]),
                     np.array(fine_omega, dtype=np.float64))
    return sample_velocities_reference(window, n_v, n_omega, current, fine_omega)


def sample_velocities_reference(window: VelocityWindow, n_v: int, n_omega: int, current: tuple[float, float],
                                fine_omega: tuple[float, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """``sample_velocities`` in numpy (any input, NaN included; the compiled grid must equal it)."""
    vs = _axis(window.v_min_mps, window.v_max_mps, n_v, current[0])
    ws = _axis(window.omega_min_radps, window.omega_max_radps, n_omega, current[1], fine_omega)
    v, w = np.meshgrid(vs, ws, indexing="ij")
    v, w = v.ravel(), w.ravel()
    moving = (v != 0.0) | (w != 0.0)
    return v[moving], w[moving]


@numba.njit(cache=True, nogil=True)
def _arcs(x0, y0, yaw0, v, w, t, xs, ys, yaws):  # pragma: no cover - compiled
    """Closed-form constant-(v, omega) arcs: chord v t sinc(omega t / 2) along yaw0 + omega t / 2."""
    for k in range(v.shape[0]):
        for j in range(t.shape[0]):
            half = 0.5 * w[k] * t[j]
            if abs(half) > 1e-4:
                sinc = math.sin(half) / half
            else:                                  # Taylor: exact to ~1e-17 here, no 0/0
                sinc = 1.0 - half * half / 6.0
            chord = v[k] * t[j] * sinc
            mid = yaw0 + half
            xs[k, j] = x0 + chord * math.cos(mid)
            ys[k, j] = y0 + chord * math.sin(mid)
            yaws[k, j] = yaw0 + 2.0 * half


class TrajectoryGenerator:
    def __init__(self, robot: RobotGeometry, horizon_s: float, spacing_m: float) -> None:
        self.robot = robot
        self.horizon_s = horizon_s
        self.spacing_m = spacing_m

    def n_samples(self, v: np.ndarray, w: np.ndarray) -> int:
        reach = float(np.max(np.abs(v) + np.abs(w) * self.robot.circumscribed_radius_m, initial=0.0))
        return max(2, int(math.ceil(self.horizon_s * reach / self.spacing_m)))

    def rollouts(self, pose: Pose2D, v: np.ndarray, w: np.ndarray) -> Rollouts:
        n = self.n_samples(v, w)
        t = np.linspace(self.horizon_s / n, self.horizon_s, n)
        v = np.ascontiguousarray(v, dtype=np.float64)
        w = np.ascontiguousarray(w, dtype=np.float64)
        x, y, yaw = (np.empty((len(v), n)) for _ in range(3))
        _arcs(float(pose.x_m), float(pose.y_m), float(pose.yaw_rad), v, w, t, x, y, yaw)
        return Rollouts(v_mps=v, omega_radps=w, t_s=t, x_m=x, y_m=y, yaw_rad=yaw)
