"""`hexplore bench ...` commands that live in the runtime (the simulator adds its own through its entry point)."""
from __future__ import annotations

from runtime.cli import CliError, json_dumps, positive_float, positive_int


def register(commands) -> None:
    """Add this group's commands to the CLI (see runtime.cli.Commands)."""
    p = commands.command("bench", "lidar", "VLP-16 decode throughput, ours vs velodyne-decoder, same run",
                         _lidar, group_help="benchmarks (print numbers)")
    p.add_argument("capture", nargs="?", metavar="CAPTURE", help="pcap/pcapng (default: the bundled fixture)")
    p.add_argument("--batch", type=positive_int,
                   help="packets per decode call at the live size (default: one revolution)")
    p.add_argument("--repeats", type=positive_int, default=30, help="timed passes per decoder (default 30)")
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")
    p = commands.command("bench", "ingest", "lidar ingest under load: a capture looped at N x real time over loopback "
                         "UDP into the runtime's ingest thread; packets dropped (sent - received + SO_RXQ_OVFL)",
                         _ingest)
    p.add_argument("capture", nargs="?", metavar="CAPTURE",
                   help="default: 2 s of dual-return packets from the simulated VLP-16 (generated)")
    p.add_argument("--speed", type=positive_float, default=2.0, help="times the capture's own rate (default 2)")
    p.add_argument("--seconds", type=positive_float, default=10.0, help="how long to send (wall s, default 10)")
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")


def _on_generated(args, return_mode: str, command) -> int:
    """``command`` on 2 s of the simulated VLP-16's packets in a temporary pcap (no capture given)."""
    import tempfile
    from pathlib import Path

    from runtime.bench.captures import generated_capture
    with tempfile.TemporaryDirectory(prefix="hexplore-bench-") as tmp:
        args.capture = str(generated_capture(Path(tmp) / f"generated_{return_mode}.pcap", return_mode, 2.0))
        return command(args)


def _lidar(args) -> int:
    from drivers.vlp16.pcap import PcapError
    from runtime.bench.lidar import format_report, run_bench
    if args.capture is None:
        return _on_generated(args, "strongest", _lidar)
    path = args.capture
    if args.repeats < 1 or (args.batch is not None and args.batch < 1):
        raise CliError("--repeats and --batch must be >= 1")
    try:
        result = run_bench(path, args.batch, args.repeats)
    except PcapError as exc:
        raise CliError(str(exc)) from None
    except FileNotFoundError:
        raise CliError(f"{path}: no such file") from None
    except ValueError as exc:
        raise CliError(str(exc)) from None
    print(json_dumps(result, indent=2) if args.json else format_report(result))
    return 0


def _ingest(args) -> int:
    from pathlib import Path

    from drivers.vlp16.pcap import PcapError
    from runtime.bench.ingest import run_load
    if args.capture is None:
        return _on_generated(args, "dual", _ingest)
    path = args.capture
    if not Path(path).exists():
        raise CliError(f"{path}: no such file")
    try:
        result = run_load(Path(path), args.speed, args.seconds).as_dict()
    except (PcapError, ValueError) as exc:
        raise CliError(" ".join(str(exc).split())) from None
    if args.json:
        print(json_dumps(result, indent=2))
    else:
        print(f"ingest at {result['speed']:g}x for {result['seconds']:g} s: {result['sent']} packets sent "
              f"({result['packets_per_s']:.0f}/s), {result['received']} received, {result['kernel_drops']} kernel drops "
              f"-> {result['drops']} dropped; {result['revolutions']} revolutions; ingest thread busy "
              f"{100 * result['ingest_busy_fraction']:.1f} %; sender late {result['sender_late']}")
    return 0 if result["drops"] == 0 else 1
