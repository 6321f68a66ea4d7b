"""Build VLP-16 packets from field values: the inverse of the decoder, for tests and tools that need exact bytes."""
from __future__ import annotations

import numpy as np

from . import packets as pk


def encode_data_packet(azimuth_cdeg, distance_raw, reflectivity=None, toh_us: int = 0,
                       return_mode: int = pk.RETURN_STRONGEST, product: int = 0x22, flags=None) -> bytes:
    """A 1206-byte data packet. ``azimuth_cdeg``: 12 block azimuths (0.01 deg); ``distance_raw``: (12, 32) in 2 mm
    units; ``reflectivity``: (12, 32) (default 100); ``flags``: 12 block flags (default 0xEEFF)."""
    raw = np.zeros(1, dtype=pk.DATA_PACKET_DTYPE)
    blocks = raw["blocks"][0]
    blocks["flag"] = pk.BLOCK_FLAG if flags is None else np.asarray(flags, dtype=np.uint16)
    blocks["azimuth"] = np.asarray(azimuth_cdeg, dtype=np.uint16)
    blocks["returns"]["distance"] = np.asarray(distance_raw, dtype=np.uint16)
    blocks["returns"]["reflectivity"] = 100 if reflectivity is None else np.asarray(reflectivity, dtype=np.uint8)
    raw["toh_us"], raw["return_mode"], raw["product"] = toh_us, return_mode, product
    return raw.tobytes()


def steady_azimuths(start_cdeg: float, rpm: float = 600.0, dual: bool = False) -> np.ndarray:
    """The 12 block azimuths of a packet on a sensor turning at ``rpm`` (dual: pairs share an azimuth)."""
    per_block_s = 2 * pk.FIRING_SEQUENCE_US * 1e-6
    blocks = np.arange(pk.BLOCKS_PER_PACKET) // 2 if dual else np.arange(pk.BLOCKS_PER_PACKET)
    return np.round(start_cdeg + blocks * per_block_s * rpm / 60.0 * pk.AZIMUTH_UNITS).astype(np.int64) % 36000


def encode_position_packet(toh_us: int, pps_status: int = 2, nmea: str = "") -> bytes:
    """A 512-byte position packet with the given timestamp, PPS state and NMEA sentence."""
    out = bytearray(pk.POSITION_PACKET_BYTES)
    out[198:202] = int(toh_us).to_bytes(4, "little")
    out[202] = pps_status
    sentence = (nmea + "\r\n").encode("ascii") if nmea else b""
    out[206:206 + len(sentence)] = sentence[:128]
    return bytes(out)
