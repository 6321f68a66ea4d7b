"""The foundation: config validation, injected clocks, rate keeper, frames, CLI error handling."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from runtime.clock import RateKeeper, SimClock
from runtime.config import ConfigError, from_dict, load
from runtime.frames import Transform2D, Transform3D, wrap_angle
from tests.conftest import assert_clean_error


@dataclass(frozen=True)
class Mount:
    x_m: float = 0.0
    z_m: float = 0.4


@dataclass(frozen=True)
class Section:
    name: str = "vlp16"
    port: int = 2368
    enabled: bool = True
    mount: Mount = field(default_factory=Mount)
    box: tuple[float, float] = (0.1, 0.2)


def test_config_defaults_and_types():
    cfg = from_dict(Section, {"port": 2369, "mount": {"z_m": 1}, "box": [1, 2.5]})
    assert cfg.port == 2369 and cfg.mount.z_m == 1.0 and isinstance(cfg.mount.z_m, float)
    assert cfg.box == (1.0, 2.5) and cfg.name == "vlp16"


@pytest.mark.parametrize("data,message", [
    ({"prot": 1}, "prot: unknown key"),
    ({"mount": {"zz_m": 1}}, "mount.zz_m: unknown key"),
    ({"port": "2368"}, "port: expected int, got str"),
    ({"mount": {"z_m": "high"}}, "mount.z_m: expected float, got str"),
    ({"enabled": 1}, "enabled: expected bool, got int"),
    ({"box": [1]}, "box: expected 2 items, got 1"),
])
def test_config_errors_name_the_key(data, message):
    with pytest.raises(ConfigError) as err:
        from_dict(Section, data)
    assert str(err.value) == message


def test_config_file_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("port = [")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load(bad, Section)
    good = tmp_path / "good.toml"
    good.write_text("port = 1\n[mount]\nbogus = 2\n")
    with pytest.raises(ConfigError, match=r"good.toml: mount.bogus: unknown key"):
        load(good, Section)
    with pytest.raises(ConfigError, match="no such config file"):
        load(tmp_path / "absent.toml", Section)


def test_sim_clock_moves_only_when_told():
    clock = SimClock(5.0)
    assert clock.now() == 5.0
    clock.sleep(0.25)
    assert clock.now() == 5.25
    with pytest.raises(ValueError):
        clock.set(1.0)


def test_rate_keeper_paces_and_counts_lag():
    clock = SimClock()
    rk = RateKeeper(50.0, clock)
    for _ in range(10):
        clock.advance(0.005)          # work within the 20 ms period
        assert rk.keep_time() is False
    assert clock.now() == pytest.approx(0.2)
    clock.advance(0.030)              # an overrun: 30 ms of work in a 20 ms frame
    assert rk.keep_time() is True
    assert rk.stats.overruns == 1 and rk.stats.lagged_frames == 1
    assert rk.stats.max_lag_s == pytest.approx(0.010)
    clock.advance(0.200)              # very late: re-anchor rather than burst
    rk.keep_time()
    t = clock.now()
    clock.advance(0.001)
    rk.keep_time()
    assert clock.now() == pytest.approx(t + 0.020)


def test_transforms_compose_and_invert():
    a = Transform2D(1.0, 2.0, math.pi / 2)
    b = Transform2D(0.5, 0.0, 0.1)
    ab = a.compose(b)
    assert (ab.x_m, ab.y_m) == pytest.approx((1.0, 2.5))
    ident = a.compose(a.inverse())
    assert (ident.x_m, ident.y_m, ident.yaw_rad) == pytest.approx((0, 0, 0), abs=1e-12)
    pts = a.apply(np.array([[1.0, 0.0]]))
    assert pts[0] == pytest.approx([1.0, 3.0])
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)


def test_transform3d_mount():
    mount = Transform3D(z_m=0.4, yaw_rad=math.pi / 2)
    x, y, z = mount.apply(np.array([1.0], np.float32), np.array([0.0], np.float32), np.array([0.0], np.float32))
    assert (float(x[0]), float(y[0]), float(z[0])) == pytest.approx((0.0, 1.0, 0.4), abs=1e-6)


def test_cli_usage_errors_are_one_line(cli):
    proc = cli("no-such-command")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    proc = cli()
    assert proc.returncode == 2 and "usage" in proc.stderr
