"""`hexplore bench ...` commands that live in the runtime (the simulator adds its own through its entry point)."""
from __future__ import annotations

from ..cli import CliError, json_dumps, positive_int


def register(commands) -> None:
    """Add this group's commands to the CLI (see runtime.cli.Commands)."""
    p = commands.command("bench", "lidar", "VLP-16 decode throughput, ours vs velodyne-decoder, same run",
                         _lidar, group_help="benchmarks (print numbers)")
    p.add_argument("capture", nargs="?", metavar="CAPTURE", help="pcap/pcapng (default: the bundled fixture)")
    p.add_argument("--batch", type=positive_int,
                   help="packets per decode call at the live size (default: one revolution)")
    p.add_argument("--repeats", type=positive_int, default=30, help="timed passes per decoder (default 30)")
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")


def _lidar(args) -> int:
    from drivers.vlp16.bench import bundled_capture, format_report, run_bench
    from drivers.vlp16.pcap import PcapError
    path = args.capture or bundled_capture()
    if path is None:
        raise CliError("no bundled capture found (not running from a checkout): pass one, "
                       "hexplore bench lidar CAPTURE")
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
