"""``hexplore bench explore``: every explorer on every map, each run written under ``OUT/<yaml stem>/<explorer>/``.

Runs are independent processes' worth of work: ``--jobs N`` runs N at a time in spawned worker processes (a fresh
interpreter each, so numba's and OpenCV's threads never cross a fork). Every run continues past the target until
the explorer's own Done or the budget. A run that fails (an exception, not a low coverage) is reported on its own
line and makes the command exit 1 after all others finished.

Each finished run prints a line with the sweep's progress and an ETA (from the wall time of the runs done so far).
``--resume`` reuses every run whose ``summary.json`` is already in ``OUT`` (it is written last, so a run killed
mid-write is run again), after checking that ``OUT/sweep.json`` — the options the sweep was started with, with the
config's, the model's and the code's hashes — matches this command's: an interrupted sweep continues where it
stopped, and a changed seed, sensor, budget, config, model or code (``runtime/``, ``drivers/``: a ``git pull``
between the two commands) is refused rather than mixed in.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import multiprocessing as mp
import signal
import sys
import threading
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from runtime.cli import CliError

from drivers.sim.harness.lockstep import RunSpec
from drivers.sim.harness.outputs import draw_coverage_curves
from drivers.sim.harness.runs import RunOptions, load_config, run_once, with_model, write_outputs


def _one(map_yaml: str, explorer: str, opts: dict) -> dict:
    """One run in a worker: returns its summary (plus the coverage curve) or an error row."""
    try:
        settings, sim = load_config(opts["config"])
        settings = with_model(settings, opts.get("model"))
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
            "speed": args.speed, "out": str(args.out),
            "model": str(args.model) if getattr(args, "model", None) else None}
    out = Path(args.out)
    jobs = [(str(m), e) for m in maps for e in explorers]
    done = _resumable(out, opts, jobs) if getattr(args, "resume", False) else {}
    _write_sweep_record(out, opts)
    results: list[dict] = list(done.values())
    todo = [(m, e) for m, e in jobs if (Path(m).stem, e) not in done]
    if done:
        print(f"resuming: {len(done)} of {len(jobs)} runs already in {out}, {len(todo)} to run", flush=True)
    progress = _Progress(len(jobs), len(done))
    if args.jobs == 1:
        for m, e in todo:
            results.append(_report(_one(m, e, opts), progress))
    elif todo:
        _run_pool(todo, opts, args.jobs, progress, results)
    order = {(Path(m).stem, e): k for k, (m, e) in enumerate(jobs)}
    results.sort(key=lambda r: order.get(_key(r), 0))
    curves = {f"{r['summary']['map']}/{r['summary']['explorer']}": [tuple(p) for p in r["curve"]]
              for r in results if "summary" in r}
    out.mkdir(parents=True, exist_ok=True)
    draw_coverage_curves(curves, out / "coverage_vs_distance.png", target=args.target)
    print_aggregate([r["summary"] for r in results if "summary" in r], args.target)
    failed = [r for r in results if "error" in r]
    if failed:
        raise CliError(f"{len(failed)} of {len(jobs)} runs failed (first: {failed[0]['map']}/"
                       f"{failed[0]['explorer']}: {failed[0]['error']})")
    return [r["summary"] for r in results]


def _run_pool(todo: list[tuple[str, str]], opts: dict, jobs: int, progress, results: list[dict]) -> None:
    """The runs in ``jobs`` worker processes. Stopped (Ctrl-C, or SIGTERM from ``timeout``, systemd or kill), the
    workers are terminated with it: left running, they went on for minutes, burning the cores and writing into
    the ``--out`` a ``--resume`` would read at the same time."""
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"))
    try:
        with _sigterm_raises():
            futures = [pool.submit(_one, m, e, opts) for m, e in todo]
            for fut in as_completed(futures):
                results.append(_report(fut.result(), progress))
    except BaseException:
        workers = list(getattr(pool, "_processes", {}).values())    # the executor offers no public handle
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in workers:
            proc.terminate()
        for proc in workers:
            proc.join(timeout=5.0)
        print(f"bench explore: stopped with {len(results)} of {progress.total} runs done; --resume continues",
              file=sys.stderr, flush=True)
        raise
    pool.shutdown()


@contextlib.contextmanager
def _sigterm_raises():
    """SIGTERM as KeyboardInterrupt while the pool runs (the main thread only: a signal handler lives there)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    def interrupt(signum, frame):
        raise KeyboardInterrupt
    before = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


RESULT_OPTIONS = ("seed", "localization", "max_distance", "max_sim_s", "target", "slip", "mode", "sensor", "speed")


def _fingerprint(opts: dict) -> dict:
    """What a run's result depends on: the options, the config's and the model's contents, and the code."""
    def digest(path: str | None) -> str | None:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None
    return {**{k: opts[k] for k in RESULT_OPTIONS}, "config_sha256": digest(opts["config"]),
            "model_sha256": digest(opts["model"]), "code_sha256": code_sha256()}


def code_sha256(root: Path = Path(__file__).resolve().parents[2]) -> str:
    """The robot's and the simulator's source: every ``.py`` under ``runtime/`` and ``drivers/`` (names and
    contents), so it needs no git checkout. The defaults of a config-less sweep live there too."""
    h = hashlib.sha256()
    for package in ("runtime", "drivers"):
        for path in sorted((root / package).rglob("*.py")):
            h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _write_sweep_record(out: Path, opts: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps(_fingerprint(opts), indent=1) + "\n")


def _resumable(out: Path, opts: dict, jobs: list[tuple[str, str]]) -> dict[tuple[str, str], dict]:
    """The finished runs of an earlier sweep into ``out`` (refused, in one line, if it ran with other options)."""
    record = out / "sweep.json"
    if not record.is_file():
        return {}
    try:
        before = json.loads(record.read_text())
    except (OSError, ValueError) as exc:
        raise CliError(f"--resume: {record} cannot be read ({exc}); remove it or use another --out") from None
    now = _fingerprint(opts)
    changed = [f"{k} {before.get(k)!r} -> {now[k]!r}" for k in now if before.get(k) != now[k]]
    if changed:
        raise CliError(f"--resume: {out} holds a sweep with other options ({'; '.join(changed)[:300]}); "
                       f"use another --out")
    found = {}
    for m, e in jobs:
        run_dir = out / Path(m).stem / e
        try:
            summary = json.loads((run_dir / "summary.json").read_text())
            curve = json.loads((run_dir / "coverage_curve.json").read_text())
        except (OSError, ValueError):
            continue            # not finished (or its files damaged): run it again
        found[(Path(m).stem, e)] = {"summary": summary, "curve": curve}
    return found


class _Progress:
    """[k/n] and an ETA from the wall time of the runs this command ran (resumed ones cost nothing)."""

    def __init__(self, total: int, already: int) -> None:
        self.total, self.k, self.ran = total, already, 0
        self.t0 = time.monotonic()

    def step(self) -> str:
        self.k += 1
        self.ran += 1
        left = self.total - self.k
        if left == 0:
            return f"[{self.k}/{self.total}]"
        eta_s = (time.monotonic() - self.t0) / self.ran * left
        return f"[{self.k}/{self.total}, ETA {_duration(eta_s)}]"


def _duration(s: float) -> str:
    return f"{s:.0f} s" if s < 90 else f"{s / 60:.0f} min" if s < 5400 else f"{s / 3600:.1f} h"


def _key(row: dict) -> tuple[str, str]:
    s = row.get("summary", row)
    return s["map"], s["explorer"]


def _report(row: dict, progress: _Progress) -> dict:
    where = progress.step()
    if "error" in row:
        print(f"{where} {row['map']}/{row['explorer']}: FAILED {row['error']}", file=sys.stderr)
        return row
    s = row["summary"]
    d95 = "never" if s["distance_to_target_m"] is None else f"{s['distance_to_target_m']:.1f} m"
    print(f"{where} {s['map']}/{s['explorer']}: coverage {s['coverage']:.3f} (observable "
          f"{s['observable_fraction']:.3f}), to target {d95}, path {s['path_length_m']:.1f} m, "
          f"{s['termination']}, {s['collisions']} collisions, decision p50 {s['decision_ms_p50']} ms, "
          f"{s['sim_s'] / max(s['wall_s'], 1e-9):.1f}x", flush=True)
    return row


def aggregate(rows: list[dict], target: float = 0.95, observable_min: float = 0.97) -> list[dict]:
    """Per explorer: maps reaching the target coverage among maps whose observable fraction allows it, the median
    path length to the target, median decision time, collisions and how runs ended."""
    import numpy as np
    out = []
    for name in sorted({r["explorer"] for r in rows}):
        mine = [r for r in rows if r["explorer"] == name]
        fair = [r for r in mine if r["observable_fraction"] >= observable_min]
        reached = [r for r in fair if r["coverage"] >= target and r["distance_to_target_m"] is not None]
        ends: dict[str, int] = {}
        for r in mine:
            ends[r["termination"]] = ends.get(r["termination"], 0) + 1
        dqn = sum(int(r.get("dqn_goals") or 0) for r in mine)
        rescue = sum(int(r.get("rescues") or 0) for r in mine)
        p50 = [r["decision_ms_p50"] for r in mine if r["decision_ms_p50"] is not None]
        p99 = [r["decision_ms_p99"] for r in mine if r["decision_ms_p99"] is not None]
        out.append({
            "explorer": name, "runs": len(mine), "observable_ok": len(fair), "reached": len(reached),
            "median_distance_to_target_m": float(np.median([r["distance_to_target_m"] for r in reached]))
            if reached else None,
            "median_coverage": float(np.median([r["coverage"] for r in mine])),
            "median_decision_ms_p50": float(np.median(p50)) if p50 else None,
            "median_decision_ms_p99": float(np.median(p99)) if p99 else None,
            "dqn_goal_share": dqn / (dqn + rescue) if dqn else None,   # learned explorers: DQN goals / all goals
            "collisions": int(sum(r["collisions"] for r in mine)),
            "max_false_free": float(max(r["false_free_fraction"] for r in mine)),
            "terminations": ends,
        })
    return out


def print_aggregate(rows: list[dict], target: float) -> None:
    print(f"\n{'explorer':<14}{'reached':>10}{'median m to target':>20}{'median cov':>12}{'decision ms p50':>17}"
          f"{'collisions':>12}{'max false-free':>16}{'dqn goals':>11}  terminations")
    for a in aggregate(rows, target):
        d = "-" if a["median_distance_to_target_m"] is None else f"{a['median_distance_to_target_m']:.1f}"
        ms = "-" if a["median_decision_ms_p50"] is None else f"{a['median_decision_ms_p50']:.2f}"
        print(f"{a['explorer']:<14}{a['reached']:>4}/{a['observable_ok']:<5}{d:>20}{a['median_coverage']:>12.3f}"
              f"{ms:>17}{a['collisions']:>12}{a['max_false_free']:>16.4f}"
              f"{'-' if a['dqn_goal_share'] is None else format(a['dqn_goal_share'], '.0%'):>11}  {a['terminations']}")
    print(f"(reached: runs at >= {target:.0%} coverage among maps whose observable fraction >= 0.97)")
