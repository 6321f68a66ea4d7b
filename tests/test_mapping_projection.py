"""3-D -> 2-D projection: height band, floor and self exclusion, nearest per bin, no-return bins, bin times."""
from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.frames import Transform3D
from runtime.mapping.config import ProjectionConfig
from runtime.mapping.projection import ProjectionError, Projector
from runtime.messages import BASE_LINK, LIDAR, PointCloud, Revolution

from mapping_scenes import constant_velocity, revolution, room


def cloud_rev(x, y, z, t=None, frame=BASE_LINK, floor: bool = True) -> Revolution:
    """The given returns, plus (``floor``) a ring of floor returns 2 m out in every direction, as the VLP-16's
    downward lasers give where nothing near blocks them (a bin with no return at all is unknown)."""
    x, y, z = (np.asarray(v, dtype=np.float32) for v in (x, y, z))
    t = np.zeros(len(x)) if t is None else np.asarray(t, dtype=np.float64)
    if floor:
        a = np.linspace(-math.pi, math.pi, 3600, endpoint=False) + 1e-4
        x = np.concatenate((x, (2.0 * np.cos(a)).astype(np.float32)))
        y = np.concatenate((y, (2.0 * np.sin(a)).astype(np.float32)))
        z = np.concatenate((z, np.zeros(len(a), np.float32)))
        t = np.concatenate((t, np.full(len(a), t.max() if len(t) else 0.0)))
    n = len(x)
    pts = PointCloud(stamp_s=1.0, x_m=x, y_m=y, z_m=z, intensity=np.zeros(n, np.uint8), ring=np.zeros(n, np.uint8),
                     laser=np.zeros(n, np.uint8), toh_s=t, return_kind=np.ones(n, np.uint8), frame=frame)
    return Revolution(stamp_s=1.0, index=0, start_s=0.9, end_s=1.0, points=pts, t_host_s=t)


def bin_of(p: Projector, angle: float) -> int:
    """The bin holding azimuth ``angle`` (bin edges lie on multiples of the bin width, e.g. at 0)."""
    return int(np.floor((angle + math.pi) / p.bin_width_rad)) % p.n_bins


def test_nearest_in_band_return_per_bin():
    p = Projector(ProjectionConfig(bin_width_deg=1.0))
    # along +x: a floor point (z=0.02), a point above the band (z=1.5), then two wall points at 2.0 and 3.0 m
    rev = cloud_rev([1.0, 1.5, 3.0, 2.0], [0.01, 0.01, 0.01, 0.01], [0.02, 1.5, 0.5, 0.3])
    scan = p.project(rev)
    k = bin_of(p, 0.005)
    assert scan.ranges_m[k] == pytest.approx(math.hypot(2.0, 0.01), abs=1e-6)
    assert not scan.no_return[k]
    # every other bin saw nothing: no return (the full-mapping input)
    others = np.ones(p.n_bins, dtype=bool)
    others[k] = False
    assert scan.no_return[others].all() and np.isnan(scan.ranges_m[others]).all()
    assert scan.max_range_m == 4.0 and scan.angles_rad.shape == (360,)


def test_floor_and_overhead_returns_are_not_obstacles():
    p = Projector()
    rev = cloud_rev([1.5, 2.5], [1.5, -2.5], [0.05, 1.2])    # a floor return and one over the robot's head
    scan = p.project(rev)
    assert np.isnan(scan.ranges_m).all() and scan.no_return.all()


def test_range_limits():
    p = Projector(ProjectionConfig(min_range_m=0.3, max_range_m=4.0, bin_width_deg=1.0))
    rev = cloud_rev([0.0, 4.5, -3.99], [-4.2, 0.0, 0.0], [0.5, 0.5, 0.5])
    scan = p.project(rev)
    assert scan.no_return[bin_of(p, -math.pi / 2)]          # beyond max range: nothing within the effective range
    assert scan.no_return[bin_of(p, 0.0)]
    assert scan.ranges_m[bin_of(p, math.pi - 0.001)] == pytest.approx(3.99, abs=1e-5)


def test_self_returns_mark_the_bin_occluded_not_free():
    p = Projector(ProjectionConfig(bin_width_deg=1.0))
    # a mast at (0.1, 0.2) inside the body box, in the band: that azimuth is blocked, not a no-return
    rev = cloud_rev([0.1, 0.2], [0.2, -0.05], [0.5, 0.4])
    scan = p.project(rev)
    for a in (math.atan2(0.2, 0.1), math.atan2(-0.05, 0.2)):
        k = bin_of(p, a)
        assert np.isnan(scan.ranges_m[k]) and not scan.no_return[k]
    assert scan.no_return.sum() == p.n_bins - 2


def test_self_return_does_not_hide_a_real_return_in_the_same_bin():
    p = Projector(ProjectionConfig(bin_width_deg=1.0))
    rev = cloud_rev([0.2, 2.0], [0.001, 0.01], [0.5, 0.5])
    k = bin_of(p, 0.005)
    assert p.project(rev).ranges_m[k] == pytest.approx(2.0, abs=1e-4)


def test_per_bin_time_follows_the_sweep():
    truth = room(6.0)
    rev = revolution(truth, constant_velocity(0.0, 0.0, 0.0, 0.0, 0.0), start_s=10.0)
    scan = Projector().project(rev)
    assert scan.t_s is not None and np.isfinite(scan.t_s).all()
    # the sweep starts at -pi at t = 10.0 and ends at +pi at t = 10.1: bin time is linear in azimuth
    expected = 10.0 + (scan.angles_rad + math.pi) / (2 * math.pi) * 0.1
    np.testing.assert_allclose(scan.t_s, expected, atol=1e-4)
    # the wall cells start 2.95 m away along the axes
    assert scan.ranges_m[bin_of(Projector(), 0.001)] == pytest.approx(2.95, abs=0.02)


def test_bins_without_points_get_interpolated_times():
    p = Projector(ProjectionConfig(bin_width_deg=90.0))
    rev = cloud_rev([1.0, -1.0], [0.01, -0.01], [0.5, 0.5], t=[0.25, 0.75])
    scan = p.project(rev)
    assert np.isfinite(scan.t_s).all()
    assert scan.t_s[bin_of(p, 0.01)] == pytest.approx(0.25)


def test_lidar_frame_needs_a_mount_and_uses_it():
    rev = cloud_rev([2.0], [0.0], [0.0], frame=LIDAR, floor=False)   # a sensor-frame point at its height
    with pytest.raises(ProjectionError, match="lidar"):
        Projector().project(rev)
    scan = Projector(ProjectionConfig(bin_width_deg=1.0), mount=Transform3D(x_m=0.1, z_m=0.4)).project(rev)
    assert np.nanmin(scan.ranges_m) == pytest.approx(2.1, abs=1e-6)


def test_nan_points_are_ignored():
    p = Projector(ProjectionConfig(bin_width_deg=1.0))
    rev = cloud_rev([np.nan, 2.0], [0.0, 0.01], [0.5, 0.5])
    scan = p.project(rev)
    assert scan.ranges_m[bin_of(p, 0.005)] == pytest.approx(2.0, abs=1e-4)
    assert np.isfinite(scan.ranges_m).sum() == 1


def test_config_rejects_bad_values():
    with pytest.raises(ValueError):
        ProjectionConfig(bin_width_deg=0.7)        # does not divide 360
    with pytest.raises(ValueError):
        ProjectionConfig(z_min_m=1.0, z_max_m=0.5)


def test_a_bins_range_is_its_nearest_surface_denoised():
    # 40 noisy returns of one wall 2 m away (sigma 1.5 cm, as a VLP-16 bin holds), and a second wall 0.3 m behind:
    # the bare minimum lies ~2 sigma short of the wall; the nearest surface's mean is the wall itself
    rng = np.random.default_rng(2)
    r = np.concatenate([2.0 + 0.015 * rng.standard_normal(40), 2.3 + 0.015 * rng.standard_normal(40)])
    a = np.full(r.size, 0.002)
    x, y, z = r * np.cos(a), r * np.sin(a), np.full(r.size, 0.4)
    denoised = Projector(ProjectionConfig(bin_width_deg=1.0)).project(cloud_rev(x, y, z))
    bare = Projector(ProjectionConfig(bin_width_deg=1.0, surface_window_m=0.0)).project(cloud_rev(x, y, z))
    k = bin_of(Projector(ProjectionConfig(bin_width_deg=1.0)), 0.002)
    assert abs(denoised.ranges_m[k] - 2.0) < 0.006
    assert bare.ranges_m[k] == pytest.approx(np.hypot(x[:40], y[:40]).min(), abs=1e-6) and bare.ranges_m[k] < 1.975


def test_a_bin_with_no_return_at_all_is_unknown_not_free():
    """The lidar driver's self filter drops a wall inside its box: its bins come empty, floor returns included
    (the wall blocks the downward lasers too). Not "no return": that cleared the grid through the wall."""
    p = Projector(ProjectionConfig(bin_width_deg=1.0))
    a = np.linspace(-math.pi, math.pi, 3600, endpoint=False) + 1e-4
    a = a[(a < math.radians(-100)) | (a > math.radians(-80))]         # a wall beside the right side blocks these
    rev = cloud_rev(2.0 * np.cos(a), 2.0 * np.sin(a), np.zeros(len(a)), floor=False)
    scan = p.project(rev)
    right = (scan.angles_rad > math.radians(-99)) & (scan.angles_rad < math.radians(-81))
    assert right.sum() == 18 and not scan.no_return[right].any() and np.isnan(scan.ranges_m[right]).all()
    assert scan.no_return[np.abs(scan.angles_rad + math.pi / 2) > math.radians(12)].all()
    trusting = Projector(ProjectionConfig(bin_width_deg=1.0, no_return_needs_floor=False)).project(rev)
    assert trusting.no_return[right].all()
