"""The simulated VLP-16: real packets that the peer decoder (velodyne_decoder) and ours turn into points on the
map's walls and floor, with the real layout, timing, rate, noise and range window."""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from drivers.sim.raycast import RangeModel
from drivers.sim.sim_config import MountConfig, SimSensorConfig, Vlp16SimConfig
from drivers.sim.vlp16 import (ELEVATION_DEG, SURFACE_FLOOR, SURFACE_NONE, SURFACE_WALL, VERTICAL_OFFSET_M,
                               SimVlp16)
from drivers.sim.world import World
from drivers.vlp16.decode import Vlp16Decoder
from runtime.config import ConfigError, from_dict
from tests.test_sim_world import room_map

import velodyne_decoder as vd  # noqa: E402  (a [dev] dependency: the peer decoder)

LASER_OF_RING = np.argsort(ELEVATION_DEG)             # ring 0 is the lowest beam
ROOM = dict(width_m=8.0, height_m=6.0)                 # free interior [0.1, 7.9] x [0.1, 5.9]
INNER = (0.1, 7.9, 0.1, 5.9)
POSE = (3.0, 2.5, 0.4)


def sensor(world: World, seed: int = 0, **cfg) -> SimVlp16:
    return SimVlp16(world.caster, world.wall_height_m, SimSensorConfig(**cfg), np.random.default_rng(seed))


def peer_decode(payloads, stamps, **config):
    """All points of a packet stream through velodyne_decoder, with absolute firing times (device clock)."""
    dec = vd.StreamDecoder(vd.Config(model=vd.Model.VLP16, **config))
    clouds = []
    for stamp, data in zip(stamps, payloads):
        out = dec.decode(float(stamp), data, as_pcl_structs=True)
        if out is not None:
            clouds.append((out[0], out[1]))
    last = dec.finish(as_pcl_structs=True)
    if last is not None:
        clouds.append(last)
    pts = np.concatenate([c for _, c in clouds])
    t = np.concatenate([c["time"].astype(np.float64) + s.device for s, c in clouds])
    return pts, t


def raw_fields(data: np.ndarray):
    """Independent little-endian parse of (N, 1206) payloads: flags, azimuths, distances, ToH, mode, product."""
    blocks = data[:, :1200].reshape(-1, 12, 100)
    flag = blocks[:, :, 0].astype(np.int64) | blocks[:, :, 1].astype(np.int64) << 8
    azimuth = blocks[:, :, 2].astype(np.int64) | blocks[:, :, 3].astype(np.int64) << 8
    slots = blocks[:, :, 4:].reshape(-1, 12, 32, 3)
    dist = slots[..., 0].astype(np.int64) | slots[..., 1].astype(np.int64) << 8
    toh = data[:, 1200:1204].astype(np.int64) @ (1 << np.arange(0, 32, 8))
    return flag, azimuth, dist, slots[..., 2], toh, data[:, 1204], data[:, 1205]


def sensor_to_map(x, y, z, ring, pose_xyyaw, mount_z=0.4):
    """Decoded points (sensor frame) -> beam origin and unit direction in the map frame, and the decoded range."""
    voff = VERTICAL_OFFSET_M[LASER_OF_RING[ring]]
    v = np.stack([x, y, z - voff], -1).astype(np.float64)
    r = np.linalg.norm(v, axis=1)
    u = v / r[:, None]
    px, py, yaw = (np.broadcast_to(np.asarray(p, dtype=np.float64), r.shape) for p in np.moveaxis(
        np.asarray(pose_xyyaw, dtype=np.float64), -1, 0))
    c, s = np.cos(yaw), np.sin(yaw)
    um = np.stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1], u[:, 2]], -1)
    origin = np.stack([px, py, mount_z + voff], -1)
    return origin, um, r


def true_range_in_room(origin, u, inner=INNER):
    """Analytic range from each origin along each direction to the room's wall planes or the floor."""
    x0, x1, y0, y1 = inner
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(u[:, 0] > 0, (x1 - origin[:, 0]) / u[:, 0], (x0 - origin[:, 0]) / u[:, 0])
        ty = np.where(u[:, 1] > 0, (y1 - origin[:, 1]) / u[:, 1], (y0 - origin[:, 1]) / u[:, 1])
        tz = np.where(u[:, 2] < 0, -origin[:, 2] / u[:, 2], np.inf)
    return np.minimum(np.minimum(tx, ty), tz), tz <= np.minimum(tx, ty)


@pytest.fixture(scope="module")
def room():
    return World(room_map(**ROOM, start=POSE))


@pytest.fixture(scope="module")
def two_revolutions(room):
    sim = sensor(room)
    batch = sim.generate(151, POSE)
    pts, t = peer_decode(batch.payloads(), batch.send_s)
    return sim, batch, pts, t


def test_packets_have_the_real_layout(two_revolutions):
    _, batch, _, _ = two_revolutions
    assert batch.data.shape == (151, 1206) and all(len(p) == 1206 for p in batch.payloads())
    flag, azimuth, dist, refl, toh, mode, product = raw_fields(batch.data)
    assert (flag == 0xEEFF).all() and (mode == 0x37).all() and (product == 0x22).all()
    assert (azimuth < 36000).all()
    assert ((dist == 0) == (refl == 0)).all()


def test_azimuth_sequence_follows_600_rpm(two_revolutions):
    _, batch, _, _ = two_revolutions
    _, azimuth, *_ = raw_fields(batch.data)
    steps = np.diff(azimuth.ravel()) % 36000
    # One block is 110.592 us: 0.398 degrees at 3600 deg/s, so 39 or 40 hundredths of a degree.
    assert set(np.unique(steps)) <= {39, 40}
    assert steps.mean() == pytest.approx(110.592e-6 * 3600 * 100, abs=0.02)
    # A packet (24 firings) advances 4.78 degrees; a turn is 75.4 packets.
    per_packet = np.diff(azimuth[:, 0]) % 36000
    assert per_packet.mean() == pytest.approx(477.76, abs=0.5)


def test_timestamps_and_packet_rate(room):
    sim = sensor(room)
    sim.warm_up()                               # compiles; emits nothing
    batch = sim.packets_until(1.0, POSE)
    assert len(batch) == 753                    # 1 s / 1327.104 us = 753.5 packets
    assert sensor(room, **return_mode_dual()).packets_until(1.0, POSE).data.shape[0] == 1507
    _, _, _, _, toh, _, _ = raw_fields(batch.data)
    assert set(np.unique(np.diff(toh))) <= {1327, 1328}
    np.testing.assert_array_equal(toh, np.floor(batch.first_firing_s * 1e6).astype(np.int64))
    assert (batch.send_s <= 1.0).all() and np.all(np.diff(batch.send_s) > 0)
    # The next call continues the stream where this one stopped.
    more = sim.packets_until(1.01, POSE)
    assert more.first_firing_s[0] == pytest.approx(batch.first_firing_s[-1] + 1327.104e-6)


def test_timestamp_is_microseconds_past_the_hour():
    world = World(room_map(**ROOM, start=POSE))
    sim = SimVlp16(world.caster, 2.0, SimSensorConfig(), np.random.default_rng(0), epoch_s=7200.0 + 3599.999)
    toh = raw_fields(sim.generate(3, POSE).data)[4]
    assert toh[0] == 3_599_999_000 and toh[1] == 327 and toh[2] == 1654      # wrapped at the top of the hour


def return_mode_dual():
    return {"vlp16": Vlp16SimConfig(return_mode="dual")}


def test_point_count_matches_beams_with_a_return(two_revolutions):
    _, batch, pts, _ = two_revolutions
    dist = raw_fields(batch.data)[2]
    assert len(pts) == int((dist > 0).sum())
    # Every beam whose true range lies in the window returned (no dropouts configured), and no other.
    inside = (batch.surface != SURFACE_NONE) & (batch.true_range_m > 0.34) & (batch.true_range_m < 3.96)
    outside = (batch.surface == SURFACE_NONE) | (batch.true_range_m < 0.26) | (batch.true_range_m > 4.04)
    assert (dist[inside] > 0).all() and (dist[outside] == 0).all()
    assert int((dist > 0).sum()) > 0.5 * dist.size


def test_points_lie_on_walls_and_floor_with_the_configured_noise(two_revolutions):
    _, _, pts, _ = two_revolutions
    origin, u, r = sensor_to_map(pts["x"], pts["y"], pts["z"], pts["ring"], POSE)
    truth, on_floor = true_range_in_room(origin, u)
    err = r - truth
    expected_sd = math.hypot(0.015, 0.002 / math.sqrt(12))     # range noise plus the 2 mm distance LSB
    assert abs(err.mean()) < 0.001
    assert err.std() == pytest.approx(expected_sd, rel=0.05)
    assert np.mean(np.abs(err) < expected_sd) == pytest.approx(0.6827, abs=0.02)
    assert np.abs(err).max() < 6 * expected_sd
    z_map = origin[:, 2] + r * u[:, 2]
    assert on_floor.sum() > 1000 and np.abs(z_map[on_floor]).max() < 0.1
    assert (z_map <= 2.0).all()


def test_floor_returns_of_the_downward_lasers_are_at_the_right_distance(room):
    sim = sensor(room, range=RangeModel(noise_std_m=0.0))
    batch = sim.generate(76, POSE)
    pts, _ = peer_decode(batch.payloads(), batch.send_s)
    laser = LASER_OF_RING[pts["ring"]]
    horiz = np.hypot(pts["x"], pts["y"])
    for las in (0, 2, 4, 6):                                   # -15, -13, -11, -9 degrees
        el = math.radians(ELEVATION_DEG[las])
        expected = (0.4 + VERTICAL_OFFSET_M[las]) / math.tan(-el)
        floor = (laser == las) & (pts["intensity"] == 20)          # the floor's reflectivity byte
        assert floor.sum() > 500
        np.testing.assert_allclose(horiz[floor], expected, atol=0.003)
        np.testing.assert_allclose(pts["z"][floor], -0.4, atol=0.002)
        # Where the wall is nearer than the floor distance, this laser hits the wall's foot instead.
        wall = (laser == las) & (pts["intensity"] == 60)
        assert (horiz[wall] < expected).all()


def test_nothing_above_the_walls(tmp_path):
    """A 20 m room, 100 m range: beams steeper than atan(1.6 / 9.9) pass over every wall and never come back."""
    world = World(room_map(20.0, 20.0, 0.1, start=(10.0, 10.0, 0.0)))
    sim = sensor(world, range=RangeModel(max_range_m=100.0, noise_std_m=0.0))
    batch = sim.generate(76, world.start)
    pts, _ = peer_decode(batch.payloads(), batch.send_s)
    laser = LASER_OF_RING[pts["ring"]]
    z_map = pts["z"] + 0.4
    assert (z_map <= 2.0 + 1e-4).all()
    assert not np.isin(laser, [11, 13, 15]).any()             # +11, +13, +15 degrees: over the walls
    assert np.isin(laser, [1, 3, 5, 7]).sum() > 4 * 1700      # +1..+7 degrees hit the walls all round
    hits = (laser == 9)                                       # +9 degrees: only where the wall is nearest
    assert 0 < hits.sum() < 1800 and z_map[hits].min() > 1.9


def test_moving_robot_uses_the_pose_at_each_firing(room):
    """Drive and turn during the sweep: points placed by the pose at their own time land on the walls; placing
    them all by one pose does not."""
    def pose_at(t):
        t = np.asarray(t)
        return np.stack([3.0 + 1.0 * t, 2.5 + 0.0 * t, 0.4 + 1.5 * t], -1)
    sim = sensor(room, range=RangeModel(noise_std_m=0.005))
    batch = sim.generate(150, pose_at)
    pts, t = peer_decode(batch.payloads(), batch.send_s)
    assert t.min() > -1e-6 and t.max() < 0.2
    for poses, good in ((pose_at(t), True), (pose_at(np.zeros_like(t)), False)):
        origin, u, r = sensor_to_map(pts["x"], pts["y"], pts["z"], pts["ring"], poses)
        err = r - true_range_in_room(origin, u)[0]
        if good:
            assert err.std() < 0.006 and np.abs(err).max() < 0.04
        else:
            assert err.std() > 0.05


def test_point_times_follow_the_firing_schedule(two_revolutions):
    _, batch, pts, t = two_revolutions
    dist = raw_fields(batch.data)[2]
    b, j = np.meshgrid(np.arange(12), np.arange(32), indexing="ij")
    offset = 55.296e-6 * (2 * b + j // 16) + 2.304e-6 * (j % 16)
    expected = (batch.first_firing_s[:, None, None] + offset)[dist > 0]
    # velodyne_decoder keeps firing order; its clock is the integer-us timestamp (float32 offsets).
    np.testing.assert_allclose(t, expected, atol=2e-6)


def test_range_window_and_dropouts(room):
    sim = sensor(room, seed=4, range=RangeModel(min_range_m=1.0, max_range_m=2.0, noise_std_m=0.0,
                                                  dropout_prob=0.2))
    batch = sim.generate(151, POSE)
    dist = raw_fields(batch.data)[2]
    inside = (batch.surface != SURFACE_NONE) & (batch.true_range_m >= 1.0) & (batch.true_range_m <= 2.0)
    assert (dist[~inside] == 0).all()
    assert np.mean(dist[inside] == 0) == pytest.approx(0.2, abs=0.02)
    pts, _ = peer_decode(batch.payloads(), batch.send_s)
    r = np.linalg.norm(np.stack([pts["x"], pts["y"], pts["z"] - VERTICAL_OFFSET_M[LASER_OF_RING[pts["ring"]]]]),
                       axis=0)
    assert r.min() >= 0.999 and r.max() <= 2.001
    again = sensor(room, seed=4, range=sim.range_model).generate(151, POSE)
    np.testing.assert_array_equal(again.data, batch.data)          # seeded
    other = sensor(room, seed=5, range=sim.range_model).generate(151, POSE)
    assert (other.data != batch.data).any()


def test_dual_mode_pairs_last_and_strongest_blocks():
    """A pillar in the room gives depth edges: there the beam's far edge meets the wall behind, and the packet
    carries two returns (last = farther); elsewhere the pair is identical and decodes as one 'both' point."""
    world = World(room_map(**ROOM, start=POSE, pillars=[(4.0, 3.0, 4.3, 3.3)]))
    sim = sensor(world, **return_mode_dual())
    batch = sim.generate(302, POSE)
    flag, azimuth, dist, refl, toh, mode, product = raw_fields(batch.data)
    assert (mode == 0x39).all() and (product == 0x22).all()
    np.testing.assert_array_equal(azimuth[:, 0::2], azimuth[:, 1::2])
    assert set(np.unique(np.diff(toh))) <= {663, 664}
    last, strongest = dist[:, 0::2], dist[:, 1::2]
    differ = (last != strongest) & (last > 0) & (strongest > 0)
    assert 10 < differ.sum() < 0.01 * last.size
    assert (last[differ] > strongest[differ]).all()
    pts, _ = peer_decode(batch.payloads(), batch.send_s)
    kinds = np.bincount(pts["return_type"], minlength=4)
    equal = (last == strongest) & (last > 0)
    assert kinds[3] == equal.sum() and kinds[2] >= differ.sum() and kinds[1] >= differ.sum()
    # Strongest mode (same seed) reports the beam centre's return: the strongest block, or, where the centre's
    # return is also the last one (the edge met something nearer), the last block (the manual's layout). Where the
    # centre saw nothing but the beam's edge did, the pair carries the edge's single return.
    single = raw_fields(sensor(world).generate(151, POSE).data)[2].reshape(-1)
    strongest, last = strongest.reshape(-1), last.reshape(-1)
    seen = single > 0
    assert ((single == strongest) | (single == last))[seen].all()
    assert (single[seen] != strongest[seen]).any() and (single[seen] != last[seen]).any()
    assert (strongest[~seen] == last[~seen]).all()


def test_tilted_mount_sees_the_same_walls(room):
    """A pitched sensor takes the general (per-beam, 3-D) path; its points must still land on the room."""
    mount = MountConfig(z_m=0.4, pitch_deg=5.0, yaw_deg=math.degrees(0.3))
    sim = sensor(room, mount=mount, range=RangeModel(noise_std_m=0.0))
    batch = sim.generate(76, POSE)
    pts, _ = peer_decode(batch.payloads(), batch.send_s)
    voff = VERTICAL_OFFSET_M[LASER_OF_RING[pts["ring"]]]
    xyz_sensor = np.stack([pts["x"], pts["y"], pts["z"]], -1).astype(np.float64)
    rot = mount.transform().rotation()
    base = xyz_sensor @ rot.T + [0.0, 0.0, 0.4]
    c, s = math.cos(POSE[2]), math.sin(POSE[2])
    xm, ym = POSE[0] + c * base[:, 0] - s * base[:, 1], POSE[1] + s * base[:, 0] + c * base[:, 1]
    on_wall = (np.minimum.reduce([xm - 0.1, 7.9 - xm, ym - 0.1, 5.9 - ym]) < 0.003)
    on_floor = np.abs(base[:, 2]) < 0.003
    assert (on_wall | on_floor).mean() > 0.999
    assert len(voff) > 10000


def test_mount_height_and_config_validation():
    with pytest.raises(ConfigError, match="mount.*wall_height_m"):
        from_dict(SimSensorConfig, {"mount": {"z_m": 2.5}})
    with pytest.raises(ConfigError, match="rpm"):
        from_dict(SimSensorConfig, {"vlp16": {"rpm": 50.0}})
    cfg = from_dict(SimSensorConfig, {"range": {"max_range_m": 100}, "vlp16": {"return_mode": "dual"}})
    assert cfg.range.max_range_m == 100.0 and cfg.vlp16.return_mode == "dual"
    assert replace(cfg, sensor="scan2d").sensor == "scan2d"


def test_our_decoder_puts_the_points_on_the_walls_too(two_revolutions):
    _, batch, peer, _ = two_revolutions
    cloud = Vlp16Decoder(min_range_m=0.1).decode(batch.payloads()).cloud
    dist = raw_fields(batch.data)[2]
    assert len(cloud) == int((dist > 0).sum()) == len(peer)
    np.testing.assert_array_equal(cloud.ring, peer["ring"])
    origin, u, r = sensor_to_map(cloud.x_m, cloud.y_m, cloud.z_m, cloud.ring, POSE)
    err = r - true_range_in_room(origin, u)[0]
    assert abs(err.mean()) < 0.001
    assert err.std() == pytest.approx(math.hypot(0.015, 0.002 / math.sqrt(12)), rel=0.05)
    b, j = np.meshgrid(np.arange(12), np.arange(32), indexing="ij")
    offset = 55.296e-6 * (2 * b + j // 16) + 2.304e-6 * (j % 16)
    np.testing.assert_allclose(cloud.toh_s, (batch.first_firing_s[:, None, None] + offset)[dist > 0], atol=2e-6)


def test_our_decoder_reads_the_dual_layout():
    world = World(room_map(**ROOM, start=POSE, pillars=[(4.0, 3.0, 4.3, 3.3)]))
    batch = sensor(world, **return_mode_dual()).generate(151, POSE)
    cloud = Vlp16Decoder(min_range_m=0.1).decode(batch.payloads()).cloud
    peer, _ = peer_decode(batch.payloads(), batch.send_s)
    assert len(cloud) == len(peer)
    np.testing.assert_array_equal(np.bincount(cloud.return_kind, minlength=4),
                                  np.bincount(peer["return_type"], minlength=4))


@pytest.mark.parametrize("max_range_m", [4.0, 100.0])
def test_shared_wedge_casting_equals_casting_every_beam(max_range_m):
    """The level-mount kernel casts two beams per firing and fills the 14 between them; on a cluttered real map it
    must give what casting every beam gives (the general path, taken for any tilt, however small)."""
    world = World.from_yaml(Path(__file__).resolve().parents[1] / "drivers/sim/maps/dm_train_img_1605_c10.yaml")
    rm = RangeModel(max_range_m=max_range_m, noise_std_m=0.0)
    fast = sensor(world, range=rm).generate(151, world.start)
    exact = sensor(world, range=rm, mount=MountConfig(pitch_deg=1e-10)).generate(151, world.start)
    np.testing.assert_array_equal(fast.surface, exact.surface)
    np.testing.assert_array_equal(fast.data, exact.data)
    assert (fast.surface == SURFACE_WALL).mean() > 0.5
