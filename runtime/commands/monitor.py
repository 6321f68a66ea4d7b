"""`hexplore monitor`: watch a robot's Zenoh telemetry (runtime/monitor.py), in the terminal, on a map picture, in
Foxglove, or to an MCAP file.

    hexplore monitor --connect tcp/192.168.1.10:7447                        # live status, refreshed in place
    hexplore monitor --connect tcp/127.0.0.1:7447 --once --snapshot map.png   # one map + one health, then exit
    hexplore monitor --connect tcp/192.168.1.10:7447 --foxglove --mcap run.mcap   # Foxglove at ws://127.0.0.1:8765

``--once`` exits 0 after one map and one health message (the snapshot written), 1 with a one-line reason if they
do not come within ``--timeout-s``. Otherwise it runs until Ctrl-C or ``--max-s``. zenoh, cv2 and foxglove are
imported by the handler, not at registration.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from ..cli import CliError, positive_float

DEFAULT_FOXGLOVE = "127.0.0.1:8765"


def register(commands) -> None:
    p = commands.top("monitor", "watch a robot's telemetry over Zenoh: terminal, map snapshot, Foxglove, MCAP",
                     _monitor)
    p.add_argument("--connect", metavar="ENDPOINT", help="the robot's Zenoh locator, e.g. tcp/192.168.1.10:7447")
    p.add_argument("--robot", metavar="NAME", help="hexplore/<NAME>/... (default: the first robot heard)")
    p.add_argument("--snapshot", type=Path, metavar="MAP.png", help="save the latest map with pose, path and goal")
    p.add_argument("--once", action="store_true", help="exit after one map and one health message")
    p.add_argument("--timeout-s", type=positive_float, default=15.0, metavar="S",
                   help="--once: give up after S seconds (default 15)")
    p.add_argument("--max-s", type=positive_float, metavar="S", help="stop after S seconds")
    p.add_argument("--foxglove", nargs="?", const=DEFAULT_FOXGLOVE, metavar="HOST:PORT",
                   help=f"serve the telemetry to Foxglove (default {DEFAULT_FOXGLOVE}; port 0 picks one)")
    p.add_argument("--mcap", type=Path, metavar="FILE", help="record the Foxglove channels to an MCAP file")
    p.add_argument("--zenoh-config", metavar="FILE.json5", default="",
                   help="Zenoh json5 laid under the connect keys (TLS certificates, see docs/telemetry.md)")
    p.add_argument("--refresh-s", type=positive_float, default=0.5, metavar="S", help="terminal refresh period")
    p.add_argument("--schemas", action="store_true", help="print the telemetry's key expressions and fields, exit")


def _monitor(args) -> int:
    if args.schemas:
        from ..telemetry_schema import describe
        print(describe())
        return 0
    if not args.connect:
        raise CliError("monitor: --connect ENDPOINT is required (e.g. tcp/127.0.0.1:7447)")
    if args.robot is not None:
        from ..telemetry_config import ROBOT_NAME
        if not ROBOT_NAME.match(args.robot):
            raise CliError(f"--robot {args.robot!r}: letters, digits, '_' and '-' only")
    if args.snapshot is not None and not args.snapshot.parent.is_dir():
        raise CliError(f"--snapshot {args.snapshot}: no such directory {args.snapshot.parent}")
    if args.mcap is not None and not args.mcap.parent.is_dir():
        raise CliError(f"--mcap {args.mcap}: no such directory {args.mcap.parent}")
    bridge = _bridge(args)
    from ..monitor import Monitor, save_snapshot, status_lines
    try:
        try:
            monitor = Monitor(args.connect, args.robot, args.zenoh_config, on_message=bridge)
        except ValueError as exc:
            raise CliError(f"monitor: {exc}") from None
        try:
            if args.once:
                return _once(args, monitor, save_snapshot, status_lines)
            _watch(args, monitor, save_snapshot, status_lines)
            return 0
        finally:
            monitor.close()
    finally:
        if bridge is not None:
            bridge.close()


def _bridge(args):
    if args.foxglove is None and args.mcap is None:
        return None
    try:
        from ..monitor_foxglove import FoxgloveBridge, parse_host_port
    except ImportError as exc:
        raise CliError(f"--foxglove/--mcap need the monitor extra (pip install 'hexplore[monitor]'): {exc}") from None
    try:
        listen = None if args.foxglove is None else parse_host_port(args.foxglove)
        bridge = FoxgloveBridge(listen, args.mcap)
    except ValueError as exc:
        raise CliError(f"monitor: {exc}") from None
    if bridge.url is not None:
        print(f"foxglove {bridge.url}", flush=True)
    return bridge


def _once(args, monitor, save_snapshot, status_lines) -> int:
    missing = monitor.wait_for(("health", "map"), args.timeout_s)
    if missing:
        heard = ", ".join(f"{k} {v}" for k, v in sorted(monitor.counts.items())) or "nothing"
        raise CliError(f"monitor: no {' and no '.join(missing)} from {monitor.prefix} at {args.connect} within "
                       f"{args.timeout_s:g} s (heard: {heard})")
    monitor.wait_for(("pose",), 0.5)                 # 10 Hz: present unless the robot has no odometry yet
    if args.snapshot is not None and not save_snapshot(monitor, args.snapshot):
        raise CliError(f"monitor: the map from {monitor.prefix} could not be drawn to {args.snapshot}")
    print("\n".join(status_lines(monitor)), flush=True)
    return 0


def _watch(args, monitor, save_snapshot, status_lines) -> None:
    tty = sys.stdout.isatty()
    end = None if args.max_s is None else time.monotonic() + args.max_s
    last_map = 0
    import signal
    signal.signal(signal.SIGTERM, _interrupt)        # a clean end (the MCAP closed) on SIGTERM too
    try:
        while end is None or time.monotonic() < end:
            if tty:
                sys.stdout.write("\x1b[H\x1b[2J" + "\n".join(status_lines(monitor)) + "\n")
                sys.stdout.flush()
            if args.snapshot is not None and monitor.counts["map"] != last_map:
                last_map = monitor.counts["map"]
                save_snapshot(monitor, args.snapshot)
            time.sleep(args.refresh_s)
    except KeyboardInterrupt:
        pass
    if args.snapshot is not None:
        save_snapshot(monitor, args.snapshot)
    if not tty:
        print("\n".join(status_lines(monitor)), flush=True)


def _interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt
