"""Scenes for the explorer tests (no tests here; imported by tests/test_explore_*.py).

- ``snapshot`` builds a MapSnapshot from a hand-drawn tri-state grid with the map stage's own ``snapshot_from_tri``.
- ``synthetic_scene`` makes a seeded world of rooms and doors, drives a trajectory through part of it and reveals
  what a 4 m, 720-beam scanner would have seen (drivers.sim's raycaster): a partly explored map like the one the
  benchmark uses. 800 x 800 cells at 5 cm is the bench size; the tests use smaller ones.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from drivers.sim.raycast import GridFrame, Raycaster
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN, GridGeometry, MapSnapshot

RES = 0.05


def grid(h: int, w: int, fill: int = UNKNOWN) -> np.ndarray:
    return np.full((h, w), fill, dtype=np.uint8)


def snapshot(tri: np.ndarray, robot_xy: tuple[float, float], res: float = RES, boundary=None,
             stamp_s: float = 0.0) -> MapSnapshot:
    geo = GridGeometry(resolution_m=res, origin_x_m=0.0, origin_y_m=0.0, height=tri.shape[0], width=tri.shape[1])
    snap = snapshot_from_tri(tri, geo, robot_xy, 0.0, stamp_s=stamp_s)
    if boundary is not None:
        snap = MapSnapshot(**{**snap.__dict__, "boundary": boundary})
    return snap


def xy_of(iy: int, ix: int, res: float = RES) -> tuple[float, float]:
    return ((ix + 0.5) * res, (iy + 0.5) * res)


def rooms_world(size: int, seed: int, room_m: float = 6.0, res: float = RES) -> np.ndarray:
    """bool blocked[iy, ix]: outer walls, a grid of rooms with 1.2 m doors and a few boxes."""
    rng = np.random.default_rng(seed)
    blocked = np.zeros((size, size), dtype=bool)
    t = 3
    blocked[:t, :] = blocked[-t:, :] = blocked[:, :t] = blocked[:, -t:] = True
    step = int(room_m / res)
    door = int(1.2 / res)
    lines = list(range(step, size - t, step))
    for c in lines:
        blocked[:, c:c + t] = True
        blocked[c:c + t, :] = True
    edges = [0] + lines + [size]
    for i, c in enumerate(lines):       # one door in every wall segment between two crossings
        for a, b in zip(edges[:-1], edges[1:]):
            if b - a < door + 2 * t + 4:
                continue
            s = int(rng.integers(a + t + 2, b - door - 2))
            blocked[s:s + door, c:c + t] = False          # door in a vertical wall
            s = int(rng.integers(a + t + 2, b - door - 2))
            blocked[c:c + t, s:s + door] = False          # door in a horizontal wall
    for _ in range(int(size * size / 40000)):                # boxes
        y, x = (int(v) for v in rng.integers(t + 10, size - t - 30, 2))
        hh, ww = (int(v) for v in rng.integers(6, 20, 2))
        blocked[y:y + hh, x:x + ww] = True
    return blocked


def reveal(blocked: np.ndarray, poses_xy: np.ndarray, res: float = RES, range_m: float = 4.0,
           n_beams: int = 720) -> np.ndarray:
    """Tri-state map seen from ``poses_xy``: the visibility polygon of each pose is FREE, hit cells OCCUPIED."""
    caster = Raycaster(blocked, GridFrame(res))
    free = np.zeros(blocked.shape, dtype=np.uint8)
    occ = np.zeros(blocked.shape, dtype=bool)
    angles = np.linspace(-math.pi, math.pi, n_beams, endpoint=False)
    for x, y in poses_xy:
        d = caster.distances(x, y, angles, range_m)
        hit = np.isfinite(d)
        r = np.where(hit, d, range_m)
        ex, ey = x + r * np.cos(angles), y + r * np.sin(angles)
        poly = np.stack([ex / res, ey / res], axis=1)
        cv2.fillPoly(free, [np.round(poly * 16).astype(np.int32)], 1, shift=4)
        hx, hy = x + (d[hit] + 0.5 * res) * np.cos(angles[hit]), y + (d[hit] + 0.5 * res) * np.sin(angles[hit])
        iy, ix = np.floor(hy / res).astype(int), np.floor(hx / res).astype(int)
        ok = (iy >= 0) & (iy < blocked.shape[0]) & (ix >= 0) & (ix < blocked.shape[1])
        occ[iy[ok], ix[ok]] = True
    tri = np.full(blocked.shape, UNKNOWN, dtype=np.uint8)
    tri[(free > 0) & ~blocked] = FREE
    tri[occ & blocked] = OCCUPIED
    return tri


def trajectory(blocked: np.ndarray, start_cell: tuple[int, int], n_poses: int, seed: int,
               clearance_m: float = 0.45, res: float = RES, spacing_m: float = 1.5) -> np.ndarray:
    """A seeded random walk over cells with clearance (poses every ``spacing_m``), as (N, 2) xy."""
    rng = np.random.default_rng(seed)
    dist = cv2.distanceTransform((~blocked).astype(np.uint8), cv2.DIST_L2, 5) * res
    ok = dist >= clearance_m
    y, x = start_cell
    out = [xy_of(y, x, res)]
    heading = 0.0
    step = spacing_m / res
    while len(out) < n_poses:
        for _ in range(40):
            a = heading + rng.normal(0.0, 0.6)
            ny, nx = int(round(y + step * math.sin(a))), int(round(x + step * math.cos(a)))
            if 0 <= ny < blocked.shape[0] and 0 <= nx < blocked.shape[1] and ok[ny, nx] and _clear(ok, y, x, ny, nx):
                y, x, heading = ny, nx, a
                break
        else:
            heading += math.pi            # boxed in: turn round
            continue
        out.append(xy_of(y, x, res))
    return np.array(out)


def _clear(ok: np.ndarray, y0: int, x0: int, y1: int, x1: int) -> bool:
    n = max(abs(y1 - y0), abs(x1 - x0)) + 1
    ys = np.round(np.linspace(y0, y1, n)).astype(int)
    xs = np.round(np.linspace(x0, x1, n)).astype(int)
    return bool(ok[ys, xs].all())


def synthetic_scene(size: int = 800, seed: int = 0, n_poses: int = 120) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(truth blocked, tri, poses_xy): a rooms world explored along a seeded walk from near the centre."""
    blocked = rooms_world(size, seed)
    dist = cv2.distanceTransform((~blocked).astype(np.uint8), cv2.DIST_L2, 5)
    c = size // 2
    ys, xs = np.nonzero(dist[c - 60:c + 60, c - 60:c + 60] > 12)
    k = int(np.argmin((ys - 60) ** 2 + (xs - 60) ** 2))
    poses = trajectory(blocked, (int(ys[k]) + c - 60, int(xs[k]) + c - 60), n_poses, seed)
    return blocked, reveal(blocked, poses), poses


def scene_snapshot(size: int = 800, seed: int = 0, n_poses: int = 120) -> MapSnapshot:
    _, tri, poses = synthetic_scene(size, seed, n_poses)
    return snapshot(tri, tuple(poses[-1]))
