"""``hexplore bench report``: the figures the learned-policy issue compares, from finished ``bench explore`` folders.

One folder is one sweep (one seed: ``OUT/sweep.json`` says which); give several to pool seeds. An explorer run with
two models (``--model``, two folders of one seed) is two explorers, ``NAME@<model sha256, 8 digits>``. Runs are
matched by (seed, map), so every ratio is paired: the main explorer's path to the target over the other's, on the same map
and seed, counted only where both reached it. Per explorer:

- reached: runs at the target among those whose ``observable_fraction`` >= 0.97 (the others cannot reach it);
- median path to the target, and the paired median ratio ``main / it`` with its number of pairs;
- decision time: the median of the runs' p50 and of their p99, and the p99 on the smallest and the largest third of
  the maps by explored free area (an explorer whose decisions grow with the map shows it there);
- collisions, the share of goals that came from the DQN (learned explorers), terminations.

``--out DIR`` also writes ``report.json``, one coverage-vs-distance picture per explorer (``coverage_<explorer>.png``,
a curve per run) from the runs' ``coverage_curve.json``, and ``coverage_median.png``: per explorer, the median
over its runs of the coverage reached by each distance (a run that ended keeps its last coverage).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from runtime.cli import CliError
from runtime.mapping.mapio import FREE, MapFileError, load_map

from drivers.sim.harness.outputs import draw_coverage_curves

from .explore_sweep import aggregate

OBSERVABLE_MIN = 0.97


def load_runs(folders: list[Path]) -> tuple[list[dict], float]:
    """Every finished run under the sweep folders, each summary with its ``seed`` and ``folder``; the target."""
    rows, targets = [], set()
    for folder in folders:
        record = folder / "sweep.json"
        try:
            sweep = json.loads(record.read_text())
            seed, target = int(sweep["seed"]), float(sweep["target"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CliError(f"{record}: not a bench explore folder ({type(exc).__name__}: {exc})") from None
        targets.add(target)
        for path in sorted(folder.glob("*/*/summary.json")):
            try:
                s = json.loads(path.read_text())
                s["distance_to_target_m"], s["observable_fraction"]      # noqa: B018  (the fields we need)
            except (OSError, ValueError, KeyError, TypeError):
                raise CliError(f"{path}: unreadable summary") from None
            rows.append({**s, "seed": seed, "run_dir": str(path.parent)})
    if not rows:
        raise CliError("no finished runs in " + ", ".join(map(str, folders)))
    if len(targets) > 1:
        raise CliError(f"the folders were run to different targets: {sorted(targets)}")
    _name_models(rows)
    keys = [(r["seed"], r["map"], r["explorer"]) for r in rows]
    if len(set(keys)) != len(keys):
        raise CliError("a (seed, map, explorer) run appears twice: give each seed's folder once")
    return rows, targets.pop()


def _name_models(rows: list[dict]) -> None:
    """An explorer run with two models (two folders of one seed, ``--model`` told apart by ``model_sha256``)
    becomes one explorer per model, ``NAME@<first 8 hex digits>``, so two models are compared like two
    explorers."""
    models: dict[str, set] = {}
    for r in rows:
        models.setdefault(r["explorer"], set()).add(r.get("model_sha256"))
    for r in rows:
        if len(models[r["explorer"]]) > 1:
            r["explorer"] = f"{r['explorer']}@{(r.get('model_sha256') or 'none')[:8]}"


def explored_area_m2(run_dir: str) -> float | None:
    """Free area of the run's final runtime map (``map.yaml`` + ``map_runtime.png``): the map's size as explored."""
    try:
        grid = load_map(Path(run_dir) / "map.yaml")
    except MapFileError:
        return None
    return float(np.count_nonzero(grid.tri == FREE)) * grid.resolution_m ** 2


def report(rows: list[dict], target: float, main: str) -> dict:
    explorers = sorted({r["explorer"] for r in rows})
    if main not in explorers:
        raise CliError(f"--main {main}: not among the explorers run ({', '.join(explorers)})")
    by_key = {(r["seed"], r["map"], r["explorer"]): r for r in rows}
    areas = {(r["seed"], r["map"]): explored_area_m2(r["run_dir"]) for r in rows if r["explorer"] == main}
    small, large = _size_thirds(areas)
    out = {"target": target, "main": main, "seeds": sorted({r["seed"] for r in rows}), "explorers": []}
    for name in explorers:
        mine = [r for r in rows if r["explorer"] == name]
        out["explorers"].append(_one_explorer(name, mine, by_key, main, small, large, target))
    return out


def _reached(r: dict | None) -> bool:
    return r is not None and r["distance_to_target_m"] is not None and r["observable_fraction"] >= OBSERVABLE_MIN


def _one_explorer(name: str, mine: list[dict], by_key: dict, main: str, small: set, large: set,
                  target: float) -> dict:
    """The sweep's own per-explorer figures (``aggregate``) plus the paired ratios, the misses and the decision
    p99 on the small and large maps."""
    base = aggregate(mine, target, OBSERVABLE_MIN)[0]
    fair = [r for r in mine if r["observable_fraction"] >= OBSERVABLE_MIN]
    ratios = []
    for r in fair:
        m = by_key.get((r["seed"], r["map"], main))
        if name != main and _reached(r) and _reached(m):
            ratios.append(m["distance_to_target_m"] / max(r["distance_to_target_m"], 1e-9))
    def p99_of(keys: set) -> float | None:
        v = [r["decision_ms_p99"] for r in mine if (r["seed"], r["map"]) in keys and r.get("decision_ms_p99")]
        return float(np.median(v)) if v else None
    return {
        "explorer": name, "runs": base["runs"], "observable_ok": base["observable_ok"], "reached": base["reached"],
        "missed": sorted(f"{r['map']}@{r['seed']}" for r in fair if not _reached(r)),
        "median_distance_to_target_m": base["median_distance_to_target_m"],
        "paired_ratio_main_over_it": _median(ratios), "pairs": len(ratios),
        "main_shorter_share": (sum(x < 1.0 for x in ratios) / len(ratios)) if ratios else None,
        "decision_ms_p50": base["median_decision_ms_p50"], "decision_ms_p99": base["median_decision_ms_p99"],
        "decision_ms_p99_small_maps": p99_of(small), "decision_ms_p99_large_maps": p99_of(large),
        "collisions": base["collisions"], "dqn_goal_share": base["dqn_goal_share"],
        "median_coverage": base["median_coverage"], "terminations": base["terminations"],
    }


def _size_thirds(areas: dict) -> tuple[set, set]:
    known = sorted((a, k) for k, a in areas.items() if a is not None)
    n = len(known) // 3
    return ({k for _, k in known[:n]}, {k for _, k in known[-n:]}) if n else (set(), set())


def _median(values: list) -> float | None:
    return float(np.median(values)) if values else None


def print_report(rep: dict) -> None:
    main = rep["main"]
    print(f"target {rep['target']:.0%}, seeds {rep['seeds']}, paired ratio = {main} / explorer (same seed and map, "
          f"both reached)")
    print(f"{'explorer':<18}{'reached':>9}{'median m':>10}{'paired':>8}{'pairs':>7}{'shorter':>9}"
          f"{'dec p50':>9}{'dec p99':>9}{'p99 small':>11}{'p99 large':>11}{'coll':>6}{'dqn':>6}")
    for e in rep["explorers"]:
        print(f"{e['explorer']:<18}{e['reached']:>4}/{e['observable_ok']:<4}{_f(e['median_distance_to_target_m'], 1):>10}"
              f"{_f(e['paired_ratio_main_over_it'], 3):>8}{e['pairs']:>7}{_pct(e['main_shorter_share']):>9}"
              f"{_f(e['decision_ms_p50'], 2):>9}{_f(e['decision_ms_p99'], 2):>9}"
              f"{_f(e['decision_ms_p99_small_maps'], 2):>11}{_f(e['decision_ms_p99_large_maps'], 2):>11}"
              f"{e['collisions']:>6}{_pct(e['dqn_goal_share']):>6}")
    for e in rep["explorers"]:
        if e["missed"]:
            print(f"{e['explorer']} missed the target on: {', '.join(e['missed'])}")
    print("(shorter: share of the pairs where the main explorer's path was shorter; p99 small / large: median "
          "decision p99 on the smallest / largest third of the maps by explored free area)")


def _f(v, digits: int) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def _pct(v) -> str:
    return "-" if v is None else f"{v:.0%}"


def write_figures(rows: list[dict], rep: dict, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(rep, indent=1) + "\n")
    written = [out / "report.json"]
    medians = {}
    for name in sorted({r["explorer"] for r in rows}):
        curves = {f"{r['map']}@{r['seed']}": c for r in rows if r["explorer"] == name
                  and (c := _curve(r["run_dir"])) is not None}
        path = out / f"coverage_{name}.png"
        draw_coverage_curves(curves, path, target=rep["target"], title=f"{name}: coverage vs distance")
        written.append(path)
        if curves:
            medians[name] = median_curve(list(curves.values()))
    draw_coverage_curves(medians, out / "coverage_median.png", target=rep["target"],
                         title="median coverage vs distance (over each explorer's runs)")
    written.append(out / "coverage_median.png")
    return written


def _curve(run_dir: str) -> list[tuple[float, float]] | None:
    try:
        pts = json.loads((Path(run_dir) / "coverage_curve.json").read_text())
        return [(float(d), float(c)) for d, c in pts]
    except (OSError, ValueError, TypeError):
        return None


def median_curve(curves: list[list[tuple[float, float]]], step_m: float = 1.0) -> list[tuple[float, float]]:
    """The median over runs of the coverage each had reached by distance d (its last value after it ended), on a
    ``step_m`` grid up to the longest run."""
    end = max(pts[-1][0] for pts in curves if pts)
    grid = np.arange(0.0, end + step_m, step_m)
    stacked = []
    for pts in curves:
        if not pts:
            continue
        d = np.array([p[0] for p in pts])
        c = np.maximum.accumulate(np.array([p[1] for p in pts]))
        k = np.searchsorted(d, grid, side="right") - 1
        stacked.append(np.where(k >= 0, c[np.clip(k, 0, None)], 0.0))
    med = np.median(np.stack(stacked), axis=0)
    return [(float(g), float(v)) for g, v in zip(grid, med)]


def register_bench_report(commands) -> None:
    p = commands.command("bench", "report", "the explorers' comparison from finished bench explore folders: "
                         "paired path ratios, decision times, DQN share, coverage pictures", _command,
                         group_help="benchmarks (print numbers)")
    p.add_argument("folders", nargs="+", type=Path, metavar="DIR", help="bench explore --out folders (one per seed)")
    p.add_argument("--main", default="hybrid", help="the explorer every other is paired against (default hybrid)")
    p.add_argument("--out", type=Path, metavar="DIR", help="write report.json and the coverage pictures here")


def _command(args) -> int:
    rows, target = load_runs(args.folders)
    rep = report(rows, target, args.main)
    print_report(rep)
    if args.out is not None:
        for path in write_figures(rows, rep, args.out):
            print(f"wrote {path}")
    return 0
