"""Row means in compiled code that equal numpy's ``a.mean(axis=1)`` bit for bit.

The critics' costs are means over each rollout's poses. Moving them into numba kernels (one pass, no temporaries)
must not change a single bit of the costs, or the lock-step runs would no longer repeat their trajectories. numpy
sums a contiguous row pairwise (``pairwise_sum`` in its loops: below 8 values in order; up to 128 in eight
interleaved partial sums combined as ((0+1)+(2+3))+((4+5)+(6+7)), then the rest in order; above 128 the two halves
split at a multiple of 8, recursively), adds that to the identity 0.0 and divides by the count. ``row_mean`` does
exactly that; the tests compare it with numpy on many lengths.
"""
from __future__ import annotations

import numba
import numpy as np

BLOCK = 128                  # numpy's PW_BLOCKSIZE


@numba.njit(cache=True, nogil=True)
def _block_sum(a, lo, n):  # pragma: no cover - compiled
    """numpy's pairwise sum of a[lo:lo + n] for n <= BLOCK (the leaf of its recursion)."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@numba.njit(cache=True, nogil=True)
def pairwise_sum(a, lo, n):  # pragma: no cover - compiled
    """numpy's pairwise sum of a[lo:lo + n] (a 1-D float64 array). Above BLOCK numpy recurses on the two halves;
    here the same tree is walked with an explicit stack (numba's on-disk cache does not keep recursive functions
    reliably), adding each pair of partial sums exactly as the recursion would."""
    if n <= BLOCK:
        return _block_sum(a, lo, n)
    los = np.empty(64, np.int64)        # pending nodes; depth <= log2(n) levels, two entries per level
    ns = np.empty(64, np.int64)
    done = np.zeros(64, np.bool_)       # children already pushed
    vals = np.empty(64)                 # finished partial sums, in left-to-right order
    top, nv = 0, 0
    los[0], ns[0], done[0] = lo, n, False
    while top >= 0:
        m = ns[top]
        if m <= BLOCK:
            vals[nv] = _block_sum(a, los[top], m)
            nv += 1
            top -= 1
        elif done[top]:
            vals[nv - 2] = vals[nv - 2] + vals[nv - 1]      # left + right
            nv -= 1
            top -= 1
        else:
            done[top] = True
            m2 = m // 2
            m2 -= m2 % 8
            start = los[top]
            los[top + 1], ns[top + 1], done[top + 1] = start + m2, m - m2, False     # right, summed second
            los[top + 2], ns[top + 2], done[top + 2] = start, m2, False              # left, summed first
            top += 2
    return vals[0]


@numba.njit(cache=True, nogil=True)
def row_mean(a, n):  # pragma: no cover - compiled
    """``numpy.mean`` of the first n values of the 1-D float64 array a: (0.0 + pairwise sum) / n."""
    return (0.0 + pairwise_sum(a, 0, n)) / n
