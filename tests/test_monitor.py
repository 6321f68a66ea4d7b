"""`hexplore monitor` against the exploring robot of tests/test_telemetry.py (`hexplore run` + `hexplore sim devices`,
telemetry on a fresh 127.0.0.1 port): --once --snapshot, its one-line failure, and --foxglove / --mcap checked with
a real Foxglove websocket client (foxglove.websocket.v1/foxglove.sdk.v1, the subprotocol foxglove-sdk 0.30 serves) (the `websockets` package) and the `mcap` reader, decoding the protobuf
messages with the schemas the server and the file carry."""
from __future__ import annotations

import base64
import json
import struct
import subprocess
import sys
import time

import cv2
import numpy as np

from tests.conftest import REPO
from tests.test_fault_injection_live import end as stop_proc
from tests.test_robot_run import _env
from tests.test_telemetry import ROBOT, free_tcp_port, robot  # noqa: F401  (the shared session fixture)


def monitor(*args: str, timeout_s: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "runtime.cli", "monitor", *args], capture_output=True, text=True,
                          cwd=REPO, env=_env(), timeout=timeout_s)


def test_once_with_snapshot_gets_pose_health_and_a_map_picture(robot, tmp_path):  # noqa: F811
    snap = tmp_path / "map.png"
    done = monitor("--connect", robot.endpoint, "--robot", ROBOT, "--once", "--snapshot", str(snap), "--timeout-s",
                   "30")
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert f"hexplore/{ROBOT}" in out and "[alive]" in out and "state exploring" in out, out
    assert "pose   x " in out and "goal   " in out and "loops  tick" in out and "map    " in out, out
    picture = cv2.imread(str(snap), cv2.IMREAD_COLOR)
    assert picture is not None and min(picture.shape[:2]) >= 600
    b, g, r = (picture[..., i].astype(int) for i in range(3))
    assert ((g > 150) & (r < 60) & (b < 60)).sum() > 50          # the robot, green
    assert ((r == 254) & (g == 254) & (b == 254)).sum() > 1000   # free space mapped
    # (the goal and the path are drawn when their messages have come: they are published on change and every
    # few seconds, so --once may end before them; test_the_snapshot_draws_pose_path_and_goal checks the drawing)


def test_the_snapshot_draws_pose_path_and_goal():
    from runtime.monitor import MapImage, draw_snapshot
    tri = np.full((100, 120), 205, np.uint8)
    tri[20:80, 10:110] = 254
    ok, png = cv2.imencode(".png", tri)
    meta = {"resolution": 0.05, "origin_x_m": -1.0, "origin_y_m": -2.0, "width": 120, "height": 100}
    pose = {"x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.5}
    path = {"xy_m": [[0.0, 0.0], [1.0, 0.3], [2.0, 0.5]]}
    goal = {"active": True, "x_m": 2.0, "y_m": 0.5, "source": "dqn"}
    picture = draw_snapshot(MapImage(png.tobytes(), meta), pose, path, goal)
    b, g, r = (picture[..., i].astype(int) for i in range(3))
    assert ((g > 150) & (r < 60) & (b < 60)).sum() > 50          # the robot, green
    assert ((r > 200) & (g < 60) & (b < 60)).sum() > 5           # the goal, red
    assert ((b > 200) & (r < 60)).sum() > 5                      # the path, blue
    near = draw_snapshot(MapImage(png.tobytes(), meta), pose, None, {**goal, "x_m": 0.1, "y_m": 0.0})
    assert ((near[..., 2] > 200) & (near[..., 1] < 60) & (near[..., 0] < 60)).sum() > 5   # a goal at the robot shows


def test_once_fails_in_one_line_when_nothing_arrives(tmp_path):
    done = monitor("--connect", f"tcp/127.0.0.1:{free_tcp_port()}", "--once", "--timeout-s", "2",
                   "--snapshot", str(tmp_path / "map.png"), timeout_s=60)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1 and len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert "no health and no map" in lines[0] and "within 2 s" in lines[0]
    assert not (tmp_path / "map.png").exists()


def test_monitor_refuses_bad_flags_in_one_line():
    for args, words in ((["--once"], "--connect"), (["--connect", "localhost"], "proto/host:port"),
                        (["--connect", "tcp/127.0.0.1:1", "--foxglove", "nohost"], "HOST:PORT"),
                        (["--connect", "tcp/127.0.0.1:1", "--robot", "a/*"], "--robot")):
        done = monitor(*args, timeout_s=60)
        lines = done.stderr.strip().splitlines()
        assert done.returncode != 0 and len(lines) == 1 and words in lines[0], (args, done.stderr)


def test_registration_imports_nothing_heavy():
    code = ("import sys, runtime.cli as c; c.build_parser(); "
            "print(sorted(m for m in ('zenoh', 'foxglove', 'cv2', 'numpy', 'mcap') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, env=_env())
    assert done.returncode == 0 and done.stdout.strip() == "[]", done.stdout + done.stderr


# ------------------------------------------------------------------------------------------------ Foxglove
def _decoder(schema_name: str, descriptor_set: bytes):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(descriptor_set).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def _check_decoded(by_topic: dict) -> None:
    grid, pose, log = by_topic["/map"], by_topic["/pose"], by_topic["/events"]
    assert grid.frame_id == "odom" and grid.cell_size.x == 0.05 and grid.cell_stride == 4
    assert grid.row_stride == 4 * grid.column_count and len(grid.data) % grid.row_stride == 0
    assert [f.name for f in grid.fields] == ["red", "green", "blue", "alpha"]
    rgba = np.frombuffer(grid.data, np.uint8).reshape(-1, grid.column_count, 4)
    assert (rgba[..., 3] == 255).sum() > 500                      # known cells (free / occupied) are opaque
    assert pose.frame_id == "odom" and abs(pose.pose.orientation.w) <= 1.0
    assert abs(pose.pose.orientation.z ** 2 + pose.pose.orientation.w ** 2 - 1.0) < 1e-6
    assert log.name and log.message


def test_foxglove_websocket_client_and_the_mcap_see_map_pose_and_events(robot, tmp_path):  # noqa: F811
    from websockets.sync.client import connect
    mcap_path = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "monitor", "--connect", robot.endpoint, "--robot",
                             ROBOT, "--foxglove", "127.0.0.1:0", "--mcap", str(mcap_path), "--max-s", "12"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=_env())
    try:
        line = proc.stdout.readline().strip()
        assert line.startswith("foxglove ws://127.0.0.1:"), (line, proc.stderr.read() if proc.poll() else "")
        url = line.split()[1]
        wanted = ("/map", "/pose", "/events", "/tf")
        decoded, channels = {}, {}
        with connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=10, max_size=None) as ws:
            end = time.monotonic() + 10
            subscribed = set()
            while time.monotonic() < end and len(decoded) < len(wanted):
                frame = ws.recv(timeout=max(0.1, end - time.monotonic()))
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg.get("op") == "advertise":
                        subs = []
                        for c in msg["channels"]:
                            channels[c["id"]] = c
                            if c["topic"] in wanted and c["id"] not in subscribed:
                                subscribed.add(c["id"])
                                subs.append({"id": c["id"], "channelId": c["id"]})
                        if subs:
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif frame[0] == 0x01:                                  # message data
                    sub_id, _stamp_ns = struct.unpack_from("<IQ", frame, 1)
                    c = channels[sub_id]
                    assert c["encoding"] == "protobuf" and c["schemaEncoding"] == "protobuf"
                    cls = _decoder(c["schemaName"], base64.b64decode(c["schema"]))
                    decoded[c["topic"]] = cls.FromString(bytes(frame[13:]))
        assert set(decoded) == set(wanted), (sorted(decoded), sorted(c["topic"] for c in channels.values()))
        assert {c["topic"]: c["schemaName"] for c in channels.values() if c["topic"] in wanted} == {
            "/map": "foxglove.Grid", "/pose": "foxglove.PoseInFrame", "/events": "foxglove.Log",
            "/tf": "foxglove.FrameTransform"}
        _check_decoded(decoded)
        assert {"/path", "/goal", "/health", "/status"} <= {c["topic"] for c in channels.values()}
        proc.wait(timeout=40)                        # --max-s: the MCAP is closed on the way out
    finally:
        stop_proc(proc)
    assert proc.returncode == 0, proc.stderr.read()
    from mcap.reader import make_reader
    seen, counts = {}, {}
    with open(mcap_path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.message_encoding == "protobuf":
                seen[channel.topic] = _decoder(schema.name, schema.data).FromString(message.data)
            else:
                seen[channel.topic] = json.loads(message.data)
    assert {"/map", "/pose", "/tf", "/events", "/path", "/goal", "/health", "/status"} <= set(seen), counts
    _check_decoded(seen)
    assert counts["/pose"] >= 50 and counts["/map"] >= 3 and counts["/health"] >= 5, counts
    assert seen["/health"]["schema"] == "hexplore.health/1"
    goal = seen["/goal"]
    assert goal.entities and goal.entities[0].texts[0].text == "frontier"


def test_the_realtime_simulator_publishes_the_same_telemetry(tmp_path):
    """`hexplore sim --mode realtime` with [telemetry] on: `hexplore monitor --once --snapshot` gets pose, health and
    a map picture from it (the simulator attaches the same publisher as `hexplore run`)."""
    port = free_tcp_port()
    config = tmp_path / "sim_telemetry.toml"
    config.write_text((REPO / "configs" / "sim.toml").read_text()
                      .replace("enabled = false                 # true: publish", "enabled = true                  # publish")
                      .replace('listen = ["tcp/127.0.0.1:7447"]', f'listen = ["tcp/127.0.0.1:{port}"]'))
    sim = subprocess.Popen([sys.executable, "-m", "runtime.cli", "sim", "--mode", "realtime", "--sensor", "scan2d",
                            "--explorer", "frontier", "--map", str(REPO / "drivers/sim/maps/dm_train_img_1605_c10.yaml"),
                            "--config", str(config), "--max-sim-s", "90", "--out", str(tmp_path / "out")],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO, env=_env())
    try:
        snap = tmp_path / "map.png"
        done = monitor("--connect", f"tcp/127.0.0.1:{port}", "--robot", "sim", "--once", "--snapshot", str(snap),
                       "--timeout-s", "60")
    finally:
        stop_proc(sim)
    assert done.returncode == 0, done.stderr
    assert "hexplore/sim" in done.stdout and "pose   x " in done.stdout, done.stdout
    picture = cv2.imread(str(snap), cv2.IMREAD_COLOR)
    assert picture is not None and ((picture[..., 1] > 150) & (picture[..., 2] < 60)).sum() > 50   # the robot
