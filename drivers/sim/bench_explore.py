"""``hexplore bench explore``: every explorer on every map, each run written under ``OUT/<yaml stem>/<explorer>/``.

Runs are independent processes' worth of work: ``--jobs N`` runs N at a time in spawned worker processes (a fresh
interpreter each, so numba's and OpenCV's threads never cross a fork). Every run continues past the target until
the explorer's own Done or the budget. A run that fails (an exception, not a low coverage) is reported on its own
line and makes the command exit 1 after all others finished.
"""
from __future__ import annotations

import multiprocessing as mp
import sys
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from runtime.cli import CliError

from .closed_loop import RunSpec
from .run_output import draw_coverage_curves
from .runs import RunOptions, load_config, run_once, write_outputs


def _one(map_yaml: str, explorer: str, opts: dict) -> dict:
    """One run in a worker: returns its summary (plus the coverage curve) or an error row."""
    try:
        settings, sim = load_config(opts["config"])
        spec = RunSpec(map_yaml=Path(map_yaml), explorer=explorer, seed=opts["seed"],
                       localization=opts["localization"], max_distance_m=opts["max_distance"],
                       max_sim_s=opts["max_sim_s"], target=opts["target"], slip=opts["slip"])
        options = RunOptions(opts["mode"], opts["sensor"], opts["speed"])
        result = run_once(spec, settings, sim, options)
        out_dir = Path(opts["out"]) / spec.map_yaml.stem / explorer
        summary = write_outputs(out_dir, result, opts["mode"])
        curve = [(round(d, 3), round(c, 5)) for d, c in result.curve]
        return {"summary": summary, "curve": curve}
    except Exception as exc:  # a crashed run is a row with the reason, never a lost benchmark
        return {"error": f"{type(exc).__name__}: {exc}", "map": Path(map_yaml).stem, "explorer": explorer,
                "trace": traceback.format_exc(limit=8)}


def run_bench(maps: list[Path], explorers: list[str], args, config_path: Path | None) -> list[dict]:
    load_config(config_path)       # a bad config fails once, up front, with one line
    opts = {"config": str(config_path) if config_path else None, "seed": args.seed,
            "localization": args.localization, "max_distance": args.max_distance, "max_sim_s": args.max_sim_s,
            "target": args.target, "slip": args.slip, "mode": args.mode, "sensor": args.sensor,
            "speed": args.speed, "out": str(args.out)}
    jobs = [(str(m), e) for m in maps for e in explorers]
    results: list[dict] = []
    if args.jobs == 1:
        for m, e in jobs:
            results.append(_report(_one(m, e, opts), len(results) + 1, len(jobs)))
    else:
        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=mp.get_context("spawn")) as pool:
            futures = [pool.submit(_one, m, e, opts) for m, e in jobs]
            for fut in as_completed(futures):
                results.append(_report(fut.result(), len(results) + 1, len(jobs)))
    order = {(Path(m).stem, e): k for k, (m, e) in enumerate(jobs)}
    results.sort(key=lambda r: order.get(_key(r), 0))
    curves = {f"{r['summary']['map']}/{r['summary']['explorer']}": [tuple(p) for p in r["curve"]]
              for r in results if "summary" in r}
    Path(args.out).mkdir(parents=True, exist_ok=True)
    draw_coverage_curves(curves, Path(args.out) / "coverage_vs_distance.png", target=args.target)
    failed = [r for r in results if "error" in r]
    if failed:
        raise CliError(f"{len(failed)} of {len(jobs)} runs failed (first: {failed[0]['map']}/"
                       f"{failed[0]['explorer']}: {failed[0]['error']})")
    return [r["summary"] for r in results]


def _key(row: dict) -> tuple[str, str]:
    s = row.get("summary", row)
    return s["map"], s["explorer"]


def _report(row: dict, k: int, n: int) -> dict:
    if "error" in row:
        print(f"[{k}/{n}] {row['map']}/{row['explorer']}: FAILED {row['error']}", file=sys.stderr)
        return row
    s = row["summary"]
    d95 = "never" if s["distance_to_target_m"] is None else f"{s['distance_to_target_m']:.1f} m"
    print(f"[{k}/{n}] {s['map']}/{s['explorer']}: coverage {s['coverage']:.3f} (observable "
          f"{s['observable_fraction']:.3f}), to target {d95}, path {s['path_length_m']:.1f} m, "
          f"{s['termination']}, {s['collisions']} collisions, decision p50 {s['decision_ms_p50']} ms, "
          f"{s['sim_s'] / max(s['wall_s'], 1e-9):.1f}x", flush=True)
    return row
