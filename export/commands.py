"""``hexplore train`` and ``hexplore export``, plugged in through the ``hexplore.commands`` entry point.

torch is imported inside the handlers only: ``hexplore --help`` (and every runtime command) never pays for it or
needs it installed.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from runtime.cli import CliError, json_dumps, non_negative_int, positive_int, seed

PROFILE_NAMES = ("paper", "budget")
LAYOUTS = ("rings", "rings6", "grid9x9", "polar9")   # runtime.policy.actions.LAYOUTS, not imported: it needs numpy


def register(commands) -> None:
    t = commands.top("train", "train the DQN goal chooser in the exploration env (export/env.py)", _train)
    t.add_argument("--profile", default="budget", help="paper | budget (default budget)")
    t.add_argument("--out", type=Path, metavar="DIR", help="run folder: checkpoints, logs, curves")
    t.add_argument("--resume", action="store_true", help="continue the run in --out from latest.pt")
    t.add_argument("--steps", type=positive_int, metavar="N", help="total env steps (default: the profile's)")
    t.add_argument("--layout", default="rings", choices=LAYOUTS, help="action layout (default rings)")
    t.add_argument("--net", choices=("small", "nature"), help="network size (default: the profile's)")
    t.add_argument("--no-gru", action="store_true", help="the ablation: no recurrent layer")
    t.add_argument("--dueling", choices=("on", "off"), help="override the profile's dueling head")
    t.add_argument("--n-step", type=positive_int, metavar="N", help="override the profile's n-step returns")
    t.add_argument("--prioritized", action="store_true", help="prioritized replay (proportional)")
    t.add_argument("--epsilon", nargs=3, type=float, metavar=("START", "END", "STEPS"),
                   help="override the profile's exploration: epsilon linear from START to END over STEPS env steps")
    t.add_argument("--no-demos", action="store_true", help="no DQfD demonstrations")
    t.add_argument("--demo-steps", type=non_negative_int, metavar="N", help="override the profile's demonstration env steps")
    t.add_argument("--pretrain-updates", type=non_negative_int, metavar="N", help="override the profile's demo pre-training")
    t.add_argument("--maps", type=Path, metavar="DIR", help="maps folder (default $HEXPLORE_MAPS; here ../shared/maps)")
    t.add_argument("--seed", type=seed, default=0)
    t.add_argument("--eval-every", type=non_negative_int, metavar="N", help="env steps between validation runs (0: never)")
    t.add_argument("--eval-maps", type=positive_int, default=30, metavar="N", help="validation maps per evaluation")
    t.add_argument("--device", default="auto", help="auto (cuda when present) | cpu | cuda")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--bench", action="store_true", help="print parameter counts and forward / update times, exit")

    b = commands.command("bench", "env", "training-env steps per second on one core, with a per-part profile",
                         _bench_env, group_help="benchmarks")
    b.add_argument("--map", type=Path, metavar="MAP.yaml", help="default: the median dev map (or the demo map)")
    b.add_argument("--steps", type=positive_int, default=300, metavar="N", help="timed env steps (default 300)")
    b.add_argument("--seed", type=seed, default=0)
    b.add_argument("--json", type=Path, metavar="FILE", help="also write the figures as JSON")

    c = commands.command("bench", "env-ceiling", "what an action layout costs before learning: the experts to "
                         "their own goals and through the layout, and random actions, on the validation maps in "
                         "the training env", _bench_ceiling, group_help="benchmarks")
    c.add_argument("--layout", default="rings", choices=LAYOUTS, help="action layout (default rings)")
    c.add_argument("--maps", type=Path, metavar="DIR", help="maps folder (default $HEXPLORE_MAPS)")
    c.add_argument("--eval-maps", type=positive_int, default=30, metavar="N", help="validation maps (default 30)")
    c.add_argument("--seed", type=seed, default=0, help="the training run's seed: the same starts as its evaluation")
    c.add_argument("--no-drop", action="store_true", help="drive every goal to its end (the env before "
                   "drop_explored_goals)")
    c.add_argument("--map-starts", action="store_true", help="start at each map's own start pose (as bench explore)")
    c.add_argument("--closed-loop", type=Path, metavar="DIR", help="a bench explore folder of the same maps: pair "
                   "each expert's env paths with its closed-loop ones (use with --map-starts)")
    c.add_argument("--model", type=Path, metavar="FILE.onnx", help="also drive an ONNX policy (row 'model'; "
                   "paired with the closed-loop folder's hybrid runs)")
    c.add_argument("--json", type=Path, metavar="FILE", help="also write the rows and per-map paths as JSON")

    e = commands.top("export", "export a training checkpoint to the ONNX model the runtime loads", _export)
    e.add_argument("checkpoint", type=Path, nargs="?", metavar="CHECKPOINT", help="latest.pt / best.pt")
    e.add_argument("--out", type=Path, metavar="FILE.onnx", help="e.g. runtime/models/NAME.onnx")
    e.add_argument("--untrained", action="store_true",
                   help="the budget profile's network with random weights (hybrid-untrained's model)")
    e.add_argument("--layout", default="rings", choices=LAYOUTS, help="--untrained: action layout")
    e.add_argument("--seed", type=seed, default=0, help="--untrained: weight seed")


def _train(args: argparse.Namespace) -> int:
    import dataclasses
    if args.profile not in PROFILE_NAMES:           # before torch: a typo answers at once
        raise CliError(f"unknown profile {args.profile!r} (known: {', '.join(PROFILE_NAMES)})")
    if args.maps is not None and not args.maps.is_dir():
        raise CliError(f"{args.maps}: no such maps folder")

    import torch
    torch.set_num_threads(1)
    from .dqn import profile
    from .network import NetConfig, benchmark
    try:
        cfg = profile(args.profile)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.bench:
        import tempfile

        from .onnx_export import export_untrained, onnx_latency_ms
        print(f"one torch thread, device cpu, profile {cfg.profile} (dueling {cfg.dueling}); median / min ms")
        with tempfile.TemporaryDirectory() as tmp:
            for arch in ("small", "nature"):
                for gru in (True, False):
                    net_cfg = NetConfig(arch, gru=gru, dueling=cfg.dueling)
                    r = benchmark(net_cfg, batch=cfg.batch)
                    path = Path(tmp) / f"{arch}_{gru}.onnx"
                    export_untrained(path, config=net_cfg)
                    r.update(onnx_latency_ms(path), onnx_mb=path.stat().st_size / 1e6)
                    print(json_dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()}))
        return 0
    if args.out is None:
        raise CliError("train: --out DIR is required")
    over: dict = {}
    if args.steps is not None:
        if args.steps < 1:
            raise CliError("--steps must be >= 1")
        over["total_steps"] = args.steps
    if args.eval_every is not None:
        if args.eval_every < 0:
            raise CliError("--eval-every must be >= 0")
        over["eval_every"] = args.eval_every
    if args.dueling is not None:
        over["dueling"] = args.dueling == "on"
    if args.n_step is not None:
        over["n_step"] = args.n_step
    if args.prioritized:
        over["prioritized"] = True
    if args.epsilon is not None:
        start, end, steps = args.epsilon
        if not (0.0 <= end <= start <= 1.0 and steps >= 1 and float(steps).is_integer()):
            raise CliError("--epsilon START END STEPS: 0 <= END <= START <= 1 and STEPS a whole number >= 1")
        over.update(eps_start=start, eps_end=end, eps_decay_steps=int(steps))
    if args.no_demos:
        over["demos"] = False
    for name in ("demo_steps", "pretrain_updates"):
        value = getattr(args, name)
        if value is not None:
            if value < 0:
                raise CliError(f"--{name.replace('_', '-')} must be >= 0")
            over[name] = value
    try:
        cfg = dataclasses.replace(cfg, **over)
        net = NetConfig(args.net or cfg.net, gru=not args.no_gru, dropout=cfg.dropout, dueling=cfg.dueling)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.device not in ("auto", "cpu", "cuda") or (args.device == "cuda" and not torch.cuda.is_available()):
        raise CliError(f"--device {args.device}: not available here (auto | cpu | cuda)")
    from .trainer import Trainer, TrainError, TrainOptions
    opts = TrainOptions(out_dir=args.out, dqn=cfg, net=net, layout=args.layout, maps_dir=args.maps,
                        seed=args.seed, resume=args.resume, eval_maps=args.eval_maps, device=args.device,
                        progress=not args.no_progress)
    import signal

    def _stop(signum, frame):         # a background run killed with SIGTERM still writes latest.pt
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, _stop)
    try:
        trainer = Trainer(opts)
        print(f"hexplore train: profile {cfg.profile}, net {net.arch}{'' if net.gru else ' (no GRU)'}, "
              f"{len(trainer.train_maps)} train / {len(trainer.val_maps)} validation maps"
              f"{' (train maps: the folder has no validation split)' if trainer.val_is_train else ''}, device "
              f"{trainer.device}, options {json.dumps(cfg.options())}, from step {trainer.counters['env_steps']}")
        summary = trainer.run()
    except TrainError as exc:
        raise CliError(str(exc)) from None
    print(json_dumps({"out": str(args.out), **summary}, default=str))
    return 0


def _export(args: argparse.Namespace) -> int:
    import torch
    torch.set_num_threads(1)
    from .onnx_export import ExportError, export_checkpoint, export_untrained
    from .trainer import TrainError
    if args.out is None:
        raise CliError("export: --out FILE.onnx is required")
    try:
        if args.untrained:
            from .dqn import profile
            from .network import NetConfig
            budget = profile("budget")            # the shipped model's network, with random weights
            result = export_untrained(args.out, layout=args.layout, seed=args.seed,
                                      config=NetConfig(budget.net, gru=True, dropout=budget.dropout,
                                                       dueling=budget.dueling))
        elif args.checkpoint is None:
            raise CliError("export: give a CHECKPOINT (or --untrained)")
        else:
            result = export_checkpoint(args.checkpoint, args.out)
    except (TrainError, ExportError) as exc:
        raise CliError(str(exc)) from None
    print(result.line())
    return 0


def _bench_env(args: argparse.Namespace) -> int:
    if args.steps < 1:
        raise CliError("--steps must be >= 1")
    if args.map is not None and not args.map.is_file():
        raise CliError(f"{args.map}: no such map")
    from runtime.mapping.mapio import MapFileError

    from .env_bench import bench_env, print_bench
    try:
        result = bench_env(args.map, args.steps, args.seed)
    except MapFileError as exc:
        raise CliError(str(exc)) from None
    print_bench(result)
    if args.json is not None:
        args.json.write_text(json_dumps(result, indent=1) + "\n")
    return 0


def _bench_ceiling(args: argparse.Namespace) -> int:
    if args.maps is not None and not args.maps.is_dir():
        raise CliError(f"{args.maps}: no such maps folder")
    if args.closed_loop is not None and not (args.closed_loop / "sweep.json").is_file():
        raise CliError(f"{args.closed_loop}: not a bench explore folder (no sweep.json)")
    from runtime.policy.config import PolicyConfig
    from runtime.policy.model_meta import ModelRefused
    from runtime.policy.session import PolicySession

    from .env import EnvConfig
    from .env_ceiling import env_ceiling
    from .env_maps import MapsError
    try:
        session = PolicySession(args.model, PolicyConfig(layout=args.layout)) if args.model is not None else None
        result = env_ceiling(args.layout, args.maps, args.eval_maps, args.seed,
                             EnvConfig(layout=args.layout, drop_explored_goals=not args.no_drop,
                                       random_start=not args.map_starts), closed_loop=args.closed_loop,
                             session=session)
    except (MapsError, ModelRefused) as exc:
        raise CliError(str(exc)) from None
    if args.json is not None:
        args.json.write_text(json_dumps(result, indent=1) + "\n")
    return 0
