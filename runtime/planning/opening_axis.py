"""An opening's axis from the walls around it (for the lead-ins, lead_in.py), and the lethal cells near a point.

On a 5 cm grid the search's staircase through a door gives its direction to ~15 degrees only; the walls give it
to a degree or two: one line (a door's wall), two parallel ones (a corridor), or two meeting square (a door beside
a room's side wall).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

SQUARE_PEAK = 1.6           # walls that meet square: the best angle bunches their edges this much more than most
EDGE_BLUR_CELLS = 1.0       # the lethal window's blur before its edges' directions are read (wall_direction)
MIN_COHERENCE = 0.3         # edge directions (x4) agreeing less than this: clutter, no walls
REFINE_DEG = 8.0            # the direction again from the edges this near it only
AGREE_DEG = 6.0             # a line fit this far from the edges' direction is leant by offset walls (a Z)


def principal_direction(cells: np.ndarray) -> np.ndarray:
    """Unit vector (dy, dx) of the cells' principal axis, oriented from the first cell towards the last."""
    pts = cells.astype(np.float64)
    centred = pts - pts.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    d = vt[0]
    if float(np.dot(pts[-1] - pts[0], d)) < 0:
        d = -d
    return d


def opening_axis(lethal: np.ndarray, cells: np.ndarray, radius_cells: float) -> np.ndarray:
    """The opening's axis at the path cells ``cells`` (a stretch of a tight run, first to last): the walls
    around it, i.e. the lethal cells within ``radius_cells`` of the stretch's middle, lie along one line (a door's
    wall) or along two parallel ones (a corridor); the axis is that line's direction or its normal, whichever lies
    nearer the cells' own direction, which on a 5 cm grid is good to ~15 degrees only (a staircase) where the
    walls' is good to a degree or two. The cells' own direction when the walls give no clear line. Where the fit
    (or, for an L, the bunching) and the edges' direction (``wall_direction``) differ by more than ``AGREE_DEG``,
    the edges': where a door's side walls run off on opposite sides (a Z: the jamb above flush with one room's
    wall, the jamb below with the other's, he_e3fb5a6f's 0.70 m door) the two parallel walls are offset along
    their length, and the line fit about their common middle leaned 21 degrees across the door: the lead-in came
    in at that slant and the robot stalled nose-in, both ways. (The fit is kept where they agree: on straight
    walls it is good to 0.6 degrees, the edges to 4.)"""
    rough = principal_direction(cells)
    centre = cells.mean(axis=0)
    pts = lethal_near(lethal, centre, radius_cells)
    pts = pts[((pts - centre) ** 2).sum(axis=1) <= radius_cells ** 2]
    if len(pts) < 8:
        return rough
    centred = pts - pts.mean(axis=0)
    _, sv, vt = np.linalg.svd(centred, full_matrices=False)
    along = _square_walls(lethal, centre, radius_cells) if sv[0] < 1.5 * sv[1] else vt[0]   # not one line: an L?
    edges = wall_direction(lethal, centre, radius_cells)
    if along is None or (edges is not None and _apart_deg(along, edges) > AGREE_DEG):
        along = edges                                   # offset walls (a Z) lean the fits; None: clutter
    if along is None:
        return rough
    normal = np.array([-along[1], along[0]])
    axis = along if abs(float(along @ rough)) >= abs(float(normal @ rough)) else normal
    return axis if float(axis @ rough) >= 0 else -axis


def wall_direction(lethal: np.ndarray, centre: np.ndarray, radius_cells: float) -> np.ndarray | None:
    """The walls' direction (dy, dx), modulo 90 degrees, round ``centre``: the mean of the lethal cells' edge
    directions within ``radius_cells``, each edge pixel's gradient angle taken four times over (so that edges at
    right angles agree) and weighted by its strength, on the window blurred by ``EDGE_BLUR_CELLS`` (a staircase's
    steps average out). None where those angles agree less than ``MIN_COHERENCE`` (round clutter) or there are
    no edges. Within 4.5 degrees on lines, corridors, Ls and Zs of walls at any angle to the grid and any
    sub-cell offset (a line fit: 0.6 on a line, 27 on a Z)."""
    r = int(math.ceil(radius_cells))
    patch, y0, x0 = lethal_window(lethal, centre, r + 2)
    if not patch.any() or patch.all():
        return None
    img = cv2.GaussianBlur(patch.astype(np.float32), (0, 0), EDGE_BLUR_CELLS, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    yy, xx = np.mgrid[0:patch.shape[0], 0:patch.shape[1]]
    inside = (yy + y0 - centre[0]) ** 2 + (xx + x0 - centre[1]) ** 2 <= radius_cells ** 2
    weight = np.hypot(gx, gy) * inside
    total = float(weight.sum())
    if total <= 0:
        return None
    four = np.exp(4j * np.arctan2(gy, gx))
    z = complex((weight * four).sum())
    if abs(z) < MIN_COHERENCE * total:
        return None
    # again over the edges within REFINE_DEG of that (x4): a round jamb tip's arc, cut by the window, leant it
    near = np.real(four * np.exp(-1j * np.angle(z))) >= math.cos(math.radians(4 * REFINE_DEG))
    z = complex((weight * near * four).sum())
    phi = np.angle(z) / 4 + math.pi / 2          # the gradient is normal to the wall
    return np.array([math.sin(phi), math.cos(phi)])


def _apart_deg(a: np.ndarray, b: np.ndarray) -> float:
    """How far apart two directions (dy, dx) are, modulo 90 degrees."""
    d = math.degrees(math.atan2(a[0], a[1]) - math.atan2(b[0], b[1]))
    return abs((d + 45.0) % 90.0 - 45.0)


def _square_walls(lethal: np.ndarray, centre: np.ndarray, radius_cells: float) -> np.ndarray | None:
    """The walls' direction (dy, dx), modulo 90 degrees, round ``centre``: where they meet square, as a door's
    wall and the room's side wall that its jamb is flush with (an L the line fit reads as clutter, and the search's
    staircase then gave an axis 18 degrees off). The angle at which the lethal cells' edge cells, projected on it
    and on its normal, bunch most (the sum of squared counts per cell-wide bin), searched in 2 degree steps, then
    a quarter degree (the middle of the best); None where the best angle bunches them less than ``SQUARE_PEAK``
    times the median angle's (round clutter). On an L of walls at 0-88 degrees to the grid it is within 2
    degrees."""
    patch, y0, x0 = lethal_window(lethal, centre, radius_cells)
    inner = cv2.erode(patch.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
    pts = np.argwhere(patch & ~inner.astype(bool)).astype(np.float64) + (y0, x0)
    pts = pts[((pts - centre) ** 2).sum(axis=1) <= radius_cells ** 2]
    if len(pts) < 8:
        return None
    coarse = np.radians(np.arange(0.0, 90.0, 2.0))
    scores = np.array([_bunching(pts, phi) for phi in coarse])
    if scores.max() < SQUARE_PEAK * float(np.median(scores)):
        return None
    fine = coarse[int(scores.argmax())] + np.radians(np.arange(-2.0, 2.01, 0.25))
    fine_scores = np.array([_bunching(pts, f) for f in fine])
    phi = float(fine[fine_scores >= fine_scores.max()].mean())    # the middle of a tie: bins are a cell wide
    return np.array([math.sin(phi), math.cos(phi)])


def _bunching(pts: np.ndarray, phi: float) -> float:
    """Sum of squared counts of the points (iy, ix) in cell-wide bins along direction ``phi`` and its normal."""
    c, s = math.cos(phi), math.sin(phi)
    total = 0.0
    for proj in (pts[:, 1] * c + pts[:, 0] * s, pts[:, 0] * c - pts[:, 1] * s):
        counts = np.bincount(np.rint(proj - proj.min()).astype(np.int64))
        total += float(counts @ counts)
    return total


def lethal_near(lethal: np.ndarray, centre: np.ndarray, radius_cells: float) -> np.ndarray:
    """(n, 2) float cell coordinates of the lethal cells within a square of ``radius_cells`` around ``centre``."""
    patch, y0, x0 = lethal_window(lethal, centre, radius_cells)
    iy, ix = np.nonzero(patch)
    return np.column_stack((iy + y0, ix + x0)).astype(np.float64)


def lethal_window(lethal: np.ndarray, centre: np.ndarray, radius_cells: float) -> tuple[np.ndarray, int, int]:
    """The crop of ``lethal`` within a square of ``radius_cells`` around ``centre``, and its first row and column."""
    r = int(math.ceil(radius_cells))
    y0, x0 = max(int(centre[0]) - r, 0), max(int(centre[1]) - r, 0)
    return lethal[y0:int(centre[0]) + r + 1, x0:int(centre[1]) + r + 1], y0, x0
