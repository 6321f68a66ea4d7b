"""``[telemetry]``: the robot's Zenoh session (runtime/telemetry.py), light to import (no zenoh here).

Off by default. When on, the session is a Zenoh peer (or a client of a router) whose endpoints are named
explicitly: nothing listens on all interfaces (``0.0.0.0``, ``[::]``) unless ``all_interfaces`` says so, and
multicast scouting stays off unless ``multicast_scouting`` says so. ``zenoh_config`` names an optional json5 file
(Zenoh's own format: TLS certificates, access control, see docs/telemetry.md) that the keys here are laid over.
Read-only by default: ``remote_commands`` lets a peer send ``pause`` / ``resume`` / ``stop`` to the supervisor.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Literal

ROBOT_NAME = re.compile(r"^[A-Za-z0-9_-]+$")          # one key-expression chunk: no '/', '*', '$', '?', '#'
ANY_HOSTS = ("0.0.0.0", "[::]", "::", "")


def endpoint_host(endpoint: str) -> str:
    """The host of a Zenoh locator ``proto/host:port[#params]`` (``[::1]`` keeps its brackets)."""
    if "/" not in endpoint:
        raise ValueError(f"endpoint {endpoint!r}: expected proto/host:port, e.g. tcp/127.0.0.1:7447")
    address = endpoint.split("/", 1)[1].split("#", 1)[0].split("?", 1)[0]
    if address.startswith("["):
        return address[:address.index("]") + 1] if "]" in address else address
    return address.rsplit(":", 1)[0] if ":" in address else address


@dataclass(frozen=True)
class TelemetryConfig:
    enabled: bool = False                  # open the session and publish (off: nothing is imported or opened)
    robot: str = "scout"                   # the key prefix: hexplore/<robot>/...
    mode: Literal["peer", "client"] = "peer"   # peer: monitors connect to ``listen``; client: via a router
    listen: tuple[str, ...] = ()           # Zenoh locators this robot listens on, e.g. ["tcp/192.168.1.10:7447"]
    connect: tuple[str, ...] = ()          # locators it connects to (a router, another peer)
    all_interfaces: bool = False           # allow a listen locator on 0.0.0.0 / [::] (every interface)
    multicast_scouting: bool = False       # Zenoh's multicast discovery on the LAN
    zenoh_config: str = ""                 # optional json5 file (TLS, access control) the keys above are laid over
    pose_hz: float = 10.0                  # pose messages per second
    health_period_s: float = 1.0           # health and status (and a repeat of goal and path) this often
    map_period_s: float = 1.0              # the map as PNG this often (only when it changed)
    path_max_points: int = 400             # longer paths are decimated for ``path``
    remote_commands: bool = False          # accept pause / resume / stop on hexplore/<robot>/cmd

    def __post_init__(self) -> None:
        if not ROBOT_NAME.match(self.robot):
            raise ValueError(f"robot {self.robot!r}: letters, digits, '_' and '-' only (it is a key chunk)")
        for name in ("pose_hz", "health_period_s", "map_period_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0 (got {getattr(self, name)})")
        if self.path_max_points < 2:
            raise ValueError(f"path_max_points must be >= 2 (got {self.path_max_points})")
        for endpoint in (*self.listen, *self.connect):
            endpoint_host(endpoint)
        for endpoint in self.listen:
            if endpoint_host(endpoint) in ANY_HOSTS and not self.all_interfaces:
                raise ValueError(f"listen {endpoint!r} is every interface; name this robot's address "
                                 f"(or set all_interfaces = true)")
        if self.enabled and not (self.listen or self.connect):
            raise ValueError("enabled needs a listen or a connect locator (Zenoh's default listens everywhere)")


def session_json5(config: TelemetryConfig) -> dict[str, str]:
    """The robot session's Zenoh keys (json5 values, as ``Config.insert_json5`` takes them)."""
    return {"mode": json.dumps(config.mode), "listen/endpoints": json.dumps(list(config.listen)),
            "connect/endpoints": json.dumps(list(config.connect)),
            "scouting/multicast/enabled": json.dumps(config.multicast_scouting)}


def monitor_json5(connect: str, mode: str = "peer") -> dict[str, str]:
    """A monitor's keys: it connects to the robot and listens nowhere."""
    endpoint_host(connect)
    return {"mode": json.dumps(mode), "listen/endpoints": "[]", "connect/endpoints": json.dumps([connect]),
            "scouting/multicast/enabled": "false"}


def open_session(keys: dict[str, str], config_file: str = ""):
    """One Zenoh session: ``config_file`` (json5) if given, the ``keys`` laid over it. Failures are ValueError with
    one line naming the endpoint."""
    import zenoh
    try:
        cfg = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
        for key, value in keys.items():
            cfg.insert_json5(key, value)
        return zenoh.open(cfg)
    except Exception as exc:          # zenoh.ZError and the file's own errors
        where = keys.get("listen/endpoints", "[]") if keys.get("listen/endpoints", "[]") != "[]" else \
            keys.get("connect/endpoints")
        raise ValueError(f"zenoh session on {where}: {' '.join(str(exc).split())[:300]}") from None
