"""Bad input as a new user types it: every numeric flag refuses NaN, inf and out-of-range values in one line; a
config of random bytes, a map whose start is outside or in a wall, a capture without VLP-16 data and a CAN log with
a bad line end in one line (or cost that line only); JSON output never holds NaN; azimuth 36000 decodes as 0 deg;
a map's border is a wall."""
from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml

from runtime import cli
from runtime.cli import json_dumps, main
from tests.conftest import FIXTURES, REPO, assert_clean_error, run_cli

DEMO = REPO / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"
OPENDLV = FIXTURES / "vlp16" / "opendlv_vlp16_sampleshort_strongest.pcap"


class Here:
    """``hexplore ARGS`` in this interpreter: (exit code, stdout, stderr) as a CompletedProcess."""

    def __init__(self, capsys) -> None:
        self.capsys = capsys

    def __call__(self, *args: str) -> subprocess.CompletedProcess:
        self.capsys.readouterr()
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:                  # argparse usage errors
            code = exc.code
        out = self.capsys.readouterr()
        return subprocess.CompletedProcess(args, code, out.out, out.err)


@pytest.fixture
def here(capsys):
    return Here(capsys)


def one_line(proc: subprocess.CompletedProcess, code: int) -> str:
    """Exit ``code``, exactly one line on stderr, no traceback, no internal error."""
    assert proc.returncode == code, (proc.returncode, proc.stdout[-300:], proc.stderr[-500:])
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr
    assert lines[0].startswith("hexplore")
    return lines[0]


def strict_json(text: str):
    """json.loads that refuses NaN / Infinity (which json.loads accepts by default)."""
    def refuse(name):
        raise ValueError(f"invalid JSON constant {name}")
    return json.loads(text, parse_constant=refuse)


# ------------------------------------------------------------------------------------------- 1. numeric flags
M = str(DEMO)
BAD_FLAGS = [
    # (argv, the flag the message names)
    (["sim", "--map", M, "--speed", "nan"], "--speed"),
    (["sim", "--map", M, "--speed", "-1"], "--speed"),
    (["sim", "--map", M, "--speed", "0"], "--speed"),
    (["sim", "--map", M, "--slip", "inf"], "--slip"),
    (["sim", "--map", M, "--slip", "-0.1"], "--slip"),
    (["sim", "--map", M, "--slip", "1"], "--slip"),
    (["sim", "--map", M, "--seed", "-3"], "--seed"),
    (["sim", "--map", M, "--seed", "1.5"], "--seed"),
    (["sim", "--map", M, "--seed", str(2 ** 40)], "--seed"),
    (["sim", "--map", M, "--max-sim-s", "0"], "--max-sim-s"),
    (["sim", "--map", M, "--max-sim-s", "nan"], "--max-sim-s"),
    (["sim", "--map", M, "--max-distance", "inf"], "--max-distance"),
    (["sim", "--map", M, "--target", "2"], "--target"),
    (["sim", "--map", M, "--target", "0"], "--target"),
    (["sim", "--map", M, "--target", "nan"], "--target"),
    (["bench", "explore", "--maps", M, "--explorer", "frontier", "--out", "/nonexistent", "--jobs", "0"], "--jobs"),
    (["bench", "explore", "--maps", M, "--explorer", "frontier", "--out", "/nonexistent", "--speed=-inf"],
     "--speed"),
    (["sim", "devices", "--map", M, "--seed", "-3"], "--seed"),
    (["sim", "devices", "--map", M, "--speed", "inf"], "--speed"),
    (["sim", "devices", "--map", M, "--tick-s", "nan"], "--tick-s"),
    (["sim", "devices", "--map", M, "--max-sim-s", "inf"], "--max-sim-s"),
    (["sim", "devices", "--map", M, "--slip", "nan"], "--slip"),
    (["sim", "devices", "--map", M, "--trajectory-hz", "inf"], "--trajectory-hz"),
    (["bench", "lidar", "--repeats", "0"], "--repeats"),
    (["bench", "lidar", "--batch", "-1"], "--batch"),
    (["bench", "can", "--port", "70000"], "--port"),
    (["bench", "can", "--frames", "0"], "--frames"),
    (["bench", "can", "--warmup", "-1"], "--warmup"),
    (["bench", "sim", "--max-sim-s", "nan"], "--max-sim-s"),
    (["bench", "env", "--steps", "0"], "--steps"),
    (["can", "odometry", "x.log", "--track-width", "nan"], "--track-width"),
    (["can", "calibrate", "x.log", "--turns", "inf"], "--turns"),
    (["can", "calibrate", "x.log", "--yaw-deg", "nan"], "--yaw-deg"),
    (["can", "record", "x.log", "--seconds", "-1"], "--seconds"),
    (["can", "record", "x.log", "--seconds", "nan"], "--seconds"),
    (["can", "record", "x.log", "--max-frames", "-1"], "--max-frames"),
    (["can", "record", "x.log", "--port", "0"], "--port"),
    (["can", "replay", "x.log", "--port", "70000"], "--port"),
    (["lidar", "replay", "x.pcap", "--port", "0"], "--port"),
    (["lidar", "replay", "x.pcap", "--position-port", "70000"], "--position-port"),
    (["lidar", "replay", "x.pcap", "--speed", "nan"], "--speed"),
    (["lidar", "replay", "x.pcap", "--speed", "-1"], "--speed"),
    (["maps", "import", "--out", "/nonexistent", "--resolution", "inf"], "--resolution"),
    (["train", "--steps", "0"], "--steps"),
    (["train", "--seed", "-1"], "--seed"),
    (["train", "--eval-maps", "0"], "--eval-maps"),
    (["train", "--eval-every", "-5"], "--eval-every"),
    (["train", "--n-step", "0"], "--n-step"),
    (["export", "--untrained", "--seed", "-1"], "--seed"),
]


@pytest.mark.parametrize("argv, flag", BAD_FLAGS, ids=[" ".join(a[:2] + a[-2:]) for a, _ in BAD_FLAGS])
def test_bad_numeric_flags_are_one_line_exit_2(here, argv, flag):
    line = one_line(here(*argv), 2)
    assert f"argument {flag}" in line and argv[-1].split("=")[-1] in line


@pytest.mark.parametrize("argv, needle", [
    (["--map", M, "--speed", "0"], "speed"),
    (["--map", M, "--lidar-port", "0"], "lidar_port"),
    (["--map", M, "--link-port", "70000"], "link_port"),
    (["--map", M, "--tick-s", "-0.01"], "tick_s"),
    (["--map", M, "--max-sim-s", "0"], "max_sim_s"),
    (["--map", M, "--trajectory-hz", "5"], "trajectory-hz"),
])
def test_devices_ranges_are_one_line_exit_1(here, argv, needle):
    """The devices process checks its ranges where its options are built (exit 1, as its tests pin)."""
    assert needle in one_line(here("sim", "devices", *argv), 1)


def _parsers(parser: argparse.ArgumentParser, prefix=()):
    yield prefix, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                if isinstance(sub, cli.LazyParser):
                    sub._load()
                yield from _parsers(sub, prefix + (name,))


def test_no_flag_of_any_command_takes_nan_or_inf():
    """Every float-typed option of every command (lazy ones loaded) refuses NaN and inf at the parser."""
    parser = cli.build_parser()
    checked = 0
    for path, p in _parsers(parser):
        for action in p._actions:
            if action.type is None or not action.option_strings or action.type in (str, int):
                continue
            try:
                action.type("1")
            except (argparse.ArgumentTypeError, ValueError, TypeError):
                continue                               # not a number type (a path, an id list)
            if not isinstance(action.type("1"), float):
                continue
            assert action.type is not float, (path, action.option_strings)
            for text in ("nan", "inf", "-inf", "NaN", "1e999"):
                with pytest.raises(argparse.ArgumentTypeError):
                    action.type(text)
            checked += 1
    assert checked >= 20, checked                      # sim, bench explore, devices, can, lidar, maps, bench sim


def test_type_helpers():
    assert cli.positive_float("0.5") == 0.5 and cli.fraction("1") == 1.0 and cli.port("65535") == 65535
    assert cli.non_negative_int("0x10") == 16 and cli.seed("0") == 0 and cli.port_or_zero("0") == 0
    for helper, text in [(cli.positive_float, "0"), (cli.fraction, "1.01"), (cli.port, "0"), (cli.port, "65536"),
                         (cli.non_negative_int, "-1"), (cli.positive_int, "2.0"), (cli.seed, "-1"),
                         (cli.finite_float, "abc"), (cli.finite_float, "")]:
        with pytest.raises(argparse.ArgumentTypeError):
            helper(text)


# -------------------------------------------------------------------------------- 3. a config of random bytes
@pytest.fixture
def garbage_config(tmp_path):
    path = tmp_path / "x.toml"
    path.write_bytes(np.random.default_rng(7).integers(0, 256, 400, dtype=np.uint8).tobytes())
    return path


@pytest.mark.parametrize("argv", [
    ["lidar", "info", str(OPENDLV), "--config", "{cfg}"],
    ["lidar", "decode", str(OPENDLV), "--out", "/nonexistent/o.npz", "--config", "{cfg}"],
    ["sim", "--map", M, "--config", "{cfg}"],
    ["sim", "devices", "--map", M, "--config", "{cfg}"],
    ["bench", "explore", "--maps", M, "--explorer", "frontier", "--out", "/nonexistent", "--config", "{cfg}"],
])
def test_a_config_of_random_bytes_is_one_line_naming_the_file(here, garbage_config, argv):
    argv = [a.replace("{cfg}", str(garbage_config)) for a in argv]
    line = one_line(here(*argv), 1)
    assert str(garbage_config) in line and "not valid TOML" in line


def test_read_toml_names_the_file_for_every_kind_of_garbage(tmp_path):
    from runtime.config import ConfigError, read_toml
    for i, data in enumerate([b"\xff\xfe\x00bad", "a = 'é'".encode("latin-1"), b"[x\n", b"\x00" * 10]):
        path = tmp_path / f"g{i}.toml"
        path.write_bytes(data)
        with pytest.raises(ConfigError, match=str(path)) as exc:
            read_toml(path)
        assert "\n" not in str(exc.value)


# ------------------------------------------------------------------------------ 4. starts and borders of maps
def write_map(folder, tri, start, resolution=0.05, **extra):
    """A map_server map of ``tri`` (0/205/254, row 0 at the top) with origin (0, 0)."""
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / "m.png"), tri.astype(np.uint8))
    meta = {"image": "m.png", "resolution": resolution, "origin": [0.0, 0.0, 0.0], "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.196, **({"start": list(start)} if start else {}), **extra}
    (folder / "m.yaml").write_text(yaml.safe_dump(meta))
    return folder / "m.yaml"


def room(n=60, free_border=False):
    """n x n cells: free inside a one-cell wall (or free to the edge), a wall block at rows/cols 40..50."""
    tri = np.full((n, n), 254, np.uint8)
    if not free_border:
        tri[0, :] = tri[-1, :] = tri[:, 0] = tri[:, -1] = 0
    tri[10:20, 40:50] = 0                     # rows 10..19 (y 2.0 .. 2.5 m), columns 40..49 (x 2.0 .. 2.5 m)
    return tri


@pytest.mark.parametrize("start, needle", [
    ((10.0, 1.5, 0.0), "outside the map"),
    ((-0.2, 1.5, 0.0), "outside the map"),
    ((2.2, 2.2, 0.0), "in a wall"),
    ((1.5, 0.01, 0.0), "edge"),
])
def test_a_start_outside_the_map_or_in_a_wall_is_one_line(here, tmp_path, start, needle):
    yaml_path = write_map(tmp_path / "m", room(), start)
    for argv in (["sim", "--map", yaml_path, "--max-sim-s", "1"],
                 ["sim", "devices", "--map", yaml_path, "--max-sim-s", "0.1"],
                 ["bench", "explore", "--maps", yaml_path, "--explorer", "frontier", "--out", tmp_path / "o"]):
        line = one_line(here(*argv), 1)
        assert needle in line and "m.yaml" in line
    assert not (tmp_path / "o").exists()


def test_a_start_whose_footprint_overlaps_a_wall_is_one_line(here, tmp_path):
    yaml_path = write_map(tmp_path / "m", room(), (1.95, 2.2, 0.0))          # the cell is free, the robot is not
    assert "overlaps a wall" in one_line(here("sim", "--map", yaml_path, "--max-sim-s", "1"), 1)


@pytest.mark.parametrize("extra, needle", [
    ({"resolution": float("nan")}, "resolution"),
    ({"resolution": float("inf")}, "resolution"),
    ({"origin": ["a", 0, 0]}, "origin[0]"),
    ({"origin": [0, float("inf"), 0]}, "origin[1]"),
    ({"start": [1.5, "here", 0]}, "start[1]"),
    ({"start": [1.5, 1.5]}, "start must be"),
    ({"negate": [1]}, "negate"),
    ({"free_thresh": "low"}, "free_thresh"),
    ({"image": ["m.png"]}, "image"),
])
def test_bad_map_fields_are_one_line(here, tmp_path, extra, needle):
    start = extra.pop("start", (1.5, 1.5, 0.0))
    yaml_path = write_map(tmp_path / "m", room(), start, **extra)
    assert needle in one_line(here("sim", "--map", yaml_path, "--max-sim-s", "1"), 1)


def test_a_free_border_is_a_wall_for_rays_and_moves(tmp_path):
    from drivers.sim.world import World
    from runtime.mapping.mapio import load_map
    yaml_path = write_map(tmp_path / "m", room(free_border=True), (1.0, 1.5, 0.0))
    world = World(load_map(yaml_path))
    assert world.blocked[0].all() and world.blocked[-1].all() and world.blocked[:, 0].all()
    assert world.blocked[:, -1].all() and not world.blocked[1:-1, 1:31].any()
    # rays toward each edge stop at the border cell (exact distance to its inner face), never leave the map
    d = world.caster.distances(1.0, 1.5, np.array([math.pi, -math.pi / 2, 0.0]), 100.0)
    assert d[0] == pytest.approx(1.0 - 0.05, abs=1e-6)       # -x: the border column's face at x = 0.05
    assert d[1] == pytest.approx(1.5 - 0.05, abs=1e-6)       # -y: the border row's face at y = 0.05
    assert d[2] == pytest.approx(2.95 - 1.0, abs=1e-6)      # +x: the border column's face at x = 2.95
    # a move that takes the footprint over the border is refused, one just inside is not
    half = 0.5 * world.robot.length_m
    assert world.try_move(0.1, 0.05 + half + 0.01, 1.5, 0.0)
    assert not world.try_move(0.2, 0.05 + half - 0.01, 1.5, 0.0)
    assert world.collisions and world.pose[0] == pytest.approx(0.05 + half + 0.01)


def test_the_demo_map_still_loads_and_starts(here):
    from drivers.sim.harness.commands import DEMO_MAP
    from runtime.mapping.mapio import check_start, load_map
    assert str(DEMO_MAP.resolve()) == str(DEMO) and DEMO_MAP.exists()     # the map `hexplore demo` runs
    check_start(load_map(DEMO_MAP))


# ------------------------------------------------------------------------ 5. lidar info on a capture without data
@pytest.mark.parametrize("make", ["position_only", "other_port"])
def test_lidar_info_without_vlp16_data_exits_1_like_decode(here, tmp_path, make):
    from drivers.vlp16.pcap import PcapWriter
    path = tmp_path / "nodata.pcap"
    with PcapWriter(path) as w:
        if make == "position_only":
            w.write(b"\x00" * 512, 1.0, src_port=8308, dst_port=8308)
        else:
            w.write(b"\x01" * 1206, 1.0, src_port=5000, dst_port=5000)
    info = one_line(here("lidar", "info", path), 1)
    decode = one_line(here("lidar", "decode", path, "--out", tmp_path / "o.npz"), 1)
    assert "no VLP-16 data packets" in info and "no VLP-16 data packets" in decode and path.name in info
    assert here("lidar", "info", path, "--json").stdout == ""


def test_lidar_info_json_is_strict_json(here):
    proc = here("lidar", "info", OPENDLV, "--json")
    assert proc.returncode == 0, proc.stderr
    summary = strict_json(proc.stdout)
    assert summary["packets"]["data"] > 0


# ---------------------------------------------------------------------------------------------- 6. CAN logs
T0 = 1765600000.0
ROWS = [(0.00, 0x221, "01F4000000000000"), (0.01, 0x311, "0001E2400001E240"), (0.02, 0x211, "0001001000000001"),
        (0.03, 0x221, "01F4000000000000"), (0.04, 0x311, "0001E24A0001E24A")]


def dash_l(t, fid, data, direction="R"):
    return f"({T0 + t:.6f}) can0 {fid:03X}#{data} {direction}"


def plain(t, fid, data, stamp=True):
    body = " ".join(data[i:i + 2] for i in range(0, len(data), 2))
    return (f"({T0 + t:.6f})  " if stamp else "") + f"  can0  {fid:03X}   [{len(data) // 2}]  {body}"


def test_one_undecodable_line_costs_that_line_only_and_is_named(here, tmp_path):
    lines = [dash_l(*r).encode() for r in ROWS]
    lines.insert(2, b"(1765600000.015000) can0 211#00\xff\xfe\x80")        # line 3: not UTF-8
    lines.insert(4, b"junk\rwith a carriage return")                      # line 5: one line, not two
    log = tmp_path / "k.log"
    log.write_bytes(b"\n".join(lines) + b"\n")
    from drivers.scout import canlog
    items = list(canlog.read_log(log))
    problems = [i for i in items if isinstance(i, canlog.LogProblem)]
    assert [p.line for p in problems] == [3, 5] and "UTF-8" in problems[0].reason
    assert sum(not isinstance(i, canlog.LogProblem) for i in items) == len(ROWS)
    proc = here("can", "decode", log)
    assert proc.returncode == 0 and len(proc.stdout.splitlines()) == len(ROWS)
    summary = proc.stderr.strip().splitlines()
    assert len(summary) == 1 and "2 bad_line" in summary[0] and "line 3" in summary[0]
    odo = here("can", "odometry", log)
    result = strict_json(odo.stdout)
    assert result["bad_lines"] == 2 and result["first_bad_line"] == 3 and result["odometry_frames"] == 2
    assert len(odo.stderr.strip().splitlines()) == 1 and "line 3" in odo.stderr


def test_a_log_of_only_bad_lines_names_the_first(here, tmp_path):
    log = tmp_path / "junk.log"
    log.write_text("\n\nnot a frame\nnor this\n")
    line = one_line(here("can", "decode", log), 1)
    assert "no readable frames" in line and "line 3" in line


def test_plain_candump_reads_as_candump_l(here, tmp_path):
    a, b, c = tmp_path / "l.log", tmp_path / "plain.log", tmp_path / "plain_nostamp.log"
    a.write_text("\n".join(dash_l(*r) for r in ROWS) + "\n")
    b.write_text("\n".join(plain(*r) for r in ROWS) + "\n")
    c.write_text("\n".join(plain(*r, stamp=False) for r in ROWS) + "\n")
    rows = {p: [strict_json(x) for x in here("can", "decode", p).stdout.splitlines()] for p in (a, b, c)}
    assert len(rows[a]) == len(ROWS) and rows[a] == rows[b]
    assert [{**r, "t": 0} for r in rows[a]] == [{**r, "t": 0} for r in rows[c]]
    assert all(r["t"] == 0.0 for r in rows[c])                  # no -t: no time
    assert strict_json(here("can", "odometry", a).stdout) == strict_json(here("can", "odometry", b).stdout)


def test_plain_candump_variants():
    from drivers.scout.canlog import LogProblem, parse_line
    m = parse_line("  can0  12345678   [2]  AB CD   '..'")
    assert (m.arbitration_id, m.is_extended_id, bytes(m.data)) == (0x12345678, True, b"\xab\xcd")
    m = parse_line(" (1765600000.500000)  can0  TX - -  111   [8]  00 01 02 03 04 05 06 07")
    assert m.timestamp == pytest.approx(T0 + 0.5) and not m.is_rx and m.dlc == 8
    m = parse_line("  vcan0  123   [2]  remote request")
    assert m.is_remote_frame and m.dlc == 2 and m.channel == "vcan0"
    m = parse_line("  can0  123  [12]  00 01 02 03 04 05 06 07 08 09 0A 0B")
    assert m.is_fd and len(m.data) == 12
    for bad in ("  can0  123   [3]  00 01", "  can0  123   [9]  " + "00 " * 9, "  can0  123   [2]  00 0G",
                "(1.0) can0 211#000", "(1.0) can0 211#" + "00" * 9):
        assert isinstance(parse_line(bad, 7), LogProblem) and parse_line(bad, 7).line == 7
    assert parse_line("   \n") is None


# ------------------------------------------------------------------------------------------- 7. JSON and NaN
def test_json_dumps_never_writes_nan():
    np_nan = np.float64("nan")
    out = json_dumps({"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": np_nan, "d": np.float32(2.5),
                      "e": np.arange(3), "f": (1, 2), "g": REPO / "x", "h": None, "i": np.int64(7)})
    assert strict_json(out) == {"a": None, "b": [None, None, 1.5], "c": None, "d": 2.5, "e": [0, 1, 2],
                                "f": [1, 2], "g": str(REPO / "x"), "h": None, "i": 7}
    with pytest.raises(TypeError):
        json_dumps({"x": object()})


def test_can_calibrate_and_bench_json_are_strict(here, tmp_path):
    import struct
    log = tmp_path / "spin.log"
    rows, left, right = [], 1000, 1000
    for k in range(101):                          # a spin: wheels opposite
        rows.append(dash_l(k * 0.02, 0x311, struct.pack(">ii", left - 3 * k, right + 3 * k).hex().upper()))
    log.write_text("\n".join(rows) + "\n")
    proc = here("can", "calibrate", log, "--turns", "0.25")
    if proc.returncode == 0:
        strict_json(proc.stdout)
    else:
        one_line(proc, 1)


# ----------------------------------------------------------------------------------- 8. azimuth 36000 = 0 deg
@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("block", [0, 5, 11])
def test_azimuth_36000_decodes_as_zero(backend, block):
    """A block at exactly 0.00 deg sent as 36000 (as real sensors do at the wrap) decodes as the same block sent
    as 0: same points, same azimuths, same rate; nothing counted as a bad azimuth."""
    from drivers.vlp16.decode import Vlp16Decoder
    from drivers.vlp16.encode import encode_data_packet, steady_azimuths
    dist = np.full((12, 32), 2500)
    base = steady_azimuths(0)
    az = (base - base[block]) % 36_000                   # block ``block`` at exactly 0; the ones before near 359 deg
    assert az[block] == 0 and (block == 0 or az[0] > 35_000)
    sensor = az.copy()
    sensor[block] = 36_000
    dec_a, dec_b = Vlp16Decoder(backend=backend), Vlp16Decoder(backend=backend)
    a = dec_a.decode([encode_data_packet(az, dist)])
    b = dec_b.decode([encode_data_packet(sensor, dist)])
    assert dec_b.stats["block_bad_azimuth"] == 0 and dec_b.stats["blocks_decoded"] == 12
    assert len(b) == len(a) == 384
    assert np.array_equal(a.azimuth_cdeg, b.azimuth_cdeg) and b.azimuth_cdeg.max() < 36_000
    assert np.array_equal(a.cloud.x_m, b.cloud.x_m) and np.array_equal(a.cloud.y_m, b.cloud.y_m)
    dec = Vlp16Decoder(backend=backend)
    dec.decode([encode_data_packet(np.r_[az[:11], 36_001], dist)])
    assert dec.stats["block_bad_azimuth"] == 1                # beyond 360.00 deg is still a bad block


# ------------------------------------------------------------------------------- 2. hosts and ports in use
def test_lidar_replay_to_a_host_that_does_not_resolve(here):
    line = one_line(here("lidar", "replay", OPENDLV, "--host", "no-such-host.invalid", "--speed", "0"), 1)
    assert "no-such-host.invalid" in line and "resolve" in line


def test_devices_on_a_can_port_held_by_another_socket(tmp_path):
    """udp_multicast binds its port with SO_REUSEADDR; a socket that holds it exclusively makes it fail: one line."""
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    held.bind(("0.0.0.0", 0))
    port = held.getsockname()[1]
    try:
        proc = run_cli("sim", "devices", "--map", M, "--can-port", str(port), "--max-sim-s", "0.05",
                       "--lidar-port", "9", timeout=120)
    finally:
        held.close()
    if proc.returncode == 0:                     # this kernel let the multicast socket share the port
        pytest.skip("the multicast bind shared the port on this host")
    line = assert_clean_error(proc)
    assert str(port) in line and "internal error" not in line


def test_a_can_bus_group_that_does_not_resolve_is_one_line(tmp_path):
    log = tmp_path / "x.log"
    log.write_text(dash_l(*ROWS[0]) + "\n")
    proc = run_cli("can", "replay", str(log), "--interface", "udp_multicast", "--channel", "no-such-host.invalid",
                   "--fast", timeout=60)
    assert "no-such-host.invalid" in one_line(proc, 1)


def test_sigterm_on_a_lockstep_sim_is_one_line(tmp_path):
    import signal
    import time
    rec = tmp_path / "rec"
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "sim", "--map", M, "--explorer", "frontier",
                             "--record", str(rec)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # the run lasts ~2 s of wall once it starts: signal it as soon as its recording grows (it is in the loop)
        end = time.monotonic() + 120
        while time.monotonic() < end and proc.poll() is None and not (
                (rec / "lidar.pcap").exists() and (rec / "lidar.pcap").stat().st_size > 100_000):
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before it could be signalled"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert one_line(subprocess.CompletedProcess([], proc.returncode, out, err), 143) == \
        "hexplore: error: terminated (SIGTERM)"

