"""Every telemetry message, in one place: key expressions, fields, types, units (docs/telemetry.md points here).

Each JSON payload carries ``schema`` (``hexplore.<topic>/<version>``); a version changes when a field is removed or
changes meaning, never for an added one. Times are seconds on the robot's monotonic clock (``stamp_s``), the same
clock as ``events.jsonl``; positions are metres in the ``odom`` frame (x forward at the start, y left), angles
radians counter-clockwise. ``validate(topic, message)`` lists what does not match (the tests check every published
message with it; ``hexplore monitor`` does not need it).

Field spec: ``name: (types, unit, meaning)``; types from ``TYPES``, ``?`` suffix = may be null; a nested object is a
dict spec instead of a type string.
"""
from __future__ import annotations

import json

VERSION = 1
KEYS = {       # under hexplore/<robot>/
    "pose": "JSON, pose_hz: the latest odometry pose",
    "health": "JSON, every health_period_s: loop rates, lag, overruns, drops, CPU, RSS, supervisor state",
    "status": "JSON, every health_period_s: what the terminal monitor shows (state, goal source, last events)",
    "goal": "JSON, on change and every health_period_s: the active goal and who chose it",
    "path": "JSON, on change and every 5 health periods: the A* path being followed",
    "events": "JSON, as they happen: a batch of runtime events; the latest 50 again when a first subscriber appears",
    "map": "PNG bytes (8-bit grey, row 0 = top = +y), every map_period_s when changed; attachment: JSON MAP_META",
    "map/latest": "queryable: replies with the latest map (PNG payload, MAP_META attachment)",
    "alive": "liveliness token: present while the robot's telemetry session is up",
    "cmd": "subscriber, only with remote_commands = true: {\"command\": \"pause\" | \"resume\" | \"stop\"}",
}
TYPES = {"number": (int, float), "integer": (int,), "string": (str,), "bool": (bool,), "object": (dict,),
         "array": (list,)}

EVENT = {"t_s": ("number?", "s", "robot clock"), "source": ("string", "", "who reported it (scout, vlp16, ...)"),
         "kind": ("string", "", "machine tag (can_mode, goal_reached, ...)"), "detail": ("string", "", "free text"),
         "severity": ("string", "", "debug | info | warning | error")}

SCHEMAS: dict[str, dict] = {
    "pose": {
        "schema": ("string", "", "hexplore.pose/1"),
        "stamp_s": ("number", "s", "the odometry's time"),
        "frame": ("string", "", "odom"),
        "x_m": ("number", "m", "position x"), "y_m": ("number", "m", "position y"),
        "yaw_rad": ("number", "rad", "heading, counter-clockwise from +x"),
    },
    "goal": {
        "schema": ("string", "", "hexplore.goal/1"),
        "stamp_s": ("number", "s", "when published"),
        "frame": ("string", "", "odom"),
        "active": ("bool", "", "false: no goal (x_m, y_m, source null)"),
        "x_m": ("number?", "m", "goal x"), "y_m": ("number?", "m", "goal y"),
        "source": ("string?", "", "who chose it: dqn, rescue, frontier, return, ..."),
        "info_gain": ("number?", "", "the explorer's own estimate"),
        "chosen_s": ("number?", "s", "when it was chosen"),
        "distance_m": ("number?", "m", "straight line from the robot"),
    },
    "path": {
        "schema": ("string", "", "hexplore.path/1"),
        "stamp_s": ("number", "s", "when the path was planned (null-free: 0 when none)"),
        "frame": ("string", "", "odom"),
        "n_points": ("integer", "", "waypoints in the planned path (before decimation)"),
        "length_m": ("number", "m", "path length"),
        "xy_m": ("array", "m", "[[x, y], ...], at most path_max_points (decimated, ends kept); [] = no path"),
    },
    "events": {
        "schema": ("string", "", "hexplore.events/1"),
        "stamp_s": ("number", "s", "when published"),
        "events": ("array", "", "objects: " + ", ".join(EVENT)),
    },
    "status": {
        "schema": ("string", "", "hexplore.status/1"),
        "stamp_s": ("number", "s", "when published"),
        "robot": ("string", "", "the key chunk <robot>"),
        "state": ("string", "", "supervisor: starting, armed, exploring, paused, returning, done, faulted"),
        "uptime_s": ("number", "s", "since telemetry started"),
        "travelled_m": ("number", "m", "odometry path length"),
        "explorer": ("string", "", "goal chooser"),
        "done_reason": ("string?", "", "the explorer's end (coverage, no_frontier, ...) or null"),
        "goal_source": ("string?", "", "the active goal's source or null"),
        "events_total": ("integer", "", "events since the start"),
        "last_events": ("array", "", "the latest (at most 5) events, objects as in events"),
        "remote_commands": ("bool", "", "whether hexplore/<robot>/cmd is accepted"),
    },
    "health": {
        "schema": ("string", "", "hexplore.health/1"),
        "stamp_s": ("number", "s", "when published"),
        "window_s": ("number", "s", "the window the rates and CPU cover"),
        "supervisor_state": ("string", "", "as status.state"),
        "main": {
            "target_hz": ("number", "Hz", "the tick's rate"),
            "rate_hz": ("number", "Hz", "ticks seen in the window / window_s"),
            "late": ("integer", "", "tick intervals in the window over 1.1 periods"),
            "overruns": ("integer", "", "tick intervals in the window over 2 periods"),
            "max_interval_ms": ("number", "ms", "the window's longest tick interval"),
        },
        "can": {
            "command_interval": ("object", "ms", "0x111 send intervals since the start: n, p50_ms, p99_ms, max_ms"),
            "slots": ("integer", "", "0x111 slots of the CAN thread since the start"),
            "lagged": ("integer", "", "slots sent late (> 10 % of a period)"),
            "overruns": ("integer", "", "slots missed"),
            "max_lag_ms": ("number", "ms", "the worst slot lag"),
        },
        "lidar": {
            "drops": ("integer", "", "packets lost before the runtime (kernel, sensor gaps) + revolutions dropped"),
            "revolutions": ("integer", "", "revolutions assembled"),
        },
        "inputs": ("object", "s", "per input: age_s (null = never), timeout_s, valid, count"),
        "cpu": {
            "process_pct": ("number", "%", "the whole process (all threads) over the window, 100 = one core"),
            "telemetry_pct": ("number", "%", "this publisher: the three below together"),
            "hook_pct": ("number", "%", "its tick hook, on the main tick's thread"),
            "map_encoder_pct": ("number", "%", "its map PNG worker thread"),
            "zenoh_pct": ("number", "%", "zenoh's runtime threads (acc-, app-, net-, rx-, tx-)"),
        },
        "memory": {
            "rss_mb": ("number?", "MB", "resident set now"), "peak_rss_mb": ("number?", "MB", "its peak"),
        },
        "telemetry": {
            "maps_sent": ("integer", "", "map PNGs published"),
            "maps_skipped": ("integer", "", "map updates skipped because the encoder was still busy"),
            "commands_accepted": ("integer", "", "remote commands handed to the supervisor"),
            "commands_ignored": ("integer", "", "remote commands refused (unknown)"),
        },
    },
}
MAP_META = {       # the map's attachment (JSON), also the queryable reply's
    "schema": ("string", "", "hexplore.map/1"),
    "resolution": ("number", "m", "cell size, metres per cell"),
    "origin_x_m": ("number", "m", "odom x of the lower-left corner of cell (row height-1, col 0) of the PNG"),
    "origin_y_m": ("number", "m", "odom y of that corner"),
    "width": ("integer", "cells", "PNG columns (x)"), "height": ("integer", "cells", "PNG rows (y, top = +y)"),
    "stamp": ("number", "s", "the map snapshot's time"),
    "frame": ("string", "", "odom"),
    "values": ("object", "", "grey levels: free 254, unknown 205, occupied 0"),
}


def schema_name(topic: str) -> str:
    return f"hexplore.{topic}/{VERSION}"


def validate(topic: str, message: dict) -> list[str]:
    """What in ``message`` does not match the ``topic``'s schema (missing, extra or mistyped fields)."""
    spec = MAP_META if topic == "map" else SCHEMAS[topic]
    errors = _check(spec, message, topic)
    if message.get("schema") != schema_name(topic):
        errors.append(f"{topic}.schema: expected {schema_name(topic)!r}, got {message.get('schema')!r}")
    if topic in ("events", "status"):
        for i, e in enumerate(message.get("events" if topic == "events" else "last_events", [])):
            errors += _check(EVENT, e, f"{topic}.events[{i}]")
    json.dumps(message, allow_nan=False)           # raises on NaN / inf: JSON has none
    return errors


def _check(spec: dict, message: dict, where: str) -> list[str]:
    if not isinstance(message, dict):
        return [f"{where}: expected an object, got {type(message).__name__}"]
    errors = [f"{where}.{k}: not in the schema" for k in message if k not in spec]
    for name, rule in spec.items():
        if name not in message:
            errors.append(f"{where}.{name}: missing")
        elif isinstance(rule, dict):
            errors += _check(rule, message[name], f"{where}.{name}")
        else:
            kind, nullable = rule[0].rstrip("?"), rule[0].endswith("?")
            value = message[name]
            if value is None and nullable:
                continue
            ok = isinstance(value, TYPES[kind]) and not (kind in ("number", "integer") and isinstance(value, bool))
            if not ok:
                errors.append(f"{where}.{name}: expected {rule[0]}, got {type(value).__name__}")
    return errors


def describe() -> str:
    """The schemas as text (``hexplore monitor --schemas``)."""
    lines = [f"key expressions under hexplore/<robot>/ (schema version {VERSION}):"]
    lines += [f"  {k:<11} {v}" for k, v in KEYS.items()]

    def table(spec: dict, indent: str) -> None:
        for name, rule in spec.items():
            if isinstance(rule, dict):
                lines.append(f"{indent}{name}: object")
                table(rule, indent + "  ")
            else:
                unit = f" [{rule[1]}]" if rule[1] else ""
                lines.append(f"{indent}{name}: {rule[0]}{unit}  {rule[2]}")
    for topic, spec in [*SCHEMAS.items(), ("map attachment", MAP_META)]:
        lines.append(f"{topic}:")
        table(spec, "  ")
    return "\n".join(lines)
