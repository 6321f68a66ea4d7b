"""The robot's telemetry: one Zenoh session publishing what the runtime does (runtime/telemetry_schema.py).

``Telemetry`` is a LiveRun observer, ``telemetry(now, run)`` after every main tick, and it never blocks the tick:
the publishers are declared once with congestion control DROP (a slow or vanished subscriber loses messages, the
loop keeps its time), the small JSON messages are built and put inline (tens of microseconds), and the map's PNG
encoding runs on a worker thread behind a queue of one (a map that finds the encoder busy is skipped and counted).
It reads the run's state, never changes it, except the optional remote commands (``remote_commands``), which go to
``run.operator`` (thread-safe) and are logged as events from the tick. Time is the ``now`` it is given; CPU time
(``time.thread_time``, /proc) is measured only to report it.

Key expressions, under ``hexplore/<robot>/``: pose, health, status, goal, path, events, map (PNG + JSON
attachment), the queryable map/latest, the liveliness token alive, and cmd (only with remote commands).
"""
from __future__ import annotations

import json
import math
import os
import queue
import threading
import time

from .messages import Event, Severity
from .telemetry_config import TelemetryConfig, open_session, session_json5
from .telemetry_schema import schema_name

COMMANDS = ("pause", "resume", "stop")
ZENOH_THREADS = ("acc-", "app-", "net-", "rx-", "tx-")      # the zenoh runtime's own thread names


def attach(run, config: TelemetryConfig):
    """The telemetry observer appended to ``run.observers`` (None when ``[telemetry]`` is off); close it after."""
    if not config.enabled:
        return None
    telemetry = Telemetry(config)
    run.observers.append(telemetry)
    return telemetry


def event_json(e: Event) -> dict:
    return {"t_s": round(e.stamp_s, 6) if math.isfinite(e.stamp_s) else None, "source": e.source, "kind": e.kind,
            "detail": e.detail, "severity": e.severity.name.lower()}


def dumps(message: dict) -> bytes:
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()


def _finite(x, digits: int = 4):
    return round(float(x), digits) if x is not None and math.isfinite(x) else None


class Telemetry:
    def __init__(self, config: TelemetryConfig) -> None:
        import zenoh
        self.config = config
        self.prefix = f"hexplore/{config.robot}"
        self.session = open_session(session_json5(config), config.zenoh_config)
        json_enc, drop = zenoh.Encoding.APPLICATION_JSON, zenoh.CongestionControl.DROP
        self._pub = {topic: self.session.declare_publisher(f"{self.prefix}/{topic}", encoding=json_enc,
                                                           congestion_control=drop)
                     for topic in ("pose", "health", "status", "goal", "path", "events")}
        self._map_pub = self.session.declare_publisher(f"{self.prefix}/map", encoding=zenoh.Encoding.IMAGE_PNG,
                                                       congestion_control=drop, priority=zenoh.Priority.DATA_LOW)
        self._png_encoding = zenoh.Encoding.IMAGE_PNG
        self._latest_map: tuple[bytes, bytes] | None = None       # (png, attachment), swapped whole
        self._queryable = self.session.declare_queryable(f"{self.prefix}/map/latest", self._on_query)
        self._token = self.session.liveliness().declare_token(f"{self.prefix}/alive")
        self._cmd_sub = (self.session.declare_subscriber(f"{self.prefix}/cmd", self._on_command)
                         if config.remote_commands else None)
        self._replay_events = False             # a first subscriber appeared: send it the latest events
        self._events_matching = self._pub["events"].declare_matching_listener(self._on_matching)
        self._run = None
        self._notes: list[str] = []                 # remote commands taken, logged as events by the tick
        self.counts = {"maps_sent": 0, "maps_skipped": 0, "commands_accepted": 0, "commands_ignored": 0}
        self.published = {t: 0 for t in (*self._pub, "map")}
        self._maps: queue.Queue = queue.Queue(maxsize=1)
        self._worker_cpu_s = 0.0
        self._inline_cpu_s = 0.0
        self._zenoh_cpu = ZenohThreadsCpu()
        self._worker = threading.Thread(target=self._map_worker, name="telemetry-map", daemon=True)
        self._worker.start()
        self._start = None
        self._next_pose = self._next_health = self._next_map = -math.inf
        self._window = _Window()
        self._events_seen, self._last_event = 0, None
        self._goal = self._path = self._snapshot = None
        self._closed = False
        self._repeat = 0

    # --- the tick hook -------------------------------------------------------------------------------------
    paused = False          # True: the observer returns at once (the with/without measurement of one run)

    def __call__(self, now: float, run) -> None:
        if self.paused:
            return
        t0 = time.thread_time()
        if self._run is None:
            self._run, self._start = run, now
            self._window.reset(now, run.loop_hz, self._cpu_now())
            self._next_health = now + self.config.health_period_s     # the first window is a whole one
        rt = run.runtime
        auto = rt.autonomy
        self._window.tick(now)
        while self._notes:
            rt._emit(Event(now, "telemetry", "remote_command", self._notes.pop(0), Severity.INFO))
        self._publish_events(rt, now)
        if now >= self._next_pose:
            self._next_pose = max(self._next_pose + 1.0 / self.config.pose_hz, now)
            pose = auto.poses.latest
            if pose is not None:
                self._put("pose", {"schema": schema_name("pose"), "stamp_s": round(pose.stamp_s, 6),
                                   "frame": pose.frame, "x_m": round(pose.x_m, 4), "y_m": round(pose.y_m, 4),
                                   "yaw_rad": round(pose.yaw_rad, 4)})
        periodic = now >= self._next_health
        if periodic or auto.goal is not self._goal:
            self._goal = auto.goal
            self._put("goal", self._goal_message(auto, now))
        if auto.path is not self._path or (periodic and self._repeat % 5 == 0):
            self._path = auto.path
            self._put("path", self._path_message(auto.path))
        if periodic:
            self._repeat += 1
            self._next_health = max(self._next_health + self.config.health_period_s, now)
            self._put("status", self._status(run, now))
            self._inline_cpu_s += time.thread_time() - t0
            t0 = time.thread_time()
            self._put("health", self._health(run, now))
        if now >= self._next_map and auto.snapshot is not None and auto.snapshot is not self._snapshot:
            self._next_map = max(self._next_map + self.config.map_period_s, now)
            self._snapshot = auto.snapshot
            try:
                self._maps.put_nowait(auto.snapshot)
            except queue.Full:
                self.counts["maps_skipped"] += 1
        self._inline_cpu_s += time.thread_time() - t0

    def _put(self, topic: str, message: dict) -> None:
        self._pub[topic].put(dumps(message))
        self.published[topic] += 1

    def _publish_events(self, rt, now: float) -> None:
        events = rt.events
        last = events[-1] if events else None
        if self._replay_events and events:
            self._replay_events = False
            self._put("events", {"schema": schema_name("events"), "stamp_s": round(now, 6),
                                 "events": [event_json(e) for e in list(events)[-50:]]})
            self._events_seen, self._last_event = sum(rt.event_counts.values()), last
            return
        if last is self._last_event:                         # the usual tick: nothing new (one identity test)
            return
        total = sum(rt.event_counts.values())
        if self._last_event is None and self._events_seen == 0:
            self._events_seen = max(0, total - 50)           # the first message: the latest 50 at most
        new = min(total - self._events_seen, len(events))
        self._events_seen, self._last_event = total, last
        if new > 0:
            batch = list(events)[-new:]
            self._put("events", {"schema": schema_name("events"), "stamp_s": round(now, 6),
                                 "events": [event_json(e) for e in batch]})

    def _goal_message(self, auto, now: float) -> dict:
        g, pose = auto.goal, auto.poses.latest
        base = {"schema": schema_name("goal"), "stamp_s": round(now, 6), "frame": "odom", "active": g is not None}
        if g is None:
            return {**base, "x_m": None, "y_m": None, "source": None, "info_gain": None, "chosen_s": None,
                    "distance_m": None}
        distance = None if pose is None else math.hypot(g.x_m - pose.x_m, g.y_m - pose.y_m)
        return {**base, "frame": g.frame, "x_m": round(g.x_m, 4), "y_m": round(g.y_m, 4), "source": g.source,
                "info_gain": _finite(g.info_gain), "chosen_s": _finite(g.stamp_s, 6),
                "distance_m": _finite(distance)}

    def _path_message(self, path) -> dict:
        base = {"schema": schema_name("path"), "frame": "odom"}
        if path is None or len(path.xy_m) == 0:
            return {**base, "stamp_s": 0.0, "n_points": 0, "length_m": 0.0, "xy_m": []}
        import numpy as np
        xy = np.asarray(path.xy_m, dtype=np.float64)
        length = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0
        if len(xy) > self.config.path_max_points:
            keep = np.unique(np.linspace(0, len(xy) - 1, self.config.path_max_points).round().astype(int))
            xy = xy[keep]
        return {**base, "frame": path.frame, "stamp_s": round(path.stamp_s, 6), "n_points": int(len(path.xy_m)),
                "length_m": round(length, 3), "xy_m": np.round(xy, 3).tolist()}

    def _status(self, run, now: float) -> dict:
        rt = run.runtime
        auto = rt.autonomy
        return {"schema": schema_name("status"), "stamp_s": round(now, 6), "robot": self.config.robot,
                "state": rt.supervisor.state.value, "uptime_s": round(now - self._start, 3),
                "travelled_m": round(auto.travelled_m, 3),
                "explorer": str(getattr(auto.explorer, "name", type(auto.explorer).__name__)),
                "done_reason": None if auto.done is None else auto.done.reason,
                "goal_source": None if auto.goal is None else auto.goal.source,
                "events_total": int(sum(rt.event_counts.values())),
                "last_events": [event_json(e) for e in list(rt.events)[-5:]],
                "remote_commands": self.config.remote_commands}

    def _health(self, run, now: float) -> dict:
        from .live import rss_mb
        from .run_report import lidar_drops
        rt = run.runtime
        cpu = self._cpu_now()
        main = self._window.take(now, cpu)
        window_s, (process_s, telemetry_s) = main.pop("window_s"), main.pop("cpu_s")
        lidar = dict(run.lidar.stats)
        lag = run.driver.slot_lag.summary()
        memory = rss_mb()
        return {"schema": schema_name("health"), "stamp_s": round(now, 6), "window_s": round(window_s, 3),
                "supervisor_state": rt.supervisor.state.value, "main": main,
                "can": {"command_interval": run.driver.command_intervals.summary_ms(), "slots": int(lag["slots"]),
                        "lagged": int(lag["lagged"]), "overruns": int(lag["overruns"]),
                        "max_lag_ms": float(lag["max_lag_ms"])},
                "lidar": {"drops": lidar_drops(lidar), "revolutions": int(lidar.get("revolutions", 0))},
                "inputs": rt.health.table(now),
                "cpu": {"process_pct": _pct(process_s, window_s), "telemetry_pct": _pct(sum(telemetry_s), window_s),
                        "hook_pct": _pct(telemetry_s[0], window_s), "map_encoder_pct": _pct(telemetry_s[1], window_s),
                        "zenoh_pct": _pct(telemetry_s[2], window_s)},
                "memory": {"rss_mb": memory.get("rss_mb"), "peak_rss_mb": memory.get("peak_rss_mb")},
                "telemetry": dict(self.counts)}

    # --- CPU accounting (reported, never used to decide anything) -----------------------------------------
    def _cpu_now(self) -> tuple[float, tuple[float, float, float]]:
        """(process CPU s, this publisher's CPU s: (tick hook, map worker, zenoh's threads))."""
        return time.process_time(), (self._inline_cpu_s, self._worker_cpu_s, self._zenoh_cpu())

    # --- other threads ------------------------------------------------------------------------------------
    def _map_worker(self) -> None:
        import cv2
        import numpy as np
        while True:
            snapshot = self._maps.get()
            if snapshot is None:
                return
            t0 = time.thread_time()
            try:
                ok, png = cv2.imencode(".png", np.ascontiguousarray(snapshot.tri[::-1]))
                if ok:
                    self._send_map(png.tobytes(), snapshot)
            finally:
                self._worker_cpu_s += time.thread_time() - t0

    def _send_map(self, png: bytes, snapshot) -> None:
        g = snapshot.geometry
        meta = dumps({"schema": schema_name("map"), "resolution": g.resolution_m, "origin_x_m": g.origin_x_m,
                      "origin_y_m": g.origin_y_m, "width": int(g.width), "height": int(g.height),
                      "stamp": round(snapshot.stamp_s, 6), "frame": "odom",
                      "values": {"free": 254, "unknown": 205, "occupied": 0}})
        self._latest_map = (png, meta)
        if not self._closed:
            self._map_pub.put(png, attachment=meta)
            self.counts["maps_sent"] += 1
            self.published["map"] += 1

    def _on_matching(self, status) -> None:
        if status.matching:
            self._replay_events = True

    def _on_query(self, query) -> None:
        latest = self._latest_map
        if latest is None:
            query.reply_err(b"no map yet")
        else:
            query.reply(query.key_expr, latest[0], encoding=self._png_encoding, attachment=latest[1])

    def _on_command(self, sample) -> None:
        """hexplore/<robot>/cmd (declared only with remote_commands): JSON {"command": ...} or the bare word."""
        text = sample.payload.to_bytes().decode("utf-8", "replace").strip()
        try:
            command = json.loads(text).get("command", "") if text.startswith("{") else text
        except (ValueError, AttributeError):
            command = ""
        run = self._run
        if command in COMMANDS and run is not None:
            run.operator(command)
            self.counts["commands_accepted"] += 1
            self._notes.append(f"{command} from {sample.key_expr}")
        else:
            self.counts["commands_ignored"] += 1

    def close(self) -> None:
        """Undeclare the token (monitors see the robot go), stop the worker, close the session. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._maps.put_nowait(None)
        except queue.Full:
            try:
                self._maps.get_nowait()
            except queue.Empty:
                pass
            self._maps.put_nowait(None)
        self._worker.join(timeout=2.0)
        try:
            self._token.undeclare()
        finally:
            self.session.close()


class _Window:
    """The main tick as the observer sees it: intervals between calls over the last window."""

    def reset(self, now: float, loop_hz: float, cpu: tuple[float, float]) -> None:
        self.period_s = 1.0 / loop_hz
        self.late_s, self.overrun_s = 1.1 * self.period_s, 2.0 * self.period_s
        self.start, self.last, self.cpu = now, now, cpu
        self.ticks = self.late = self.overruns = 0
        self.max_interval_s = 0.0

    def tick(self, now: float) -> None:
        dt = now - self.last
        self.last = now
        self.ticks += 1
        if dt > self.late_s:
            self.late += 1
            if dt > self.overrun_s:
                self.overruns += 1
            if dt > self.max_interval_s:
                self.max_interval_s = dt

    def take(self, now: float, cpu: tuple[float, float]) -> dict:
        window = now - self.start
        out = {"target_hz": round(1.0 / self.period_s, 3), "rate_hz": round(self.ticks / window, 2) if window > 0
               else 0.0, "late": self.late, "overruns": self.overruns,
               "max_interval_ms": round(1e3 * max(self.max_interval_s, self.period_s if self.ticks else 0.0), 3),
               "window_s": window,
               "cpu_s": (cpu[0] - self.cpu[0], tuple(b - a for a, b in zip(self.cpu[1], cpu[1])))}
        self.start, self.cpu = now, cpu
        self.ticks = self.late = self.overruns = 0
        self.max_interval_s = 0.0
        return out


def _pct(cpu_s: float, window_s: float) -> float:
    return round(100 * cpu_s / window_s, 3) if window_s > 0 else 0.0


class ZenohThreadsCpu:
    """CPU seconds the zenoh runtime's threads used, counted from when each was first seen (Linux /proc schedstat,
    in ns; 0 elsewhere). The threads are listed at every call (1 Hz, ~20 small reads): a thread counts from the call
    that first sees it, so a late one never puts its whole life into one window, and one that exits subtracts
    nothing."""

    def __init__(self) -> None:
        self._last_ns: dict[str, int] = {}
        self.total_s = 0.0

    def __call__(self) -> float:
        seen: dict[str, int] = {}
        try:
            tids = os.listdir("/proc/self/task")
        except OSError:
            return self.total_s
        for tid in tids:
            try:
                with open(f"/proc/self/task/{tid}/comm") as fh:
                    if not fh.read().startswith(ZENOH_THREADS):
                        continue
                with open(f"/proc/self/task/{tid}/schedstat") as fh:
                    seen[tid] = int(fh.read().split()[0])
            except (OSError, ValueError, IndexError):
                continue                           # gone between the listing and the read
        self.total_s += sum(ns - self._last_ns.get(tid, ns) for tid, ns in seen.items()) / 1e9
        self._last_ns = seen
        return self.total_s
