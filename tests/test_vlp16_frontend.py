"""The front end stage (decode -> LidarClock -> mount + self filter -> revolutions) and its configuration."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.vlp16 import packets as pk
from drivers.vlp16.config import MountConfig, SelfFilterConfig, Vlp16Config
from drivers.vlp16.encode import encode_data_packet, encode_position_packet, steady_azimuths
from drivers.vlp16.filters import MountFilter
from drivers.vlp16.pipeline import Vlp16FrontEnd
from drivers.vlp16.replay import load_capture
from drivers.vlp16.sources import Packet
from runtime.config import ConfigError, from_dict
from runtime.messages import BASE_LINK, PointCloud
from tests.conftest import FIXTURES


@pytest.mark.parametrize("table,message", [
    ({"mount": {"z_m": "high"}}, "lidar.mount.z_m: expected float, got str"),
    ({"self_filter": {"bogus": 1}}, "lidar.self_filter.bogus: unknown key"),
    ({"model": "hdl32"}, "lidar.model: expected one of 'vlp16', got 'hdl32'"),
    ({"clock": {"drift_ppm": "x"}}, "lidar.clock.drift_ppm: expected float, got str"),
    ({"self_filter": {"x_min_m": 1.0, "x_max_m": 0.0}}, "lidar.self_filter: x_min_m must be < x_max_m"),
])
def test_config_errors_name_the_key(table, message):
    with pytest.raises(ConfigError) as err:
        from_dict(Vlp16Config, table, "lidar")
    assert str(err.value).startswith(message)


def test_config_defaults_round_trip():
    cfg = from_dict(Vlp16Config, {"bind_address": "0.0.0.0", "revolution": {"cut_angle_deg": 180},
                                  "mount": {"yaw_deg": 90}}, "lidar")
    assert cfg.bind_address == "0.0.0.0" and cfg.revolution.cut_angle_deg == 180.0
    assert cfg.mount.transform().yaw_rad == pytest.approx(math.pi / 2) and cfg.data_port == 2368


def cloud_of(xyz) -> PointCloud:
    xyz = np.asarray(xyz, dtype=np.float32)
    n = len(xyz)
    u1 = np.arange(n, dtype=np.uint8)
    return PointCloud(1.0, xyz[:, 0], xyz[:, 1], xyz[:, 2], u1, u1, u1, np.arange(n, dtype=float), u1)


def test_mount_then_self_filter():
    f = MountFilter(MountConfig(x_m=0.1, z_m=0.4, yaw_deg=90), SelfFilterConfig())
    out, keep = f.apply(cloud_of([[1, 0, 0], [0.1, 0.0, -0.3], [0, -2, 0.5]]))
    assert keep.tolist() == [True, False, True] and out.frame == BASE_LINK
    assert np.allclose(np.c_[out.x_m, out.y_m, out.z_m], [[0.1, 1, 0.4], [2.1, 0, 0.9]], atol=1e-6)
    assert out.intensity.tolist() == [0, 2] and f.stats["points_self_filtered"] == 1
    off = MountFilter(MountConfig(), SelfFilterConfig(enabled=False))
    assert off.apply(cloud_of([[0.1, 0.0, -0.3]]))[1].all()


def test_front_end_on_a_real_capture():
    cfg = Vlp16Config(mount=MountConfig(z_m=0.4))
    front = Vlp16FrontEnd(cfg)
    packets = load_capture(FIXTURES / "vlp16" / "opendlv_vlp16_sampleshort_strongest.pcap")
    revs = []
    for a in range(0, len(packets), 90):
        revs += front.step(packets[a:a + 90])
    revs += front.finish()
    assert len(revs) == 5 and revs[0].partial_start and revs[-1].partial_end
    assert all(not (r.partial_start or r.partial_end) for r in revs[1:-1])
    total = sum(len(r.points) for r in revs)
    assert total == 87_529 - front.filter.stats["points_self_filtered"]
    assert all(r.points.frame == BASE_LINK for r in revs)
    t = np.concatenate([r.t_host_s for r in revs])
    # host times only step back when the offset estimate tightens (a less delayed packet): here by < 0.1 ms
    assert np.diff(t).min() > -1e-4 and (np.diff(t) < 0).sum() <= 3
    assert t[0] == pytest.approx(packets[0].stamp_s, abs=0.05)
    events = front.take_events()
    assert [e.kind for e in events] == ["pps_status"] and front.position.pps_name == "locked"
    assert front.stats["position_packets"] == 56


def test_self_filter_removes_the_robot_body_and_keeps_the_world():
    dist = np.zeros((12, 32), np.int64)
    dist[0, 0] = 150            # 0.3 m on laser 0 (-15 deg) ahead: the robot's own front edge
    dist[0, 1] = 2500           # 5 m on laser 1: a wall
    packet = encode_data_packet(steady_azimuths(0), dist, toh_us=5_000_000)
    front = Vlp16FrontEnd(Vlp16Config())
    front.step([Packet(10.0, packet, pk.DATA_PORT), Packet(10.001, encode_position_packet(5_000_500, 0),
                                                            pk.POSITION_PORT)])
    (rev,) = front.finish()
    assert len(rev.points) == 1 and rev.points.laser[0] == 1 and rev.points.x_m[0] > 4.9
    assert front.filter.stats["points_self_filtered"] == 1
    assert rev.t_host_s[0] == pytest.approx(10.0 + 2.304e-6)      # the first packet sets the clock offset
    assert [e.detail for e in front.take_events()] == ["PPS absent"]
