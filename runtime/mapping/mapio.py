"""ROS map_server maps on disk: a YAML file naming a PNG/PGM, with ``resolution``, ``origin``, ``negate`` and the
thresholds. We read them as map_server's trinary mode does and write map_saver's convention: 0 occupied,
254 free, 205 unknown. The dev maps also carry ``start: [x, y, theta]`` in the YAML.

Arrays are stored as images are: row 0 is the top of the picture (the largest y).
"""
from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

OCCUPIED = 0
UNKNOWN = 205
FREE = 254


class MapFileError(ValueError):
    """A map YAML or image that cannot be used; one line, names the file."""


@dataclass(frozen=True)
class MapFile:
    tri: np.ndarray                   # uint8 (H, W): OCCUPIED / UNKNOWN / FREE, row 0 at the top
    resolution_m: float
    origin: tuple[float, float, float]   # pose of the bottom-left pixel's corner: x_m, y_m, yaw_rad
    start: tuple[float, float, float] | None   # x_m, y_m, theta_rad in the map frame, if the YAML has one
    yaml_path: Path | None = None
    image_path: Path | None = None

    @property
    def height(self) -> int:
        return int(self.tri.shape[0])

    @property
    def width(self) -> int:
        return int(self.tri.shape[1])

    def cell_of(self, x_m: float, y_m: float) -> tuple[int, int]:
        """(row, col) of a map-frame point (origin yaw is assumed 0, as in every map we use)."""
        col = int(math.floor((x_m - self.origin[0]) / self.resolution_m))
        row = self.height - 1 - int(math.floor((y_m - self.origin[1]) / self.resolution_m))
        return row, col

    def xy_of(self, row: int, col: int) -> tuple[float, float]:
        """Map-frame centre of a cell."""
        x = self.origin[0] + (col + 0.5) * self.resolution_m
        y = self.origin[1] + (self.height - row - 0.5) * self.resolution_m
        return x, y


def _field(meta: dict, key: str, path: Path, kind=float):
    if key not in meta:
        raise MapFileError(f"{path}: missing '{key}'")
    return _value(meta[key], key, path, kind)


def _value(value, key: str, path: Path, kind=float):
    """``kind(value)``, refusing what YAML may hold instead (a list, a date, ``.nan``, ``.inf``, a bool)."""
    if kind is not str and (isinstance(value, bool) or not isinstance(value, (int, float, str))):
        raise MapFileError(f"{path}: '{key}' is not a {kind.__name__}")
    try:
        out = kind(value)
    except (TypeError, ValueError, OverflowError):
        raise MapFileError(f"{path}: '{key}' is not a {kind.__name__}") from None
    if kind is float and not math.isfinite(out):
        raise MapFileError(f"{path}: '{key}' is not a finite number")
    return out


def _triple(meta: dict, key: str, path: Path, what: str) -> tuple[float, float, float] | None:
    value = meta.get(key)
    if value is None:
        return None
    if not (isinstance(value, (list, tuple)) and len(value) == 3):
        raise MapFileError(f"{path}: {key} must be {what}")
    return tuple(_value(v, f"{key}[{i}]", path) for i, v in enumerate(value))


def load_map(yaml_path: str | Path) -> MapFile:
    path = Path(yaml_path)
    try:
        meta = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise MapFileError(f"{path}: no such map file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapFileError(f"{path}: cannot read ({exc})") from None
    except yaml.YAMLError:
        raise MapFileError(f"{path}: not valid YAML") from None
    except RecursionError:
        raise MapFileError(f"{path}: not valid YAML (nested too deeply)") from None
    if not isinstance(meta, dict):
        raise MapFileError(f"{path}: not a map_server YAML (expected a mapping)")
    image_name = meta.get("image")
    if not isinstance(image_name, str) or not image_name.strip():
        raise MapFileError(f"{path}: missing 'image'" if image_name is None else f"{path}: 'image' is not a str")
    image = path.parent / image_name
    resolution = _field(meta, "resolution", path)
    if not resolution > 0:
        raise MapFileError(f"{path}: resolution must be > 0")
    origin = _triple(meta, "origin", path, "[x, y, yaw]") or (0.0, 0.0, 0.0)
    negate = _value(meta.get("negate", 0), "negate", path, int)
    occ_t = _value(meta.get("occupied_thresh", 0.65), "occupied_thresh", path)
    free_t = _value(meta.get("free_thresh", 0.196), "free_thresh", path)
    start = _triple(meta, "start", path, "[x, y, theta]")
    pixels = _read_image(image)
    tri = tri_from_pixels(pixels, negate, occ_t, free_t)
    return MapFile(tri=tri, resolution_m=resolution, origin=origin, start=start, yaml_path=path, image_path=image)


def _read_image(image: Path) -> np.ndarray:
    """The map image, grayscale; one ``MapFileError`` line when it is missing or not a readable image. The codecs
    (libpng, OpenCV) print their own complaints on the process's stderr: those are caught and, for an image that
    cannot be read, become the error's reason."""
    try:
        data = image.read_bytes()
    except FileNotFoundError:
        raise MapFileError(f"{image}: missing or not an image") from None
    except OSError as exc:
        raise MapFileError(f"{image}: cannot read ({exc.strerror or exc})") from None
    said: list[str] = []
    pixels = None
    if data:
        with _c_stderr_to(said):
            try:
                pixels = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
            except cv2.error:
                pixels = None
    if pixels is None or pixels.size == 0:
        why = next((ln.strip() for ln in "".join(said).splitlines() if "error" in ln.lower()), "")
        raise MapFileError(f"{image}: missing or not an image" + (f" ({why})" if why else ""))
    return pixels


@contextlib.contextmanager
def _c_stderr_to(sink: list[str]):
    """File descriptor 2 into a temporary file for the block (what C libraries print there goes to ``sink``)."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            sink.append(tmp.read(4096).decode("utf-8", "replace"))


def check_start(m: MapFile, path: str | Path | None = None) -> None:
    """Refuse (``MapFileError``, one line) a start pose outside the map or on a cell that is not free: a robot
    cannot start in a wall, in the unknown, or on the map's edge (the simulator's border is a wall)."""
    if m.start is None:
        return
    where = path if path is not None else m.yaml_path
    x, y, _ = m.start
    row, col = m.cell_of(x, y)
    if not (0 <= row < m.height and 0 <= col < m.width):
        x0, y0 = m.origin[0], m.origin[1]
        raise MapFileError(f"{where}: the start ({x:g}, {y:g}) lies outside the map (x {x0:g} .. "
                           f"{x0 + m.width * m.resolution_m:g}, y {y0:g} .. {y0 + m.height * m.resolution_m:g} m)")
    if row in (0, m.height - 1) or col in (0, m.width - 1):
        raise MapFileError(f"{where}: the start ({x:g}, {y:g}) lies on the map's edge (a wall in the simulator)")
    if m.tri[row, col] != FREE:
        kind = "a wall" if m.tri[row, col] == OCCUPIED else "an unknown cell"
        raise MapFileError(f"{where}: the start ({x:g}, {y:g}) lies in {kind} (row {row}, column {col})")


def tri_from_pixels(pixels: np.ndarray, negate: int = 0, occupied_thresh: float = 0.65,
                    free_thresh: float = 0.196) -> np.ndarray:
    """map_server's trinary interpretation of an 8-bit image."""
    p = pixels.astype(np.float32) / 255.0
    occ = p if negate else 1.0 - p
    tri = np.full(pixels.shape, UNKNOWN, dtype=np.uint8)
    tri[occ > occupied_thresh] = OCCUPIED
    tri[occ < free_thresh] = FREE
    return tri


def save_map(yaml_path: str | Path, tri: np.ndarray, resolution_m: float,
             origin: tuple[float, float, float] = (0.0, 0.0, 0.0), image_name: str | None = None,
             extra: dict | None = None) -> Path:
    """Write ``tri`` (0/205/254, row 0 at the top) as PNG + map_server YAML. Returns the YAML path."""
    path = Path(yaml_path)
    tri = np.asarray(tri, dtype=np.uint8)
    bad = ~np.isin(tri, (OCCUPIED, UNKNOWN, FREE))
    if bad.any():
        raise ValueError(f"tri-state map holds {int(bad.sum())} cells that are not 0/205/254")
    image = image_name or (path.stem + ".png")
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path.parent / image), tri):
        raise OSError(f"{path.parent / image}: could not write image")
    meta = {"image": image, "resolution": float(resolution_m), "origin": [float(v) for v in origin],
            "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary"}
    if extra:
        meta.update(extra)
    path.write_text(yaml.safe_dump(meta, default_flow_style=None, sort_keys=False))
    return path
