"""VLP-16 packet layout, geometry and timing (see ../shared/docs/vlp16-packets.md).

Everything here is a constant or a pure function of bytes. Layout facts from the VLP-16 manual (63-9243 Rev D,
pp. 52-60); conventions (timing table, vertical offset, ring order) chosen to match velodyne_decoder 3.1, the peer
decoder the tests hold us against.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DATA_PORT = 2368
POSITION_PORT = 8308
DATA_PACKET_BYTES = 1206
POSITION_PACKET_BYTES = 512

BLOCKS_PER_PACKET = 12
SLOTS_PER_BLOCK = 32          # two firing sequences of 16 lasers
LASERS = 16
BLOCK_FLAG = 0xEEFF           # bytes FF EE on the wire
AZIMUTH_UNITS = 36000         # 0.01 degree units per turn
DISTANCE_RESOLUTION_M = 0.002
HOUR_US = 3_600_000_000

RETURN_STRONGEST = 0x37
RETURN_LAST = 0x38
RETURN_DUAL = 0x39
RETURN_MODES = {RETURN_STRONGEST: "strongest", RETURN_LAST: "last", RETURN_DUAL: "dual"}

# return_kind values in decoded points (velodyne_decoder's return_type)
KIND_STRONGEST = 1
KIND_LAST = 2
KIND_BOTH = 3

# Factory (product) byte. Older VLP-16 firmware reports 0x21 (the HDL-32E value), so a mismatch is only noted.
PRODUCTS = {0x21: "HDL-32E", 0x22: "VLP-16", 0x24: "Puck Hi-Res", 0x28: "VLP-32C", 0x31: "Velarray", 0xA1: "VLS-128"}
MODEL_PRODUCT = {"vlp16": 0x22}

# Packed layout of one data packet; numpy structured dtypes are packed unless asked to align.
BLOCK_DTYPE = np.dtype([("flag", "<u2"), ("azimuth", "<u2"),
                        ("returns", [("distance", "<u2"), ("reflectivity", "u1")], (SLOTS_PER_BLOCK,))])
DATA_PACKET_DTYPE = np.dtype([("blocks", BLOCK_DTYPE, (BLOCKS_PER_PACKET,)), ("toh_us", "<u4"),
                              ("return_mode", "u1"), ("product", "u1")])
assert DATA_PACKET_DTYPE.itemsize == DATA_PACKET_BYTES

# Per-laser elevation, firing-order id 0..15 (manual p.54).
ELEVATION_DEG = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15], dtype=np.float64)
# Ring: 0 = lowest beam (argsort of the elevation), as velodyne_decoder reports it.
RING_OF_LASER = np.argsort(np.argsort(ELEVATION_DEG)).astype(np.uint8)
# The manual's vertical offset of each beam from the origin; velodyne_decoder derives it from the 41.91 mm focal
# distance as 41.91 mm * tan(-elevation), which reproduces the manual's table, and adds it to z.
VERTICAL_OFFSET_M = (0.04191 * np.tan(np.radians(-ELEVATION_DEG))).astype(np.float32)

FIRING_SEQUENCE_US = 55.296   # 16 firings of 2.304 us plus recharge
FIRING_US = 2.304


def firing_offsets_us() -> np.ndarray:
    """(12, 32) offset of each slot from the packet timestamp in single-return mode, in microseconds.

    Slot j of block b is laser j % 16 of firing sequence 2b + j // 16. In dual-return mode block pair (2k, 2k+1)
    uses row k.
    """
    b = np.arange(BLOCKS_PER_PACKET)[:, None]
    j = np.arange(SLOTS_PER_BLOCK)[None, :]
    return FIRING_SEQUENCE_US * (2 * b + j // LASERS) + FIRING_US * (j % LASERS)


@dataclass(frozen=True)
class PositionPacket:
    """A decoded 512-byte position (telemetry/GPS) packet."""
    toh_us: int           # microseconds past the top of the hour
    pps_status: int       # 0 absent, 1 synchronising, 2 locked, 3 error
    nmea: str             # the NMEA sentence without CR/LF ("" when none)
    temp_top_c: int       # newer firmware only (0 on older)
    temp_bottom_c: int

    @property
    def pps_name(self) -> str:
        return PPS_STATES.get(self.pps_status, f"unknown({self.pps_status})")


PPS_STATES = {0: "absent", 1: "synchronizing", 2: "locked", 3: "error"}
_POS_TOH = 198
_POS_PPS = 202
_POS_NMEA = 206
_POS_NMEA_LEN = 128


def decode_position(payload: bytes) -> PositionPacket | None:
    """Decode a position packet, or None when it is not one (wrong length, bad timestamp or PPS byte)."""
    if len(payload) != POSITION_PACKET_BYTES:
        return None
    toh = int.from_bytes(payload[_POS_TOH:_POS_TOH + 4], "little")
    pps = payload[_POS_PPS]
    if toh >= HOUR_US or pps > 3:
        return None
    raw = payload[_POS_NMEA:_POS_NMEA + _POS_NMEA_LEN].split(b"\x00", 1)[0]
    nmea = raw.decode("ascii", errors="replace").strip()
    return PositionPacket(toh_us=toh, pps_status=pps, nmea=nmea, temp_top_c=payload[0xBB],
                          temp_bottom_c=payload[0xBC])


def nmea_checksum_ok(sentence: str) -> bool:
    """True when an NMEA sentence's ``*HH`` checksum matches its body."""
    if not sentence.startswith("$") or "*" not in sentence:
        return False
    body, _, given = sentence[1:].partition("*")
    value = 0
    for ch in body.encode("ascii", errors="replace"):
        value ^= ch
    return given[:2].upper() == f"{value:02X}"


def rpm_from_azimuths(azimuth_cdeg: np.ndarray, toh_us: np.ndarray) -> float:
    """Mean rotation speed from per-packet first-block azimuths and timestamps (NaN with fewer than 2)."""
    if len(azimuth_cdeg) < 2:
        return math.nan
    turn = np.diff(azimuth_cdeg.astype(np.int64)) % AZIMUTH_UNITS
    dt = np.diff(toh_us.astype(np.int64)) % HOUR_US
    ok = dt > 0
    if not ok.any():
        return math.nan
    return float(turn[ok].sum() / AZIMUTH_UNITS / (dt[ok].sum() * 1e-6) * 60.0)
