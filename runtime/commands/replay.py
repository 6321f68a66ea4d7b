"""`hexplore replay`: a recording (or a bare capture) drives the runtime on the capture's own time."""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from ..cli import CliError

REFERENCE_DIR = "replay_reference"


def register(commands) -> None:
    """Add this command to the CLI (see runtime.cli.Commands)."""
    p = commands.top("replay", "replay a recording (hexplore sim/run --record DIR) or a capture through the runtime",
                     _replay)
    p.add_argument("recording", nargs="?", metavar="DIR",
                   help="a recording folder (lidar.pcap / lidar-NNNN.pcap, can.log / can-NNNN.log, meta.json)")
    p.add_argument("--pcap", metavar="P", help="a bare VLP-16 capture instead of a recording")
    p.add_argument("--can", metavar="L", help="with --pcap: the base's CAN log (candump); none = a stationary base")
    p.add_argument("--config", metavar="C",
                   help="settings TOML with an optional [replay] table (default: the recording's own config)")
    p.add_argument("--out", metavar="OUT", help="output folder: map.yaml map.png sent.log events.jsonl "
                                                "summary.json timing.json")
    p.add_argument("--explorer", metavar="NAME", help="override the recording's explorer (default: pinned)")
    p.add_argument("--model", metavar="FILE", help="the learned explorers' ONNX model (default: the recording's)")
    p.add_argument("--allow-model-change", action="store_true",
                   help="replay with a model whose sha256 is not the recording's")
    p.add_argument("--max-s", type=float, metavar="S", help="stop after S seconds of capture time")
    p.add_argument("--strict", action="store_true",
                   help="exit 1 when any input was skipped (a truncated capture, bad CAN lines); default: warn")
    p.add_argument("--update-refs", action="store_true",
                   help=f"write the outputs into DIR/{REFERENCE_DIR}/ (the references tests compare with)")


def _replay(args: argparse.Namespace) -> int:
    import dataclasses

    from ..replay import OUTPUTS, pin_model, plan_files, plan_recording, run_replay
    from ..replay_inputs import ReplayInputError
    if (args.recording is None) == (args.pcap is None):
        raise CliError("give a recording DIR or --pcap P (not both)", 2)
    if args.can is not None and args.pcap is None:
        raise CliError("--can goes with --pcap (a recording brings its own CAN log)", 2)
    if args.update_refs and args.recording is None:
        raise CliError("--update-refs needs a recording DIR", 2)
    if (args.out is None) == (not args.update_refs):
        raise CliError("give --out OUT, or --update-refs (which writes DIR/replay_reference)", 2)
    if args.max_s is not None and not (math.isfinite(args.max_s) and args.max_s > 0):
        raise CliError(f"--max-s must be a positive number of seconds (got {args.max_s})", 2)
    try:
        plan = (plan_recording(args.recording, args.config) if args.recording is not None
                else plan_files(args.pcap, args.can, args.config))
        if args.explorer is not None:
            _check_explorer(args.explorer)
            plan = dataclasses.replace(plan, explorer=args.explorer)
        if args.max_s is not None:
            plan = dataclasses.replace(plan, replay=dataclasses.replace(plan.replay, max_s=args.max_s))
        plan = pin_model(plan, args.model, args.allow_model_change)
    except ReplayInputError as exc:
        raise CliError(str(exc)) from None
    out = Path(args.recording) / REFERENCE_DIR if args.update_refs else Path(args.out)
    if out.exists() and not out.is_dir():
        raise CliError(f"{out}: exists and is not a folder")
    try:
        summary = run_replay(plan, out)
    except ValueError as exc:       # the explorer's or a stage's refusal of its settings (one line)
        raise CliError(" ".join(str(exc).split())) from None
    if args.update_refs:
        (out / "timing.json").unlink(missing_ok=True)      # wall-clock numbers are not a reference
    lidar = summary["inputs"]["lidar"]
    can_in = summary["inputs"]["can"]
    print(json.dumps({"out": str(out), "files": list(OUTPUTS), "termination": summary["termination"],
                      "replayed_s": summary["replayed_s"], "lidar_packets": lidar["data_packets"],
                      "can_frames": can_in["frames_rx"], "frames_sent": summary["frames_sent"],
                      "bad_input": {"truncated": lidar["truncated_files"], "corrupt": lidar["corrupt_files"],
                                    "can_bad_lines": can_in["bad_lines"]}}))
    bad = lidar["truncated_files"] or lidar["corrupt_files"] or lidar["unreadable_files"] or can_in["bad_lines"]
    if bad:
        print(f"hexplore: warning: bad input skipped: truncated {lidar['truncated_files']}, corrupt "
              f"{lidar['corrupt_files']}, unreadable {lidar['unreadable_files']}, CAN lines {can_in['bad_lines']}",
              file=sys.stderr)
        return 1 if args.strict else 0
    return 0


def _check_explorer(name: str) -> None:
    from ..explore.base import resolve
    from ..replay_inputs import ReplayInputError
    try:
        resolve(name)
    except Exception as exc:  # unknown name or a plugin that does not import: one line
        raise ReplayInputError(f"explorer '{name}' cannot run: {' '.join(str(exc).split())}") from None
