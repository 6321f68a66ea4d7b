"""Opening the configured python-can bus, and polling one without blocking. The driver that owns the bus, on
the robot and in the lock-step simulator alike, is ``driver.ScoutBaseDriver``."""
from __future__ import annotations

import can

from .config import BusConfig
from .protocol import Rx

BUS_ERRORS = (can.CanError, OSError)    # CanOperationError, ENOBUFS (OSError 105), bus-off surface as these


def open_bus(cfg: BusConfig) -> can.BusABC:
    """A python-can bus for ``cfg``. udp_multicast runs classic CAN frames (not FD) and stays on this host."""
    if cfg.interface == "udp_multicast":
        return can.Bus(interface="udp_multicast", channel=cfg.channel, port=cfg.port, hop_limit=cfg.hop_limit,
                       fd=False)
    if cfg.interface == "virtual":
        return can.Bus(interface="virtual", channel=cfg.channel)
    return can.Bus(interface="socketcan", channel=cfg.channel)


def poll(bus: can.BusABC, stamp_s: float, limit: int = 10_000) -> list[Rx]:
    """Everything pending on ``bus`` right now (non-blocking), stamped ``stamp_s``."""
    out = []
    for _ in range(limit):
        msg = bus.recv(timeout=0)
        if msg is None:
            break
        out.append((stamp_s, msg))
    return out
