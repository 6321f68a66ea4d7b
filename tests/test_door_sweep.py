"""The whole door sweep (slow): widths 0.60-0.80 m in 2 cm steps x angles 0/10/27/45 deg x two sub-cell offsets x
the four layouts (door_scenes.py), closed loop (lock-step, scan2d, sensor noise on, frontier, seed 3). Writes the
table the issue asks for to ``out/door_sweep/`` (``runs.csv``: one row per scene; ``table.md``: per layout and angle the narrowest
width passed at both offsets, and the refusal times of the doors narrower than the padded body).

What must hold: 0 collisions everywhere; every door narrower than the body plus twice the footprint padding
(< 0.62 m) is never driven through and, where the planner let the explorer try it, its goal failed within 30 s;
with scan2d and with packets, every door of 0.66 m or more is driven through (192 of 192 since the pinch band and the turn leads,
2026-12-25: 84 recoveries, 165 passes without one; the table's narrowest width is 0.66 m everywhere; with the Z
door and its axis from the walls' edges, 256 of 256, 68 recoveries; with packets, 256 of 256, 43 recoveries).

    .venv/bin/python -m pytest -m slow tests/test_door_sweep.py
    DOOR_SWEEP_LAYOUTS=two_rooms DOOR_SWEEP_ANGLES=0,10 DOOR_SWEEP_WIDTHS=0.60,0.66 ...   (a part of it)
    DOOR_SWEEP_SENSOR=packets ...      (the VLP-16's packets through the whole pipeline; out/door_sweep_packets/)
    DOOR_SWEEP_OUT=DIR ...             (another folder: two processes, each its own layouts)
"""
from __future__ import annotations

import csv
import os
from pathlib import Path

import pytest

from door_scenes import DoorScene, widths_m
from drivers.sim.harness.lockstep import LockstepSim, RunSpec
from drivers.sim.sim_config import SimSensorConfig
from runtime.settings import Settings

SENSOR = os.environ.get("DOOR_SWEEP_SENSOR", "scan2d")
OUT = Path(os.environ.get("DOOR_SWEEP_OUT") or Path(__file__).resolve().parents[1] / "out"
           / ("door_sweep" if SENSOR == "scan2d" else f"door_sweep_{SENSOR}"))
PADDED_BODY_M = 0.62
LAYOUTS = os.environ.get("DOOR_SWEEP_LAYOUTS", "two_rooms,side_door,corner_door,z_door").split(",")
ANGLES = [float(a) for a in os.environ.get("DOOR_SWEEP_ANGLES", "0,10,27,45").split(",")]
WIDTHS = [float(w) for w in os.environ["DOOR_SWEEP_WIDTHS"].split(",")] if os.environ.get("DOOR_SWEEP_WIDTHS") \
    else widths_m()
OFFSETS = (0.0, 0.025)


def run_scene(scene: DoorScene, directory: Path) -> dict:
    spec = RunSpec(map_yaml=scene.write(directory), explorer="frontier", seed=3, max_sim_s=120.0)
    result = LockstepSim(spec, Settings(), SimSensorConfig(sensor=SENSOR)).run()
    events = [e for e in result.runtime.events if e.source == "autonomy"]
    refused = [e.stamp_s for e in events if e.kind == "gap_too_narrow"]
    return {"layout": scene.layout, "width_m": scene.width_m, "angle_deg": scene.angle_deg,
            "offset_m": scene.offset_m, "through": any(scene.far_side(x, y) for x, y in result.trajectory[:, 1:3]),
            "collisions": result.collisions, "termination": result.termination, "sim_s": round(result.sim_s, 1),
            "refused_s": round(refused[0], 1) if refused else "", "failed_goals": result.runtime.autonomy.outcomes["failed"],
            "recoveries": result.runtime.autonomy.recoveries, "coverage": round(result.curve[-1][1], 3)}


def table(rows: list[dict]) -> str:
    lines = ["| layout | angle | narrowest passed (both offsets) | refusal s (< 0.62 m, max) | collisions |",
             "|---|---|---|---|---|"]
    for layout in LAYOUTS:
        for angle in ANGLES:
            mine = [r for r in rows if r["layout"] == layout and r["angle_deg"] == angle]
            passed = sorted({r["width_m"] for r in mine if all(q["through"] for q in mine
                                                               if q["width_m"] == r["width_m"])})
            refusals = [r["refused_s"] for r in mine if r["width_m"] < PADDED_BODY_M and r["refused_s"] != ""]
            lines.append(f"| {layout} | {angle:g} | {passed[0] if passed else 'none'} | "
                         f"{max(refusals) if refusals else '-'} | {sum(r['collisions'] for r in mine)} |")
    return "\n".join(lines) + "\n"


def write_rows(rows: list[dict]) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / "runs.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


@pytest.mark.slow
def test_the_door_sweep(tmp_path):
    rows = []
    for layout in LAYOUTS:
        for angle in ANGLES:
            for offset in OFFSETS:
                for width in WIDTHS:
                    rows.append(run_scene(DoorScene(layout, width, angle, offset), tmp_path))
                    write_rows(rows)              # as it goes: a sweep stopped early keeps what it ran
    (OUT / "table.md").write_text(table(rows))
    assert all(r["collisions"] == 0 for r in rows), [r for r in rows if r["collisions"]]
    narrow = [r for r in rows if r["width_m"] < PADDED_BODY_M]
    assert not any(r["through"] for r in narrow)
    slow = [r for r in narrow if r["failed_goals"] and (r["refused_s"] == "" or r["refused_s"] > 30.0)]
    assert not slow, slow
    missed = [r for r in rows if r["width_m"] >= 0.66 and not r["through"]]     # packets too since 378287b
    assert not missed, missed
