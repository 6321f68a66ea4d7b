"""A python-can bus wrapper that logs what one party sees and sends, stamped on an injected clock."""
from __future__ import annotations

import can

from runtime.clock import Clock


class RecordingBus:
    """Delegates ``recv``/``send`` to ``bus`` and writes each frame to ``writer`` (a python-can Listener such as
    ``CanutilsLogWriter``) with ``is_rx`` kept and the timestamp set to ``epoch_s + clock.now()``, so a lock-step
    run's log carries simulated time, not the wall clock at which it happened to be computed."""

    def __init__(self, bus: can.BusABC, writer: can.Listener, clock: Clock, epoch_s: float = 0.0) -> None:
        self.bus, self.writer, self.clock, self.epoch_s = bus, writer, clock, epoch_s

    def _log(self, msg: can.Message, is_rx: bool) -> None:
        copy = can.Message(timestamp=self.epoch_s + self.clock.now(), arbitration_id=msg.arbitration_id,
                           is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                           is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=bytes(msg.data), is_rx=is_rx,
                           channel="can0")
        self.writer.on_message_received(copy)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.bus.recv(timeout=timeout)
        if msg is not None:
            self._log(msg, True)
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout=timeout)
        self._log(msg, False)

    def shutdown(self) -> None:
        self.bus.shutdown()
