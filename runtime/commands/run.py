"""`hexplore run`: the robot's process (what the systemd service starts), also pointed at `hexplore sim devices`.

    hexplore run --config configs/robot.toml                        # on the robot: SocketCAN can0 + VLP-16 UDP
    hexplore sim devices --map M --lidar-port 2368 --can-port 43113 &
    hexplore run --config configs/sim.toml --out out/run            # the same process against the simulator

It ends on the supervisor's end (exploration done and back at the start, or a fault), ``--max-s``, or SIGTERM /
SIGINT (zero to the base, the map saved, exit within a second). SIGUSR1 is the operator's start (or resume after
a pause), SIGUSR2 a pause. ``--out`` gets ``map.yaml`` + ``map.png`` (the runtime's own map in ``odom``),
``events.jsonl`` (written as they happen) and ``summary.json``.
"""
from __future__ import annotations

from pathlib import Path

from ..cli import CliError, port, positive_float, seed


def register(commands) -> None:
    p = commands.top("run", "run the robot: real-time loops over the VLP-16 UDP socket and the Scout's CAN bus", _run)
    p.add_argument("--config", type=Path, required=True, metavar="FILE",
                   help="configs/robot.toml on the robot, configs/sim.toml against `hexplore sim devices`")
    p.add_argument("--explorer", default="hybrid", help="goal chooser (default: hybrid)")
    p.add_argument("--model", type=Path, metavar="FILE.onnx", help="the learned explorers' model")
    p.add_argument("--lidar-port", type=port, metavar="P", help="VLP-16 data port (overrides [lidar] data_port)")
    p.add_argument("--can-port", type=port, metavar="Q", help="udp_multicast CAN port (overrides [base.bus])")
    p.add_argument("--can-group", metavar="G", help="udp_multicast CAN group (overrides [base.bus] channel)")
    p.add_argument("--max-s", type=positive_float, metavar="S", help="stop after S seconds")
    p.add_argument("--record", type=Path, metavar="DIR", help="record lidar pcap, CAN candump, events, config")
    p.add_argument("--out", type=Path, default=Path("out/run"), metavar="DIR", help="outputs (default out/run)")
    p.add_argument("--seed", type=seed, default=0, help="the explorer's seed")
    p.add_argument("--linger", action="store_true",
                   help="after the end (done or faulted) keep the loops running, stationary, until --max-s or a signal")


def _run(args) -> int:
    from ..robot_run import RunRequest, robot_run
    request = RunRequest(config=args.config, explorer=args.explorer, model=args.model, lidar_port=args.lidar_port,
                         can_port=args.can_port, can_group=args.can_group, max_s=args.max_s, record=args.record,
                         out=args.out, seed=args.seed, linger=args.linger)
    if args.linger and args.max_s is None:
        raise CliError("--linger needs --max-s (or a signal) to end")
    try:
        summary = robot_run(request)
    except ValueError as exc:
        raise CliError(" ".join(str(exc).split())) from None
    i = summary["command_interval"]
    print(f"hexplore run: {summary['end_reason']} after {summary['duration_s']:.1f} s; "
          f"{summary['odometry_path_m']:.1f} m; 0x111 interval p50 {i['p50_ms']} / p99 {i['p99_ms']} / "
          f"max {i['max_ms']} ms; lidar drops {summary['lidar']['drops']}; peak RSS "
          f"{summary['memory'].get('peak_rss_mb')} MB; outputs in {args.out}")
    return 0 if summary["end_reason"] in ("done", "max_s", "sigterm", "sigint") else 1
