"""The VLP-16 front end: received packets -> timed, mounted, self-filtered revolutions.

A plain stage with no sockets or clock of its own: the caller hands it packets (from UDP, the simulator's queue
or a capture) and gets revolutions back, so live, simulated and replayed runs drive the same code.
"""
from __future__ import annotations

from collections import Counter

import numpy as np

from runtime.messages import Event, Revolution, Severity

from .config import Vlp16Config
from .decode import DecodedBatch, Vlp16Decoder
from .filters import MountFilter
from .lidar_clock import LidarClock
from .packets import PositionPacket, decode_position
from .revolution import RevolutionAssembler
from .sources import Packet


class Vlp16FrontEnd:
    """``step(packets)`` -> completed revolutions; ``finish()`` at the end of a stream; ``take_events()``.

    With ``apply_mount`` the points come out in ``base_link`` with the self-filter box removed; without it they
    stay in the sensor frame (``hexplore lidar decode``). Per-point host times come from the LidarClock fed with
    the packets' receive stamps."""

    def __init__(self, config: Vlp16Config | None = None, apply_mount: bool = True) -> None:
        self.config = config or Vlp16Config()
        c = self.config
        self.decoder = Vlp16Decoder(c.model, c.min_range_m, c.max_range_m, backend=c.decoder)
        self.clock = LidarClock(c.clock)
        self.filter = MountFilter(c.mount, c.self_filter) if apply_mount else None
        self.assembler = RevolutionAssembler(c.revolution)
        self.stats: Counter[str] = Counter()
        self.position: PositionPacket | None = None
        self.last_batch: DecodedBatch | None = None
        self._events: list[Event] = []

    def step(self, packets: list[Packet]) -> list[Revolution]:
        data = []
        for p in packets:
            if p.port == self.config.position_port:
                self._position(p)
            else:
                data.append(p)
        if not data:
            return []
        self.stats["data_packets"] += len(data)
        batch = self.decoder.decode([p.payload for p in data], stamp_s=data[-1].stamp_s)
        self.last_batch = batch
        host = self._packet_host_times(data, batch.packet_toh_us)
        t_host = host[batch.packet_index] + batch.offset_s
        cloud, azimuth = batch.cloud, batch.azimuth_cdeg
        if self.filter is not None:
            cloud, keep = self.filter.apply(cloud)
            if len(cloud) != len(keep):
                azimuth, t_host = azimuth[keep], t_host[keep]
        return self.assembler.push(cloud, azimuth, t_host)

    def finish(self) -> list[Revolution]:
        rev = self.assembler.finish()
        return [] if rev is None else [rev]

    def take_events(self) -> list[Event]:
        out = self._events + self.decoder.take_events() + self.clock.take_events()
        self._events = []
        return sorted(out, key=lambda e: e.stamp_s)

    def _packet_host_times(self, data: list[Packet], packet_toh: np.ndarray) -> np.ndarray:
        host = np.full(len(data), np.nan)
        update = self.clock.update
        for i in np.flatnonzero(packet_toh >= 0).tolist():
            host[i] = update(data[i].stamp_s, int(packet_toh[i]))
        return host

    def _position(self, p: Packet) -> None:
        pos = decode_position(p.payload)
        if pos is None:
            self.stats["position_bad"] += 1
            return
        self.stats["position_packets"] += 1
        if self.position is None or pos.pps_status != self.position.pps_status:
            severity = Severity.INFO if pos.pps_status == 2 else Severity.WARNING
            self._events.append(Event(p.stamp_s, "vlp16", "pps_status", f"PPS {pos.pps_name}", severity))
        self.position = pos


def warm_up(config: Vlp16Config | None = None) -> int:
    """Run the front end once on two revolutions of synthetic packets, single and dual return, so the decoder's
    kernels are compiled (or loaded from numba's cache) before the robot's first packet; returns the revolutions
    assembled. The packets are ``bytes``, as a socket delivers them: the kernels see the same read-only buffers."""
    from .encode import encode_data_packet, steady_azimuths
    from . import packets as pk

    front = Vlp16FrontEnd(config)
    distance = np.full((pk.BLOCKS_PER_PACKET, 32), 1000, np.uint16)      # 2 m
    distance[:, ::5] = 0                                                 # some no-returns
    per_packet_s = pk.BLOCKS_PER_PACKET * 2 * pk.FIRING_SEQUENCE_US * 1e-6
    revolutions = 0
    for mode in (pk.RETURN_STRONGEST, pk.RETURN_DUAL):
        dual = mode == pk.RETURN_DUAL
        step_cdeg = per_packet_s / (2 if dual else 1) * 600.0 / 60.0 * pk.AZIMUTH_UNITS
        batch = []
        for i in range(int(2.2 * pk.AZIMUTH_UNITS / step_cdeg)):
            toh_us = int(i * per_packet_s * 1e6 / (2 if dual else 1))
            payload = encode_data_packet(steady_azimuths(i * step_cdeg, dual=dual), distance, toh_us=toh_us,
                                         return_mode=mode)
            batch.append(Packet(toh_us * 1e-6, payload, front.config.data_port))
        for start in range(0, len(batch), 40):
            revolutions += len(front.step(batch[start:start + 40]))
    return revolutions
