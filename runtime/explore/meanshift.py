"""Mean-Shift with a flat kernel and sample weights: scikit-learn's algorithm, compiled.

``sklearn.cluster.MeanShift`` is the reference (the tests compare against it), but it has no sample weights and
costs ~400 ms on the bench scene's 3,000 frontier cells (a Python loop of radius queries per seed). The frontier
rescue clusters cells downsampled per group with their counts as weights, which needs weights; and it must take
well under a millisecond. So this module runs the same procedure in numba:

- seeds: ``bin_seeds`` is ``sklearn.cluster.get_bin_seeds`` (points rounded to a ``bin_size`` grid, bins with at
  least ``min_bin_freq`` members, the points themselves if every point has its own bin), with weights counting
  towards the frequency;
- per seed: repeatedly replace the mean by the (weighted) mean of the points within ``bandwidth`` (inclusive), until
  it moves by at most 1e-3 bandwidth or after ``max_iter`` iterations; the seed's intensity is the weight within
  the bandwidth at its last step, and a seed with no point within the bandwidth is dropped;
- post-processing: centres sorted by (intensity, coordinates) descending; each centre still kept removes every
  other centre within ``bandwidth`` of it.

With unit weights, the same seeds and the default merge radius (the bandwidth) the result equals scikit-learn's
``cluster_centers_`` (asserted in the tests). A smaller ``merge_radius`` keeps converged modes that lie between it
and a bandwidth apart, which scikit-learn would drop (the frontier rescue uses half a bandwidth; see rescue.py).
Neighbour queries use a bucket grid of cell size ``bandwidth`` (3 x 3 buckets per query).
"""
from __future__ import annotations

import math

import numba
import numpy as np


def bin_seeds(points: np.ndarray, bin_size: float, min_bin_freq: float = 1, weights: np.ndarray | None = None
              ) -> np.ndarray:
    """Seeds as ``sklearn.cluster.get_bin_seeds`` (weights add to a bin's frequency)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if bin_size == 0 or pts.shape[0] == 0:
        return pts
    binned = np.round(pts / bin_size)
    w = np.ones(pts.shape[0]) if weights is None else np.ascontiguousarray(weights, dtype=np.float64)
    lo = binned.min(axis=0)
    first = _first_of_bins(binned - lo, w, float(min_bin_freq))
    seeds = binned[first].astype(np.float32)
    if seeds.shape[0] == pts.shape[0]:
        return pts
    return (seeds * np.float32(bin_size)).astype(np.float64)


@numba.njit(cache=True, nogil=True)
def _first_of_bins(rel, w, min_freq):  # pragma: no cover - compiled
    """Index of the first point of every bin whose weight reaches ``min_freq`` (bins on a dense grid)."""
    n = rel.shape[0]
    nx = int(rel[:, 0].max()) + 1
    ny = int(rel[:, 1].max()) + 1
    first = np.full(nx * ny, -1, dtype=np.int64)
    freq = np.zeros(nx * ny, dtype=np.float64)
    for i in range(n):
        b = int(rel[i, 0]) * ny + int(rel[i, 1])
        if first[b] < 0:
            first[b] = i
        freq[b] += w[i]
    out = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        b = int(rel[i, 0]) * ny + int(rel[i, 1])
        if first[b] == i and freq[b] >= min_freq:
            out[m] = i
            m += 1
    return out[:m]


@numba.njit(cache=True, nogil=True)
def _extent(points, cell):  # pragma: no cover - compiled
    x0 = points[:, 0].min()
    y0 = points[:, 1].min()
    return x0, y0, int((points[:, 0].max() - x0) // cell) + 1, int((points[:, 1].max() - y0) // cell) + 1


@numba.njit(cache=True, nogil=True)
def _buckets(points, cell, x0, y0, nbx, nby):  # pragma: no cover - compiled
    n = points.shape[0]
    key = np.empty(n, dtype=np.int64)
    for i in range(n):
        bx = min(max(int(math.floor((points[i, 0] - x0) / cell)), 0), nbx - 1)
        by = min(max(int(math.floor((points[i, 1] - y0) / cell)), 0), nby - 1)
        key[i] = by * nbx + bx
    order = np.argsort(key, kind="mergesort")
    start = np.zeros(nbx * nby + 1, dtype=np.int64)
    for i in range(n):
        start[key[i] + 1] += 1
    for b in range(nbx * nby):
        start[b + 1] += start[b]
    return order, start


@numba.njit(cache=True, nogil=True)
def _shift_all(points, weights, seeds, bandwidth, max_iter, x0, y0, nbx, nby, order, start):  # pragma: no cover
    s = seeds.shape[0]
    out = np.empty((s, 2), dtype=np.float64)
    intensity = np.zeros(s, dtype=np.float64)
    r2 = bandwidth * bandwidth
    stop = 1e-3 * bandwidth
    for k in range(s):
        mx = seeds[k, 0]
        my = seeds[k, 1]
        it = 0
        while True:
            bx = int(math.floor((mx - x0) / bandwidth))
            by = int(math.floor((my - y0) / bandwidth))
            sw = 0.0
            sx = 0.0
            sy = 0.0
            for yy in range(max(by - 1, 0), min(by + 2, nby)):
                for xx in range(max(bx - 1, 0), min(bx + 2, nbx)):
                    b = yy * nbx + xx
                    for j in range(start[b], start[b + 1]):
                        p = order[j]
                        dx = points[p, 0] - mx
                        dy = points[p, 1] - my
                        if dx * dx + dy * dy <= r2:
                            w = weights[p]
                            sw += w
                            sx += w * points[p, 0]
                            sy += w * points[p, 1]
            intensity[k] = sw
            if sw == 0.0:
                break
            ox = mx
            oy = my
            mx = sx / sw
            my = sy / sw
            if math.sqrt((mx - ox) ** 2 + (my - oy) ** 2) <= stop or it == max_iter:
                break
            it += 1
        out[k, 0] = mx
        out[k, 1] = my
    return out, intensity


@numba.njit(cache=True, nogil=True)
def _post_process(means, intensity, bandwidth):  # pragma: no cover - compiled
    """scikit-learn's post-processing: drop seeds that found nothing, merge identical centres, sort by
    (intensity, x, y) descending, and let each kept centre remove the others within ``bandwidth`` (the merge
    radius)."""
    found = np.nonzero(intensity > 0)[0]
    means = means[found]
    intensity = intensity[found]
    order = np.argsort(-means[:, 1], kind="mergesort")             # stable sorts, least significant key first
    order = order[np.argsort(-means[order, 0], kind="mergesort")]
    order = order[np.argsort(-intensity[order], kind="mergesort")]
    n = order.shape[0]
    keep = np.ones(n, dtype=np.bool_)
    for a in range(1, n):                                            # identical centres are neighbours now
        i = order[a]
        j = order[a - 1]
        if means[i, 0] == means[j, 0] and means[i, 1] == means[j, 1]:
            keep[a] = False
    r2 = bandwidth * bandwidth
    for a in range(n):
        if keep[a]:
            i = order[a]
            for b in range(n):
                if b != a and keep[b]:
                    j = order[b]
                    if (means[j, 0] - means[i, 0]) ** 2 + (means[j, 1] - means[i, 1]) ** 2 <= r2:
                        keep[b] = False
    sel = order[keep]
    return means[sel], intensity[sel]


@numba.njit(cache=True, nogil=True)
def mean_shift_core(points, weights, seeds, bandwidth, max_iter, merge_radius):  # pragma: no cover - compiled
    """``mean_shift`` for contiguous float64 arrays, callable from other compiled code."""
    x0, y0, nbx, nby = _extent(points, bandwidth)
    order, start = _buckets(points, bandwidth, x0, y0, nbx, nby)
    means, intensity = _shift_all(points, weights, seeds, bandwidth, max_iter, x0, y0, nbx, nby, order, start)
    return _post_process(means, intensity, merge_radius)


def mean_shift(points: np.ndarray, bandwidth: float, weights: np.ndarray | None = None,
               seeds: np.ndarray | None = None, max_iter: int = 300, merge_radius: float | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """(centres (K, 2), intensity (K,)) in scikit-learn's order (strongest first). ``seeds`` default to the
    points (scikit-learn's ``bin_seeding=False``); ``merge_radius`` (default: the bandwidth, as scikit-learn)
    is how close a weaker centre may be to a kept one before it is dropped."""
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] == 0:
        return np.zeros((0, 2)), np.zeros(0)
    w = np.ones(pts.shape[0]) if weights is None else np.ascontiguousarray(weights, dtype=np.float64)
    sd = pts if seeds is None else np.ascontiguousarray(seeds, dtype=np.float64).reshape(-1, 2)
    merge = float(bandwidth if merge_radius is None else merge_radius)
    return mean_shift_core(pts, w, sd, float(bandwidth), int(max_iter), merge)


@numba.njit(cache=True, nogil=True)
def nearest_centre(points, centres):  # pragma: no cover - compiled
    """Index of the nearest centre for each point (scikit-learn's label assignment)."""
    n = points.shape[0]
    lab = np.empty(n, dtype=np.int64)
    for i in range(n):
        best = np.inf
        bj = -1
        for j in range(centres.shape[0]):
            d = (points[i, 0] - centres[j, 0]) ** 2 + (points[i, 1] - centres[j, 1]) ** 2
            if d < best:
                best = d
                bj = j
        lab[i] = bj
    return lab
