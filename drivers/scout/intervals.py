"""Inter-frame intervals of a periodic frame (the 0x111 command), kept for hours in constant memory.

A fixed histogram of 0.1 ms bins up to 1 s (plus the exact maximum) instead of a list that grows: p50/p99 are
read from the bins (0.1 ms resolution is finer than the 20 ms period's requirements of p99 <= 25 ms, max <= 60 ms).
"""
from __future__ import annotations

import math

import numpy as np

BIN_S = 1e-4
MAX_S = 1.0


class IntervalHistogram:
    def __init__(self) -> None:
        self.counts = np.zeros(int(MAX_S / BIN_S) + 1, np.int64)    # the last bin holds everything >= MAX_S
        self.max_s = 0.0
        self.n = 0
        self._last_s: float | None = None

    def add(self, stamp_s: float) -> None:
        last, self._last_s = self._last_s, stamp_s
        if last is None:
            return
        dt = max(0.0, stamp_s - last)
        self.counts[min(int(dt / BIN_S), len(self.counts) - 1)] += 1
        self.max_s = max(self.max_s, dt)
        self.n += 1

    def restart(self) -> None:
        """Forget the last stamp (the next frame starts a new run: after a deliberate pause, not a fault)."""
        self._last_s = None

    def quantile_s(self, q: float) -> float:
        if self.n == 0:
            return math.nan
        k = int(np.searchsorted(np.cumsum(self.counts), q * self.n, side="left"))
        return min((k + 1) * BIN_S, self.max_s)          # the bin's upper edge, never beyond the true maximum

    def summary_ms(self) -> dict:
        """{n, p50_ms, p99_ms, max_ms} (None where there is no interval yet: JSON holds no NaN)."""
        if self.n == 0:
            return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
        return {"n": self.n, "p50_ms": round(1e3 * self.quantile_s(0.5), 2),
                "p99_ms": round(1e3 * self.quantile_s(0.99), 2), "max_ms": round(1e3 * self.max_s, 2)}
