"""The python-can bus a replay hands the real Scout driver: it receives the capture's frames when they fall due
and records what the driver sends instead of sending it."""
from __future__ import annotations

import collections
from typing import Callable

import can

from .recording import candump_line


class ReplayBus(can.BusABC):
    """``deliver(frames)`` queues frames that are due; ``recv(timeout=0)`` hands them out in order and returns
    None when none is left (it never waits: the replay owns time). ``send`` writes the frame (counted in ``sent``) as a
    ``candump -L`` line (to ``sink``), direction T, stamped ``epoch_s + now_s()`` on the replay clock."""

    def __init__(self, now_s: Callable[[], float], sink: Callable[[str], object], epoch_s: float = 0.0,
                 channel: str = "can0") -> None:
        super().__init__(channel=channel)
        self.channel_info = "hexplore replay"
        self._now_s, self._sink, self._epoch_s, self._channel = now_s, sink, float(epoch_s), channel
        self._pending: collections.deque[can.Message] = collections.deque()
        self.sent_by_id: collections.Counter[int] = collections.Counter()
        self.delivered = 0
        self.sent = 0

    def deliver(self, frames: list[can.Message]) -> None:
        self._pending.extend(frames)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._pending:
            return None, False
        self.delivered += 1
        return self._pending.popleft(), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._sink(candump_line(self._epoch_s + self._now_s(), msg.arbitration_id, bytes(msg.data), False,
                                      is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                                      is_error_frame=msg.is_error_frame, channel=self._channel))
        self.sent_by_id[msg.arbitration_id] += 1
        self.sent += 1

    def shutdown(self) -> None:
        super().shutdown()
