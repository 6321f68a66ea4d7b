"""The control kernels as they were before the speed work (commit f61a38a), kept verbatim as the references the
faster versions must equal bit for bit (tests/test_control_speed.py). Not imported by the runtime."""
from __future__ import annotations

import math

import numba
import numpy as np

from runtime.control.ramp import MAX_SUBSTEP_S, _ramp_mean, _rot

ZERO_SNAP = 1e-9


def _axis(lo: float, hi: float, n: int, current: float) -> np.ndarray:
    values = [lo + (hi - lo) * k / (n - 1) for k in range(n)]       # linspace, without its call overhead
    values += [x for x in (0.0, current) if lo <= x <= hi]
    return np.unique(np.array([0.0 if abs(x) < ZERO_SNAP else x for x in values]))


def sample_velocities(window, n_v: int, n_omega: int, current: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    vs = _axis(window.v_min_mps, window.v_max_mps, n_v, current[0])
    ws = _axis(window.omega_min_radps, window.omega_max_radps, n_omega, current[1])
    v, w = np.meshgrid(vs, ws, indexing="ij")
    v, w = v.ravel(), w.ravel()
    moving = (v != 0.0) | (w != 0.0)
    return v[moving], w[moving]


@numba.njit(nogil=True)
def _ramped(x0, y0, yaw0, v0, w0, v, w, t, acc, dec, alpha, xs, ys, yaws):  # pragma: no cover - compiled
    k_n, t_n = xs.shape
    c0, s0 = math.cos(yaw0), math.sin(yaw0)
    for k in range(k_n):
        x, y, th, c, s = x0, y0, yaw0, c0, s0
        cv, cw = v0, w0
        tprev = 0.0
        hold_dt = -1.0
        half = chord = ch = sh = ca = sa = 0.0
        for j in range(t_n):
            dt = t[j] - tprev
            tprev = t[j]
            if cv == v[k] and cw == w[k]:          # holding: one exact arc step, rotations precomputed
                if dt != hold_dt:
                    hold_dt = dt
                    half = 0.5 * cw * dt
                    chord = cv * dt * (math.sin(half) / half if abs(half) > 1e-4 else 1.0 - half * half / 6.0)
                    ch, sh = math.cos(half), math.sin(half)
                    ca, sa = math.cos(2.0 * half), math.sin(2.0 * half)
                x += chord * (c * ch - s * sh)
                y += chord * (s * ch + c * sh)
                c, s = c * ca - s * sa, s * ca + c * sa
                th += 2.0 * half
            else:
                n = int(math.ceil(dt / MAX_SUBSTEP_S))
                h = dt / n
                for _ in range(n):
                    nv, vm = _ramp_mean(cv, v[k], h, acc, dec)
                    nw, wm = _ramp_mean(cw, w[k], h, alpha, alpha)
                    half = 0.5 * wm * h
                    ch, sh = _rot(half)
                    chord = vm * h * (1.0 - half * half / 6.0)
                    cm, sm = c * ch - s * sh, s * ch + c * sh       # heading half way through the step
                    x += chord * cm
                    y += chord * sm
                    c, s = cm * ch - sm * sh, sm * ch + cm * sh     # and at its end: the same half turn again
                    th += 2.0 * half
                    cv, cw = nv, nw
            xs[k, j] = x
            ys[k, j] = y
            yaws[k, j] = th



@numba.njit(nogil=True)
def _align(xs, ys, yaws, idx, seg, pts, ahead, min_pursuit, dist_out, heading_out):  # pragma: no cover - compiled
    """Per rollout: the mean distance of its ``idx`` poses to the polyline ``seg`` (a single point counts as a
    zero-length segment), and |heading error| at its end towards the pursuit point ``ahead`` points beyond the
    path point ``pts`` nearest that end (0 within ``min_pursuit`` of it). The same arithmetic as the numpy
    reference ``_segment_d2`` + argmin, one pass, no temporaries."""
    n_seg = max(seg.shape[0] - 1, 1)
    for k in range(xs.shape[0]):
        total = 0.0
        for i in range(idx.shape[0]):
            px, py = xs[k, idx[i]], ys[k, idx[i]]
            best = 1e300
            for m in range(n_seg):
                ax, ay = seg[m, 0], seg[m, 1]
                bx, by = (seg[m + 1, 0], seg[m + 1, 1]) if seg.shape[0] > 1 else (ax, ay)
                ex, ey = bx - ax, by - ay
                t = ((px - ax) * ex + (py - ay) * ey) / max(ex * ex + ey * ey, 1e-18)
                t = min(max(t, 0.0), 1.0)
                qx, qy = ax + t * ex - px, ay + t * ey - py
                best = min(best, qx * qx + qy * qy)
            total += math.sqrt(best)
        dist_out[k] = total / idx.shape[0]
        t_n = xs.shape[1] - 1
        ex, ey = xs[k, t_n], ys[k, t_n]
        near, best = 0, 1e300
        for m in range(pts.shape[0]):
            d2 = (ex - pts[m, 0]) ** 2 + (ey - pts[m, 1]) ** 2
            if d2 < best:
                near, best = m, d2
        j = min(near + ahead, pts.shape[0] - 1)
        to_x, to_y = pts[j, 0] - ex, pts[j, 1] - ey
        if math.hypot(to_x, to_y) > min_pursuit:
            err = yaws[k, t_n] - math.atan2(to_y, to_x)
            heading_out[k] = abs((err + math.pi) % (2.0 * math.pi) - math.pi)
        else:
            heading_out[k] = 0.0



def next_occupied(occ: np.ndarray) -> np.ndarray:
    h, w = occ.shape
    cols = np.where(occ != 0, np.arange(w, dtype=np.int32), np.int32(w))
    out = np.full((h, w + 1), w, dtype=np.int32)
    out[:, :w] = np.minimum.accumulate(cols[:, ::-1], axis=1)[:, ::-1]
    return out


def around(snapshot, x_m: float, y_m: float, radius_m: float, unknown_is_obstacle: bool = False):
    """The obstacle window's arrays as ``ObstacleWindow.around`` first built them (numpy crops, OpenCV's distance
    transform): (occ, cost, next_occ, dist_m). Call with OpenCV's IPP path off (see the test) for exact values."""
    import cv2

    from runtime.control.footprint import FAR_M, UNKNOWN_COST
    from runtime.mapping.snapshot import OCCUPIED, UNKNOWN
    geo = snapshot.geometry
    res = geo.resolution_m
    r = int(math.ceil(radius_m / res)) + 1
    cy, cx = geo.cell_of(x_m, y_m)
    y0, x0 = cy - r, cx - r
    size = 2 * r + 1
    occ = np.full((size, size), 1 if unknown_is_obstacle else 0, dtype=np.uint8)
    cost = np.full((size, size), UNKNOWN_COST, dtype=np.uint8)
    sy0, sy1 = max(y0, 0), min(y0 + size, geo.height)
    sx0, sx1 = max(x0, 0), min(x0 + size, geo.width)
    if sy0 < sy1 and sx0 < sx1:
        tri = snapshot.tri[sy0:sy1, sx0:sx1]
        blocked = (tri == OCCUPIED) | (tri == UNKNOWN) if unknown_is_obstacle else tri == OCCUPIED
        occ[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = blocked
        cost[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = snapshot.cost[sy0:sy1, sx0:sx1]
    if occ.any():
        dist = cv2.distanceTransform(1 - occ, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * np.float32(res)
    else:
        dist = np.full(occ.shape, FAR_M, dtype=np.float32)
    return occ, cost, next_occupied(occ), dist
