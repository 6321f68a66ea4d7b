"""``hexplore replay``: the committed closed-loop recording replays to its committed references (maps by cell
agreement, commands by value), bit for bit twice, and through the same map stage as the simulator; real VLP-16
captures map where velodyne_decoder puts their points; bad input is counted and skipped; the CLI refuses nonsense
in one line.

References change only through ``hexplore replay tests/fixtures/closed_loop_small --update-refs`` and a commit
that says why."""
from __future__ import annotations

import dataclasses
import json
import shutil
import struct

import can
import cv2
import numpy as np
import pytest

from drivers.scout import codec as c
from drivers.scout.canlog import read_log
from drivers.vlp16.pcap import PcapReader, PcapWriter
from runtime.mapping.grid_io import load_grid
from runtime.mapping.mapio import OCCUPIED, UNKNOWN
from runtime.replay import OUTPUTS, load_config, pin_model, plan_files, plan_recording, run_replay
from tests.conftest import FIXTURES, REPO, assert_clean_error

RUN = FIXTURES / "closed_loop_small"
REF = RUN / "replay_reference"
REAL = sorted((FIXTURES / "vlp16").glob("*.pcap"))
CODEC = c.ScoutCodec()


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay")
    return out, run_replay(pin_model(plan_recording(RUN), None, False), out)


def aligned(a_yaml, b_yaml) -> tuple[np.ndarray, np.ndarray]:
    """Two odom grids of one resolution on their common extent (UNKNOWN outside each)."""
    (a, ga), (b, gb) = load_grid(a_yaml), load_grid(b_yaml)
    assert ga.resolution_m == gb.resolution_m
    r = ga.resolution_m
    x0, y0 = min(ga.origin_x_m, gb.origin_x_m), min(ga.origin_y_m, gb.origin_y_m)
    x1 = max(ga.origin_x_m + ga.width * r, gb.origin_x_m + gb.width * r)
    y1 = max(ga.origin_y_m + ga.height * r, gb.origin_y_m + gb.height * r)
    shape = (int(round((y1 - y0) / r)), int(round((x1 - x0) / r)))
    out = []
    for tri, g in ((a, ga), (b, gb)):
        canvas = np.full(shape, UNKNOWN, np.uint8)
        oy, ox = int(round((g.origin_y_m - y0) / r)), int(round((g.origin_x_m - x0) / r))
        canvas[oy:oy + g.height, ox:ox + g.width] = tri
        out.append(canvas)
    return out[0], out[1]


def agreement(a_yaml, b_yaml) -> float:
    """Share of the cells known in either map that both maps call the same."""
    a, b = aligned(a_yaml, b_yaml)
    known = (a != UNKNOWN) | (b != UNKNOWN)
    return float((a[known] == b[known]).mean())


def commands(log) -> dict[int, tuple[float, float]]:
    """0x111 frames of a candump log by time (ms): (v m/s, omega rad/s)."""
    out = {}
    for m in read_log(log):
        if isinstance(m, can.Message) and m.arbitration_id == c.MOTION_COMMAND and not m.is_rx:
            s = CODEC.decode(m).signals
            out[int(round(m.timestamp * 1000))] = (s["linear_velocity_mps"], s["angular_velocity_radps"])
    return out


def test_replay_matches_the_committed_references(replayed):
    out, summary = replayed
    assert agreement(out / "map.yaml", REF / "map.yaml") >= 0.99
    got, ref = commands(out / "sent.log"), commands(REF / "sent.log")
    assert len(ref) > 100 and abs(len(got) - len(ref)) <= 3
    common = sorted(set(got) & set(ref))
    assert len(common) >= len(ref) - 3
    worst = max(max(abs(got[t][0] - ref[t][0]), abs(got[t][1] - ref[t][1])) for t in common)
    assert worst <= 1e-3, worst
    assert max(abs(v) for v, _ in ref.values()) > 0.2          # the reference drives: the comparison means something
    ref_summary = json.loads((REF / "summary.json").read_text())
    assert summary["inputs"] == ref_summary["inputs"]
    assert summary["termination"] == ref_summary["termination"]
    ref_kinds = {json.loads(line)["kind"] for line in (REF / "events.jsonl").read_text().splitlines()}
    assert {json.loads(line)["kind"] for line in (out / "events.jsonl").read_text().splitlines()} == ref_kinds


def test_replay_is_deterministic_bit_for_bit(replayed, tmp_path):
    out, _ = replayed
    run_replay(pin_model(plan_recording(RUN), None, False), tmp_path)
    for name in OUTPUTS:
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes(), name


def test_replay_counts_every_input_of_the_recording(replayed):
    out, summary = replayed
    meta = json.loads((RUN / "meta.json").read_text())
    lines = (RUN / "can.log").read_text().splitlines()
    assert summary["inputs"]["lidar"]["data_packets"] == meta["lidar_packets"]
    assert summary["inputs"]["can"]["frames_rx"] == sum(ln.endswith(" R") for ln in lines) == summary[
        "frames_delivered"]
    assert summary["inputs"]["can"]["frames_tx_recorded"] == sum(ln.endswith(" T") for ln in lines)
    assert summary["explorer"] == meta["explorer"] and summary["seed"] == meta["seed"]
    assert summary["end_s"] == pytest.approx(meta["sim_s"], abs=0.011)
    assert summary["frames_sent"] == len((out / "sent.log").read_text().splitlines())
    assert summary["decode_errors"] == {} and summary["revolutions"] >= 10 * meta["sim_s"] - 3
    for line in (out / "events.jsonl").read_text().splitlines():
        assert {"t", "source", "kind", "detail", "severity"} <= set(json.loads(line))


def test_replay_feeds_the_map_stage_what_the_simulator_fed_it(tmp_path):
    """With the mapping settings of the commit that recorded the run (no hit offset, the bare nearest return),
    the replayed map is the simulator's own runtime map (reference/map.yaml) cell for cell: the same packets and
    odometry reached the same stage at the same times."""
    plan = pin_model(plan_recording(RUN), None, False)
    m = plan.settings.mapping
    m = dataclasses.replace(m, hit_offset_m=0.0, projection=dataclasses.replace(m.projection, surface_window_m=0.0))
    run_replay(dataclasses.replace(plan, settings=dataclasses.replace(plan.settings, mapping=m)), tmp_path)
    assert agreement(tmp_path / "map.yaml", RUN / "reference" / "map.yaml") >= 0.999


# --------------------------------------------------------------------------------------------- real captures
def velodyne_decoder_points(path) -> np.ndarray:
    vd = pytest.importorskip("velodyne_decoder")
    dec = vd.StreamDecoder(vd.Config(model=vd.Model.VLP16))
    scans = []
    for rec in PcapReader(path):
        if rec.dst_port == 2368 and len(rec.payload) == 1206:
            if (res := dec.decode(rec.stamp_s, rec.payload)) is not None:
                scans.append(res)
    if (res := dec.finish()) is not None:
        scans.append(res)
    return np.concatenate([np.asarray(pts, dtype=np.float64).reshape(-1, 8)[:, :3] for _, pts in scans])


def near_points_fraction(map_yaml, xy: np.ndarray) -> float:
    """Share of the map's occupied cells within one cell (8-neighbourhood) of a cell holding a point."""
    tri, g = load_grid(map_yaml)
    iy, ix = g.cells_of(xy)
    inside = (iy >= 0) & (iy < g.height) & (ix >= 0) & (ix < g.width)
    hit = np.zeros(tri.shape, np.uint8)
    hit[iy[inside], ix[inside]] = 1
    near = cv2.dilate(hit, np.ones((3, 3), np.uint8)) > 0
    occupied = tri == OCCUPIED
    assert occupied.sum() >= 50, "too few occupied cells for the check to mean anything"
    return float(near[occupied].mean())


@pytest.mark.parametrize("capture", REAL, ids=[p.stem for p in REAL])
def test_real_capture_maps_where_velodyne_decoder_puts_the_points(capture, tmp_path):
    config = REPO / "configs" / "replay.toml"
    summary = run_replay(pin_model(plan_files(capture, None, config), None, False), tmp_path)
    settings, _ = load_config(config)
    assert summary["inputs"]["can"]["synthetic_base"] and summary["travelled_odometry_m"] == 0.0
    assert summary["frames_sent_by_id"].get("0x111", 0) > 0 and summary["revolutions"] >= 2
    pts = velodyne_decoder_points(capture)
    x, y, z = settings.lidar.mount.transform().apply(pts[:, 0], pts[:, 1], pts[:, 2])   # lidar -> base_link = odom
    p = settings.mapping.projection
    r = np.hypot(x, y)
    band = (z >= p.z_min_m) & (z <= p.z_max_m) & (r >= p.min_range_m) & (r <= p.max_range_m)
    xy = np.column_stack([x[band], y[band]])
    assert near_points_fraction(tmp_path / "map.yaml", xy) >= 0.90
    # the check can fail: the same points turned by 90 degrees explain far fewer of the occupied cells
    assert near_points_fraction(tmp_path / "map.yaml", np.column_stack([-xy[:, 1], xy[:, 0]])) < 0.6


# ----------------------------------------------------------------------------------------------- bad input
def _short_inputs(tmp_path, packets: int = 800, can_lines: int = 120):
    """The recording's first packets with a record cut short at the end, and its CAN log's first lines with two
    garbage lines; returns (pcap, log, the garbage lines' numbers)."""
    pcap, log = tmp_path / "short.pcap", tmp_path / "short.log"
    with PcapWriter(pcap) as w:
        for i, rec in enumerate(PcapReader(RUN / "lidar.pcap")):
            if i == packets:
                break
            w.write(rec.payload, rec.stamp_s)
    with open(pcap, "ab") as fh:
        fh.write(struct.pack("<IIII", 1765600001, 0, 1248, 1248) + b"\xff" * 100)   # promises more than is there
    lines = (RUN / "can.log").read_text().splitlines()[:can_lines]
    lines.insert(10, "this is not candump")
    lines.insert(50, "(1765600000.5) can0 3ZZ#00 R")
    log.write_text("\n".join(lines) + "\n")
    return pcap, log, (11, 51)


def test_truncated_pcap_and_garbage_can_lines_are_counted_reported_skipped(tmp_path, cli):
    pcap, log, bad = _short_inputs(tmp_path)
    proc = cli("replay", "--pcap", str(pcap), "--can", str(log), "--out", str(tmp_path / "out"))
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-400:]
    assert [ln for ln in proc.stderr.splitlines() if ln.strip()][-1].startswith("hexplore: warning: bad input")
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["inputs"]["lidar"]["truncated_files"] == ["short.pcap"] and s["inputs"]["lidar"]["data_packets"] == 800
    assert s["inputs"]["can"]["bad_lines"] == 2
    assert [int(x.split(":")[1].split()[0]) for x in s["inputs"]["can"]["bad_line_list"]] == list(bad)
    kinds = [json.loads(ln)["kind"] for ln in (tmp_path / "out" / "events.jsonl").read_text().splitlines()]
    assert "input_truncated" in kinds and "input_bad_lines" in kinds
    strict = cli("replay", "--pcap", str(pcap), "--can", str(log), "--out", str(tmp_path / "o2"), "--strict")
    assert strict.returncode == 1


def _main(capsys, *args: str) -> tuple[int, str]:
    """``hexplore ARGS`` in this process: (exit status, stderr)."""
    from runtime.cli import main
    capsys.readouterr()
    try:
        rc = main(list(args))
    except SystemExit as exc:              # argparse's own usage errors leave parse_args this way
        rc = exc.code
    return rc, capsys.readouterr().err


def test_cli_refuses_nonsense_in_one_line(tmp_path, cli, capsys):
    junk = tmp_path / "junk.pcap"
    junk.write_bytes(b"random bytes, not a capture" * 10)
    other = tmp_path / "other_port.pcap"
    with PcapWriter(other, src=("10.0.0.2", 9998), dst=("10.0.0.1", 9999)) as w:
        w.write(b"x" * 1206, 1.0)
    cases = [
        ((str(RUN), "--pcap", str(junk), "--out", str(tmp_path / "o")), 2),
        (("--out", str(tmp_path / "o")), 2),
        ((str(RUN), "--can", str(RUN / "can.log"), "--out", str(tmp_path / "o")), 2),
        ((str(RUN),), 2),
        (("--pcap", str(junk), "--update-refs"), 2),
        ((str(RUN), "--out", str(tmp_path / "o"), "--max-s", "nan"), 2),
        ((str(tmp_path / "missing"), "--out", str(tmp_path / "o")), 1),
        ((str(tmp_path), "--out", str(tmp_path / "o")), 1),                       # a folder with no meta.json
        (("--pcap", str(junk), "--out", str(tmp_path / "o")), 1),
        (("--pcap", str(other), "--out", str(tmp_path / "o")), 1),                # no VLP-16 data at all
        (("--pcap", str(tmp_path / "nope.pcap"), "--out", str(tmp_path / "o")), 1),
        ((str(RUN), "--out", str(tmp_path / "o"), "--explorer", "no-such-explorer"), 1),
        (("--pcap", str(RUN / "lidar.pcap"), "--config", str(junk), "--out", str(tmp_path / "o")), 1),
    ]
    for args, code in cases:                # in-process (a subprocess each costs ~1 s of imports)
        rc, err = _main(capsys, "replay", *args)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert rc == code and len(lines) == 1 and lines[0].startswith("hexplore"), (args, rc, err)
        assert "internal error" not in err and "Traceback" not in err, (args, err)
    line = assert_clean_error(cli("replay", str(RUN), "--pcap", str(junk), "--out", str(tmp_path / "o")), 2)
    assert "not both" in line                # and the same through a real process


def test_the_model_is_pinned_by_its_hash(tmp_path, cli):
    rec = tmp_path / "rec"
    shutil.copytree(RUN, rec, ignore=shutil.ignore_patterns("reference", "replay_reference"))
    meta = json.loads((rec / "meta.json").read_text())
    meta["model_sha256"] = "0" * 64                          # the recording's model is not the file we have
    (rec / "meta.json").write_text(json.dumps(meta))
    model = REPO / "runtime" / "models" / "hexplore_dqn.onnx"
    line = assert_clean_error(cli("replay", str(rec), "--model", str(model), "--out", str(tmp_path / "o")))
    assert "sha256" in line and "--allow-model-change" in line
    ok = cli("replay", str(rec), "--model", str(model), "--allow-model-change", "--max-s", "0.3",
             "--out", str(tmp_path / "o"))
    assert ok.returncode == 0, ok.stderr[-400:]
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["recorded_model_sha256"] == "0" * 64 and s["termination"] == "max_s" and s["end_s"] <= 0.3


def test_update_refs_writes_the_reference_folder(tmp_path, cli):
    rec = tmp_path / "rec"
    shutil.copytree(RUN, rec, ignore=shutil.ignore_patterns("reference", "replay_reference"))
    proc = cli("replay", str(rec), "--update-refs", "--max-s", "0.5")
    assert proc.returncode == 0, proc.stderr[-400:]
    written = sorted(p.name for p in (rec / "replay_reference").iterdir())
    assert written == sorted(OUTPUTS)                        # no timing.json: wall-clock numbers are no reference
