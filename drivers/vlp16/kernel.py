"""The numba decode loop: one pass over a batch of raw packets, same rules and same float32 arithmetic as the
numpy path in ``decode.py`` (a test holds the two equal on random and mutated packets).

numba does not check array bounds, so every index here comes from a value validated first (azimuth <= 36000, where
36000, which real sensors emit at the wrap, is 0.00 deg; block
and slot counts fixed, distance indexing a 65536-entry table). Written for speed: the numpy path spends most of its
time in per-call overhead of ~30 array operations, which dominates at the live batch size (one revolution).
"""
from __future__ import annotations

import numpy as np
from numba import njit

# counter slots returned by the kernel (names match Vlp16Decoder.stats)
COUNT_NAMES = ("packet_bad_return_mode", "packet_unknown_product", "packet_bad_timestamp", "packet_no_valid_block",
               "packets_decoded", "block_bad_flag", "block_bad_azimuth", "block_unpaired", "blocks_decoded",
               "returns_zero", "returns_below_min_range", "returns_above_max_range", "returns_merged_dual",
               "points_out", "product_mismatch")
(BAD_MODE, UNKNOWN_PRODUCT, BAD_TOH, NO_BLOCK, DECODED, BAD_FLAG, BAD_AZ, UNPAIRED, BLOCKS, ZERO, BELOW, ABOVE,
 MERGED, POINTS, MISMATCH) = range(len(COUNT_NAMES))
FIRST_MISMATCH = len(COUNT_NAMES)        # extra slot: product byte of the first mismatching packet, +1
N_COUNTS = FIRST_MISMATCH + 1

_HOUR_US = 3_600_000_000
_UNITS = 36000


@njit(cache=True, nogil=True)
def _u16(buf, p, o):
    return np.int64(buf[p, o]) | (np.int64(buf[p, o + 1]) << 8)


@njit(cache=True, nogil=True)
def _reason(d, keep_range):
    """0 keep, 1 no return, 2 below the minimum range, 3 beyond the maximum."""
    if d == 0:
        return 1
    if d < keep_range[0]:
        return 2
    if d > keep_range[1]:
        return 3
    return 0


@njit(cache=True, nogil=True)
def _packet_rate(az, ok, block_t, fallback):
    """Azimuth units per second from the first and last usable block; ``fallback`` when they share a time."""
    first = -1
    last = -1
    for b in range(12):
        if ok[b]:
            if first < 0:
                first = b
            last = b
    span = block_t[last] - block_t[first]
    if span > 0:
        return np.float32((az[last] - az[first]) % _UNITS) / span, True
    return fallback, False


@njit(cache=True, nogil=True)
def decode_packets(buf, known_product, expected_product, keep_range, single, dual, cos_t, sin_t, fallback_rate,
                   out_f32, out_u8, out_az, out_pidx, out_toh, counts, packet_toh):
    """Decode ``buf`` (P, 1206) uint8 into the ``out_*`` arrays (capacity P * 384); return (points, last rate).

    ``keep_range`` = (lowest, highest) raw distance kept (2 mm units; the range filter as integers).
    ``single``/``dual`` are per-cell tables (laser, ring, cos_elev, sin_elev, vert_offset, dt_s, offset_s,
    block_t_s, block). ``out_f32`` rows: x, y, z, offset_s; ``out_u8`` rows: intensity, ring, laser, kind.
    """
    n = 0
    rate = fallback_rate
    az = np.zeros(12, np.int64)
    ok = np.zeros(12, np.bool_)
    for p in range(buf.shape[0]):
        mode = buf[p, 1204]
        product = buf[p, 1205]
        toh = _u16(buf, p, 1200) | (_u16(buf, p, 1202) << 16)
        if mode < 0x37 or mode > 0x39:
            counts[BAD_MODE] += 1
            continue
        if not known_product[product]:
            counts[UNKNOWN_PRODUCT] += 1
            continue
        if toh >= _HOUR_US:
            counts[BAD_TOH] += 1
            continue
        if product != expected_product:
            counts[MISMATCH] += 1
            if counts[FIRST_MISMATCH] == 0:
                counts[FIRST_MISMATCH] = product + 1
        is_dual = mode == 0x39
        usable = 0
        for b in range(12):
            o = b * 100
            flag_ok = buf[p, o] == 0xFF and buf[p, o + 1] == 0xEE
            az[b] = _u16(buf, p, o + 2)
            if az[b] == _UNITS:         # 360.00 deg, as real sensors emit it at the wrap: 0.00 deg
                az[b] = 0
            ok[b] = flag_ok and az[b] < _UNITS
            if not flag_ok:
                counts[BAD_FLAG] += 1
            elif not ok[b]:
                counts[BAD_AZ] += 1
        if is_dual:
            for k in range(6):
                if ok[2 * k] != ok[2 * k + 1]:
                    counts[UNPAIRED] += 1
                    ok[2 * k] = False
                    ok[2 * k + 1] = False
        for b in range(12):
            usable += ok[b]
        if usable == 0:
            counts[NO_BLOCK] += 1
            continue
        counts[DECODED] += 1
        counts[BLOCKS] += usable
        packet_toh[p] = toh
        t = dual if is_dual else single
        r, measured = _packet_rate(az, ok, t[7], rate)
        if measured:
            rate = r
        kind = np.uint8(2) if mode == 0x38 else np.uint8(1)
        if is_dual:
            n = _emit_dual(buf, p, toh, az, ok, r, t, keep_range, cos_t, sin_t, counts, n,
                           out_f32, out_u8, out_az, out_pidx, out_toh)
        else:
            n = _emit_single(buf, p, toh, az, ok, r, kind, t, keep_range, cos_t, sin_t, counts, n,
                             out_f32, out_u8, out_az, out_pidx, out_toh)
    counts[POINTS] += n
    return n, rate


@njit(cache=True, nogil=True)
def _emit(buf, p, toh, o, azb, rate, cell, kind, t, cos_t, sin_t, n, out_f32, out_u8, out_az, out_pidx, out_toh):
    """Write the return at byte offset ``o`` of packet ``p`` as point ``n`` (cell tables ``t``)."""
    a = np.int64(np.float32(azb) + rate * t[5][cell] + np.float32(36000.5)) - _UNITS
    while a >= _UNITS:              # at most twice (azimuth < 1 turn, interpolation < 1 turn); cheaper than %
        a -= _UNITS
    r = np.float32(_u16(buf, p, o)) * np.float32(0.002)
    flat = r * t[2][cell]
    out_f32[0, n] = flat * cos_t[a]
    out_f32[1, n] = -(flat * sin_t[a])
    out_f32[2, n] = r * t[3][cell] + t[4][cell]
    out_f32[3, n] = np.float32(t[6][cell])
    out_u8[0, n] = buf[p, o + 2]
    out_u8[1, n] = t[1][cell]
    out_u8[2, n] = t[0][cell]
    out_u8[3, n] = kind
    out_az[n] = a
    out_pidx[n] = p
    s = np.float64(toh) * 1e-6 + t[6][cell]
    out_toh[n] = s - 3600.0 if s >= 3600.0 else s
    return n + 1


@njit(cache=True, nogil=True)
def _emit_single(buf, p, toh, az, ok, rate, kind, t, keep_range, cos_t, sin_t, counts, n,
                 out_f32, out_u8, out_az, out_pidx, out_toh):
    for b in range(12):
        if not ok[b]:
            continue
        for j in range(32):
            o = b * 100 + 4 + 3 * j
            reason = _reason(_u16(buf, p, o), keep_range)
            if reason != 0:
                counts[ZERO + reason - 1] += 1
                continue
            n = _emit(buf, p, toh, o, az[b], rate, b * 32 + j, kind, t, cos_t, sin_t, n,
                      out_f32, out_u8, out_az, out_pidx, out_toh)
    return n


@njit(cache=True, nogil=True)
def _emit_dual(buf, p, toh, az, ok, rate, t, keep_range, cos_t, sin_t, counts, n,
               out_f32, out_u8, out_az, out_pidx, out_toh):
    """Even block = last return, odd block = strongest; an equal nonzero pair is one point of kind 3 (both)."""
    for k in range(6):
        if not ok[2 * k]:
            continue
        for j in range(32):
            o_last = 2 * k * 100 + 4 + 3 * j
            o_strong = o_last + 100
            d_last = _u16(buf, p, o_last)
            same = d_last == _u16(buf, p, o_strong)
            cell = k * 64 + 2 * j
            if same and d_last != 0:
                counts[MERGED] += 1
            else:
                reason = _reason(d_last, keep_range)
                if reason != 0:
                    counts[ZERO + reason - 1] += 1
                else:
                    n = _emit(buf, p, toh, o_last, az[2 * k], rate, cell, np.uint8(2), t, cos_t, sin_t, n,
                              out_f32, out_u8, out_az, out_pidx, out_toh)
            reason = _reason(_u16(buf, p, o_strong), keep_range)
            if reason != 0:
                counts[ZERO + reason - 1] += 1
                continue
            kind = np.uint8(3) if same else np.uint8(1)
            n = _emit(buf, p, toh, o_strong, az[2 * k + 1], rate, cell + 1, kind, t, cos_t, sin_t, n,
                      out_f32, out_u8, out_az, out_pidx, out_toh)
    return n
