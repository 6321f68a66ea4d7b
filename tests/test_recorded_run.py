"""The committed closed-loop recording is self-consistent: its packets decode, its CAN log decodes, and the
odometry it carries agrees with the true trajectory the run wrote."""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from tests.conftest import FIXTURES

RUN = FIXTURES / "closed_loop_small"


def test_recording_files_decode(cli):
    meta = json.loads((RUN / "meta.json").read_text())
    info = json.loads(cli("lidar", "info", str(RUN / "lidar.pcap"), "--json").stdout)
    assert info["packets"]["data"] == meta["lidar_packets"] > 3000
    assert info["return_mode"] == {"strongest": meta["lidar_packets"]} and info["drops"] in ({}, None, [])
    assert info["rpm"] == pytest.approx(600.0, abs=2.0)
    dec = cli("can", "decode", str(RUN / "can.log"))
    assert dec.returncode == 0
    frames = [json.loads(line) for line in dec.stdout.splitlines()]
    assert all("error" not in f for f in frames)
    commands = [f for f in frames if f["name"] == "MotionCommand"]
    assert commands and all(f["dir"] == "tx" for f in commands)
    assert max(abs(f["linear_velocity_mps"]) for f in commands) > 0.2        # the runtime really drove


def test_recorded_odometry_matches_the_true_path(cli):
    odo = json.loads(cli("can", "odometry", str(RUN / "can.log")).stdout.strip().splitlines()[-1])
    rows = list(csv.DictReader(open(RUN / "reference" / "trajectory.csv")))
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    yaw = np.array([float(r["yaw"]) for r in rows])
    true_len = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
    assert odo["distance_m"] == pytest.approx(true_len, rel=0.03)
    # the final pose in odom (start frame) against the truth's end expressed in the start frame
    c, s = math.cos(yaw[0]), math.sin(yaw[0])
    dx, dy = xy[-1] - xy[0]
    assert odo["x_m"] == pytest.approx(c * dx + s * dy, abs=0.05)
    assert odo["y_m"] == pytest.approx(-s * dx + c * dy, abs=0.05)
    summary = json.loads((RUN / "reference" / "summary.json").read_text())
    assert summary["collisions"] == 0 and summary["coverage"] > 0.9
