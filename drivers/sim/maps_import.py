"""``hexplore maps import``: turn the public DungeonMaps images and HouseExpo JSON plans into our map format.

A user without /work/shared/maps downloads the data sets and runs this offline. The output follows the dev maps'
conventions exactly (their SOURCE.md), so imported maps and dev maps are interchangeable in benchmarks:

- ``NAME.png``: 8-bit, 0 = obstacle, 255 = free, 0.05 m/px, row 0 at the top; everything outside the building is
  obstacle, with a 1 m obstacle margin on every side of the free space's bounding box; every obstacle pixel lies
  in a 2x2 all-obstacle block (no 1-px walls); the free space is one 4-connected component (the largest; other
  pockets become obstacle). ``NAME.yaml`` is map_server trinary plus ``start: [x, y, theta]``; ``NAME.json`` is
  the sidecar (the dev fields that have exact definitions; the heuristic ones - tags, narrow_fraction - are not
  computed); ``index.json`` lists the maps; ``SOURCE.md`` names the data sets and their licences.
- DungeonMaps (``dm_<split>_<file stem>[_s<scale %>]``): free = grey > 150 (grey 195 floor and the yellow start
  square; grey 127 is wall), as Chen et al.'s own loader thresholds. One source pixel is ``--scale`` metres
  (0.05 by default, i.e. scale 1.0); other scales are area-resampled, a cell free when >= half of it is free.
- HouseExpo (``he_<house id>``): the ``verts`` polygon (metres) is filled at resolution / 5 (1 cm) exactly as
  HouseExpo's own map drawer does (truncated to integer pixels, row = y - y_min, so the picture is that tool's,
  mirrored against the metre frame), then each 5x5 block is free when >= 13 of its 25 pixels are: the dev
  ``he_*`` maps were made this way from 1 cm rasters.
- Start: the DungeonMaps marker when its clearance is >= 0.5 m; otherwise a seeded random cell with clearance
  >= min(0.6 x the map's largest clearance, 1.0 m), never below the robot's circumscribed radius + 0.02 m +
  half a cell (so the simulator accepts the pose at any heading; this is above the lethal inscribed 0.29 + 0.02).
  The random stream is seeded from ``--seed`` and the map's name, so a map's start does not depend on which
  other files were imported with it.
"""
from __future__ import annotations

import json
import math
import sys
import tarfile
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from runtime.cli import CliError
from runtime.robot import RobotGeometry

NATIVE_PX_M = 0.05            # one DungeonMaps pixel at scale 1.0 (dev SOURCE.md)
DM_FREE_GREY = 150            # DRL_robot_exploration's loader: free = grey > 150
HE_SUPERSAMPLE = 5            # HouseExpo polygons are filled at resolution / 5 (1 cm for 5 cm cells)
MARGIN_M = 1.0
REACH_RADIUS_M = 0.20         # dev sidecar's center_reachable_cells disc
MARKER_MIN_CLEARANCE_M = 0.5
MAX_SIDE_M = 80.0             # a HouseExpo plan larger than this is refused (1 cm fill memory); houses are < 60 m
_ROBOT = RobotGeometry()
FOOTPRINT_CLEARANCE_M = _ROBOT.circumscribed_radius_m + 0.02


class Skip(Exception):
    """One input file that cannot be imported; the message is one line."""


@dataclass
class Raw:
    """A source plan rasterised at the output resolution, before the shared clean-up."""
    name: str
    free: np.ndarray                       # bool (H, W), row 0 at the top
    source: dict
    marker: tuple[float, float] | None     # (row, col) of the start marker in ``free``, if the source has one


# ---------------------------------------------------------------- readers

def read_dungeon(path: Path, data: bytes, scale_m: float, res: float) -> Raw:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim not in (2, 3) or img.size == 0:
        raise Skip("not a readable image")
    if img.dtype != np.uint8:
        img = (img.astype(np.float64) * 255.0 / max(float(np.iinfo(img.dtype).max), 1.0)).astype(np.uint8)
    alpha = None
    if img.ndim == 2:
        bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.shape[2] == 4:
        bgr, alpha = img[:, :, :3], img[:, :, 3]
    else:
        bgr = img[:, :, :3]
    free = cv2.cvtColor(np.ascontiguousarray(bgr), cv2.COLOR_BGR2GRAY) > DM_FREE_GREY
    if alpha is not None:
        free &= alpha >= 128                   # transparent = outside
    b, g, r = (bgr[:, :, i].astype(np.int16) for i in range(3))
    ys, xs = np.nonzero((r >= 200) & (g >= 200) & (b <= 100))
    marker = (float(ys.mean()), float(xs.mean())) if len(ys) else None
    factor = scale_m / res
    if abs(factor - 1.0) > 1e-9:
        h, w = free.shape
        size = (max(1, round(w * factor)), max(1, round(h * factor)))
        free = cv2.resize(free.astype(np.float32), size, interpolation=cv2.INTER_AREA) >= 0.5 - 1e-6
        if marker is not None:
            marker = ((marker[0] + 0.5) * factor - 0.5, (marker[1] + 0.5) * factor - 0.5)
    split = _slug(path.parent.name) or "x"
    ratio = scale_m / NATIVE_PX_M
    name = f"dm_{split}_{_slug(path.stem)}" + ("" if abs(ratio - 1) < 1e-9 else f"_s{round(ratio * 100)}")
    source = {"dataset": "DungeonMaps", "split": split, "file": f"DungeonMaps/{split}/{path.name}",
              "source_px_m": scale_m, "scale": round(ratio, 4)}
    return Raw(name, free, source, marker)


def read_houseexpo(path: Path, data: bytes, res: float) -> Raw:
    try:
        plan = json.loads(data)
    except (UnicodeDecodeError, ValueError):
        raise Skip("not valid JSON") from None
    verts = plan.get("verts") if isinstance(plan, dict) else None
    if verts is None:
        raise Skip("no 'verts' (not a HouseExpo plan)")
    try:                                       # one polygon (HouseExpo) or a list of them, ragged or not
        arr = np.asarray(verts, dtype=np.float64)
        polys = [arr] if arr.ndim == 2 else list(arr)
    except (TypeError, ValueError):
        try:
            polys = [np.asarray(p, dtype=np.float64) for p in verts] if isinstance(verts, list) else []
        except (TypeError, ValueError):
            polys = []
    if not polys or any(p.ndim != 2 or p.shape[1] != 2 or len(p) < 3 for p in polys):
        raise Skip("'verts' is not a polygon of [x, y] points (>= 3)")
    if not all(np.isfinite(p).all() for p in polys):
        raise Skip("'verts' holds non-finite numbers")
    fine = res / HE_SUPERSAMPLE
    pts = [np.trunc(p / fine).astype(np.int64) for p in polys]
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    if ((hi - lo) * fine > MAX_SIDE_M).any():
        raise Skip(f"plan larger than {MAX_SIDE_M:.0f} m")
    pad = 5 * HE_SUPERSAMPLE                   # HouseExpo's own 25 px pad; a multiple of the block size
    h = -(-(int(hi[1] - lo[1]) + 2 * pad) // HE_SUPERSAMPLE) * HE_SUPERSAMPLE
    w = -(-(int(hi[0] - lo[0]) + 2 * pad) // HE_SUPERSAMPLE) * HE_SUPERSAMPLE
    canvas = np.zeros((h, w), np.uint8)
    cv2.drawContours(canvas, [(p - lo + pad).astype(np.int32).reshape(-1, 1, 2) for p in pts], -1, 1, -1)
    blocks = canvas.reshape(h // HE_SUPERSAMPLE, HE_SUPERSAMPLE, w // HE_SUPERSAMPLE, HE_SUPERSAMPLE)
    free = blocks.sum(axis=(1, 3)) * 2 >= HE_SUPERSAMPLE * HE_SUPERSAMPLE
    hid = _slug(str(plan.get("id") or path.stem), keep_case=True)
    source = {"dataset": "HouseExpo", "house_id": hid, "file": f"json/{path.name}", "source_px_m": fine}
    return Raw(f"he_{hid}", free, source, None)


def _slug(text: str, keep_case: bool = False) -> str:
    s = "".join(ch if ch.isalnum() else "_" for ch in (text if keep_case else text.lower()))
    return "_".join(part for part in s.split("_") if part)


# ---------------------------------------------------------------- shared clean-up and the start pose

def thicken(obstacle: np.ndarray) -> np.ndarray:
    """Make every obstacle pixel part of a 2x2 all-obstacle block (outside the array counts as obstacle), adding
    for each offending pixel the neighbouring block that already holds the most obstacle: thin walls gain one
    pixel, thick ones are untouched, and a 4-connected robot cannot slip through a diagonal wall."""
    o = np.pad(obstacle.astype(bool), 1, constant_values=True)
    quads = (o[:-1, :-1], o[1:, :-1], o[:-1, 1:], o[1:, 1:])
    full = quads[0] & quads[1] & quads[2] & quads[3]          # block with top-left (i, j), padded coords
    count = sum(q.astype(np.int8) for q in quads)
    covered = np.zeros_like(o)
    for dr in (0, 1):
        for dc in (0, 1):
            covered[dr:dr + full.shape[0], dc:dc + full.shape[1]] |= full
    rows, cols = np.nonzero(o & ~covered)
    if len(rows):
        hgt, wid = count.shape
        cand = [(rows - 1, cols - 1), (rows - 1, cols), (rows, cols - 1), (rows, cols)]
        scores = np.stack([np.where((r >= 0) & (c >= 0) & (r < hgt) & (c < wid),
                                    count[np.clip(r, 0, hgt - 1), np.clip(c, 0, wid - 1)], -1) for r, c in cand])
        best = scores.argmax(axis=0)
        br = np.choose(best, [c[0] for c in cand])
        bc = np.choose(best, [c[1] for c in cand])
        for dr in (0, 1):
            for dc in (0, 1):
                o[br + dr, bc + dc] = True
    return o[1:-1, 1:-1]


def clean(free: np.ndarray, res: float) -> tuple[np.ndarray, tuple[int, int]]:
    """Thicken walls, keep the largest 4-connected free component, crop to it plus the 1 m margin. Returns the
    free mask and the (row, col) of its top-left corner in the input array's cells."""
    free = ~thicken(~free)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(free.astype(np.uint8), connectivity=4)
    if n < 2:
        raise Skip("no free space")
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, w, h = (int(stats[k, i]) for i in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH,
                                             cv2.CC_STAT_HEIGHT))
    m = round(MARGIN_M / res)
    out = np.zeros((h + 2 * m, w + 2 * m), bool)
    out[m:m + h, m:m + w] = labels[y:y + h, x:x + w] == k
    return out, (y - m, x - m)


def choose_start(free: np.ndarray, res: float, marker: tuple[int, int] | None, rng: np.random.Generator
                 ) -> tuple[int, int, float, float]:
    """(row, col, theta, clearance_m) by the dev rule (module docstring); clearance is the distance from the
    cell's centre to the nearest obstacle cell's centre, as the dev sidecars measure it."""
    dist = cv2.distanceTransform(free.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * res
    floor = FOOTPRINT_CLEARANCE_M + 0.5 * res
    best = float(dist.max())
    if best < floor - 1e-9:
        raise Skip(f"no cell with {floor:.2f} m clearance for the robot (largest {best:.2f} m)")
    if marker is not None:
        r, c = marker
        if 0 <= r < free.shape[0] and 0 <= c < free.shape[1] and dist[r, c] >= max(MARKER_MIN_CLEARANCE_M,
                                                                                    floor) - 1e-9:
            return r, c, _theta(rng), float(dist[r, c])
    need = max(floor, min(0.6 * best, 1.0))
    rows, cols = np.nonzero(dist >= need - 1e-9)
    i = int(rng.integers(len(rows)))
    return int(rows[i]), int(cols[i]), _theta(rng), float(dist[rows[i], cols[i]])


def _theta(rng: np.random.Generator) -> float:
    return round(float(rng.uniform(-math.pi, math.pi)), 4)


def finish(raw: Raw, res: float, seed: int) -> dict:
    """Clean ``raw``, choose its start; returns the sidecar (with the PNG array under ``_free``)."""
    free, (r0, c0) = clean(raw.free, res)
    marker = None if raw.marker is None else tuple(math.floor(v + 0.5) - o for v, o in zip(raw.marker, (r0, c0)))
    rng = np.random.default_rng([seed & 0xFFFFFFFF, zlib.crc32(raw.name.encode())])
    row, col, theta, clearance = choose_start(free, res, marker, rng)
    h, w = free.shape
    dist = cv2.distanceTransform(free.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * res
    _, reach = cv2.connectedComponents((dist >= REACH_RADIUS_M - 1e-6).astype(np.uint8), connectivity=4)
    m = round(MARGIN_M / res)
    cells = int(free.sum())
    return {
        "name": raw.name, "source": raw.source, "resolution": res, "width_px": w, "height_px": h,
        "size_m": [round(w * res, 4), round(h * res, 4)],
        "free_extent_m": [round((w - 2 * m) * res, 4), round((h - 2 * m) * res, 4)],
        "frame": "x=(col+0.5)*res, y=(height_px-row-0.5)*res; origin bottom-left",
        "start": {"row": row, "col": col, "x": round((col + 0.5) * res, 4), "y": round((h - row - 0.5) * res, 4),
                  "theta": theta, "clearance_m": round(clearance, 3)},
        "free_cells": cells, "free_area_m2": round(cells * res * res, 2),
        "center_reachable_cells": {"robot_radius_m": REACH_RADIUS_M,
                                   "count": int((reach == reach[row, col]).sum()) if reach[row, col] else 0},
        "min_wall_px": 2, "margin_m": MARGIN_M, "tags": [], "_free": free,
    }


def write_map(out: Path, side: dict) -> None:
    name, res = side["name"], side["resolution"]
    png = np.where(side.pop("_free"), 255, 0).astype(np.uint8)
    if not cv2.imwrite(str(out / f"{name}.png"), png):
        raise OSError(f"{out / name}.png: could not write")
    s = side["start"]
    meta = {"image": f"{name}.png", "resolution": res, "origin": [0.0, 0.0, 0.0], "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary", "start": [s["x"], s["y"], s["theta"]]}
    (out / f"{name}.yaml").write_text(yaml.safe_dump(meta, default_flow_style=None, sort_keys=False))
    (out / f"{name}.json").write_text(json.dumps(side, indent=1) + "\n")


# ---------------------------------------------------------------- inputs and the command

def collect(paths: list[Path], suffix: str) -> list[tuple[Path, object]]:
    """(display path, how to read it) per input file: files, folders (recursive) and, for HouseExpo, the
    ``json.tar.gz`` archive as downloaded. Sorted, so a run is reproducible."""
    items: list[tuple[Path, object]] = []
    for p in paths:
        if p.is_dir():
            items += [(f, f) for f in sorted(p.rglob(f"*{suffix}")) if f.is_file()]
        elif suffix == ".json" and p.name.endswith((".tar.gz", ".tgz", ".tar")):
            try:
                with tarfile.open(p) as tar:
                    names = sorted(m.name for m in tar.getmembers() if m.isfile() and m.name.endswith(suffix))
            except (OSError, tarfile.TarError) as exc:
                raise CliError(f"{p}: cannot read the archive ({exc})", 2) from None
            items += [(p / n, (p, n)) for n in names]
        elif p.is_file():
            items.append((p, p))
        else:
            raise CliError(f"{p}: no such file or folder", 2)
    return items


def _read_bytes(how, archives: dict) -> bytes:
    if isinstance(how, Path):
        return how.read_bytes()
    arch, member = how
    if arch not in archives:
        archives[arch] = tarfile.open(arch)
    f = archives[arch].extractfile(member)
    if f is None:
        raise Skip("not a regular archive member")
    return f.read()


def import_maps(jobs: list[tuple[str, Path, object]], out: Path, res: float, scale: float, seed: int,
                log=None) -> tuple[list[dict], list[str]]:
    """Convert every job; returns (sidecars written, one-line reasons for the skipped files)."""
    log = log or sys.stderr
    out.mkdir(parents=True, exist_ok=True)
    done, bad, seen, archives = [], [], set(), {}
    t_last, n = time.monotonic(), len(jobs)
    try:
        for i, (kind, shown, how) in enumerate(jobs, 1):
            try:
                data = _read_bytes(how, archives)
                raw = read_dungeon(shown, data, scale, res) if kind == "dungeon" else read_houseexpo(shown, data, res)
                if raw.name in seen:
                    raise Skip(f"duplicate map name {raw.name}")
                side = finish(raw, res, seed)
                write_map(out, side)
                seen.add(raw.name)
                done.append(side)
            except (Skip, OSError, tarfile.TarError, KeyError) as exc:
                bad.append(f"skipped {shown}: {exc}")
                print(bad[-1], file=log)
            if time.monotonic() - t_last > 5.0 or (i == n and n >= 50):
                t_last = time.monotonic()
                print(f"maps import: {i}/{n} files, {len(done)} imported, {len(bad)} skipped", file=log, flush=True)
    finally:
        for tar in archives.values():
            tar.close()
    return done, bad


def register_maps(commands) -> None:
    p = commands.command("maps", "import", "convert downloaded DungeonMaps PNGs / HouseExpo JSON plans into map "
                         "YAML + PNG with a start pose", _command, group_help="map data sets")
    p.add_argument("--dungeon", nargs="+", type=Path, default=[], metavar="PATH",
                   help="DungeonMaps PNGs or folders of them (e.g. DRL_robot_exploration/DungeonMaps/train)")
    p.add_argument("--houseexpo", nargs="+", type=Path, default=[], metavar="PATH",
                   help="HouseExpo JSON plans, folders of them, or HouseExpo/json.tar.gz")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--resolution", type=float, default=0.05, help="m per cell (default 0.05, as the dev maps)")
    p.add_argument("--scale", type=float, default=None, metavar="M_PER_PX",
                   help=f"DungeonMaps: metres per source pixel (default {NATIVE_PX_M}; 0.04 = the dev '_s80')")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="a seeded random sample of N files per set")
    p.add_argument("--seed", type=int, default=0, help="for the sample and the start poses (default 0)")


def _command(args) -> int:
    if not args.dungeon and not args.houseexpo:
        raise CliError("maps import: give --dungeon PATH... and/or --houseexpo PATH...", 2)
    if not 0 < args.resolution <= 1.0:
        raise CliError("--resolution must be in (0, 1] m", 2)
    if args.scale is not None and not args.dungeon:
        raise CliError("--scale applies to --dungeon images only", 2)
    scale = NATIVE_PX_M if args.scale is None else args.scale
    if not 0 < scale <= 1.0:
        raise CliError("--scale must be in (0, 1] m per pixel", 2)
    if args.limit is not None and args.limit < 1:
        raise CliError("--limit must be >= 1", 2)
    jobs = []
    for kind, paths, suffix in (("dungeon", args.dungeon, ".png"), ("houseexpo", args.houseexpo, ".json")):
        items = collect(paths, suffix) if paths else []
        if paths and not items:
            raise CliError(f"no {suffix} files in {' '.join(map(str, paths))}")
        if args.limit is not None and len(items) > args.limit:
            pick = np.random.default_rng(args.seed & 0xFFFFFFFF).choice(len(items), args.limit, replace=False)
            items = [items[i] for i in sorted(pick)]
        jobs += [(kind, shown, how) for shown, how in items]
    done, bad = import_maps(jobs, args.out, args.resolution, scale, args.seed)
    if not done:
        raise CliError(f"nothing imported: all {len(bad)} files were skipped (see above)")
    _write_index(args.out, done)
    (args.out / "SOURCE.md").write_text(source_md(_read_index(args.out), args.resolution, scale, args.seed))
    kinds = {k: sum(1 for d in done if d["source"]["dataset"] == k) for k in ("DungeonMaps", "HouseExpo")}
    print(f"imported {len(done)} maps ({kinds['DungeonMaps']} DungeonMaps, {kinds['HouseExpo']} HouseExpo) into "
          f"{args.out}; {len(bad)} bad files skipped")
    return 0


def _read_index(out: Path) -> list[dict]:
    try:
        rows = json.loads((out / "index.json").read_text())
        return rows if isinstance(rows, list) else []
    except (OSError, ValueError):
        return []


def _write_index(out: Path, done: list[dict]) -> None:
    """index.json as the dev set's, merged with an earlier import into the same folder."""
    rows = {r["name"]: r for r in _read_index(out) if isinstance(r, dict) and "name" in r}
    rows.update({d["name"]: {"name": d["name"], "size_m": d["size_m"], "free_cells": d["free_cells"],
                             "tags": d["tags"]} for d in done})
    (out / "index.json").write_text(json.dumps([rows[k] for k in sorted(rows)], indent=1) + "\n")


_BSD = """BSD 3-Clause License

Copyright (c) 2020, Robust Field Autonomy Lab
All rights reserved.

Redistribution and use in source and binary forms, with or without modification, are permitted provided that the
following conditions are met:

1. Redistributions of source code must retain the above copyright notice, this list of conditions and the
   following disclaimer.

2. Redistributions in binary form must reproduce the above copyright notice, this list of conditions and the
   following disclaimer in the documentation and/or other materials provided with the distribution.

3. Neither the name of the copyright holder nor the names of its contributors may be used to endorse or promote
   products derived from this software without specific prior written permission.

THIS SOFTWARE IS PROVIDED BY THE COPYRIGHT HOLDERS AND CONTRIBUTORS "AS IS" AND ANY EXPRESS OR IMPLIED WARRANTIES,
INCLUDING, BUT NOT LIMITED TO, THE IMPLIED WARRANTIES OF MERCHANTABILITY AND FITNESS FOR A PARTICULAR PURPOSE ARE
DISCLAIMED. IN NO EVENT SHALL THE COPYRIGHT HOLDER OR CONTRIBUTORS BE LIABLE FOR ANY DIRECT, INDIRECT, INCIDENTAL,
SPECIAL, EXEMPLARY, OR CONSEQUENTIAL DAMAGES (INCLUDING, BUT NOT LIMITED TO, PROCUREMENT OF SUBSTITUTE GOODS OR
SERVICES; LOSS OF USE, DATA, OR PROFITS; OR BUSINESS INTERRUPTION) HOWEVER CAUSED AND ON ANY THEORY OF LIABILITY,
WHETHER IN CONTRACT, STRICT LIABILITY, OR TORT (INCLUDING NEGLIGENCE OR OTHERWISE) ARISING IN ANY WAY OUT OF THE
USE OF THIS SOFTWARE, EVEN IF ADVISED OF THE POSSIBILITY OF SUCH DAMAGE."""

_MIT = """MIT License

Copyright (c) 2019 Tingguang Li

Permission is hereby granted, free of charge, to any person obtaining a copy of this software and associated
documentation files (the "Software"), to deal in the Software without restriction, including without limitation
the rights to use, copy, modify, merge, publish, distribute, sublicense, and/or sell copies of the Software, and to
permit persons to whom the Software is furnished to do so, subject to the following conditions:

The above copyright notice and this permission notice shall be included in all copies or substantial portions of
the Software.

THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND, EXPRESS OR IMPLIED, INCLUDING BUT NOT LIMITED TO
THE WARRANTIES OF MERCHANTABILITY, FITNESS FOR A PARTICULAR PURPOSE AND NONINFRINGEMENT. IN NO EVENT SHALL THE
AUTHORS OR COPYRIGHT HOLDERS BE LIABLE FOR ANY CLAIM, DAMAGES OR OTHER LIABILITY, WHETHER IN AN ACTION OF CONTRACT,
TORT OR OTHERWISE, ARISING FROM, OUT OF OR IN CONNECTION WITH THE SOFTWARE OR THE USE OR OTHER DEALINGS IN THE
SOFTWARE."""


def source_md(rows: list[dict], res: float, scale: float, seed: int) -> str:
    """The out folder's SOURCE.md: where the maps came from, under which licences, and how they were made (the
    licence texts travel with the derived maps, as BSD-3 clause 2 and MIT ask)."""
    dm = sum(1 for r in rows if r["name"].startswith("dm_"))
    he = sum(1 for r in rows if r["name"].startswith("he_"))
    return f"""# Imported maps ({len(rows)})

Made by `hexplore maps import` (resolution {res} m, DungeonMaps {scale} m per source pixel, seed {seed}):
{dm} DungeonMaps (`dm_<split>_<file>[_s<scale %>]`), {he} HouseExpo (`he_<house id>`). Same format as the dev
maps: `NAME.png` 0 = obstacle, 255 = free, row 0 at the top, obstacle outside the building with a
{MARGIN_M:g} m margin, walls >= 2 px, one 4-connected free component; `NAME.yaml` (ROS map_server, trinary,
plus `start: [x, y, theta]`); `NAME.json` sidecar; `index.json`. DungeonMaps: free = grey > {DM_FREE_GREY}; the
yellow start marker is kept when its clearance is >= {MARKER_MIN_CLEARANCE_M} m. HouseExpo: `verts` filled at
resolution / {HE_SUPERSAMPLE}, a cell free when >= half of it is. Other starts: seeded random cell with clearance
>= min(0.6 x the largest, 1.0 m). No code of the source repositories is used.

## Data sets

1. **DungeonMaps** - github.com/RobustFieldAutonomyLab/DRL_robot_exploration (folder `DungeonMaps/`, `train/`
   and `test/`, 640x480 PNGs; the dev maps used commit `b611d20010ea01a1af5cfc8a8aeb7d4e4e9359ea`). Maps of
   Chen, Bai, Shan, Englot, "Self-Learning Exploration and Mapping for Mobile Robots via Deep Reinforcement
   Learning", AIAA SciTech 2019. Licence: **BSD 3-Clause** (text below).
2. **HouseExpo** - github.com/TeaganLi/HouseExpo (`HouseExpo/json.tar.gz`: 35,126 plans, `verts` in metres),
   T. Li et al., "HouseExpo: A Large-scale 2D Indoor Layout Dataset for Learning-based Algorithms on Mobile
   Robots", arXiv:1903.09845. Licence: **MIT** (text below). Caveat: HouseExpo's README says it is "built on
   SUNCG dataset", which had its own terms of use and is no longer distributed; treat `he_*` maps as
   research-use data and keep this notice with them.

## Licence texts

### DungeonMaps - BSD 3-Clause

```
{_BSD}
```

### HouseExpo - MIT

```
{_MIT}
```
"""
