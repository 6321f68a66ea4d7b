"""Opening the configured python-can bus, and driving the stage lock-step without threads.

``BusStepper`` is what the lock-step simulator uses: poll the bus non-blocking (``recv(timeout=0)`` until None),
stamp what arrived with ``now``, step the stage, send what it returns. Same stage, same bytes as the live driver.
"""
from __future__ import annotations

import can

from .config import BusConfig
from .protocol import Rx, ScoutDriverStage, StepOutput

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


class BusStepper:
    """One thread, one clock: ``step(now)`` = poll, stage.step, send. Bus errors become events."""

    def __init__(self, bus: can.BusABC, stage: ScoutDriverStage) -> None:
        self.bus = bus
        self.stage = stage

    def step(self, now: float) -> StepOutput:
        try:
            received = poll(self.bus, now)
        except BUS_ERRORS as exc:
            received = []
            err = self.stage.bus_error(now, f"recv: {type(exc).__name__}: {exc}")
        else:
            err = []
        out = self.stage.step(received, now)
        out.events[:0] = err
        self._send(out.frames, now, out)
        return out

    def shutdown(self, now: float) -> None:
        out = StepOutput()
        self._send(self.stage.shutdown(now), now, out)

    def _send(self, frames: list, now: float, out: StepOutput) -> None:
        for frame in frames:
            try:
                self.bus.send(frame)
            except BUS_ERRORS as exc:
                out.events += self.stage.bus_error(now, f"send: {type(exc).__name__}: {exc}")
                return
