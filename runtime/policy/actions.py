"""The 81 goal actions: goal positions relative to the robot, as a table in metres (``forward_m``, ``left_m`` in
``base_link``). The table is part of the model's metadata; the runtime refuses a model whose table differs.

Layouts (the paper's Fig. 7 shows the layout matters; ``hexplore train --layout`` compares them):
- ``grid9x9``: a 9 x 9 lattice, 0.75 m apart, +-3 m forward and sideways (the centre is the robot: always invalid).
- ``rings``: 3 rings (1, 2, 3 m) x 27 directions, each ring turned by a third of a step against the one inside it
  so no two goals share a bearing.
- ``rings6``: ``rings`` at 2, 4 and 6 m (the 12.6 m window's reach): in the training env, ``frontier``'s goals
  mapped to the nearest valid action explore as well as ``frontier`` itself (paired median path to 95 % 1.00x on
  the validation maps), where ``rings``' 3 m reach costs 1.06x: a short window forces short hops.
- ``polar9``: 9 directions (40 deg apart, one straight ahead) x 9 ranges (0.5 .. 3.7 m, 0.4 m apart).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

N_ACTIONS = 81
LAYOUTS = ("rings", "rings6", "grid9x9", "polar9")


@dataclass(frozen=True, eq=False)
class ActionTable:
    layout: str
    offsets_m: np.ndarray        # (81, 2) float64: forward_m, left_m

    def goals_xy(self, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
        """(81, 2) goal points in the snapshot's frame for a robot at (x, y, yaw)."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        f, l = self.offsets_m[:, 0], self.offsets_m[:, 1]
        return np.stack([x_m + c * f - s * l, y_m + s * f + c * l], axis=1)

    def nearest(self, x_m: float, y_m: float, yaw_rad: float, goal_xy: tuple[float, float],
                allowed: np.ndarray | None = None) -> int:
        """The action whose goal is nearest ``goal_xy`` (among ``allowed``, when given and not empty)."""
        d2 = ((self.goals_xy(x_m, y_m, yaw_rad) - np.asarray(goal_xy, np.float64)) ** 2).sum(axis=1)
        if allowed is not None and np.any(allowed):
            d2 = np.where(allowed, d2, np.inf)
        return int(np.argmin(d2))

    def to_dict(self) -> dict:
        return {"layout": self.layout, "offsets_m": np.round(self.offsets_m, 6).tolist()}

    def same_as(self, other: dict) -> bool:
        """True when a metadata table ``{"layout", "offsets_m"}`` is this one (within 1 micrometre)."""
        try:
            offsets = np.asarray(other["offsets_m"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            return False
        return (other.get("layout") == self.layout and offsets.shape == self.offsets_m.shape
                and bool(np.all(np.abs(offsets - self.offsets_m) <= 1e-6)))


def action_table(layout: str = "rings") -> ActionTable:
    if layout == "grid9x9":
        v = np.arange(-4, 5) * 0.75
        f, l = np.meshgrid(v[::-1], v[::-1], indexing="ij")      # row-major: far-left first, like the image
        offsets = np.stack([f.ravel(), l.ravel()], axis=1)
    elif layout in ("rings", "rings6"):
        rows = []
        for k, radius in enumerate((1.0, 2.0, 3.0) if layout == "rings" else (2.0, 4.0, 6.0)):
            a = 2.0 * math.pi * (np.arange(27) + k / 3.0) / 27
            rows.append(np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1))
        offsets = np.concatenate(rows)
    elif layout == "polar9":
        a = np.radians(np.arange(9) * 40.0)
        r = 0.5 + 0.4 * np.arange(9)
        rr, aa = np.meshgrid(r, a, indexing="ij")
        offsets = np.stack([(rr * np.cos(aa)).ravel(), (rr * np.sin(aa)).ravel()], axis=1)
    else:
        raise ValueError(f"unknown action layout {layout!r} (known: {', '.join(LAYOUTS)})")
    offsets = np.ascontiguousarray(offsets, dtype=np.float64)
    assert offsets.shape == (N_ACTIONS, 2)
    offsets.setflags(write=False)
    return ActionTable(layout, offsets)
