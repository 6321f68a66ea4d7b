"""`hexplore lidar info|decode|replay`: inspect, export and replay VLP-16 captures."""
from __future__ import annotations

import argparse
import socket
import sys
from pathlib import Path

from ..cli import CliError, json_dumps, non_negative_float, port
from ..config import from_dict, read_toml

MODELS = ("vlp16",)


def register(commands) -> None:
    """Add this group's commands to the CLI (see runtime.cli.Commands)."""
    help_ = "VLP-16 captures: summary, point export, replay to UDP"
    p = commands.command("lidar", "info", "summarise a capture: packets, return mode, product, rpm, drops",
                         _info, group_help=help_)
    _common(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p = commands.command("lidar", "decode", "decode a capture to an npz of points (sensor frame, firing order)",
                         _decode, group_help=help_)
    _common(p)
    p.add_argument("--out", required=True, metavar="POINTS.npz", help="output file (numpy .npz)")
    p = commands.command("lidar", "replay", "send a capture's packets to UDP ports at its recorded pace",
                         _replay, group_help=help_)
    p.add_argument("capture", metavar="CAPTURE", help="pcap or pcapng file")
    p.add_argument("--host", default="127.0.0.1", help="destination address (default 127.0.0.1)")
    p.add_argument("--port", type=port, default=2368, help="destination port for data packets (default 2368)")
    p.add_argument("--position-port", type=port, default=8308, help="destination port for position packets")
    p.add_argument("--speed", type=non_negative_float, default=1.0, help="pace multiplier; 0 = as fast as possible")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("capture", metavar="CAPTURE", help="pcap or pcapng file")
    p.add_argument("--model", choices=MODELS, default="vlp16", help="sensor model deciding the geometry")
    p.add_argument("--config", metavar="TOML", help="take the [lidar] table of this config file")


def _config(args):
    from drivers.vlp16.config import Vlp16Config
    table = read_toml(args.config).get("lidar", {}) if args.config else {}
    cfg = from_dict(Vlp16Config, table, "lidar")
    return cfg if cfg.model == args.model else from_dict(Vlp16Config, {**table, "model": args.model}, "lidar")


def _open_run(args):
    from drivers.vlp16.capture import run_capture
    from drivers.vlp16.pcap import PcapError
    try:
        return run_capture(args.capture, _config(args))
    except PcapError as exc:
        raise CliError(str(exc)) from None
    except FileNotFoundError:
        raise CliError(f"{args.capture}: no such file") from None
    except IsADirectoryError:
        raise CliError(f"{args.capture}: is a directory, not a capture") from None


def _warn_if_cut(reader, path: str) -> None:
    if reader.truncated:
        print(f"hexplore: warning: {path}: truncated after {reader.stats['records']} whole records "
              f"(decoded those)", file=sys.stderr)
    elif reader.corrupt:
        print(f"hexplore: warning: {path}: corrupt record header after {reader.stats['records']} records "
              f"(decoded those, skipped the rest)", file=sys.stderr)


def _info(args) -> int:
    from drivers.vlp16.capture import summarize_capture
    from drivers.vlp16.pcap import PcapError
    config = _config(args)
    try:
        summary = summarize_capture(args.capture, config)
    except PcapError as exc:
        raise CliError(str(exc)) from None
    except FileNotFoundError:
        raise CliError(f"{args.capture}: no such file") from None
    except IsADirectoryError:
        raise CliError(f"{args.capture}: is a directory, not a capture") from None
    if summary["records"] == 0:
        raise CliError(f"{args.capture}: no readable record")
    if summary["packets"]["data"] == 0:          # as `lidar decode` says: nothing of the sensor's in it
        raise CliError(f"{args.capture}: no VLP-16 data packets (UDP port {config.data_port}; "
                       f"{summary['records']} records, {summary['packets']['position']} position packets)")
    if summary["truncated"] or summary["corrupt"]:
        print(f"hexplore: warning: {args.capture}: {'truncated' if summary['truncated'] else 'corrupt'} after "
              f"{summary['records']} whole records (summarised those)", file=sys.stderr)
    if args.json:
        print(json_dumps(summary, indent=2))
    else:
        print(format_summary(summary))
    return 0


def format_summary(s: dict) -> str:
    pk = s["packets"]
    rev = s["revolutions"]
    lines = [
        f"{s['file']}: {s['format']}, {s['records']} records{' (truncated)' if s['truncated'] else ''}",
        f"  packets      data {pk['data']}, position {pk['position']}, other {pk['other']}",
        f"  return mode  {_counts(s['return_mode'])}",
        f"  product      {_counts(s['product'])}" + (f" ({s['product_mismatch']} differ from the configured "
                                                     f"model)" if s["product_mismatch"] else ""),
        f"  rpm          {s['rpm'] if s['rpm'] is not None else 'n/a'}",
        f"  duration     {s['duration_s']:.3f} s capture time, {s['sensor_span_s']:.3f} s sensor time",
        f"  points       {s['points']}",
        f"  revolutions  {rev['total']} ({rev['complete']} complete, {rev['partial']} partial)",
        f"  drops        {_counts(s['drops']) or 'none'}",
    ]
    if s["position"]:
        p = s["position"]
        lines.append(f"  position     PPS {p['pps']}; {p['nmea'] or 'no NMEA'}")
    for e in s["events"]:
        lines.append(f"  event        {e}")
    return "\n".join(lines)


def _counts(d: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in d.items())


def _decode(args) -> int:
    import numpy as np
    from drivers.vlp16.capture import capture_arrays
    run = _open_run(args)
    if run.reader.stats["records"] == 0:
        raise CliError(f"{args.capture}: no readable record")
    if run.data_packets == 0:
        raise CliError(f"{args.capture}: no VLP-16 data packets (UDP port {run.front.config.data_port})")
    _warn_if_cut(run.reader, args.capture)
    arrays = capture_arrays(run)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("wb") as fh:            # a file handle keeps the name exactly as given (no added .npz)
        np.savez(fh, **arrays)
    drops = run.front.decoder.drops()
    print(f"{out}: {len(arrays['x'])} points, {len(run.revolutions)} revolutions from {run.data_packets} data "
          f"packets" + (f"; dropped {_counts(drops)}" if drops else ""))
    return 0


def _replay(args) -> int:
    from drivers.vlp16.pcap import PcapError
    from drivers.vlp16.replay import Replayer, load_capture
    try:                                          # once, here: not a DNS look-up per packet, and one line if none
        address = socket.getaddrinfo(args.host, args.port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
    except (socket.gaierror, UnicodeError) as exc:
        raise CliError(f"--host {args.host}: cannot resolve ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        packets = load_capture(args.capture)
    except PcapError as exc:
        raise CliError(str(exc)) from None
    except FileNotFoundError:
        raise CliError(f"{args.capture}: no such file") from None
    if not packets:
        raise CliError(f"{args.capture}: no VLP-16 packets")
    stats = Replayer(packets, address, {2368: args.port, 8308: args.position_port}, args.speed).run()
    if stats.sent == 0 and stats.send_errors:
        raise CliError(f"could not send to {args.host}: all {stats.send_errors} packets failed")
    print(f"sent {stats.sent} packets to {args.host} in {stats.duration_s:.3f} s "
          f"({stats.late} late, {stats.send_errors} send errors)")
    return 0
