"""Revolution assembly: cuts at the configured angle, partial flags, gaps and stalls, nothing lost or reordered."""
from __future__ import annotations

import numpy as np
import pytest

from drivers.vlp16.decode import Vlp16Decoder
from drivers.vlp16.replay import load_capture
from drivers.vlp16.revolution import RevolutionAssembler, RevolutionConfig, slice_cloud
from runtime.messages import PointCloud
from tests.conftest import FIXTURES


def sweep(n: int, start_cdeg: int = 5000, step_cdeg: int = 7, dt_s: float = 20e-6, t0: float = 100.0):
    """``n`` points of a sensor turning steadily: azimuth and host time per point, plus a cloud tagged by index."""
    az = ((start_cdeg + np.arange(n) * step_cdeg) % 36000).astype(np.uint16)
    t = t0 + np.arange(n) * dt_s
    idx = np.arange(n, dtype=np.float32)
    u1 = np.zeros(n, np.uint8)
    cloud = PointCloud(0.0, idx, idx, idx, u1, u1, u1, np.zeros(n), u1 + 1)
    return cloud, az, t


def push_in_chunks(asm, cloud, az, t, chunk):
    out = []
    for a in range(0, len(az), chunk):
        out += asm.push(slice_cloud(cloud, slice(a, a + chunk)), az[a:a + chunk], t[a:a + chunk])
    if (last := asm.finish()) is not None:
        out.append(last)
    return out


@pytest.mark.parametrize("chunk", [13, 977, 100_000])
@pytest.mark.parametrize("cut_deg", [0.0, 90.0, 359.5])
def test_cuts_where_the_azimuth_passes_the_cut_angle(cut_deg, chunk):
    cloud, az, t = sweep(20_000)                    # 3.9 turns starting at 50 deg
    revs = push_in_chunks(RevolutionAssembler(RevolutionConfig(cut_angle_deg=cut_deg)), cloud, az, t, chunk)
    got = np.concatenate([r.points.x_m for r in revs])
    assert np.array_equal(got, cloud.x_m)                                  # nothing lost, nothing reordered
    assert [r.index for r in revs] == list(range(len(revs)))
    cut = round(cut_deg * 100)
    for r in revs[1:]:                                                     # each starts just past the cut
        first = int(az[int(r.points.x_m[0])])
        assert (first - cut) % 36000 < 7
    for r in revs[1:-1]:
        assert len(r.points) in (36000 // 7, 36000 // 7 + 1) and not (r.partial_start or r.partial_end)
        assert r.start_s == r.t_host_s[0] and r.end_s == r.stamp_s == r.t_host_s[-1]
    assert revs[0].partial_start and not revs[0].partial_end and revs[-1].partial_end


def test_gap_splits_and_flags_both_sides():
    cloud, az, t = sweep(3000)
    t = t.copy()
    t[1500:] += 0.08                              # 80 ms of lost packets
    revs = push_in_chunks(RevolutionAssembler(RevolutionConfig(max_gap_s=0.05)), cloud, az, t, 400)
    assert [len(r.points) for r in revs] == [1500, 1500]
    assert revs[0].partial_end and revs[1].partial_start


def test_stalled_motor_is_cut_by_duration():
    cloud, az, t = sweep(30_000, step_cdeg=0)       # not turning: the azimuth never wraps
    revs = push_in_chunks(RevolutionAssembler(RevolutionConfig(max_duration_s=0.25)), cloud, az, t, 2500)
    assert len(revs) >= 2 and all(r.end_s - r.start_s <= 0.25 + 2500 * 20e-6 for r in revs)
    assert all(r.partial_start and r.partial_end for r in revs[1:])


def test_real_capture_revolutions():
    packets = [p for p in load_capture(FIXTURES / "vlp16" / "einride_vlp16_strongest.pcap")]
    dec = Vlp16Decoder()
    asm = RevolutionAssembler()
    revs = []
    for a in range(0, len(packets), 75):
        chunk = packets[a:a + 75]
        batch = dec.decode([p.payload for p in chunk])
        t = np.array([p.stamp_s for p in chunk])[batch.packet_index] + batch.offset_s
        revs += asm.push(batch.cloud, batch.azimuth_cdeg, t)
    revs.append(asm.finish())
    assert len(revs) == 14                                 # 13.26 turns from a mid-turn start: 13 wraps
    full = revs[1:-1]
    assert all(0.099 < r.end_s - r.start_s < 0.101 for r in full)      # 600 rpm
    assert sum(len(r.points) for r in revs) == 203_034
