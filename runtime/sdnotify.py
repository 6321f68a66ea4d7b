"""sd_notify(3) by hand: a datagram to ``$NOTIFY_SOCKET`` (systemd's ``Type=notify`` protocol), no dependency.

    n = Notifier.from_environ()          # disabled (every call a no-op) when NOTIFY_SOCKET is unset
    n.notify("READY=1", "STATUS=exploring")
    watchdog_interval_s()                # WatchdogSec= of the unit, from WATCHDOG_USEC (+ WATCHDOG_PID), or None

The socket is an AF_UNIX datagram socket: a path, or an abstract name written with a leading ``@``. Sends never
block and never raise (a full or vanished socket is counted in ``errors``): the caller is the robot's main tick.
"""
from __future__ import annotations

import os
import socket
from typing import Mapping


def notify_address(environ: Mapping[str, str] = os.environ) -> str | bytes | None:
    """The address to send to (abstract names as bytes starting with NUL), or None when not under systemd or when
    the socket is of a kind this module does not speak (``vsock:``)."""
    value = environ.get("NOTIFY_SOCKET") or ""
    if value.startswith("@"):
        return b"\0" + value[1:].encode()
    if value.startswith("/"):
        return value
    return None


def watchdog_interval_s(environ: Mapping[str, str] = os.environ, pid: int | None = None) -> float | None:
    """The service's watchdog timeout in seconds, or None when there is none for this process: WATCHDOG_USEC unset
    or not a positive integer, or WATCHDOG_PID naming another process (as sd_watchdog_enabled(3))."""
    try:
        usec = int(environ.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    if usec <= 0:
        return None
    owner = environ.get("WATCHDOG_PID")
    if owner:
        try:
            if int(owner) != (os.getpid() if pid is None else pid):
                return None
        except ValueError:
            return None
    return usec / 1e6


class Notifier:
    def __init__(self, address: str | bytes | None) -> None:
        self.address = address
        self.sent = 0
        self.errors = 0
        self.last_error: str | None = None
        self._sock: socket.socket | None = None
        if address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)

    @classmethod
    def from_environ(cls, environ: Mapping[str, str] = os.environ) -> "Notifier":
        return cls(notify_address(environ))

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *fields: str) -> bool:
        """One datagram of ``KEY=value`` lines; True when it left. A no-op (False) when disabled."""
        if self._sock is None:
            return False
        data = "\n".join(f.replace("\n", " ") for f in fields).encode("utf-8", "replace")
        try:
            self._sock.sendto(data, self.address)
        except OSError as exc:                  # ENOENT, ECONNREFUSED, EAGAIN (the manager's queue is full)
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1", *([f"STATUS={status}"] if status else []))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
