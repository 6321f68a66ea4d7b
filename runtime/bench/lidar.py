"""Decode throughput, ours against velodyne_decoder on the same preloaded payloads in the same process.

Batches: the live batch is one revolution's worth of packets (~75 single-return packets at 600 rpm), as the live
front end decodes; "whole" decodes the entire capture in one call. velodyne_decoder runs in its two modes: the
batch API (``ScanDecoder`` on a prebuilt ``PacketVector``, its fastest) and the per-packet streaming API
(``StreamDecoder.decode``, how a live user feeds it). The ratio we report is against the faster of the two.
"""
from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from drivers.vlp16 import packets as pk
from drivers.vlp16.decode import Vlp16Decoder
from drivers.vlp16.replay import load_capture


@dataclass(frozen=True)
class Row:
    decoder: str
    batch: str
    packets: int           # packets decoded per timed pass
    median_pps: float
    best_pps: float


def packets_per_revolution(payloads: list[bytes]) -> int:
    raw = np.frombuffer(b"".join(payloads), dtype=pk.DATA_PACKET_DTYPE)
    az = raw["blocks"]["azimuth"][:, 0].astype(np.int64)
    turns = (np.diff(az) % pk.AZIMUTH_UNITS).sum() / pk.AZIMUTH_UNITS
    return max(1, int(round(len(payloads) / turns))) if turns > 0 else len(payloads)


def _time_round_robin(contenders: list[tuple[str, str, int, Callable[[], object]]], repeats: int) -> list[Row]:
    """Time every contender once per round, ``repeats`` rounds: load from others on a shared machine then hits
    all of them alike, so the ratios hold even when the absolute numbers wander."""
    for *_, fn in contenders:
        fn()                                   # warm-up: JIT, caches, first allocations
    times: list[list[float]] = [[] for _ in contenders]
    for _ in range(repeats):
        for k, (*_, fn) in enumerate(contenders):
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return [Row(name, batch, n, n / statistics.median(t), n / min(t))
            for (name, batch, n, _), t in zip(contenders, times)]


def run_bench(path: str | Path, batch: int | None = None, repeats: int = 30) -> dict:
    packets = [p for p in load_capture(path) if len(p.payload) == pk.DATA_PACKET_BYTES]
    if not packets:
        raise ValueError(f"{path}: no VLP-16 data packets")
    payloads = [p.payload for p in packets]
    batch = batch or packets_per_revolution(payloads)
    batches = [payloads[i:i + batch] for i in range(0, len(payloads) - batch + 1, batch)] or [payloads]
    n_live, n_all = sum(len(b) for b in batches), len(payloads)
    numba_dec, numpy_dec, whole_dec = Vlp16Decoder(), Vlp16Decoder(backend="numpy"), Vlp16Decoder()
    ours = [("hexplore (numba)", str(batch), n_live, lambda: [numba_dec.decode(b) for b in batches]),
            ("hexplore (numpy)", str(batch), n_live, lambda: [numpy_dec.decode(b) for b in batches]),
            ("hexplore (numba)", "whole", n_all, lambda: whole_dec.decode(payloads))]
    try:
        peer, peer_error = _peer_contenders(packets, batch, n_live), None
    except (RuntimeError, ValueError) as exc:   # e.g. it refuses a product byte other than 0x22
        peer, peer_error = [], " ".join(str(exc).split())
    rows = _time_round_robin(ours + peer, repeats)
    by = {(r.decoder, r.batch): r.median_pps for r in rows}
    live_peer = [r.median_pps for r in rows[len(ours):] if r.batch == str(batch)]
    return {"capture": str(path), "data_packets": n_all, "batch_packets": batch, "repeats": repeats,
            "rows": [r.__dict__ for r in rows], "peer_available": bool(peer), "peer_error": peer_error,
            "ratio_live_batch": by[("hexplore (numba)", str(batch))] / max(live_peer) if live_peer else None,
            "ratio_whole": (by[("hexplore (numba)", "whole")] / by[("velodyne_decoder ScanDecoder", "whole")]
                            if peer else None)}


def _peer_contenders(packets, batch: int, n_live: int) -> list:
    try:
        import velodyne_decoder as vd
    except ImportError:
        return []
    config = vd.Config(model=vd.Model.VLP16)
    live = packets[:n_live]
    vectors = [vd.PacketVector([vd.VelodynePacket(p.stamp_s, p.payload) for p in live[i:i + batch]])
               for i in range(0, n_live, batch)]
    whole = vd.PacketVector([vd.VelodynePacket(p.stamp_s, p.payload) for p in packets])
    scan = vd.ScanDecoder(config)
    scan.decode(vectors[0])            # raises here (not mid-timing) when it refuses the capture

    def stream() -> None:
        s = vd.StreamDecoder(config)
        for p in live:
            s.decode(p.stamp_s, p.payload)
        s.finish()

    return [("velodyne_decoder ScanDecoder", str(batch), n_live, lambda: [scan.decode(v) for v in vectors]),
            ("velodyne_decoder StreamDecoder", f"1 ({batch}/scan)", n_live, stream),
            ("velodyne_decoder ScanDecoder", "whole", len(packets), lambda: scan.decode(whole))]


def format_report(result: dict) -> str:
    lines = [f"bench lidar: {result['capture']}",
             f"  {result['data_packets']} data packets; live batch = {result['batch_packets']} packets "
             f"(one revolution); {result['repeats']} timed passes each; packets preloaded in memory",
             f"  {'decoder':32s} {'batch':>14s} {'packets/s median':>18s} {'best':>12s}"]
    for r in result["rows"]:
        lines.append(f"  {r['decoder']:32s} {r['batch']:>14s} {r['median_pps']:18,.0f} {r['best_pps']:12,.0f}")
    if result["peer_available"]:
        lines.append(f"  ratio ours/velodyne_decoder at the live batch: {result['ratio_live_batch']:.2f}x "
                     f"(against its faster mode); whole capture: {result['ratio_whole']:.2f}x")
    elif result["peer_error"]:
        lines.append(f"  velodyne_decoder failed on this capture: {result['peer_error']}")
    else:
        lines.append("  velodyne-decoder is not installed: no peer numbers (pip install velodyne-decoder)")
    lines.append("  (wall-clock timings on a shared machine: compare the ratio, not the absolute numbers)")
    return "\n".join(lines)
