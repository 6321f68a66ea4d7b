"""Whole-capture helpers behind ``hexplore lidar info|decode``: run a capture through the front end (the same code
as live, fed with the capture's receive stamps) and summarise or export what came out."""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runtime.messages import Event, Revolution

from . import packets as pk
from .config import Vlp16Config
from .pcap import PcapReader
from .pipeline import Vlp16FrontEnd
from .sources import PcapSource

_BATCH = 2000


@dataclass
class CaptureRun:
    """What a capture produced: revolutions in order plus everything counted on the way."""
    path: Path
    revolutions: list[Revolution]
    front: Vlp16FrontEnd
    reader: PcapReader
    source_stats: Counter
    events: list[Event]
    data_packets: int = 0
    position_packets: int = 0
    first_stamp_s: float = float("nan")
    last_stamp_s: float = float("nan")
    header: dict = field(default_factory=dict)   # per data packet: mode, product, azimuth0, toh (numpy arrays)

    @property
    def points(self) -> int:
        return sum(len(r.points) for r in self.revolutions)


def run_capture(path: str | Path, config: Vlp16Config | None = None, apply_mount: bool = False) -> CaptureRun:
    """Decode a capture (raises PcapError / OSError only for a file that is not a readable capture)."""
    config = config or Vlp16Config()
    source = PcapSource(path, config.data_port, config.position_port)
    front = Vlp16FrontEnd(config, apply_mount=apply_mount)
    revs: list[Revolution] = []
    heads: list[np.ndarray] = []
    first = last = float("nan")
    n_data = n_pos = 0
    while batch := source.read(_BATCH):
        if math.isnan(first):
            first = batch[0].stamp_s
        last = batch[-1].stamp_s
        data = [p.payload for p in batch if p.port != config.position_port]
        n_data += len(data)
        n_pos += len(batch) - len(data)
        heads.append(_headers(data))
        revs.extend(front.step(batch))
    revs.extend(front.finish())
    header = {k: np.concatenate([h[k] for h in heads]) for k in heads[0].dtype.names} if heads else {}
    return CaptureRun(Path(path), revs, front, source.reader, source.stats, front.take_events(), n_data, n_pos,
                      first, last, header)


def _headers(payloads: list[bytes]) -> np.ndarray:
    """Return mode, product, first azimuth and timestamp of each well-sized data payload."""
    good = [p for p in payloads if len(p) == pk.DATA_PACKET_BYTES]
    out = np.zeros(len(good), dtype=[("mode", "u1"), ("product", "u1"), ("azimuth", "<u2"), ("toh", "<u4")])
    if good:
        raw = np.frombuffer(b"".join(good), dtype=pk.DATA_PACKET_DTYPE)
        out["mode"], out["product"] = raw["return_mode"], raw["product"]
        out["azimuth"], out["toh"] = raw["blocks"]["azimuth"][:, 0], raw["toh_us"]
    return out


def capture_arrays(run: CaptureRun) -> dict[str, np.ndarray]:
    """The npz arrays of ``hexplore lidar decode``: the contract fields plus ``t_host`` (LidarClock seconds)."""
    revs = run.revolutions
    if not revs:
        f4, u1 = np.zeros(0, np.float32), np.zeros(0, np.uint8)
        return dict(x=f4, y=f4, z=f4, intensity=u1, ring=u1, laser=u1, t=np.zeros(0), scan=np.zeros(0, np.int32),
                    return_kind=u1, t_host=np.zeros(0))
    cat = lambda name: np.concatenate([getattr(r.points, name) for r in revs])   # noqa: E731
    return dict(
        x=cat("x_m").astype(np.float32), y=cat("y_m").astype(np.float32), z=cat("z_m").astype(np.float32),
        intensity=cat("intensity").astype(np.uint8), ring=cat("ring").astype(np.uint8),
        laser=cat("laser").astype(np.uint8), t=cat("toh_s").astype(np.float64),
        scan=np.concatenate([np.full(len(r.points), r.index, np.int32) for r in revs]),
        return_kind=cat("return_kind").astype(np.uint8), t_host=np.concatenate([r.t_host_s for r in revs]))


def summarize_capture(path: str | Path, config: Vlp16Config | None = None) -> dict:
    """Packets by kind, return mode, product, rpm, duration, points, revolutions, drops by reason."""
    run = run_capture(path, config)
    h = run.header
    dec = run.front.decoder
    modes = Counter(pk.RETURN_MODES.get(int(m), f"0x{int(m):02x}") for m in h.get("mode", []))
    products = Counter(f"0x{int(p):02x} {pk.PRODUCTS.get(int(p), 'unknown')}" for p in h.get("product", []))
    ok = (h["azimuth"] < pk.AZIMUTH_UNITS) & (h["toh"] < pk.HOUR_US) if h else np.zeros(0, bool)
    rpm = pk.rpm_from_azimuths(h["azimuth"][ok], h["toh"][ok]) if h else float("nan")
    toh = h["toh"][ok].astype(np.int64) if h else np.zeros(0, np.int64)
    sensor_span = float((np.diff(toh) % pk.HOUR_US).sum() * 1e-6) if len(toh) > 1 else 0.0
    drops = dict(dec.drops())
    drops.update({k: v for k, v in run.reader.stats.items() if k.startswith("skipped")})
    drops.update({k: v for k, v in run.source_stats.items() if k.startswith("skipped")})
    if run.front.stats["position_bad"]:
        drops["position_bad"] = run.front.stats["position_bad"]
    pos = run.front.position
    return {
        "file": str(run.path), "format": run.reader.format, "truncated": run.reader.truncated,
        "corrupt": run.reader.corrupt, "records": run.reader.stats["records"],
        "packets": {"data": run.data_packets, "position": run.position_packets,
                    "other": run.reader.stats["records"] - run.data_packets - run.position_packets},
        "return_mode": dict(modes), "product": dict(products), "product_mismatch": dec.stats["product_mismatch"],
        "rpm": None if math.isnan(rpm) else round(rpm, 1),
        "duration_s": round(run.last_stamp_s - run.first_stamp_s, 6) if run.data_packets else 0.0,
        "sensor_span_s": round(sensor_span, 6),
        "points": run.points,
        "revolutions": {"total": len(run.revolutions),
                        "complete": sum(not (r.partial_start or r.partial_end) for r in run.revolutions),
                        "partial": sum(r.partial_start or r.partial_end for r in run.revolutions)},
        "drops": drops,
        "position": None if pos is None else {"pps": pos.pps_name, "nmea": pos.nmea,
                                              "nmea_checksum_ok": pk.nmea_checksum_ok(pos.nmea)},
        "clock_jumps": run.front.clock.jumps,
        "events": [f"{e.kind}: {e.detail}" for e in run.events],
    }
