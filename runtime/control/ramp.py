"""Acceleration-aware rollouts: ramp from the measured velocity to a target at the robot's limits, then hold.

Why not constant-velocity arcs over the one-period window (the textbook DWA): from rest that window is a few cm/s
and ±0.15 rad/s wide, so every candidate creeps, and the critics cannot see that turning hard is possible at all;
a robot facing a wall stub in a doorway (where it may not rotate in place) chose to creep straight at it, forever
(closed-loop runs on the HouseExpo dev maps). Here a candidate is a *target* (v, omega) anywhere the limits reach
within ``target_window_s``; its rollout is what the robot actually does when commanded towards it: v and omega move
towards the target exactly as the base's command gate ramps them (``drivers/scout/command_gate.py``: ``accel``
when speeding up away from zero, ``decel`` towards zero, a sign change stops at zero first), then hold. The
command sent is the first control period's velocity along that ramp (inside the one-period window), so the gate
has nothing to change and the checked trajectory is the one driven; the next cycle re-plans from the new state.

Poses are integrated in one numba pass: during a ramp, sub-steps of at most ``MAX_SUBSTEP_S`` with the mean
velocities (midpoint rule; rotations by the small-angle series, so no trig in the loop); once both velocities
have reached the target, exact constant-arc steps between the (evenly spaced) sample times, by a rotation
computed once per rollout and step length. v's ramp does not depend on omega's, and the candidates are a grid, so
each ramp is tabulated once per distinct target value and every rollout reads its two tables: the same numbers,
computed a tenth as often.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..messages import Pose2D
from ..robot import RobotGeometry
from .critics.base import Rollouts

MAX_SUBSTEP_S = 0.035      # |omega| <= 1.5 rad/s: <= 0.053 rad per sub-step, series error ~3e-11; ~0.1 mm over a ramp


def ramp_velocity(current: float, target: float, dt_s: float, accel: float, decel: float) -> float:
    """One ``dt_s`` of the command gate's ramp from ``current`` towards ``target`` (the same rule, in Python)."""
    return float(_ramp(current, target, dt_s, accel, decel))


@numba.njit(cache=True, nogil=True, inline="always")
def _ramp(cur, target, h, accel, decel):  # pragma: no cover - compiled
    if cur * target >= 0.0 and abs(target) > abs(cur):
        step, goal = accel * h, target
    else:
        step, goal = decel * h, (0.0 if cur * target < 0.0 else target)
    d = goal - cur
    if abs(d) <= step:
        return goal                                # exactly: "reached" is an equality test below
    return cur + step if d > 0.0 else cur - step


@numba.njit(cache=True, nogil=True, inline="always")
def _ramp_mean(cur, target, h, accel, decel):  # pragma: no cover - compiled
    """(value after ``h``, its exact mean over ``h``) of the continuous ramp: towards zero at ``decel`` first
    when the sign changes, then away from zero at ``accel``, then holding the target. The kinks inside the step
    are integrated exactly (the mean of the end points would misplace a ramp that ends inside it)."""
    left = h
    area = 0.0
    for _ in range(3):                              # at most: to zero, to the target, hold
        if left <= 0.0 or cur == target:
            break
        if cur * target >= 0.0 and abs(target) > abs(cur):
            rate, goal = accel, target
        else:
            rate, goal = decel, (0.0 if cur * target < 0.0 else target)
        d = goal - cur
        if abs(d) >= rate * left:
            nxt = cur + rate * left if d > 0.0 else cur - rate * left
            area += 0.5 * (cur + nxt) * left
            return nxt, area / h
        dt = abs(d) / rate
        area += 0.5 * (cur + goal) * dt
        left -= dt
        cur = goal
    area += cur * left
    return cur, area / h


@numba.njit(cache=True, nogil=True, inline="always")
def _rot(a):  # pragma: no cover - compiled
    """(cos a, sin a) for |a| <= ~0.05 by their series (error < 1e-12)."""
    a2 = a * a
    return 1.0 - a2 * (0.5 - a2 / 24.0), a * (1.0 - a2 * (1.0 / 6.0 - a2 / 120.0))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _step_classes(t):  # pragma: no cover - compiled
    """The sample steps dt_j = t_j - t_(j-1) (t_(-1) = 0) and, per j, the index of its value among the distinct
    ones: linspace's steps differ in their last bits, so a handful of values recur along every rollout."""
    t_n = t.shape[0]
    dts = np.empty(t_n)
    cls = np.empty(t_n, np.int64)
    distinct = np.empty(t_n)
    n_distinct = 0
    tprev = 0.0
    for j in range(t_n):
        dt = t[j] - tprev
        tprev = t[j]
        dts[j] = dt
        u = 0
        while u < n_distinct and distinct[u] != dt:
            u += 1
        if u == n_distinct:
            distinct[u] = dt
            n_distinct += 1
        cls[j] = u
    return dts, cls, n_distinct


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _distinct(values, out_index):  # pragma: no cover - compiled
    """The distinct values (first-seen order) and, per entry, the index of its value among them."""
    uniq = np.empty(values.shape[0])
    n = 0
    for k in range(values.shape[0]):
        u = 0
        while u < n and uniq[u] != values[k]:
            u += 1
        if u == n:
            uniq[n] = values[k]
            n += 1
        out_index[k] = u
    return uniq[:n]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ramp_tables(start, targets, subs, hs, rate_up, rate_down):  # pragma: no cover - compiled
    """For each target: the velocity after, and the mean over, every sub-step of the sampling (``subs[j]``
    sub-steps of ``hs[j]`` in sample step j), ramping from ``start``; and whether it already equals the target at
    the start of each sample step. One velocity's ramp does not depend on the other's, so every rollout with this
    target takes exactly these numbers."""
    n_u, t_n, n_sub = targets.shape[0], subs.shape[0], max(1, subs.max())
    after = np.empty((n_u, t_n, n_sub))
    mean = np.empty((n_u, t_n, n_sub))
    held = np.empty((n_u, t_n), np.bool_)
    for u in range(n_u):
        cur, target = start, targets[u]
        for j in range(t_n):
            held[u, j] = cur == target
            for i in range(subs[j]):
                cur, m = _ramp_mean(cur, target, hs[j], rate_up, rate_down)
                after[u, j, i] = cur
                mean[u, j, i] = m
    return after, mean, held


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ramped(x0, y0, yaw0, v0, w0, v, w, t, acc, dec, alpha, xs, ys, yaws):  # pragma: no cover - compiled
    k_n, t_n = xs.shape
    c0, s0 = math.cos(yaw0), math.sin(yaw0)
    dts, cls, n_cls = _step_classes(t)
    subs = np.empty(t_n, np.int64)
    hs = np.empty(t_n)
    for j in range(t_n):
        subs[j] = int(math.ceil(dts[j] / MAX_SUBSTEP_S))
        hs[j] = dts[j] / subs[j]
    # the ramps, once per distinct target value (the candidates are a grid: a few v's, a few omegas)
    iv = np.empty(k_n, np.int64)
    iw = np.empty(k_n, np.int64)
    v_after, v_mean, v_held = _ramp_tables(v0, _distinct(v, iv), subs, hs, acc, dec)
    w_after, w_mean, w_held = _ramp_tables(w0, _distinct(w, iw), subs, hs, alpha, alpha)
    # the holding arc's constants per distinct step, computed once per rollout and step value (exactly what a
    # recomputation would give: they depend on (v, omega, dt) only, and v, omega no longer change once held)
    seen = np.full(n_cls, -1, np.int64)
    arc = np.empty((n_cls, 6))          # half, chord, cos(half), sin(half), cos(2 half), sin(2 half)
    for k in range(k_n):
        x, y, th, c, s = x0, y0, yaw0, c0, s0
        a, b = iv[k], iw[k]
        cv, cw = v0, w0
        for j in range(t_n):
            if v_held[a, j] and w_held[b, j]:      # holding: one exact arc step, rotations precomputed
                cv, cw = v[k], w[k]
                u = cls[j]
                if seen[u] != k:
                    seen[u] = k
                    dt = dts[j]
                    half = 0.5 * cw * dt
                    arc[u, 0] = half
                    arc[u, 1] = cv * dt * (math.sin(half) / half if abs(half) > 1e-4 else 1.0 - half * half / 6.0)
                    arc[u, 2], arc[u, 3] = math.cos(half), math.sin(half)
                    arc[u, 4], arc[u, 5] = math.cos(2.0 * half), math.sin(2.0 * half)
                half, chord, ch, sh, ca, sa = arc[u, 0], arc[u, 1], arc[u, 2], arc[u, 3], arc[u, 4], arc[u, 5]
                x += chord * (c * ch - s * sh)
                y += chord * (s * ch + c * sh)
                c, s = c * ca - s * sa, s * ca + c * sa
                th += 2.0 * half
            else:
                h = hs[j]
                for i in range(subs[j]):
                    vm, wm = v_mean[a, j, i], w_mean[b, j, i]
                    half = 0.5 * wm * h
                    ch, sh = _rot(half)
                    chord = vm * h * (1.0 - half * half / 6.0)
                    cm, sm = c * ch - s * sh, s * ch + c * sh       # heading half way through the step
                    x += chord * cm
                    y += chord * sm
                    c, s = cm * ch - sm * sh, sm * ch + cm * sh     # and at its end: the same half turn again
                    th += 2.0 * half
            xs[k, j] = x
            ys[k, j] = y
            yaws[k, j] = th


class RampedTrajectoryGenerator:
    """Rollouts for targets (v, omega) from the measured (v0, omega0), sampled so that no footprint point moves
    more than ``spacing_m`` between samples (as TrajectoryGenerator does)."""

    def __init__(self, robot: RobotGeometry, horizon_s: float, spacing_m: float) -> None:
        self.robot = robot
        self.horizon_s = horizon_s
        self.spacing_m = spacing_m

    def n_samples(self, v: np.ndarray, w: np.ndarray, v0: float, w0: float) -> int:
        speed = np.maximum(np.abs(v), abs(v0)) + np.maximum(np.abs(w), abs(w0)) * self.robot.circumscribed_radius_m
        return max(2, int(math.ceil(self.horizon_s * float(np.max(speed, initial=0.0)) / self.spacing_m)))

    def rollouts(self, pose: Pose2D, velocity: tuple[float, float], v: np.ndarray, w: np.ndarray) -> Rollouts:
        v0, w0 = float(velocity[0]), float(velocity[1])
        n = self.n_samples(v, w, v0, w0)
        t = np.linspace(self.horizon_s / n, self.horizon_s, n)
        v = np.ascontiguousarray(v, dtype=np.float64)
        w = np.ascontiguousarray(w, dtype=np.float64)
        x, y, yaw = (np.empty((len(v), n)) for _ in range(3))
        r = self.robot
        _ramped(float(pose.x_m), float(pose.y_m), float(pose.yaw_rad), v0, w0, v, w, t, r.max_accel_mps2,
                r.max_decel_mps2, r.max_alpha_radps2, x, y, yaw)
        return Rollouts(v_mps=v, omega_radps=w, t_s=t, x_m=x, y_m=y, yaw_rad=yaw)

    def first_command(self, velocity: tuple[float, float], v: float, w: float, dt_s: float) -> tuple[float, float]:
        """The velocity after one control period of the ramp towards (v, w): what to send now."""
        r = self.robot
        return (ramp_velocity(velocity[0], v, dt_s, r.max_accel_mps2, r.max_decel_mps2),
                ramp_velocity(velocity[1], w, dt_s, r.max_alpha_radps2, r.max_alpha_radps2))
