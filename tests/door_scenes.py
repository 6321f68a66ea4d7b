"""Door scenes for closed-loop tests: two rooms joined by a door, the same with the door in the rooms' corner (its
jamb flush with their common side wall), the rooms offset by the door (a Z: its upper jamb flush with one room's
wall, its lower jamb with the other's), and a 1.0 m corridor with a door in its side wall.

The truth is drawn at ``TRUTH_RES_M`` (1 cm), so a door's effective width -- the widest disc that passes, measured
to the occupied cell edges of the truth -- is exactly ``width_m`` for every width of the 0.60-0.80 m sweep in 2 cm
steps, while the runtime maps at 5 cm. The runtime's odom grid is the start pose's, so two knobs place the door
against it: ``angle_deg`` turns the start heading (every wall then lies at that angle to the odom grid) and
``offset_m`` shifts the start along both axes (the jambs then fall at another sub-cell position). The robot's
start faces the door's wall (two rooms, corner door, Z door) or runs along the corridor (side door), rotated by
``angle_deg`` off that.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from runtime.mapping.mapio import FREE, OCCUPIED, save_map

TRUTH_RES_M = 0.01
WALL_M = 0.15                  # thickness of the wall holding the door
Layout = Literal["two_rooms", "side_door", "corner_door", "z_door"]


@dataclass(frozen=True)
class DoorScene:
    """One door scene. ``far_side`` is the test that the robot got through: a predicate on a true (x, y) that
    holds only well beyond the door (a body length past its far face)."""
    layout: Layout
    width_m: float
    angle_deg: float = 0.0
    offset_m: float = 0.0

    @property
    def name(self) -> str:
        return f"{self.layout}_w{self.width_m:.2f}_a{self.angle_deg:g}_o{self.offset_m:.3f}"

    def far_side(self, x_m: float, y_m: float) -> bool:
        if self.layout in ("two_rooms", "corner_door", "z_door"):
            return x_m > 4.1 + WALL_M + 0.6
        return y_m > 1.1 + WALL_M + 0.6

    def write(self, directory: Path) -> Path:
        """Write the map (PNG + YAML with its start pose); returns the YAML path."""
        img, start = _LAYOUTS[self.layout](self.width_m)
        yaw = start[2] + math.radians(self.angle_deg)
        pose = [round(start[0] + self.offset_m, 4), round(start[1] + self.offset_m, 4), round(yaw, 6)]
        return save_map(directory / f"{self.name}.yaml", img, TRUTH_RES_M, extra={"start": pose})


def _cells(m: float) -> int:
    return int(round(m / TRUTH_RES_M))


class _Canvas:
    """A truth image in metres: ``free(x0, y0, x1, y1)`` clears a box given in map coordinates (y up)."""

    def __init__(self, width_m: float, height_m: float) -> None:
        self.img = np.full((_cells(height_m), _cells(width_m)), OCCUPIED, np.uint8)

    def free(self, x0: float, y0: float, x1: float, y1: float) -> None:
        """Spans are rounded to whole cells once (so a 0.67 m span is exactly 67 cells wherever it starts)."""
        h = self.img.shape[0]
        c0, r0 = _cells(x0), _cells(y0)
        self.img[h - r0 - _cells(y1 - y0):h - r0, c0:c0 + _cells(x1 - x0)] = FREE


def _two_rooms(width_m: float) -> tuple[np.ndarray, tuple[float, float, float]]:
    """Room A x in [0.1, 4.1], wall [4.1, 4.25], room B [4.25, 10.25] (deeper than the 4 m range: the explorer
    must go through to finish); y in [0.1, 4.1]; door centred at y = 2.1."""
    c = _Canvas(10.35, 4.2)
    c.free(0.1, 0.1, 4.1, 4.1)
    c.free(4.1 + WALL_M, 0.1, 10.25, 4.1)
    c.free(4.0, 2.1 - width_m / 2, 4.4, 2.1 + width_m / 2)
    return c.img, (2.0, 2.1, 0.0)


def _side_door(width_m: float) -> tuple[np.ndarray, tuple[float, float, float]]:
    """A 1.0 m corridor (y in [0.1, 1.1], x in [0.1, 6.1]) with a door in its upper wall centred at x = 4.0 into a
    3 x 6 m room above it (y in [1.25, 7.25], deeper than the 4 m range): the robot must turn 90 degrees into
    the door."""
    c = _Canvas(6.2, 7.35)
    c.free(0.1, 0.1, 6.1, 1.1)
    c.free(2.5, 1.1 + WALL_M, 5.5, 7.25)
    c.free(4.0 - width_m / 2, 1.0, 4.0 + width_m / 2, 1.1 + WALL_M + 0.1)
    return c.img, (1.0, 0.6, 0.0)


def _corner_door(width_m: float) -> tuple[np.ndarray, tuple[float, float, float]]:
    """The two rooms, with the door in the corner: its lower jamb is the rooms' common lower wall (y = 0.1), one
    straight face through both rooms, as where a door sits beside a room's side wall (he_1605d751's top room).
    The robot must run along that wall with a few centimetres to spare for the last body length before the
    door, where it cannot turn in place."""
    c = _Canvas(10.35, 4.2)
    c.free(0.1, 0.1, 4.1, 4.1)
    c.free(4.1 + WALL_M, 0.1, 10.25, 4.1)
    c.free(4.0, 0.1, 4.4, 0.1 + width_m)
    return c.img, (2.0, 2.1, 0.0)


def _z_door(width_m: float) -> tuple[np.ndarray, tuple[float, float, float]]:
    """Two rooms offset by the door: the door in room A's upper right corner (its upper jamb is A's top wall,
    y = 4.1) and in room B's lower left corner (its lower jamb is B's bottom wall, y = 4.1 - width): a corner door
    on both faces, the side walls on opposite sides, as where he_e3fb5a6f's robot stalled both ways (0.70 m)."""
    c = _Canvas(10.35, 8.2)
    c.free(0.1, 0.1, 4.1, 4.1)
    c.free(4.1 + WALL_M, 4.1 - width_m, 10.25, 8.1)
    c.free(4.0, 4.1 - width_m, 4.4, 4.1)
    return c.img, (2.0, 2.1, 0.0)


_LAYOUTS = {"two_rooms": _two_rooms, "side_door": _side_door, "corner_door": _corner_door, "z_door": _z_door}


def widths_m(lo_m: float = 0.60, hi_m: float = 0.80, step_m: float = 0.02) -> list[float]:
    """The sweep's widths, rounded to the truth's centimetre."""
    n = int(round((hi_m - lo_m) / step_m))
    return [round(lo_m + k * step_m, 2) for k in range(n + 1)]
