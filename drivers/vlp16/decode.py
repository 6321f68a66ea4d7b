"""Vectorised VLP-16 data-packet decoder: many packets at once, numpy only, never raises on bad bytes.

Each packet is viewed as 384 "cells". In single-return mode a cell is one slot (block b, slot j). In dual-return
mode a cell is one candidate of a block pair: (pair k, slot j, c) with c = 0 the last return (even block) and c = 1
the strongest (odd block); an equal-distance pair becomes one point of kind "both" from the odd block, as
velodyne_decoder does. Per-cell constants (laser, ring, elevation, firing time, block) are tables, so the per-point
work is a handful of gathers and multiplies on the returns that survive the filters.

The conventions match velodyne_decoder 3.1 (the peer the tests hold us against): one rotation rate per packet from
the first and last usable block, azimuth rounded to 0.01 deg with float32 arithmetic, x = r cos(w) cos(a),
y = -r cos(w) sin(a), z = r sin(w) + vertical offset, a return kept when min_range <= r <= max_range.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from runtime.messages import Event, PointCloud, Severity

from . import kernel
from . import packets as pk

BACKENDS = ("numba", "numpy")

_CELLS = pk.BLOCKS_PER_PACKET * pk.SLOTS_PER_BLOCK      # 384
_NOMINAL_RATE = pk.AZIMUTH_UNITS * 10.0                 # 600 rpm in azimuth units per second
_REASON_KEEP, _REASON_ZERO, _REASON_BELOW, _REASON_ABOVE, _REASON_MERGED = range(5)
_RETURN_REASONS = ("returns_zero", "returns_below_min_range", "returns_above_max_range", "returns_merged_dual")
_PACKET_REASONS = ("packet_wrong_length", "packet_bad_return_mode", "packet_unknown_product",
                   "packet_bad_timestamp", "packet_no_valid_block")
_BLOCK_REASONS = ("block_bad_flag", "block_bad_azimuth", "block_unpaired")


@dataclass(frozen=True)
class DecodedBatch:
    """What one ``decode`` call returns: the points plus what is needed to time and cut them."""
    cloud: PointCloud            # sensor frame, firing order
    azimuth_cdeg: np.ndarray     # uint16 per point: interpolated firing azimuth, 0.01 deg, clockwise from +x
    packet_index: np.ndarray     # int32 per point: index into the payloads handed to decode()
    offset_s: np.ndarray         # float32 per point: firing time after its packet's timestamp
    packet_toh_us: np.ndarray    # int64 per payload: the packet's timestamp, -1 where the packet was dropped

    def __len__(self) -> int:
        return len(self.cloud)


@dataclass(frozen=True)
class _CellTables:
    """Per-cell constants for one return mode (arrays of length 384)."""
    block: np.ndarray        # int32, block index 0..11 the cell's measurement comes from
    laser: np.ndarray        # uint8
    ring: np.ndarray         # uint8
    cos_elev: np.ndarray     # float32
    sin_elev: np.ndarray     # float32
    vert_offset: np.ndarray  # float32
    dt_s: np.ndarray         # float32, firing time after the block's first firing (azimuth interpolation)
    offset_s: np.ndarray     # float64, firing time after the packet timestamp
    block_t_s: np.ndarray    # float32 (12,), time of each block's first firing after the packet timestamp


def _cell_tables(dual: bool) -> _CellTables:
    timing_s = (pk.firing_offsets_us() * 1e-6)                      # (12, 32) float64
    timing32 = timing_s.astype(np.float32)                           # velodyne_decoder keeps float32 timings
    cell = np.arange(_CELLS)
    if dual:
        pair, slot, cand = cell // 64, (cell // 2) % 32, cell % 2
        block, row = 2 * pair + cand, pair
    else:
        block, slot = cell // 32, cell % 32
        row = block
    laser = (slot % pk.LASERS).astype(np.uint8)
    elev = np.radians(pk.ELEVATION_DEG).astype(np.float32)
    rows = np.arange(pk.BLOCKS_PER_PACKET) // 2 if dual else np.arange(pk.BLOCKS_PER_PACKET)
    return _CellTables(
        block=block.astype(np.int32), laser=laser, ring=pk.RING_OF_LASER[laser],
        cos_elev=np.cos(elev)[laser], sin_elev=np.sin(elev)[laser], vert_offset=pk.VERTICAL_OFFSET_M[laser],
        dt_s=(timing32[row, slot] - timing32[row, 0]).astype(np.float32),
        offset_s=timing32[row, slot].astype(np.float64), block_t_s=timing32[rows, 0])


def _block_azimuths(raw: np.ndarray) -> np.ndarray:
    """(P, 12) block azimuths, 36000 (360.00 deg, which real sensors emit at the wrap) read as 0: as the numba
    loop reads them. Larger values are bad blocks, refused by ``_usable_blocks``."""
    azimuth = raw["blocks"]["azimuth"]
    return np.where(azimuth == pk.AZIMUTH_UNITS, np.uint16(0), azimuth)


def _kernel_tuple(t: _CellTables) -> tuple:
    """The tables in the order the numba loop indexes them."""
    return (t.laser, t.ring, t.cos_elev, t.sin_elev, t.vert_offset, t.dt_s, t.offset_s, t.block_t_s)


def _trig_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """cos/sin of every azimuth step over three turns, and the wrapped azimuth of each index. The numpy path
    indexes them with the rounded azimuth before wrapping (block azimuth < 1 turn, + at most 0.82 turn of
    interpolation, + 1 turn from velodyne_decoder's rounding offset); the numba loop wraps first."""
    k = np.arange(3 * pk.AZIMUTH_UNITS + 1000)
    wrapped = (k % pk.AZIMUTH_UNITS).astype(np.uint16)
    rad = (np.float32(0.01) * wrapped.astype(np.float32)) * np.float32(math.pi / 180.0)
    return np.cos(rad).astype(np.float32), np.sin(rad).astype(np.float32), wrapped


class Vlp16Decoder:
    """Decodes batches of VLP-16 data payloads (1206 B) into point clouds.

    Bad input is counted in ``stats`` by reason and skipped; ``decode`` never raises on packet contents. Counters
    add up: ``packets_in`` = ``packets_decoded`` + the ``packet_*`` drops; 12 x (``packets_decoded`` +
    ``packet_no_valid_block``) = ``blocks_decoded`` + the ``block_*`` drops; 32 x ``blocks_decoded`` =
    ``points_out`` + the ``returns_*`` counts. A product byte other than the configured model's is decoded with the
    model's geometry, counted as ``product_mismatch`` and reported once as an event.
    """

    def __init__(self, model: str = "vlp16", min_range_m: float = 0.1, max_range_m: float = 200.0,
                 backend: str = "numba") -> None:
        if model not in pk.MODEL_PRODUCT:
            raise ValueError(f"unknown lidar model {model!r} (known: {', '.join(pk.MODEL_PRODUCT)})")
        if not 0 <= min_range_m < max_range_m:
            raise ValueError(f"need 0 <= min_range_m < max_range_m (got {min_range_m}, {max_range_m})")
        if backend not in BACKENDS:
            raise ValueError(f"unknown decoder backend {backend!r} (known: {', '.join(BACKENDS)})")
        self.model = model
        self.backend = backend
        self.expected_product = pk.MODEL_PRODUCT[model]
        self.stats: Counter[str] = Counter()
        self.events: list[Event] = []
        self._mismatch_reported = False
        self._fallback_rate = _NOMINAL_RATE
        self._tables = {False: _cell_tables(False), True: _cell_tables(True)}
        self._cos, self._sin, self._wrapped = _trig_tables()
        raw_m = np.arange(65536, dtype=np.float32) * np.float32(pk.DISTANCE_RESOLUTION_M)
        reason = np.full(65536, _REASON_KEEP, dtype=np.uint8)
        reason[raw_m < np.float32(min_range_m)] = _REASON_BELOW
        reason[raw_m > np.float32(max_range_m)] = _REASON_ABOVE
        reason[0] = _REASON_ZERO
        self._reason_of_distance = reason
        kept = np.flatnonzero(reason == _REASON_KEEP)       # the filter is a contiguous range of raw distances
        self._keep_range = np.array([kept[0], kept[-1]] if len(kept) else [65536, 0], dtype=np.int64)
        self._known_products = np.array(sorted(pk.PRODUCTS), dtype=np.uint8)
        self._known_product_mask = np.isin(np.arange(256), self._known_products)
        self._kernel_tables = {d: _kernel_tuple(self._tables[d]) for d in (False, True)}

    # -- public -------------------------------------------------------------------------------------------------
    def decode(self, payloads: Sequence[bytes], stamp_s: float = math.nan) -> DecodedBatch:
        """Decode data payloads; ``stamp_s`` stamps the cloud and any event."""
        n = len(payloads)
        self.stats["packets_in"] += n
        good = [i for i, p in enumerate(payloads) if len(p) == pk.DATA_PACKET_BYTES]
        self.stats["packet_wrong_length"] += n - len(good)
        if not good:
            return self._empty(stamp_s, np.full(n, -1, dtype=np.int64))
        data = b"".join(payloads) if len(good) == n else b"".join(payloads[i] for i in good)
        original = np.asarray(good, dtype=np.int32) if len(good) < n else None
        if self.backend == "numba":
            return self._decode_numba(data, original, n, stamp_s)
        return self._decode_numpy(data, original, n, stamp_s)

    def take_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out

    def drops(self) -> dict[str, int]:
        """Dropped packets, blocks and returns by reason (only the nonzero ones)."""
        names = _PACKET_REASONS + _BLOCK_REASONS + _RETURN_REASONS[1:3]
        return {k: self.stats[k] for k in names if self.stats[k]}

    # -- numba path ---------------------------------------------------------------------------------------------
    def _decode_numba(self, data: bytes, original: np.ndarray | None, n: int, stamp_s: float) -> DecodedBatch:
        buf = np.frombuffer(data, dtype=np.uint8).reshape(-1, pk.DATA_PACKET_BYTES)
        cap = len(buf) * _CELLS
        f32, u8 = np.empty((4, cap), np.float32), np.empty((4, cap), np.uint8)
        az, pidx, toh = np.empty(cap, np.uint16), np.empty(cap, np.int32), np.empty(cap, np.float64)
        counts = np.zeros(kernel.N_COUNTS, np.int64)
        packet_toh = np.full(len(buf), -1, dtype=np.int64)
        m, rate = kernel.decode_packets(
            buf, self._known_product_mask, self.expected_product, self._keep_range,
            self._kernel_tables[False], self._kernel_tables[True], self._cos, self._sin,
            np.float32(self._fallback_rate), f32, u8, az, pidx, toh, counts, packet_toh)
        self._fallback_rate = float(rate)
        for name, value in zip(kernel.COUNT_NAMES, counts[:len(kernel.COUNT_NAMES)].tolist()):
            if value:
                self.stats[name] += value
        if counts[kernel.FIRST_MISMATCH]:
            self._note_mismatch(int(counts[kernel.FIRST_MISMATCH]) - 1, stamp_s)
        if original is not None:   # map back to the caller's indices (wrong-length payloads were left out)
            pidx[:m] = original[pidx[:m]]
            full = np.full(n, -1, dtype=np.int64)
            full[original] = packet_toh
            packet_toh = full
        cloud = PointCloud(stamp_s, f32[0, :m], f32[1, :m], f32[2, :m], u8[0, :m], u8[1, :m], u8[2, :m], toh[:m],
                           u8[3, :m])
        return DecodedBatch(cloud, az[:m], pidx[:m], f32[3, :m], packet_toh)

    # -- numpy path ---------------------------------------------------------------------------------------------
    def _decode_numpy(self, data: bytes, original: np.ndarray | None, n: int, stamp_s: float) -> DecodedBatch:
        raw = np.frombuffer(data, dtype=pk.DATA_PACKET_DTYPE)
        original = np.arange(n, dtype=np.int32) if original is None else original
        packet_toh = np.full(n, -1, dtype=np.int64)
        keep = self._check_packets(raw, stamp_s)
        raw, original = raw[keep], original[keep]
        usable = self._usable_blocks(raw)
        some = usable.any(axis=1)
        self.stats["packet_no_valid_block"] += int((~some).sum())
        raw, original, usable = raw[some], original[some], usable[some]
        self.stats["packets_decoded"] += len(raw)
        self.stats["blocks_decoded"] += int(usable.sum())
        packet_toh[original] = raw["toh_us"]
        if len(raw) == 0:
            return self._empty(stamp_s, packet_toh)
        dual = raw["return_mode"] == pk.RETURN_DUAL
        # rates in packet order, before a mixed batch is split by mode: a packet that cannot measure its own rate
        # borrows the previous packet's, whatever its mode (as the numba loop does)
        rate = self._rates(_block_azimuths(raw), usable, dual)
        if dual.all() or not dual.any():
            parts = [self._decode_group(raw, original, usable, bool(dual[0]), rate)]
        else:
            parts = [self._decode_group(raw[m], original[m], usable[m], d, rate[m])
                     for d, m in ((False, ~dual), (True, dual))]
        return self._assemble(parts, stamp_s, packet_toh)

    def _note_mismatch(self, product: int, stamp_s: float) -> None:
        if self._mismatch_reported:
            return
        self._mismatch_reported = True
        self.events.append(Event(
            stamp_s, "vlp16", "product_mismatch",
            f"packets report product 0x{product:02x} ({pk.PRODUCTS.get(product, '?')}); decoding as "
            f"{self.model} (0x{self.expected_product:02x}) as configured", Severity.WARNING))

    def _check_packets(self, raw: np.ndarray, stamp_s: float) -> np.ndarray:
        mode, product, toh = raw["return_mode"], raw["product"], raw["toh_us"]
        mode_ok = (mode >= pk.RETURN_STRONGEST) & (mode <= pk.RETURN_DUAL)
        product_ok = mode_ok & self._known_product_mask[product]
        toh_ok = product_ok & (toh < pk.HOUR_US)
        self.stats["packet_bad_return_mode"] += int((~mode_ok).sum())
        self.stats["packet_unknown_product"] += int((mode_ok & ~product_ok).sum())
        self.stats["packet_bad_timestamp"] += int((product_ok & ~toh_ok).sum())
        mismatch = toh_ok & (product != self.expected_product)
        if mismatch.any():
            self.stats["product_mismatch"] += int(mismatch.sum())
            self._note_mismatch(int(product[mismatch][0]), stamp_s)
        return toh_ok

    def _usable_blocks(self, raw: np.ndarray) -> np.ndarray:
        """(P, 12) blocks with a good flag and azimuth; in dual mode both blocks of a pair must be good."""
        blocks = raw["blocks"]
        flag_ok = blocks["flag"] == pk.BLOCK_FLAG
        ok = flag_ok & (blocks["azimuth"] <= pk.AZIMUTH_UNITS)      # 36000 is 0.00 deg (see _block_azimuths)
        self.stats["block_bad_flag"] += int((~flag_ok).sum())
        self.stats["block_bad_azimuth"] += int((flag_ok & ~ok).sum())
        dual = raw["return_mode"] == pk.RETURN_DUAL
        if dual.any():
            pair_ok = np.repeat(ok[:, 0::2] & ok[:, 1::2], 2, axis=1)
            unpaired = ok & ~pair_ok & dual[:, None]
            self.stats["block_unpaired"] += int(unpaired.sum())
            ok = ok & ~unpaired
        return ok

    # -- decoding -----------------------------------------------------------------------------------------------
    def _rates(self, azimuth: np.ndarray, usable: np.ndarray, dual: np.ndarray) -> np.ndarray:
        """Rotation rate per packet (azimuth units/s, float32) from the first and last usable blocks, each packet
        timed by its own mode's block times."""
        rows = np.arange(len(usable))
        first = np.argmax(usable, axis=1)
        last = pk.BLOCKS_PER_PACKET - 1 - np.argmax(usable[:, ::-1], axis=1)
        turn = (azimuth[rows, last].astype(np.int32) - azimuth[rows, first]) % pk.AZIMUTH_UNITS
        single_t, dual_t = self._tables[False].block_t_s, self._tables[True].block_t_s
        span = np.where(dual, dual_t[last] - dual_t[first], single_t[last] - single_t[first])
        good = span > 0
        rate = np.full(len(usable), np.float32(self._fallback_rate), dtype=np.float32)
        rate[good] = turn[good].astype(np.float32) / span[good]
        if not good.all():
            # one usable block (or pair): carry the last measured rate forward, as the numba loop does
            last_good = np.maximum.accumulate(np.where(good, rows, -1))
            borrow = ~good & (last_good >= 0)
            rate[borrow] = rate[last_good[borrow]]
        if good.any():
            self._fallback_rate = float(rate[np.flatnonzero(good)[-1]])
        return rate

    def _cells(self, raw: np.ndarray, usable: np.ndarray, dual: bool) -> tuple[np.ndarray, ...]:
        """(P, 384) distance, reflectivity, reason and kind of every cell."""
        returns = raw["blocks"]["returns"]
        dist, refl = returns["distance"], returns["reflectivity"]             # (P, 12, 32)
        reason = self._reason_of_distance[dist]
        reason[~usable] = 255                                                  # not counted, not kept
        if not dual:
            kind_value = np.where(raw["return_mode"] == pk.RETURN_LAST, pk.KIND_LAST, pk.KIND_STRONGEST)
            kind = np.broadcast_to(kind_value.astype(np.uint8)[:, None], (len(raw), _CELLS))
            return dist.reshape(-1, _CELLS), refl.reshape(-1, _CELLS), reason.reshape(-1, _CELLS), kind
        last_d, strong_d = dist[:, 0::2], dist[:, 1::2]                       # (P, 6, 32)
        same = last_d == strong_d
        reason_last = reason[:, 0::2].copy()
        reason_last[same & (last_d != 0) & (reason_last != 255)] = _REASON_MERGED
        kind = np.stack([np.full(same.shape, pk.KIND_LAST, np.uint8),
                         np.where(same, pk.KIND_BOTH, pk.KIND_STRONGEST).astype(np.uint8)], axis=-1)
        stack = lambda a, b: np.stack([a, b], axis=-1).reshape(-1, _CELLS)   # noqa: E731
        return (stack(last_d, strong_d), stack(refl[:, 0::2], refl[:, 1::2]),
                stack(reason_last, reason[:, 1::2]), kind.reshape(-1, _CELLS))

    def _decode_group(self, raw: np.ndarray, original: np.ndarray, usable: np.ndarray, dual: bool,
                      rate: np.ndarray) -> dict:
        t = self._tables[dual]
        dist, refl, reason, kind = self._cells(raw, usable, dual)
        counts = np.bincount(reason.ravel(), minlength=256)
        for code, name in enumerate(_RETURN_REASONS, start=1):
            self.stats[name] += int(counts[code])
        idx = np.flatnonzero(reason == _REASON_KEEP)
        self.stats["points_out"] += len(idx)
        p, cell = idx // _CELLS, idx % _CELLS
        azimuth = _block_azimuths(raw)
        block_az = azimuth.astype(np.float32).ravel()[p * pk.BLOCKS_PER_PACKET + t.block[cell]]
        # velodyne_decoder: lround(block_azimuth + rate * dt + 36000); kept unwrapped to index the 2-turn tables
        turned = (block_az + rate[p] * t.dt_s[cell] + np.float32(pk.AZIMUTH_UNITS + 0.5)).astype(np.int32)
        r = dist.ravel()[idx].astype(np.float32) * np.float32(pk.DISTANCE_RESOLUTION_M)
        r_flat = r * t.cos_elev[cell]
        toh_s = raw["toh_us"].astype(np.float64)[p] * 1e-6 + t.offset_s[cell]
        return dict(
            x=r_flat * self._cos[turned], y=-(r_flat * self._sin[turned]),
            z=r * t.sin_elev[cell] + t.vert_offset[cell],
            intensity=refl.ravel()[idx], ring=t.ring[cell], laser=t.laser[cell], toh_s=toh_s,
            return_kind=kind.ravel()[idx] if dual else kind[:, 0][p], azimuth_cdeg=self._wrapped[turned],
            packet_index=original[p], offset_s=t.offset_s[cell].astype(np.float32))

    def _assemble(self, parts: list[dict], stamp_s: float, packet_toh: np.ndarray) -> DecodedBatch:
        if len(parts) == 1:
            a = parts[0]
        else:  # mixed return modes in one batch: merge back into packet (firing) order
            a = {k: np.concatenate([part[k] for part in parts]) for k in parts[0]}
            order = np.argsort(a["packet_index"], kind="stable")
            a = {k: v[order] for k, v in a.items()}
        toh = a["toh_s"]
        if (packet_toh > pk.HOUR_US - 2000).any():      # a packet stamped in the hour's last 2 ms may fire past it
            toh = np.where(toh >= 3600.0, toh - 3600.0, toh)
        cloud = PointCloud(stamp_s, a["x"], a["y"], a["z"], a["intensity"], a["ring"], a["laser"], toh,
                           a["return_kind"])
        return DecodedBatch(cloud, a["azimuth_cdeg"], a["packet_index"].astype(np.int32), a["offset_s"],
                            packet_toh)

    def _empty(self, stamp_s: float, packet_toh: np.ndarray) -> DecodedBatch:
        f4, u1 = np.zeros(0, np.float32), np.zeros(0, np.uint8)
        cloud = PointCloud(stamp_s, f4, f4.copy(), f4.copy(), u1, u1.copy(), u1.copy(), np.zeros(0), u1.copy())
        return DecodedBatch(cloud, np.zeros(0, np.uint16), np.zeros(0, np.int32), f4.copy(), packet_toh)
