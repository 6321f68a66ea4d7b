"""Sensor time -> host time.

Without GPS the VLP-16's microseconds-past-the-hour follow its own free-running clock, unrelated to the host's. The
offset host - sensor is estimated as the running minimum of (receive time - sensor time): the packet that waited
least in the network and the kernel gives the tightest bound. The minimum leaks upward at ``drift_ppm`` so a sensor
clock slower than the host's is followed too. The hour rollover is unwrapped by taking, of the previous, current
and next hour, the reading closest to the last one (reordered packets around a rollover land in the right hour).

A sensor clock that jumps (GPS lock, power cycle) shows as a receive-minus-sensor step. A step down (packets
arriving "before" they were stamped) is a jump at once; a step up is a jump only when it lasts ``confirm_s``,
because a host stall looks the same for a moment. Either resets the estimate and is reported as an Event.
Live and replay use the same class: replay feeds the capture's receive stamps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from runtime.messages import Event, Severity

_HOUR_S = 3600.0


@dataclass(frozen=True)
class LidarClockConfig:
    jump_threshold_s: float = 0.5     # a receive-minus-sensor step larger than this is a clock jump
    confirm_s: float = 0.2            # how long a step up must last before it counts (host stalls are shorter)
    drift_ppm: float = 200.0          # leak of the running minimum: the largest sensor-vs-host rate error followed

    def __post_init__(self) -> None:
        if not self.jump_threshold_s > 0 or self.confirm_s < 0 or self.drift_ppm < 0:
            raise ValueError("jump_threshold_s must be > 0, confirm_s and drift_ppm >= 0")


class LidarClock:
    """Maps packet timestamps (us past the hour) to host seconds. ``update`` per received packet, in order."""

    def __init__(self, config: LidarClockConfig | None = None, source: str = "vlp16") -> None:
        self.config = config or LidarClockConfig()
        self.source = source
        self.offset_s = math.nan          # host - sensor (unwrapped) at minimum latency
        self.events: list[Event] = []
        self.jumps = 0
        self.rollovers = 0
        self._hour = 0                    # hours added to the sensor reading
        self._last_sensor_s = math.nan
        self._last_recv_s = math.nan
        self._step_up_since = math.nan

    def update(self, recv_s: float, toh_us: int) -> float:
        """Feed one packet (host receive time, its timestamp); return the host time of its timestamp."""
        sensor = self._unwrap(toh_us * 1e-6)
        lag = recv_s - sensor
        if math.isnan(self.offset_s):
            self.offset_s = lag
        else:
            self.offset_s += (recv_s - self._last_recv_s) * self.config.drift_ppm * 1e-6
            self._track(recv_s, lag)
        self._last_recv_s = recv_s
        self._last_sensor_s = sensor
        return sensor + self.offset_s

    def to_host(self, toh_us: int) -> float:
        """Host time of a sensor timestamp near the latest one, without updating the estimate."""
        if math.isnan(self.offset_s):
            return math.nan
        return self._nearest(toh_us * 1e-6)[0] + self.offset_s

    def take_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out

    # -- internals ----------------------------------------------------------------------------------------------
    def _nearest(self, toh_s: float) -> tuple[float, int]:
        """The unwrapped reading nearest the last one, and its hour."""
        if math.isnan(self._last_sensor_s):
            return toh_s, self._hour
        best = min((self._hour + d for d in (-1, 0, 1)),
                   key=lambda h: abs(h * _HOUR_S + toh_s - self._last_sensor_s))
        return best * _HOUR_S + toh_s, best

    def _unwrap(self, toh_s: float) -> float:
        sensor, hour = self._nearest(toh_s)
        if hour > self._hour:
            self.rollovers += 1
            self._hour = hour
        return sensor

    def _track(self, recv_s: float, lag: float) -> None:
        step = lag - self.offset_s
        threshold = self.config.jump_threshold_s
        if step < -threshold:
            self._jump(recv_s, lag, step)
        elif step < 0:
            self.offset_s = lag
            self._step_up_since = math.nan
        elif step > threshold:
            if math.isnan(self._step_up_since):
                self._step_up_since = recv_s
            elif recv_s - self._step_up_since >= self.config.confirm_s:
                self._jump(recv_s, lag, step)
        else:
            self._step_up_since = math.nan

    def _jump(self, recv_s: float, lag: float, step: float) -> None:
        self.jumps += 1
        self.offset_s = lag
        self._step_up_since = math.nan
        direction = "backward" if step > 0 else "forward"
        self.events.append(Event(recv_s, self.source, "clock_jump",
                                 f"sensor clock jumped {direction} by {abs(step):.6f} s; offset re-estimated",
                                 Severity.WARNING))
