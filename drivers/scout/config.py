"""Settings of the Scout-Mini base driver (the ``[base]`` table of a robot config), with documented defaults."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from runtime.config import positive

# python-can's udp_multicast default IPv4 group; give every simulator instance its own group or port.
DEFAULT_UDP_GROUP = "239.74.163.2"
DEFAULT_UDP_PORT = 43113


@dataclass(frozen=True)
class BusConfig:
    """Which python-can bus carries the base's frames.

    ``socketcan`` on the robot (bring can0 up at 500 kbit/s outside the process: the systemd CAN unit),
    ``virtual`` for tests in one process, ``udp_multicast`` for a simulator in another process (host-local:
    ``hop_limit`` 0 keeps the datagrams off the LAN).
    """
    interface: Literal["socketcan", "virtual", "udp_multicast"] = "socketcan"
    channel: str = "can0"              # socketcan device, virtual channel name, or multicast group address
    port: int = DEFAULT_UDP_PORT       # udp_multicast only
    hop_limit: int = 0                 # udp_multicast only: 0 = this host only

    def __post_init__(self) -> None:
        if self.interface == "udp_multicast" and self.hop_limit != 0:
            # the simulator's frames must never reach the robot's LAN
            raise ValueError("udp_multicast hop_limit must be 0 (host-local)")
        if not 0 < self.port < 65536:
            raise ValueError(f"port out of range ({self.port})")


@dataclass(frozen=True)
class BaseConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    command_rate_hz: float = 50.0      # 0x111 rate; the base wants one every 20 ms and stops after 500 ms
    mode_retry_s: float = 0.2          # resend 0x421 this often until 0x211 reports CAN mode
    mode_entry_timeout_s: float = 2.0  # report "mode_entry_timeout" when CAN mode is still unconfirmed (keeps trying)
    stale_periods: float = 5.0         # an input is fresh when seen within this many of its nominal periods
    command_timeout_s: float = 0.5     # a velocity command older than this is replaced by zero
    zero_when_stale: bool = True       # send zero while 0x211 or 0x221 is stale (the base may be unreachable)
    # Effective track width for 0x311 odometry: the geometric track from scout_ros's URDF. Skid steer scrubs, so the
    # real value is usually larger and depends on the floor: calibrate it (`hexplore can calibrate`).
    track_width_m: float = 0.4165
    reopen_backoff_min_s: float = 0.1  # after a bus error: first reopen delay, doubling per failure...
    reopen_backoff_max_s: float = 2.0  # ...up to this
    odometer_max_speed_mps: float = 5.0  # a counter step faster than this is a reset (power cycle), not motion
    # The I/O thread's nice relative to the process (Linux; lowering it needs CAP_SYS_NICE or systemd's LimitNICE=,
    # else an event and the process's own): on a shared machine its 20 ms slots then wake ahead of the map and
    # decision work. Measured with a busy process beside the run on 2 cores: 0x111 p99 21.8-21.9 ms at -10,
    # 23.1-28.1 ms at 0. 0 leaves it alone.
    io_thread_nice_offset: int = -10

    def __post_init__(self) -> None:
        for name in ("command_rate_hz", "mode_retry_s", "mode_entry_timeout_s", "stale_periods", "command_timeout_s",
                     "track_width_m", "reopen_backoff_min_s", "reopen_backoff_max_s", "odometer_max_speed_mps"):
            positive(name, getattr(self, name))
        if not -40 <= self.io_thread_nice_offset <= 0:
            raise ValueError(f"io_thread_nice_offset must be in [-40, 0] (got {self.io_thread_nice_offset})")
        if self.reopen_backoff_max_s < self.reopen_backoff_min_s:
            raise ValueError("reopen_backoff_max_s < reopen_backoff_min_s")

    @property
    def command_period_s(self) -> float:
        return 1.0 / self.command_rate_hz
