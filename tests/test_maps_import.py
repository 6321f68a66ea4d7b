"""``hexplore maps import``: synthetic DungeonMaps-style PNGs and HouseExpo-style JSON plans come out in the dev
maps' format (0/255 at 5 cm, 1 m obstacle margin, 2-px walls, one free component, start with clearance), rooms
keep their size in metres, the bundled dev map survives a round trip unchanged, bad files are skipped and
counted, and argument errors are one line."""
from __future__ import annotations

import io
import json
import math
import tarfile

import cv2
import numpy as np
import pytest

from drivers.sim.maps_import import FOOTPRINT_CLEARANCE_M, thicken
from drivers.sim.world import World
from runtime.cli import main
from runtime.mapping.mapio import FREE, OCCUPIED, load_map
from tests.conftest import REPO, assert_clean_error

BUNDLED = REPO / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10"


def dungeon_png(path, free: np.ndarray, marker: tuple[int, int] | None = None) -> None:
    """The DungeonMaps look: RGBA, grey 127 walls, grey 195 floor, a 16x16 yellow start square."""
    g = np.where(free, 195, 127).astype(np.uint8)
    img = cv2.merge([g, g, g, np.full_like(g, 255)])
    if marker is not None:
        r, c = marker
        img[r - 8:r + 8, c - 8:c + 8] = (0, 255, 255, 255)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


def room(h=480, w=640, top=100, left=150, rows=100, cols=200) -> np.ndarray:
    free = np.zeros((h, w), bool)
    free[top:top + rows, left:left + cols] = True
    return free


def house_json(path, verts, hid=None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"id": hid or path.stem, "room_num": 1, "verts": verts,
                                "bbox": {"min": np.min(verts, 0).tolist(), "max": np.max(verts, 0).tolist()}}))


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main(["maps", "import", *map(str, argv)])
    out = capsys.readouterr()
    return code, out.out, out.err


def check_map(yaml_path, clearance_at_least=FOOTPRINT_CLEARANCE_M):
    """Loads as the runtime and the simulator load maps; the start is free with clearance; returns the map."""
    m = load_map(yaml_path)
    assert m.resolution_m == pytest.approx(0.05) and m.origin == (0.0, 0.0, 0.0)
    assert set(np.unique(m.tri).tolist()) == {OCCUPIED, FREE}
    free = m.tri == FREE
    margin = 20
    assert not free[:margin].any() and not free[-margin:].any() and not free[:, :margin].any() \
        and not free[:, -margin:].any()
    assert free[margin].any() or free[:, margin].any()            # the margin is exactly 1 m on some side
    assert cv2.connectedComponents(free.astype(np.uint8), connectivity=4)[0] == 2
    np.testing.assert_array_equal(thicken(~free), ~free)           # every obstacle pixel in a 2x2 block
    r, c = m.cell_of(*m.start[:2])
    dist = cv2.distanceTransform(free.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * m.resolution_m
    assert free[r, c] and dist[r, c] >= clearance_at_least - 1e-6 and dist[r, c] >= 0.29 + 0.02
    World.from_yaml(yaml_path)                                     # the simulator accepts the start pose
    return m


def test_dungeon_room_keeps_its_size_and_marker_start(tmp_path, capsys):
    dungeon_png(tmp_path / "DungeonMaps" / "train" / "img_7.png", room(), marker=(150, 250))
    code, out, err = run(capsys, "--dungeon", tmp_path / "DungeonMaps", "--out", tmp_path / "out")
    assert code == 0, err
    assert "imported 1 maps (1 DungeonMaps, 0 HouseExpo)" in out and "0 bad files" in out
    m = check_map(tmp_path / "out" / "dm_train_img_7.yaml", clearance_at_least=0.5)
    assert m.tri.shape == (100 + 40, 200 + 40)                     # 10 m x 5 m room + 1 m margin each side
    assert int((m.tri == FREE).sum()) == 200 * 100
    r, c = m.cell_of(*m.start[:2])
    assert (r, c) == (150 - 100 + 20, 250 - 150 + 20)              # the yellow marker, moved by the crop
    side = json.loads((tmp_path / "out" / "dm_train_img_7.json").read_text())
    assert side["free_extent_m"] == [10.0, 5.0] and side["size_m"] == [12.0, 7.0]
    assert side["source"]["file"] == "DungeonMaps/train/img_7.png" and side["start"]["clearance_m"] >= 0.5


def test_dungeon_scale_resamples_and_names_like_dev(tmp_path, capsys):
    dungeon_png(tmp_path / "train" / "3.png", room(), marker=(150, 250))
    code, _, err = run(capsys, "--dungeon", tmp_path / "train" / "3.png", "--scale", "0.04", "--out", tmp_path / "o")
    assert code == 0, err
    m = check_map(tmp_path / "o" / "dm_train_3_s80.yaml")
    ys, xs = np.nonzero(m.tri == FREE)
    assert (np.ptp(xs) + 1, np.ptp(ys) + 1) == (160, 80)               # 200 px x 0.04 m = 8.0 m, 100 px = 4.0 m


def test_bundled_dev_map_round_trips_unchanged(tmp_path, capsys):
    """The dev map drawn back as a DungeonMaps image (marker at its start) imports to the same pixels and start:
    padding, wall rule, component rule and start rule are the dev set's."""
    png = cv2.imread(str(BUNDLED.with_suffix(".png")), cv2.IMREAD_GRAYSCALE)
    side = json.loads(BUNDLED.with_suffix(".json").read_text())
    dungeon_png(tmp_path / "train" / "img_1605.png", png == 255, (side["start"]["row"], side["start"]["col"]))
    code, _, err = run(capsys, "--dungeon", tmp_path / "train", "--out", tmp_path / "o")
    assert code == 0, err
    again = tmp_path / "o" / "dm_train_img_1605.png"
    np.testing.assert_array_equal(cv2.imread(str(again), cv2.IMREAD_GRAYSCALE), png)
    ours = json.loads(again.with_suffix(".json").read_text())
    assert (ours["start"]["row"], ours["start"]["col"]) == (side["start"]["row"], side["start"]["col"])
    for key in ("free_cells", "free_extent_m", "size_m", "center_reachable_cells"):
        assert ours[key] == side[key], key


def test_thin_walls_thickened_and_pockets_filled(tmp_path, capsys):
    free = room(top=50, left=50, rows=300, cols=400)
    free[50:250, 250] = False                                      # a 1-px interior wall, open at the bottom
    free[380:400, 100:120] = True                                  # a separate pocket: filled as obstacle
    free[200, 100] = False                                         # a lone 1-px post
    dungeon_png(tmp_path / "test" / "9.png", free)
    code, _, err = run(capsys, "--dungeon", tmp_path / "test", "--out", tmp_path / "o")
    assert code == 0, err
    m = check_map(tmp_path / "o" / "dm_test_9.yaml")               # one component, 2x2 walls
    assert int((m.tri == FREE).sum()) == 400 * 300 - 200 * 2 - 4   # the wall and the post gained one pixel each way


def test_cramped_marker_falls_back_to_a_seeded_open_cell(tmp_path, capsys):
    free = room(top=100, left=100, rows=200, cols=300)
    free[300:310, 200:600] = True                                  # a 0.5 m corridor; the marker sits in it
    dungeon_png(tmp_path / "train" / "5.png", free, marker=(305, 500))
    starts = []
    for seed in (0, 0, 1):
        code, _, err = run(capsys, "--dungeon", tmp_path / "train", "--out", tmp_path / f"o{seed}", "--seed", seed)
        assert code == 0, err
        m = check_map(tmp_path / f"o{seed}" / "dm_train_5.yaml", clearance_at_least=1.0)   # min(0.6 x 5 m, 1 m)
        starts.append(m.start)
    assert starts[0] == starts[1]                                  # deterministic for a seed
    assert starts[0] != starts[2]


def test_houseexpo_plans_keep_their_metres(tmp_path, capsys):
    house_json(tmp_path / "json" / "aa11.json", [[0, 0], [4, 0], [4, 3], [0, 3]])
    l_shape = [[1.0, 1.0], [7.0, 1.0], [7.0, 3.0], [3.0, 3.0], [3.0, 6.0], [1.0, 6.0]]
    house_json(tmp_path / "json" / "bb22.json", l_shape)
    code, out, err = run(capsys, "--houseexpo", tmp_path / "json", "--out", tmp_path / "o")
    assert code == 0, err
    assert "2 HouseExpo" in out
    rect = check_map(tmp_path / "o" / "he_aa11.yaml")
    assert int((rect.tri == FREE).sum()) == 80 * 60 and rect.tri.shape == (60 + 40, 80 + 40)
    ell = check_map(tmp_path / "o" / "he_bb22.yaml")
    assert int((ell.tri == FREE).sum()) == 120 * 40 + 40 * 60      # 6x2 m + 2x3 m
    assert json.loads((tmp_path / "o" / "he_bb22.json").read_text())["free_extent_m"] == [6.0, 5.0]
    index = json.loads((tmp_path / "o" / "index.json").read_text())
    assert [r["name"] for r in index] == ["he_aa11", "he_bb22"]
    source = (tmp_path / "o" / "SOURCE.md").read_text()
    for needle in ("github.com/TeaganLi/HouseExpo", "github.com/RobustFieldAutonomyLab/DRL_robot_exploration",
                   "BSD 3-Clause", "MIT License", "SUNCG"):
        assert needle in source


def test_houseexpo_archive_limit_and_index_merge(tmp_path, capsys):
    buf = tmp_path / "json.tar.gz"
    with tarfile.open(buf, "w:gz") as tar:
        for i in range(5):
            data = json.dumps({"id": f"h{i}", "verts": [[0, 0], [3 + i, 0], [3 + i, 3], [0, 3]]}).encode()
            info = tarfile.TarInfo(f"json/h{i}.json")
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    names = []
    for _ in range(2):
        code, _, err = run(capsys, "--houseexpo", buf, "--limit", 2, "--seed", 3, "--out", tmp_path / "o")
        assert code == 0, err
        names.append(sorted(p.stem for p in (tmp_path / "o").glob("he_*.yaml")))
    assert names[0] == names[1] and len(names[0]) == 2
    dungeon_png(tmp_path / "train" / "1.png", room(), (150, 250))
    assert run(capsys, "--dungeon", tmp_path / "train", "--out", tmp_path / "o")[0] == 0
    index = [r["name"] for r in json.loads((tmp_path / "o" / "index.json").read_text())]
    assert index == sorted(["dm_train_1", *names[0]])              # a second import adds to the index


def test_bad_files_are_skipped_counted_and_reported(tmp_path, capsys):
    good = tmp_path / "train"
    dungeon_png(good / "1.png", room(), (150, 250))
    dungeon_png(good / "2.png", room(rows=120), (150, 250))
    (good / "3.png").write_bytes(b"not a png")
    dungeon_png(good / "4.png", np.zeros((480, 640), bool))        # all wall
    dungeon_png(good / "5.png", room(rows=12, cols=300))           # a 0.6 m corridor: no room for the robot
    code, out, err = run(capsys, "--dungeon", good, "--out", tmp_path / "o")
    assert code == 0
    skipped = [ln for ln in err.splitlines() if ln.startswith("skipped ")]
    assert len(skipped) == 3 and all(ln.count("\n") == 0 for ln in skipped)
    assert "3.png: not a readable image" in err and "4.png: no free space" in err and "5.png: no cell" in err
    assert "imported 2 maps" in out and "3 bad files skipped" in out
    plans = tmp_path / "he"
    (plans / "x").mkdir(parents=True)
    (plans / "x" / "a.json").write_text("{")
    (plans / "x" / "b.json").write_text(json.dumps({"verts": [[0, 0], [1, 1]]}))
    (plans / "x" / "c.json").write_text(json.dumps({"rooms": []}))
    code, _, err = run(capsys, "--houseexpo", plans, "--out", tmp_path / "o2")
    assert code == 1 and err.strip().splitlines()[-1] == \
        "hexplore: error: nothing imported: all 3 files were skipped (see above)"


def test_cli_errors_are_one_line(cli, tmp_path):
    (tmp_path / "empty").mkdir()
    cases = [
        ((), 2),
        (("--dungeon", str(tmp_path / "nope"),), 2),
        (("--dungeon", str(tmp_path / "empty"),), 1),
        (("--houseexpo", str(tmp_path / "empty"), "--scale", "0.04"), 2),
        (("--dungeon", str(tmp_path / "empty"), "--resolution", "0"), 2),
        (("--dungeon", str(tmp_path / "empty"), "--limit", "0"), 2),
    ]
    for argv, code in cases:
        line = assert_clean_error(cli("maps", "import", "--out", str(tmp_path / "o"), *argv), code)
        assert line.startswith("hexplore: error:"), line
    proc = cli("maps", "import", "--dungeon", str(tmp_path))          # --out missing: argparse, exit 2
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_simulator_runs_on_an_imported_map(tmp_path, capsys):
    from drivers.sim.harness.lockstep import LockstepSim, RunSpec
    from drivers.sim.harness.runs import consistent, load_config
    free = room(top=60, left=60, rows=160, cols=240)
    free[140:220, 200:204] = False                                 # a wall with a gap, so it is not one box
    dungeon_png(tmp_path / "train" / "8.png", free, (100, 100))
    assert run(capsys, "--dungeon", tmp_path / "train", "--out", tmp_path / "o")[0] == 0
    settings, sim = consistent(*load_config(None), "scan2d")
    spec = RunSpec(map_yaml=tmp_path / "o" / "dm_train_8.yaml", seed=1, max_sim_s=4.0)
    result = LockstepSim(spec, settings, sim).run()
    assert result.sim_s >= 4.0 - 1e-6 and result.collisions == 0
    assert math.isfinite(result.odometry_drift_m)
