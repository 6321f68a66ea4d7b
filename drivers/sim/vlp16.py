"""A simulated VLP-16 that emits real 1206-byte data packets (layout and timing: ../shared/docs/vlp16-packets.md).

Geometry: 16 lasers at the manual's elevations, each beam starting at the manual's per-laser vertical offset
(41.91 mm * tan(-elevation), which decoders add back to z), azimuth measured clockwise from +x (ROS frame x forward,
y left), spinning at ``rpm``. Timing: a firing sequence every 55.296 us, lasers 2.304 us apart, 24 sequences per
strongest-return packet (1327.104 us, ~753.5 packets/s) or 12 per dual-return packet (~1507/s), whatever the rpm.
The packet timestamp is the first firing's time in us past the top of the hour of ``epoch_s + t``; the block
azimuth is the azimuth at the block's first firing, in 0.01 degree units.

Each firing sequence uses the robot's true pose at its own time (``pose_at``), so a moving robot sees the world as
a real spinning sensor does. Each beam is cast into the world: walls (``wall_height_m`` high) and the floor answer;
nothing stands above the walls. The shared ``RangeModel`` adds noise, the effective-range window and dropouts; a
beam without a return carries distance 0.

Use: each sim step, move the robot first (``world.try_move(t, ...)``), then take ``packets_until(t,
world.history)``: every packet sent by ``t`` comes out once, with the poses of the step just simulated. The first
call compiles the numba kernels (cached on disk afterwards); ``warm_up()`` does that at start-up.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Union

import numba
import numpy as np

from .raycast import HIT, RangeModel, Raycaster, traverse
from .sim_config import SimSensorConfig

PACKET_BYTES = 1206
LASERS = 16
BLOCKS = 12
FIRING_SEQUENCE_S = 55.296e-6
LASER_FIRING_S = 2.304e-6
DISTANCE_UNIT_M = 0.002
HOUR_US = 3_600_000_000
BLOCK_FLAG = 0xEEFF
MODE_BYTE = {"strongest": 0x37, "dual": 0x39}
PRODUCT_VLP16 = 0x22
ELEVATION_DEG = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15], dtype=np.float64)
VERTICAL_OFFSET_M = 0.04191 * np.tan(np.radians(-ELEVATION_DEG))

SURFACE_NONE, SURFACE_WALL, SURFACE_FLOOR = 0, 1, 2

_BLOCK = np.dtype([("flag", "<u2"), ("azimuth", "<u2"),
                   ("returns", [("distance", "<u2"), ("reflectivity", "u1")], (32,))])
_PACKET = np.dtype([("blocks", _BLOCK, (BLOCKS,)), ("toh_us", "<u4"), ("mode", "u1"), ("product", "u1")])
assert _PACKET.itemsize == PACKET_BYTES

PoseSource = Union[Callable[[np.ndarray], np.ndarray], tuple[float, float, float]]


def pose_source(pose: PoseSource) -> Callable[[np.ndarray], np.ndarray]:
    """A fixed ``(x, y, yaw)`` becomes a constant callable; a callable (e.g. ``World.history``) is kept."""
    if callable(pose):
        return pose
    fixed = np.asarray(pose, dtype=np.float64).reshape(3)
    return lambda t: np.broadcast_to(fixed, np.shape(t) + (3,))


@dataclass(frozen=True)
class PacketBatch:
    """Packets generated in one call. ``send_s``: sim time each was sent (just after its last firing);
    ``first_firing_s``: the time its timestamp encodes; ``data``: (N, 1206) uint8, one payload per row.
    ``surface`` and ``true_range_m`` (N, BLOCKS, 32) say what each slot's beam truly met (ground truth, for tests
    and diagnostics; dual mode: the beam centre's ray)."""
    send_s: np.ndarray
    first_firing_s: np.ndarray
    data: np.ndarray
    surface: np.ndarray
    true_range_m: np.ndarray

    def __len__(self) -> int:
        return int(self.data.shape[0])

    def payloads(self) -> list[bytes]:
        return [row.tobytes() for row in self.data]


class SimVlp16:
    """Generates the packet stream of one sensor from sim time ``t0_s`` on. Stateless apart from the packet
    counter; all randomness comes from ``rng``."""

    def __init__(self, caster: Raycaster, wall_height_m: float, config: SimSensorConfig, rng: np.random.Generator,
                 t0_s: float = 0.0, epoch_s: float = 0.0) -> None:
        self.caster, self.wall_height_m = caster, float(wall_height_m)
        self.config, self.rng = config, rng
        self.cfg = config.vlp16
        self.range_model: RangeModel = config.range
        self.t0_s, self.epoch_s = float(t0_s), float(epoch_s)
        self.sequences_per_packet = 24 if self.cfg.return_mode == "strongest" else 12
        self.packet_period_s = self.sequences_per_packet * FIRING_SEQUENCE_S
        self.deg_per_s = 6.0 * self.cfg.rpm
        mount = config.mount.transform()
        self._mount_r = mount.rotation()
        self._mount_t = np.array([mount.x_m, mount.y_m, mount.z_m])
        # Beam origins in base_link: the mount point plus each laser's vertical offset along the sensor's z.
        self._origin_base = self._mount_t + VERTICAL_OFFSET_M[:, None] * self._mount_r[:, 2]
        self._cos_el = np.cos(np.radians(ELEVATION_DEG))
        self._sin_el = np.sin(np.radians(ELEVATION_DEG))
        self._reach_m = self.range_model.max_range_m + 6.0 * self.range_model.noise_std_m
        self._level = config.mount.roll_deg == 0.0 and config.mount.pitch_deg == 0.0
        self._level_constants()
        self._laser_step_rad = np.radians(self.deg_per_s * LASER_FIRING_S * np.arange(LASERS))
        self.next_packet = 0

    @classmethod
    def from_world(cls, world, config: SimSensorConfig, rng: np.random.Generator, **kwargs) -> "SimVlp16":
        """The sensor on ``world``'s robot (walls of the world's height)."""
        return cls(world.caster, world.wall_height_m, config, rng, **kwargs)

    def warm_up(self) -> None:
        """Compile the casting kernels now (a fraction of a second, or a cache load) without touching the
        stream or the random generator."""
        self._cast(np.zeros((1, 1, 3)), np.zeros((1, 1, LASERS)))

    @property
    def packets_per_s(self) -> float:
        return 1.0 / self.packet_period_s

    def packets_until(self, t_end_s: float, pose_at: PoseSource) -> PacketBatch:
        """Every packet not yet emitted whose send time is at or before ``t_end_s``."""
        sent_by_then = math.floor((t_end_s - self.t0_s) / self.packet_period_s + 1e-9)
        return self.generate(max(0, sent_by_then - self.next_packet), pose_at)

    def generate(self, n_packets: int, pose_at: PoseSource) -> PacketBatch:
        """The next ``n_packets`` packets of the stream."""
        n = int(n_packets)
        index = self.next_packet + np.arange(n)
        self.next_packet += n
        t_first = self.t0_s + index * self.packet_period_s
        s = self.sequences_per_packet
        t_seq = t_first[:, None] + FIRING_SEQUENCE_S * np.arange(s)[None, :]                  # (n, s)
        pose = np.asarray(pose_source(pose_at)(t_seq.ravel()), dtype=np.float64).reshape(n, s, 3)
        # Each laser's azimuth at its own firing (not wrapped: only its sine and cosine are used).
        azimuth_rad = np.radians(self._azimuth_deg(t_seq))[:, :, None] + self._laser_step_rad     # (n, s, 16)
        true_m, surface = self._cast(pose, azimuth_rad)
        strongest = self.range_model.measure(true_m, self.rng)
        dist, refl = self._encode(strongest.ranges_m, strongest.status, surface)
        if self.cfg.return_mode == "strongest":
            dist_slots, refl_slots = dist.reshape(n, BLOCKS, 32), refl.reshape(n, BLOCKS, 32)
            surf_slots, true_slots = surface.reshape(n, BLOCKS, 32), true_m.reshape(n, BLOCKS, 32)
            t_block = t_seq[:, 0::2]
        else:
            dist_slots, refl_slots = self._dual_blocks(pose, azimuth_rad, strongest, dist, refl)
            surf_slots = np.repeat(surface.reshape(n, 6, 32), 2, axis=1)
            true_slots = np.repeat(true_m.reshape(n, 6, 32), 2, axis=1)
            t_block = np.repeat(t_seq[:, 0::2], 2, axis=1)
        packets = np.zeros(n, dtype=_PACKET)
        packets["blocks"]["flag"] = BLOCK_FLAG
        packets["blocks"]["azimuth"] = np.rint(self._azimuth_deg(t_block) * 100.0).astype(np.int64) % 36000
        packets["blocks"]["returns"]["distance"] = dist_slots
        packets["blocks"]["returns"]["reflectivity"] = refl_slots
        packets["toh_us"] = np.floor((self.epoch_s + t_first) * 1e6).astype(np.int64) % HOUR_US
        packets["mode"] = MODE_BYTE[self.cfg.return_mode]
        packets["product"] = PRODUCT_VLP16
        data = packets.view(np.uint8).reshape(n, PACKET_BYTES)
        return PacketBatch(send_s=t_first + self.packet_period_s, first_firing_s=t_first, data=data,
                           surface=surf_slots, true_range_m=true_slots)

    def _azimuth_deg(self, t_s: np.ndarray) -> np.ndarray:
        return (self.cfg.start_azimuth_deg + self.deg_per_s * (t_s - self.t0_s)) % 360.0

    def _cast(self, pose: np.ndarray, azimuth_rad: np.ndarray, extra_heading_rad: float = 0.0):
        """True range along every beam (inf: none) and the surface it meets. ``pose`` (n, s, 3) per firing,
        ``azimuth_rad`` (n, s, 16) per beam."""
        if self._level:
            return self._cast_level(pose, azimuth_rad, extra_heading_rad)
        ca, sa = np.cos(azimuth_rad), np.sin(azimuth_rad)
        # Beam direction in the sensor frame (ROS: x forward, y left; azimuth clockwise), then in base_link.
        d_sensor = np.stack([self._cos_el * ca, -self._cos_el * sa, np.broadcast_to(self._sin_el, ca.shape)], -1)
        d_base = d_sensor @ self._mount_r.T
        yaw = pose[..., 2:3]
        cy, sy = np.cos(yaw), np.sin(yaw)
        ox = pose[..., 0:1] + cy * self._origin_base[:, 0] - sy * self._origin_base[:, 1]
        oy = pose[..., 1:2] + sy * self._origin_base[:, 0] + cy * self._origin_base[:, 1]
        oz = np.broadcast_to(self._origin_base[:, 2], ox.shape)
        heading = np.arctan2(d_base[..., 1], d_base[..., 0]) + yaw + extra_heading_rad
        horiz = np.hypot(d_base[..., 0], d_base[..., 1])
        slope = d_base[..., 2] / horiz
        return _beam_ranges(self.caster, ox, oy, oz, heading, horiz, slope, self.wall_height_m, self._reach_m)

    def _level_constants(self) -> None:
        """Per-laser horizontal reaches of a level mount (no roll or pitch): the beams' slopes are fixed."""
        oz = self._origin_base[:, 2]
        tan_el = self._sin_el / self._cos_el
        self._reach_h = self._reach_m * self._cos_el
        with np.errstate(divide="ignore"):
            self._floor_h = np.where(tan_el < 0, oz / -tan_el, np.inf)
            top_h = np.where(tan_el > 0, (self.wall_height_m - oz) / tan_el, np.inf)
        self._limit_h = np.minimum(self._reach_h, np.minimum(self._floor_h, top_h))

    def _cast_level(self, pose: np.ndarray, azimuth_rad: np.ndarray, extra_heading_rad: float):
        mount = self.config.mount
        yaw = pose[..., 2]
        cy, sy = np.cos(yaw), np.sin(yaw)
        ox = pose[..., 0] + cy * mount.x_m - sy * mount.y_m
        oy = pose[..., 1] + sy * mount.x_m + cy * mount.y_m
        heading = (yaw + math.radians(mount.yaw_deg) + extra_heading_rad)[..., None] - azimuth_rad
        shape = azimuth_rad.shape
        out_range = np.empty(shape, dtype=np.float64)
        out_surface = np.empty(shape, dtype=np.uint8)
        g = self.caster.frame
        _level_kernel(self.caster.blocked, self.caster.clearance, float(g.resolution_m), float(g.origin_x_m), float(g.origin_y_m),
                      np.ascontiguousarray(ox.ravel()), np.ascontiguousarray(oy.ravel()),
                      np.ascontiguousarray(heading.reshape(-1, LASERS)), self._limit_h, self._reach_h,
                      self._floor_h, self._cos_el, out_range.reshape(-1, LASERS), out_surface.reshape(-1, LASERS))
        return out_range, out_surface

    def _encode(self, ranges_m: np.ndarray, status: np.ndarray, surface: np.ndarray):
        hit = status == HIT
        dist = np.rint(np.where(hit, ranges_m, 0.0) * (1.0 / DISTANCE_UNIT_M)).astype(np.uint16)
        refl = np.where(surface == SURFACE_WALL, self.cfg.wall_reflectivity, self.cfg.floor_reflectivity)
        refl = np.where(dist > 0, refl, 0).astype(np.uint8)
        return dist, refl

    def _dual_blocks(self, pose, azimuth_rad, strongest, dist, refl):
        """Blocks 2k (last) and 2k+1 (strongest) of each pair from firing sequences 2k, 2k+1. A second ray at the
        beam's edge gives a second, farther return where the beam straddles a depth edge; otherwise both blocks
        carry the same return, as the manual says for a single return."""
        n = pose.shape[0]
        edge_m, edge_surface = self._cast(pose, azimuth_rad, -self.cfg.beam_divergence_rad)
        edge = self.range_model.measure(edge_m, self.rng)
        edge_dist, edge_refl = self._encode(edge.ranges_m, edge.status, edge_surface)
        sep_units = self.cfg.dual_min_separation_m / DISTANCE_UNIT_M
        both = (dist > 0) & (edge_dist > 0)
        two = both & (np.abs(edge_dist.astype(np.int64) - dist) >= sep_units)
        only_edge = (dist == 0) & (edge_dist > 0)
        farther = two & (edge_dist > dist)
        nearer = two & (edge_dist < dist)
        last_d = np.where(farther | only_edge, edge_dist, dist)
        last_r = np.where(farther | only_edge, edge_refl, refl)
        strong_d = np.where(nearer | only_edge, edge_dist, dist)
        strong_r = np.where(nearer | only_edge, edge_refl, refl)
        out_d = np.stack([last_d.reshape(n, 6, 32), strong_d.reshape(n, 6, 32)], axis=2).reshape(n, BLOCKS, 32)
        out_r = np.stack([last_r.reshape(n, 6, 32), strong_r.reshape(n, 6, 32)], axis=2).reshape(n, BLOCKS, 32)
        return out_d, out_r


def _beam_ranges(caster: Raycaster, ox, oy, oz, heading, horiz, slope, wall_height_m: float, reach_m: float):
    """3-D ranges from 2-D casts. A beam leaves (ox, oy, oz) along ``heading`` with ``slope`` = dz per metre of
    horizontal travel. Its 2-D cast stops where the beam would reach the floor, rise above the walls or run out of
    range; a wall met before then is hit (at a height within [0, wall height]); otherwise a falling beam meets the
    floor, if within range. Returns (range along the beam, surface code)."""
    reach_h = reach_m * horiz
    with np.errstate(divide="ignore"):
        floor_h = np.where(slope < 0, oz / -slope, np.inf)
        top_h = np.where(slope > 0, (wall_height_m - oz) / slope, np.inf)
    wall_h = caster.distances(ox, oy, heading, np.minimum(reach_h, np.minimum(floor_h, top_h)))
    on_wall = np.isfinite(wall_h)
    on_floor = ~on_wall & (floor_h <= reach_h)
    horiz_m = np.where(on_wall, wall_h, np.where(on_floor, floor_h, np.inf))
    surface = np.where(on_wall, SURFACE_WALL, np.where(on_floor, SURFACE_FLOOR, SURFACE_NONE)).astype(np.uint8)
    return horiz_m / horiz, surface


@numba.njit(cache=True, nogil=True, inline="always")
def _agree(t, cx, cy, ax, th, lo, hi):  # pragma: no cover - compiled
    """Whether beams lo and hi met the same thing: both nothing, both start inside a wall, or the same face."""
    if t[lo] == math.inf and t[hi] == math.inf:
        return True
    if t[lo] == 0.0 and t[hi] == 0.0:
        return True
    if not (0.0 < t[lo] < math.inf and 0.0 < t[hi] < math.inf):
        return False
    if cx[lo] != cx[hi] or cy[lo] != cy[hi] or ax[lo] != ax[hi]:
        return False
    if ax[lo] == 0:
        return (math.cos(th[lo]) > 0) == (math.cos(th[hi]) > 0)
    return (math.sin(th[lo]) > 0) == (math.sin(th[hi]) > 0)


@numba.njit(cache=True, nogil=True)
def _level_kernel(blocked, clearance, res, gox, goy, ox, oy, heading, limit_h, reach_h, floor_h, cos_el,
                  out_range, out_surface):  # pragma: no cover - compiled
    """All beams of a level-mounted sensor. The 16 beams of a firing sequence share one 2-D origin and differ in
    heading only by the 2.304 us firing steps (0.13° per sequence at 600 rpm). Two beams cast from one origin
    bound a thin wedge; while it is narrower than a third of a cell (checked), no wall can hide inside it, so
    when both beams miss, every beam between them misses, and when both enter the same cell through the same face,
    every beam between meets that face (computed exactly from its line). Where they disagree the range is split
    in two (bisection), so a wall corner costs a few casts, not 16. ``limit_h``: each laser's horizontal reach
    before it runs out of range, meets the floor or rises above the walls."""
    n_seq, n_las = heading.shape
    lim_max = 0.0
    for j in range(n_las):
        lim_max = max(lim_max, limit_h[j])
    t = np.empty(n_las)
    cx = np.empty(n_las, np.int64)
    cy = np.empty(n_las, np.int64)
    ax = np.empty(n_las, np.int64)
    stack = np.empty((2 * n_las, 2), np.int64)
    for m in range(n_seq):
        px, py = (ox[m] - gox) / res, (oy[m] - goy) / res
        th = heading[m]
        spread = abs((th[n_las - 1] - th[0] + math.pi) % (2.0 * math.pi) - math.pi)
        wedge = (lim_max / res + 1.0) * spread
        if wedge >= 0.35:                      # a long reach or a slow spin: cast every beam on its own
            for j in range(n_las):
                t[j], cx[j], cy[j], ax[j] = traverse(blocked, clearance, px, py, th[j], limit_h[j] / res)
        else:
            reach_t = lim_max / res + wedge
            for j in (0, n_las - 1):
                t[j], cx[j], cy[j], ax[j] = traverse(blocked, clearance, px, py, th[j], reach_t)
            top = 0
            stack[0, 0], stack[0, 1] = 0, n_las - 1
            top = 1
            while top > 0:
                top -= 1
                lo, hi = stack[top, 0], stack[top, 1]
                if hi - lo <= 1:
                    continue
                if _agree(t, cx, cy, ax, th, lo, hi):
                    for j in range(lo + 1, hi):
                        if 0.0 < t[lo] < math.inf and ax[lo] == 0:
                            c = math.cos(th[j])
                            t[j] = ((cx[lo] if c > 0 else cx[lo] + 1) - px) / c
                        elif 0.0 < t[lo] < math.inf:
                            sn = math.sin(th[j])
                            t[j] = ((cy[lo] if sn > 0 else cy[lo] + 1) - py) / sn
                        else:
                            t[j] = t[lo]
                    continue
                mid = (lo + hi) // 2
                t[mid], cx[mid], cy[mid], ax[mid] = traverse(blocked, clearance, px, py, th[mid], reach_t)
                stack[top, 0], stack[top, 1] = lo, mid
                stack[top + 1, 0], stack[top + 1, 1] = mid, hi
                top += 2
        for j in range(n_las):
            wall = t[j] * res
            if wall <= limit_h[j]:
                out_range[m, j] = wall / cos_el[j]
                out_surface[m, j] = 1
            elif floor_h[j] <= reach_h[j]:
                out_range[m, j] = floor_h[j] / cos_el[j]
                out_surface[m, j] = 2
            else:
                out_range[m, j] = math.inf
                out_surface[m, j] = 0
