"""`hexplore can ...`: decode, odometry and track-width calibration from recorded logs; record and replay.

``decode`` prints one JSON object per frame (``t`` = the log's own seconds, ``id``, ``name``, ``dir``, SI signals;
malformed frames as ``{"t", "id", "error"}``) and a one-line count on stderr, which names the first malformed line
by its number in the file. ``odometry`` replays the log through the driver stage and prints the 0x311 pose plus the
0x221 cross-check (``motion_*``). A log holds ``candump -L`` lines or candump's default output. Unreadable input:
exit 1. python-can and cantools are imported by the handlers, not at registration.
"""
from __future__ import annotations

import argparse
import logging
import math
import sys
from collections import Counter

from drivers.scout.config import DEFAULT_UDP_GROUP, DEFAULT_UDP_PORT, BaseConfig, BusConfig
from runtime.cli import CliError, finite_float, json_dumps, non_negative_float, non_negative_int, port

GROUP_HELP = "Scout-Mini CAN: decode, odometry, calibration, record, replay"


def register(commands) -> None:
    p = commands.command("can", "decode", "Decode a CAN log (candump .log, .asc, .blf) to JSON lines", _decode,
                         group_help=GROUP_HELP)
    p.add_argument("log")
    p.add_argument("--names", action="store_true", help="also print <signal>_name for enumerations")
    p.add_argument("--ids", type=_id_list, help="only these ids, e.g. 0x211,0x311")
    p = commands.command("can", "odometry", "Dead-reckon the pose from a log's 0x311 (and 0x221 as a cross-check)",
                         _odometry)
    p.add_argument("log")
    p.add_argument("--track-width", type=finite_float, default=BaseConfig.track_width_m, metavar="M",
                   help=f"effective track width B_eff (default {BaseConfig.track_width_m})")
    p = commands.command("can", "calibrate", "Estimate the effective track width from a spin-in-place log",
                         _calibrate)
    p.add_argument("log")
    rot = p.add_mutually_exclusive_group(required=True)
    rot.add_argument("--turns", type=finite_float, help="full turns made in the log, counter-clockwise positive")
    rot.add_argument("--yaw-deg", type=finite_float, help="total rotation in degrees, counter-clockwise positive")
    p = commands.command("can", "record", "Record a bus to a log (the suffix picks the format)", _record)
    p.add_argument("out")
    _bus_args(p)
    p.add_argument("--seconds", type=non_negative_float, default=math.inf,
                   help="stop after this long (default: Ctrl-C)")
    p.add_argument("--max-frames", type=non_negative_int, default=0, help="stop after this many frames (0: no limit)")
    p = commands.command("can", "replay", "Send a log's frames onto a bus", _replay)
    p.add_argument("log")
    _bus_args(p)
    p.add_argument("--dir", choices=("rx", "tx", "all"), default="rx",
                   help="which recorded direction to send (rx: the base's frames, the default)")
    p.add_argument("--ids", type=_id_list, help="only these ids")
    p.add_argument("--fast", action="store_true", help="ignore the recorded timing")


def _id_list(text: str) -> frozenset[int]:
    try:
        return frozenset(int(x, 0) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of ids: {text!r}") from None


def _bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", choices=("socketcan", "virtual", "udp_multicast"), default="socketcan")
    p.add_argument("--channel", help=f"can0 / a virtual channel / a multicast group (default {DEFAULT_UDP_GROUP})")
    p.add_argument("--port", type=port, default=DEFAULT_UDP_PORT, help="udp_multicast port")


def _bus_config(args) -> BusConfig:
    channel = args.channel or (DEFAULT_UDP_GROUP if args.interface == "udp_multicast" else "can0")
    try:
        return BusConfig(interface=args.interface, channel=channel, port=args.port)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _open_log(path: str):
    from drivers.scout import canlog
    try:
        return canlog.read_log(path)
    except canlog.LogError as exc:
        raise CliError(str(exc)) from None


def _items(path: str):
    """read_log's items; a LogError raised while iterating becomes a CliError."""
    from drivers.scout import canlog
    it = _open_log(path)
    try:
        yield from it
    except canlog.LogError as exc:
        raise CliError(str(exc)) from None


def _round(v):
    return round(v, 6) if isinstance(v, float) else v


class FrameFormatter:
    """A frame as ``can decode`` prints it; counts frames by outcome."""

    def __init__(self, names: bool = False) -> None:
        from drivers.scout.codec import ScoutCodec
        self.codec = ScoutCodec()
        self.names = names
        self.counts: Counter = Counter()

    def __call__(self, msg) -> dict:
        from drivers.scout import canlog
        from drivers.scout.codec import Decoded
        self.counts["frames"] += 1
        result = self.codec.decode(msg)
        base = {"t": msg.timestamp, "id": int(msg.arbitration_id)}
        if not isinstance(result, Decoded):
            self.counts[result.reason] += 1
            return {**base, "dir": canlog.direction_of(msg), "error": result.detail}
        self.counts["decoded"] += 1
        row = {**base, "name": result.name, "dir": canlog.direction_of(msg)}
        row.update({k: _round(v) for k, v in result.signals.items()})
        if self.names:
            for sig, table in self.codec.enum_names(result.frame_id).items():
                row[f"{sig}_name"] = table.get(int(result.signals[sig]), "unknown")
        return row

    def summary(self, problems: "BadLines | None" = None) -> str:
        c = self.counts
        parts = [f"{c['frames']} frames", f"{c['decoded']} decoded"]
        parts += [f"{c[k]} {k}" for k in sorted(c) if k not in ("frames", "decoded") and c[k]]
        return ", ".join(parts) + (f" ({problems.first_text()})" if problems and problems.count else "")


class BadLines:
    """The log's malformed lines: counted, and the first named by its line number in the file."""

    def __init__(self) -> None:
        self.count = 0
        self.first = None

    def add(self, problem) -> None:
        self.count += 1
        if self.first is None:
            self.first = problem

    def first_text(self) -> str:
        p = self.first
        where = f"line {p.line}" if p.line else "at the end"
        return f"first bad line: {where}: {p.reason}"


def _decode(args) -> int:
    from drivers.scout import canlog
    fmt = FrameFormatter(args.names)
    bad = BadLines()
    try:
        for item in _items(args.log):
            if isinstance(item, canlog.LogProblem):
                fmt.counts["bad_line"] += 1
                bad.add(item)
                continue
            if args.ids is not None and item.arbitration_id not in args.ids:
                continue
            print(json_dumps(fmt(item)))
        sys.stdout.flush()
    except BrokenPipeError:          # `| head`: stop quietly
        sys.stdout = None
        return 0
    if fmt.counts["frames"] == 0 and bad.count:
        raise CliError(f"{args.log}: no readable frames ({bad.count} malformed lines; {bad.first_text()})")
    print(f"hexplore can decode: {fmt.summary(bad)}", file=sys.stderr)
    return 0


def _odometry(args) -> int:
    from drivers.scout import canlog
    from drivers.scout.codec import ODOMETRY
    from drivers.scout.protocol import ScoutDriverStage
    if not args.track_width > 0:
        raise CliError("--track-width must be > 0")
    stage = ScoutDriverStage(BaseConfig(track_width_m=args.track_width))
    bad = BadLines()
    first = last = None
    for item in _items(args.log):
        if isinstance(item, canlog.LogProblem):
            bad.add(item)
            continue
        first = item.timestamp if first is None else first
        last = item.timestamp
        stage.receive([(item.timestamp, item)])
    odo, motion = stage.odometry, stage.motion_odometry
    if first is None and bad.count:
        raise CliError(f"{args.log}: no readable frames ({bad.count} malformed lines; {bad.first_text()})")
    if odo.frames == 0:
        raise CliError(f"{args.log}: no 0x{ODOMETRY:03X} odometry frames")
    pose = odo.pose
    rejected = dict(stage.stats.rx_rejected)
    print(json_dumps({
        "x_m": pose.x_m, "y_m": pose.y_m, "yaw_rad": pose.yaw_rad, "distance_m": odo.distance_m,
        "motion_x_m": motion.x_m, "motion_y_m": motion.y_m, "motion_yaw_rad": motion.pose.yaw_rad,
        "motion_distance_m": motion.distance_m, "odometry_frames": odo.frames, "motion_frames": motion.frames,
        "odometer_resets": odo.resets, "track_width_m": args.track_width, "duration_s": round(last - first, 6),
        "rejected": rejected, "bad_lines": bad.count, "first_bad_line": bad.first.line if bad.first else None}))
    if bad.count:
        print(f"hexplore can odometry: warning: {args.log}: skipped {bad.count} malformed lines "
              f"({bad.first_text()})", file=sys.stderr)
    return 0


def _calibrate(args) -> int:
    from drivers.scout import canlog
    from drivers.scout.codec import ODOMETRY, Decoded, ScoutCodec
    from drivers.scout.odometry import calibrate_track_width
    yaw = 2.0 * math.pi * args.turns if args.turns is not None else math.radians(args.yaw_deg)
    codec = ScoutCodec()

    def samples():
        for msg in canlog.frames(_items(args.log)):
            if msg.arbitration_id != ODOMETRY:
                continue
            r = codec.decode(msg)
            if isinstance(r, Decoded):
                yield msg.timestamp, r.signals["left_odometer_m"], r.signals["right_odometer_m"]

    try:
        cal = calibrate_track_width(samples(), yaw)
    except ValueError as exc:
        raise CliError(f"{args.log}: {exc}") from None
    wheel = 0.5 * (abs(cal.left_m) + abs(cal.right_m))
    if wheel > 0 and cal.centre_m > 0.1 * wheel:
        print(f"hexplore can calibrate: warning: the centre moved {cal.centre_m:.2f} m against {wheel:.2f} m of "
              f"wheel travel; not a clean spin in place", file=sys.stderr)
    print(json_dumps({"track_width_m": cal.track_width_m, "yaw_rad": cal.yaw_rad, "left_m": cal.left_m,
                      "right_m": cal.right_m, "centre_m": cal.centre_m, "frames": cal.frames, "resets": cal.resets,
                      "default_track_width_m": BaseConfig.track_width_m}))
    return 0


def _open_bus(args):
    from drivers.scout.bus import BUS_ERRORS, open_bus
    cfg = _bus_config(args)
    try:
        return open_bus(cfg)
    except BUS_ERRORS as exc:
        # the half-built bus would log "not properly shut down" when collected: a second line, and no news
        logging.getLogger("can").setLevel(logging.CRITICAL)
        raise CliError(f"cannot open {cfg.interface} bus {cfg.channel!r}: {exc}") from None
    except ImportError as exc:
        raise CliError(f"cannot open {cfg.interface} bus: {exc}") from None


def _record(args) -> int:
    from drivers.scout import canlog
    from runtime.clock import MonotonicClock
    clock = MonotonicClock()
    bus = _open_bus(args)
    try:
        recorder = canlog.LogRecorder(args.out, channel=args.channel or "can0")
    except canlog.LogError as exc:
        bus.shutdown()
        raise CliError(str(exc)) from None
    end = clock.now() + args.seconds
    try:
        while clock.now() < end and not (args.max_frames and recorder.frames >= args.max_frames):
            msg = bus.recv(timeout=min(0.2, max(end - clock.now(), 0.0)))
            if msg is not None:
                recorder.write(msg)
    except KeyboardInterrupt:
        pass
    finally:
        recorder.close()
        bus.shutdown()
    print(f"hexplore can record: {recorder.frames} frames to {args.out}", file=sys.stderr)
    return 0


def _replay(args) -> int:
    from drivers.scout import canlog
    msgs = canlog.select(canlog.frames(_items(args.log)), args.dir, args.ids)
    bus = _open_bus(args)
    try:
        sent = canlog.replay(msgs, bus, realtime=not args.fast)
    except KeyboardInterrupt:
        sent = -1
    finally:
        bus.shutdown()
    print(f"hexplore can replay: {sent if sent >= 0 else 'interrupted,'} frames sent", file=sys.stderr)
    return 0
