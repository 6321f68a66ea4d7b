"""`hexplore lidar info|decode|replay` and `hexplore bench lidar`, run as a user runs them (subprocess)."""
from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from drivers.vlp16 import packets as pk
from drivers.vlp16.sources import UdpSource
from tests.conftest import FIXTURES, REPO, assert_clean_error, run_cli

OPENDLV = FIXTURES / "vlp16" / "opendlv_vlp16_sampleshort_strongest.pcap"
DUAL = FIXTURES / "vlp16" / "floriantimm_vlp16_dual.pcap"


def test_info_json_summary():
    proc = run_cli("lidar", "info", str(OPENDLV), "--json")
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["packets"] == {"data": 291, "position": 56, "other": 0}
    assert s["return_mode"] == {"strongest": 291} and s["product"] == {"0x22 VLP-16": 291}
    assert 590 < s["rpm"] < 610 and s["duration_s"] == pytest.approx(0.385, abs=0.002)
    assert s["points"] == 87_529 and s["revolutions"] == {"total": 5, "complete": 3, "partial": 2}
    assert s["drops"] == {} and s["position"]["pps"] == "locked" and s["position"]["nmea_checksum_ok"]


def test_info_text_of_a_dual_capture():
    proc = run_cli("lidar", "info", str(DUAL))
    assert proc.returncode == 0, proc.stderr
    assert "return mode  dual 1500" in proc.stdout and "points       255112" in proc.stdout
    assert "rpm          30" in proc.stdout          # ~300 rpm


def test_decode_writes_the_contract_arrays(tmp_path):
    out = tmp_path / "points.npz"
    proc = run_cli("lidar", "decode", str(DUAL), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    z = np.load(out)
    dtypes = {k: z[k].dtype.str for k in ("x", "y", "z", "intensity", "ring", "laser", "t", "scan", "return_kind")}
    assert dtypes == {"x": "<f4", "y": "<f4", "z": "<f4", "intensity": "|u1", "ring": "|u1", "laser": "|u1",
                      "t": "<f8", "scan": "<i4", "return_kind": "|u1"}
    assert len(z["x"]) == 255_112 and np.bincount(z["return_kind"]).tolist() == [0, 2167, 1965, 250_980]
    assert z["scan"][0] == 0 and (np.diff(z["scan"]) >= 0).all() and z["scan"][-1] == 6
    assert ((z["t"] >= 0) & (z["t"] < 3600)).all() and z["ring"].max() == 15
    assert np.array_equal(z["ring"], pk.RING_OF_LASER[z["laser"]])


def test_truncated_capture_decodes_whole_records_and_warns(tmp_path):
    raw = OPENDLV.read_bytes()
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(raw[:len(raw) // 3 + 7])
    out = tmp_path / "cut.npz"
    proc = run_cli("lidar", "decode", str(cut), "--out", str(out))
    assert proc.returncode == 0 and "Traceback" not in proc.stderr
    assert "warning" in proc.stderr and "truncated" in proc.stderr
    n = len(np.load(out)["x"])
    assert 0 < n < 87_529 / 2


@pytest.mark.parametrize("make", ["junk", "absent", "directory", "empty_pcap", "no_data"])
def test_bad_inputs_exit_1_with_one_line(tmp_path, make):
    path = tmp_path / "input.pcap"
    if make == "junk":
        path.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    elif make == "directory":
        path.mkdir()
    elif make == "empty_pcap":
        path.write_bytes(OPENDLV.read_bytes()[:24])
    elif make == "no_data":
        from drivers.vlp16.pcap import PcapWriter
        with PcapWriter(path) as w:
            w.write(b"\x00" * 512, 1.0, src_port=8308, dst_port=8308)
    proc = run_cli("lidar", "decode", str(path), "--out", str(tmp_path / "o.npz"))
    line = assert_clean_error(proc)
    assert str(path.name) in line and not (tmp_path / "o.npz").exists()


def test_decode_uses_the_config_file(tmp_path):
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[lidar]\nmin_range_m = 5.0\n")
    out = tmp_path / "far.npz"
    proc = run_cli("lidar", "decode", str(OPENDLV), "--out", str(out), "--config", str(cfg))
    assert proc.returncode == 0, proc.stderr
    z = np.load(out)
    r = np.sqrt(z["x"].astype(float) ** 2 + z["y"] ** 2 + (z["z"] - pk.VERTICAL_OFFSET_M[z["laser"]]) ** 2)
    assert r.min() >= 4.999 and 0 < len(r) < 87_529
    cfg.write_text("[lidar]\nmin_rnage_m = 5.0\n")
    line = assert_clean_error(run_cli("lidar", "decode", str(OPENDLV), "--out", str(out), "--config", str(cfg)))
    assert "lidar.min_rnage_m: unknown key" in line


def test_replay_command_sends_to_a_loopback_port():
    with UdpSource("127.0.0.1", data_port=0, position_port=0) as src:
        got: list = []
        stop = threading.Event()

        def listen():
            while not stop.is_set() and len(got) < 347:
                got.extend(src.read(500, 0.1))
        t = threading.Thread(target=listen)
        t.start()
        proc = run_cli("lidar", "replay", str(OPENDLV), "--port", str(src.data_port), "--position-port",
                       str(src.position_port), "--speed", "20")
        t.join(10)
        stop.set()
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("sent 347 packets to 127.0.0.1") and len(got) == 347


def test_bench_lidar_prints_ours_and_the_peer():
    # no capture given: 2 s of the simulated sensor's strongest-return packets, generated (~754 packets/s)
    proc = run_cli("bench", "lidar", "--repeats", "2", "--json")
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert r["batch_packets"] in (75, 76) and 1500 <= r["data_packets"] <= 1510
    proc = run_cli("bench", "lidar", str(FIXTURES / "vlp16" / "opendlv_vlp16_sampleshort_strongest.pcap"),
                   "--repeats", "2", "--json")
    r = json.loads(proc.stdout)
    assert r["batch_packets"] in (75, 76) and r["data_packets"] == 291
    names = [(row["decoder"], row["batch"]) for row in r["rows"]]
    assert ("hexplore (numba)", "whole") in names and ("velodyne_decoder ScanDecoder", "76") in names
    assert all(row["median_pps"] > 0 for row in r["rows"]) and r["ratio_live_batch"] > 0
    line = assert_clean_error(run_cli("bench", "lidar", "/nonexistent/x.pcap"))
    assert "no such file" in line


@pytest.mark.slow
def test_outside_check_passes():
    """The contract checker the outside uses (../shared/tools/check_vlp16.py), on every fixture."""
    tool = REPO.parent / "shared" / "tools" / "check_vlp16.py"
    if not tool.exists():
        pytest.skip("shared tools not present")
    exe = Path(sys.executable).with_name("hexplore")
    proc = subprocess.run([sys.executable, str(tool), str(exe), *map(str, sorted((FIXTURES / "vlp16").glob("*.pcap")))],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip().splitlines()[-1].startswith("3/3 captures match")
