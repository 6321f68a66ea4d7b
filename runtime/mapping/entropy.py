"""Shannon entropy of an occupancy grid, in **bits** (paper eq.: H = -sum p log p + (1-p) log(1-p), Carrillo et al.).

An unknown cell (p = 0.5, log-odds 0) holds 1 bit; a saturated one (p = 0.97) about 0.19 bits. Entropy is written
in log-odds l so no probability is ever formed near 0 or 1: with e = exp(-|l|),
H(l) = [log1p(e) + |l| e / (1 + e)] / ln 2, which is symmetric in l.

The per-update reward (the change of entropy) is computed inside the ray-update kernel over exactly the cells the
update touched (``raycast_update``): cells it did not change contribute exactly 0, and cells that enter the grid
when it grows enter at l = 0 with 1 bit each, so growth never changes a reward. ``information_bits`` (the sum of
1 - H) is the growth-invariant total for a whole grid.
"""
from __future__ import annotations

import math

import numba
import numpy as np

LN2 = math.log(2.0)


@numba.njit(cache=True, nogil=True, inline="always")
def cell_entropy_bits(l: float) -> float:  # pragma: no cover - compiled
    a = abs(l)
    e = math.exp(-a)
    return (math.log1p(e) + a * e / (1.0 + e)) / 0.6931471805599453


def entropy_bits(logodds: np.ndarray) -> np.ndarray:
    """Per-cell entropy (bits) of a log-odds array, float64."""
    a = np.abs(np.asarray(logodds, dtype=np.float64))
    e = np.exp(-a)
    return (np.log1p(e) + a * e / (1.0 + e)) / LN2


def total_entropy_bits(logodds: np.ndarray) -> float:
    return float(entropy_bits(logodds).sum())


def information_bits(logodds: np.ndarray) -> float:
    """sum(1 - H): what the grid knows, in bits; unchanged by growing it with unknown cells."""
    return float((1.0 - entropy_bits(logodds)).sum())
