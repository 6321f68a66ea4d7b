"""The log-odds occupancy grid in ``odom``: grows as the robot goes, keeps its tri-state view up to date.

Log-odds are float32 (0 = the p = 0.5 prior). Growth pads whole cells on the sides that need it, so every
existing cell keeps its index offset, value and tri state, and new cells enter unknown (l = 0).
"""
from __future__ import annotations

import math

import numpy as np

from .config import MappingConfig
from .mapio import FREE, OCCUPIED, UNKNOWN
from .raycast_update import (B_X0, B_X1, B_Y0, B_Y1, S_CHANGED, S_DH, S_KNOWN_DELTA, S_TOUCHED, S_TRI_CHANGED,
                             UpdateResult,
                             beam_bounds, beam_cells, empty_box, integrate_beams)
from .snapshot import GridGeometry

_GROW_ALIGN = 32          # grow in multiples of this many cells (fewer, larger reallocations)
_MARK_LIMIT = 1 << 29     # stamps are int32 = 3 * mark + 2; restart marks well before that overflows


class LogOddsGrid:
    def __init__(self, config: MappingConfig, geometry: GridGeometry | None = None) -> None:
        self.config = config
        if geometry is None:
            n = int(math.ceil(config.initial_size_m / config.resolution_m))
            half = n // 2
            geometry = GridGeometry(config.resolution_m, -half * config.resolution_m, -half * config.resolution_m,
                                    n, n)
        self.geometry = geometry
        shape = (geometry.height, geometry.width)
        self.logodds = np.zeros(shape, dtype=np.float32)
        self.tri = np.full(shape, UNKNOWN, dtype=np.uint8)
        self._stamp = np.zeros(shape, dtype=np.int32)
        self._mark = 0
        self._alloc_buffers(1 << 16)
        self.known_cells = 0
        self._n_tri = 0
        self._params = np.array([config.l_min, config.l_max, config.l_occupied, config.l_free, config.l_hit,
                                 config.l_miss], dtype=np.float32)

    @classmethod
    def from_tri(cls, tri: np.ndarray, geometry: GridGeometry, config: MappingConfig) -> "LogOddsGrid":
        """A grid holding a tri-state map (e.g. a loaded one): known cells at their clamp, unknown at 0."""
        grid = cls(config, geometry)
        grid.tri[...] = tri
        grid.logodds[tri == OCCUPIED] = np.float32(config.l_max)
        grid.logodds[tri == FREE] = np.float32(config.l_min)
        grid.tri[(tri != OCCUPIED) & (tri != FREE)] = UNKNOWN
        grid.known_cells = int(np.count_nonzero(grid.tri != UNKNOWN))
        return grid

    @property
    def shape(self) -> tuple[int, int]:
        return self.logodds.shape

    # ---------------------------------------------------------------- growth
    def ensure_contains(self, x_min: float, y_min: float, x_max: float, y_max: float) -> tuple | None:
        """Grow so the box (m, odom) lies inside; returns ((pad_y0, pad_y1), (pad_x0, pad_x1)) or None."""
        g = self.geometry
        res = g.resolution_m
        need = (int(math.floor((y_min - g.origin_y_m) / res)), int(math.floor((y_max - g.origin_y_m) / res)),
                int(math.floor((x_min - g.origin_x_m) / res)), int(math.floor((x_max - g.origin_x_m) / res)))
        margin = int(math.ceil(self.config.grow_margin_m / res))

        def pad_for(lo: int, hi: int, size: int) -> tuple[int, int]:
            before = 0 if lo >= 0 else _align(-lo + margin)
            after = 0 if hi < size else _align(hi - size + 1 + margin)
            return before, after

        pad_y = pad_for(need[0], need[1], g.height)
        pad_x = pad_for(need[2], need[3], g.width)
        if pad_y == (0, 0) and pad_x == (0, 0):
            return None
        self._pad(pad_y, pad_x)
        return pad_y, pad_x

    def _pad(self, pad_y: tuple[int, int], pad_x: tuple[int, int]) -> None:
        g = self.geometry
        pads = (pad_y, pad_x)
        self.logodds = np.pad(self.logodds, pads, constant_values=0.0)
        self.tri = np.pad(self.tri, pads, constant_values=UNKNOWN)
        self._stamp = np.pad(self._stamp, pads, constant_values=0)
        self.geometry = GridGeometry(g.resolution_m, g.origin_x_m - pad_x[0] * g.resolution_m,
                                     g.origin_y_m - pad_y[0] * g.resolution_m,
                                     g.height + sum(pad_y), g.width + sum(pad_x))

    # ---------------------------------------------------------------- update
    def integrate(self, ox: np.ndarray, oy: np.ndarray, ex: np.ndarray, ey: np.ndarray,
                  hit: np.ndarray) -> UpdateResult:
        """One scan's beams in odom metres: origins (ox, oy), end points (ex, ey), hit (False = a no-return beam
        cut at the effective range); 1-D arrays of one length. Grows the grid to hold them first."""
        ox, oy, ex, ey = (np.asarray(v, dtype=np.float64).ravel() for v in (ox, oy, ex, ey))
        hit = np.ascontiguousarray(hit, dtype=np.bool_).ravel()
        self._n_tri = 0
        if ox.shape[0] == 0:
            return UpdateResult(0.0, 0, 0, 0, 0, (0, 0, 0, 0), 0)
        self.ensure_contains(*beam_bounds(ox, oy, ex, ey))
        g = self.geometry
        n = ox.shape[0]
        y0, x0, y1, x1 = (np.empty(n, dtype=np.int64) for _ in range(4))
        need = beam_cells(ox, oy, ex, ey, g.origin_x_m, g.origin_y_m, 1.0 / g.resolution_m, y0, x0, y1, x1)
        if self._cells.shape[0] < need:
            self._alloc_buffers(max(need, 2 * self._cells.shape[0]))
        self._next_mark()
        stats = np.zeros(5, dtype=np.float64)
        box = empty_box()
        integrate_beams(self.logodds, self.tri, self._stamp, self._mark, y0, x0, y1, x1, hit, self._params,
                        stats, box, self._cells, self._tri_cells, self._tri_old,
                        self.config.no_return_stops_at_occupied)
        self._n_tri = int(stats[S_TRI_CHANGED])
        self.known_cells += int(stats[S_KNOWN_DELTA])
        tri_box = (int(box[B_Y0]), int(box[B_Y1]), int(box[B_X0]), int(box[B_X1])) if box[B_Y1] >= 0 else (0, 0, 0, 0)
        return UpdateResult(delta_entropy_bits=float(stats[S_DH]), cells_touched=int(stats[S_TOUCHED]),
                            cells_changed=int(stats[S_CHANGED]), known_delta=int(stats[S_KNOWN_DELTA]),
                            tri_changed=self._n_tri, tri_box=tri_box, beams=int(hit.shape[0]))

    def tri_changes(self) -> tuple[np.ndarray, np.ndarray]:
        """(flat cell indices, previous tri states) of the cells the last ``integrate`` changed."""
        return self._tri_cells[:self._n_tri], self._tri_old[:self._n_tri]

    def _alloc_buffers(self, n: int) -> None:
        self._cells = np.empty(n, dtype=np.int64)        # the cells one scan touches (reused buffers)
        self._tri_cells = np.empty(n, dtype=np.int64)
        self._tri_old = np.empty(n, dtype=np.uint8)

    def _next_mark(self) -> None:
        self._mark += 1
        if self._mark >= _MARK_LIMIT:
            self._stamp[...] = 0
            self._mark = 1


def _align(n: int) -> int:
    return int(math.ceil(n / _GROW_ALIGN)) * _GROW_ALIGN
