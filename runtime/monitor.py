"""``hexplore monitor``: a Zenoh peer that watches one robot's telemetry (runtime/telemetry_schema.py).

``Monitor`` connects to the robot's endpoint (it listens nowhere, multicast scouting off), subscribes to
``hexplore/<robot>/*`` and the liveliness token, and keeps the latest message of each topic, the last events and the
latest map (PNG + its attachment). With ``robot=None`` it follows the first robot it hears. ``status_lines`` is the
terminal view; ``draw_snapshot`` the map with the pose, the path and the goal drawn on it. Messages arrive on
zenoh's threads; ``on_message(topic, message)`` (the Foxglove bridge) is called there too.
"""
from __future__ import annotations

import collections
import json
import math
import threading
import time
from dataclasses import dataclass

from .telemetry_config import monitor_json5, open_session

TOPICS = ("pose", "health", "status", "goal", "path", "events", "map")


@dataclass(frozen=True)
class MapImage:
    png: bytes
    meta: dict          # MAP_META: resolution, origin_x_m, origin_y_m, width, height, stamp, ...


class Monitor:
    def __init__(self, connect: str, robot: str | None = None, zenoh_config: str = "", on_message=None) -> None:
        self.connect = connect
        self.robot = robot
        self.on_message = on_message
        self._lock = threading.Lock()
        self.latest: dict[str, tuple[float, object]] = {}        # topic -> (monotonic receive s, message)
        self.counts: collections.Counter = collections.Counter()
        self.events: collections.deque = collections.deque(maxlen=20)
        self.alive: dict[str, bool] = {}                          # robot -> token present
        self.errors = 0
        self._backfilled = False
        self.session = open_session(monitor_json5(connect), zenoh_config)
        pattern = robot or "*"
        self._sub = self.session.declare_subscriber(f"hexplore/{pattern}/*", self._on_sample)
        self._alive = self.session.liveliness().declare_subscriber(f"hexplore/{pattern}/alive", self._on_alive,
                                                                    history=True)

    @property
    def prefix(self) -> str:
        return f"hexplore/{self.robot or '*'}"

    # --- zenoh threads ------------------------------------------------------------------------------------
    def _mine(self, key: str) -> str | None:
        parts = key.split("/")
        if len(parts) < 3:
            return None
        if self.robot is None:
            self.robot = parts[1]                 # follow the first robot heard
        return parts[2] if parts[1] == self.robot else None

    def _on_sample(self, sample) -> None:
        topic = self._mine(str(sample.key_expr))
        if topic not in TOPICS:
            return
        try:
            if topic == "map":
                attachment = sample.attachment
                message = MapImage(sample.payload.to_bytes(), json.loads(attachment.to_bytes()) if attachment
                                   is not None else {})
            else:
                message = json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            self.errors += 1
            return
        self._store(topic, message)

    def _store(self, topic: str, message) -> None:
        if topic == "status" and not self._backfilled:
            self._backfilled = True             # joined late: the robot's last events stand in for the history
            if not self.counts["events"] and message.get("last_events"):
                self._store("events", {"schema": "hexplore.events/1", "stamp_s": message.get("stamp_s"),
                                       "events": message["last_events"]})
        with self._lock:
            self.latest[topic] = (time.monotonic(), message)
            self.counts[topic] += 1
            if topic == "events":
                self.events.extend(message.get("events", []))
        if self.on_message is not None:
            try:
                self.on_message(topic, message)
            except Exception:               # a viewer's trouble never stops the monitor
                self.errors += 1

    def _on_alive(self, sample) -> None:
        import zenoh
        parts = str(sample.key_expr).split("/")
        if len(parts) == 3:
            self.alive[parts[1]] = sample.kind == zenoh.SampleKind.PUT

    # --- the caller's thread ------------------------------------------------------------------------------
    def get(self, topic: str):
        with self._lock:
            item = self.latest.get(topic)
        return None if item is None else item[1]

    def age_s(self, topic: str) -> float | None:
        with self._lock:
            item = self.latest.get(topic)
        return None if item is None else time.monotonic() - item[0]

    def query_map(self, timeout_s: float = 2.0) -> MapImage | None:
        """Ask hexplore/<robot>/map/latest (the queryable); the map is also stored as the latest."""
        if self.robot is None:
            return None
        for reply in self.session.get(f"hexplore/{self.robot}/map/latest", timeout=timeout_s):
            if reply.ok is not None:
                att = reply.ok.attachment
                image = MapImage(reply.ok.payload.to_bytes(), json.loads(att.to_bytes()) if att is not None else {})
                if self.get("map") is None:
                    self._store("map", image)
                return image
        return None

    def wait_for(self, topics: tuple[str, ...], timeout_s: float, poll_s: float = 0.05) -> list[str]:
        """Wait until each of ``topics`` has a message; returns those still missing at the timeout."""
        end = time.monotonic() + timeout_s
        queried = False
        while True:
            missing = [t for t in topics if self.get(t) is None]
            if not missing or time.monotonic() >= end:
                return missing
            if "map" in missing and self.robot is not None and not queried:
                queried = self.query_map(timeout_s=min(1.0, max(0.1, end - time.monotonic()))) is not None
            time.sleep(poll_s)

    def close(self) -> None:
        self.session.close()


# ----------------------------------------------------------------------------------------------- terminal
def _f(value, fmt: str = ".2f", none: str = "-") -> str:
    return none if value is None else format(value, fmt)


def status_lines(m: Monitor) -> list[str]:
    status, health, pose, goal = m.get("status") or {}, m.get("health") or {}, m.get("pose"), m.get("goal")
    robot = m.robot or "?"
    alive = {True: "alive", False: "GONE"}.get(m.alive.get(robot), "no token")
    lines = [f"hexplore/{robot} via {m.connect}  [{alive}]  state {status.get('state', health.get('supervisor_state', '?'))}"
             f"  up {_f(status.get('uptime_s'), '.1f')} s  travelled {_f(status.get('travelled_m'), '.1f')} m"
             f"  explorer {status.get('explorer', '?')}"
             + (f"  done: {status['done_reason']}" if status.get("done_reason") else "")]
    if pose:
        lines.append(f"pose   x {pose['x_m']:+.2f} m  y {pose['y_m']:+.2f} m  yaw {math.degrees(pose['yaw_rad']):+.0f} deg"
                     f"  ({_f(m.age_s('pose'), '.1f')} s ago)")
    else:
        lines.append("pose   -")
    if goal and goal.get("active"):
        lines.append(f"goal   {goal['source']}  ({goal['x_m']:+.2f}, {goal['y_m']:+.2f}) m  "
                     f"{_f(goal.get('distance_m'), '.1f')} m away")
    else:
        lines.append("goal   none")
    if health:
        main, can, cpu, mem = health["main"], health["can"], health["cpu"], health["memory"]
        ci = can["command_interval"]
        lines.append(f"loops  tick {main['rate_hz']:.0f}/{main['target_hz']:.0f} Hz late {main['late']} overruns "
                     f"{main['overruns']} max {main['max_interval_ms']:.1f} ms | 0x111 p99 {_f(ci.get('p99_ms'), '.1f')}"
                     f" max {_f(ci.get('max_ms'), '.1f')} ms overruns {can['overruns']} | lidar drops "
                     f"{health['lidar']['drops']}")
        lines.append(f"host   CPU {cpu['process_pct']:.0f} % (telemetry {cpu['telemetry_pct']:.1f} %)  RSS "
                     f"{_f(mem.get('rss_mb'), '.0f')} MB (peak {_f(mem.get('peak_rss_mb'), '.0f')})"
                     f"  ({_f(m.age_s('health'), '.1f')} s ago)")
    else:
        lines.append("loops  - (no health yet)")
    image = m.get("map")
    if image is not None:
        meta = image.meta
        lines.append(f"map    {meta.get('width')} x {meta.get('height')} cells @ {meta.get('resolution')} m"
                     f"  ({_f(m.age_s('map'), '.1f')} s ago)")
    else:
        lines.append("map    -")
    events = list(m.events)[-5:] or status.get("last_events", [])
    lines.append("events" + ("" if events else "  none"))
    for e in events[-5:]:
        lines.append(f"  {_f(e.get('t_s'), '10.2f')}  {e['severity']:<7} {e['source']}/{e['kind']}  {e['detail'][:80]}")
    return lines


# ----------------------------------------------------------------------------------------------- snapshot
def world_to_pixel(meta: dict, x_m: float, y_m: float, scale: int) -> tuple[int, int]:
    """(col, row) in the scaled PNG of an odom point (row 0 = top = +y)."""
    res = meta["resolution"]
    col = (x_m - meta["origin_x_m"]) / res
    row = meta["height"] - (y_m - meta["origin_y_m"]) / res
    return int(round(col * scale)), int(round(row * scale))


def draw_snapshot(image: MapImage, pose: dict | None, path: dict | None, goal: dict | None,
                  min_side_px: int = 600):
    """The map (BGR) scaled up to ``min_side_px`` (integer factor, at most 8) with the path (blue), the goal
    (red, its source written beside it, drawn last) and the robot (green disc + heading) drawn; None if the PNG is
    bad."""
    import cv2
    import numpy as np
    grey = cv2.imdecode(np.frombuffer(image.png, np.uint8), cv2.IMREAD_GRAYSCALE)
    if grey is None:
        return None
    meta = image.meta
    scale = int(min(8, max(1, math.ceil(min_side_px / max(1, min(grey.shape))))))
    bgr = cv2.cvtColor(cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST),
                       cv2.COLOR_GRAY2BGR)
    px = max(1, int(round(scale * 0.05 / meta["resolution"])))          # ~5 cm in pixels
    if path and path.get("xy_m"):
        pts = np.array([world_to_pixel(meta, x, y, scale) for x, y in path["xy_m"]], np.int32)
        cv2.polylines(bgr, [pts.reshape(-1, 1, 2)], False, (255, 120, 0), max(1, px // 2 + 1), cv2.LINE_AA)
    if pose:
        c = world_to_pixel(meta, pose["x_m"], pose["y_m"], scale)
        radius = max(3, int(round(scale * 0.3 / meta["resolution"])))     # the 0.3 m body
        tip = world_to_pixel(meta, pose["x_m"] + 0.5 * math.cos(pose["yaw_rad"]),
                             pose["y_m"] + 0.5 * math.sin(pose["yaw_rad"]), scale)
        cv2.circle(bgr, c, radius, (0, 170, 0), -1, cv2.LINE_AA)
        cv2.line(bgr, c, tip, (0, 90, 0), max(1, px // 2 + 1), cv2.LINE_AA)
    # the goal over the robot: a robot about to reach it must not hide it
    if goal and goal.get("active"):
        g = world_to_pixel(meta, goal["x_m"], goal["y_m"], scale)
        cv2.drawMarker(bgr, g, (0, 0, 230), cv2.MARKER_TILTED_CROSS, 6 * px, max(1, px // 2 + 1))
        cv2.putText(bgr, str(goal.get("source")), (g[0] + 4 * px, g[1] - 2 * px), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5, (0, 0, 230), 1, cv2.LINE_AA)
    return bgr


def save_snapshot(m: Monitor, path) -> bool:
    """Write the latest map with pose, path and goal to ``path`` (PNG); False when there is no map yet."""
    import cv2
    image = m.get("map")
    if image is None:
        return False
    picture = draw_snapshot(image, m.get("pose"), m.get("path"), m.get("goal"))
    if picture is None:
        return False
    ok, buf = cv2.imencode(".png", picture)
    if not ok:
        return False
    tmp = f"{path}.tmp"
    with open(tmp, "wb") as fh:
        fh.write(buf.tobytes())
    import os
    os.replace(tmp, path)
    return True
