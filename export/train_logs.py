"""The run folder's logs: CSV rows appended as the run goes (a resumed run continues the same files) and the
learning-curve picture, redrawn at every evaluation (matplotlib, Agg: no display needed)."""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np


def append_csv(path: Path, fields: tuple, row: dict) -> None:
    new = not path.exists()
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def plot_curves(out: Path) -> Path | None:
    """``curves.png``: episode reward and coverage (rolling means), loss, and the evaluation's median path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def read(name):
        path = out / name
        if not path.exists():
            return {}
        with path.open() as fh:
            rows = list(csv.DictReader(fh))
        return {k: np.array([_num(r[k]) for r in rows]) for k in (rows[0] if rows else {})}

    train, ev = read("train_log.csv"), read("eval_log.csv")
    if not train:
        return None
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    x = train["env_steps"]
    for ax, key in zip(axes.flat[:3], ("episode_reward", "episode_coverage", "loss")):
        y = train[key]
        k = max(1, len(y) // 50)
        smooth = np.convolve(np.nan_to_num(y), np.ones(k) / k, mode="same") if len(y) > k else y
        ax.plot(x, y, ".", ms=2, alpha=0.3)
        ax.plot(x, smooth)
        ax.set_title(key)
        ax.set_xlabel("env steps")
    ax = axes.flat[3]
    if ev:
        ax.plot(ev["env_steps"], ev["median_dist_to_95"], "o-", label="median path to 95 % (m)")
        ax2 = ax.twinx()
        ax2.plot(ev["env_steps"], ev["median_coverage"], "s--", color="tab:orange", label="median coverage")
        ax.legend(loc="upper left")
        ax2.legend(loc="upper right")
    ax.set_title("validation (greedy, with rescue)")
    fig.tight_layout()
    path = out / "curves.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _num(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan
