"""The observation builder on known images (heading-up: ahead is the top row, left the left column; the robot's
mark; the encoding) and the action tables (81 unique goals per layout, layouts differ, the metadata check)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN, GridGeometry
from runtime.policy.actions import LAYOUTS, N_ACTIONS, action_table
from runtime.policy.observation import ENCODING, ObservationBuilder, ObservationSpec

RES = 0.05


def _world(blocks):
    """A free 20 x 20 m world (origin -10, -10) with 0.45 m occupied squares centred at the given points."""
    tri = np.full((400, 400), FREE, np.uint8)
    geo = GridGeometry(RES, -10.0, -10.0, 400, 400)
    for x, y in blocks:
        iy, ix = geo.cell_of(x, y)
        tri[iy - 4:iy + 5, ix - 4:ix + 5] = OCCUPIED
    return tri, geo


def _dark_centroid(img):
    """(row, col) centroid of the fully occupied pixels."""
    rows, cols = np.nonzero(img == ENCODING["occupied"])
    assert rows.size > 0
    return rows.mean(), cols.mean()


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.3, math.pi])
def test_ahead_is_up_and_left_is_left_whatever_the_heading(yaw):
    builder = ObservationBuilder()
    spec = builder.spec
    c, s = math.cos(yaw), math.sin(yaw)
    robot = (1.02, -0.53)
    ahead = (robot[0] + 3.0 * c, robot[1] + 3.0 * s)
    tri, geo = _world([ahead])
    img = builder.build(tri, geo, *robot, yaw)
    centre = (spec.size - 1) / 2.0
    row, col = _dark_centroid(img)
    assert row == pytest.approx(centre - 3.0 / spec.metres_per_pixel, abs=1.0)   # 3 m above the centre
    assert col == pytest.approx(centre, abs=1.0)
    left = (robot[0] - 3.0 * s, robot[1] + 3.0 * c)
    tri, geo = _world([left])
    row, col = _dark_centroid(builder.build(tri, geo, *robot, yaw))
    assert col == pytest.approx(centre - 3.0 / spec.metres_per_pixel, abs=1.0)   # 3 m left of the centre
    assert row == pytest.approx(centre, abs=1.0)


def test_robot_mark_encoding_and_unknown_border():
    spec = ObservationSpec()
    builder = ObservationBuilder(spec)
    tri = np.full((100, 100), FREE, np.uint8)                  # 5 x 5 m known free, unknown beyond (12.6 m window)
    tri[:, 60:] = UNKNOWN
    geo = GridGeometry(RES, 0.0, 0.0, 100, 100)
    img = builder.build(tri, geo, 2.5, 2.5, 0.0)
    assert img.shape == (84, 84) and img.dtype == np.uint8
    centre = (spec.size - 1) / 2.0
    r = np.hypot(*np.meshgrid(np.arange(84) - centre, np.arange(84) - centre, indexing="ij")) * spec.metres_per_pixel
    assert np.all(img[r <= spec.robot_radius_m] == spec.robot_value)          # the 0.3 m mark, exact
    assert np.all(img[(r > spec.robot_radius_m) & (r < 0.4)] == ENCODING["free"])      # just outside the mark
    assert img[0, 0] == ENCODING["unknown"] and img[-1, -1] == ENCODING["unknown"]   # outside the grid
    assert img[42, 52] == ENCODING["free"] and img[52, 42] == ENCODING["free"]    # 1.5 m right / behind: known
    assert img[42, 0] == ENCODING["unknown"] and img[0, 42] == ENCODING["unknown"]  # beyond the grid
    assert img[31, 42] == ENCODING["unknown"]                  # 1.5 m ahead: x = 4 m, not mapped (x >= 3 m)
    assert img[45, 42] == ENCODING["free"]                     # 0.5 m behind


def test_resize_is_an_exact_area_reduction():
    builder = ObservationBuilder()
    assert builder.n_src(0.05) == 252                          # 12.6 m at 5 cm: 3 cells per pixel
    assert builder.n_src(0.025) == 504 and builder.n_src(0.15) == 84


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_layout_has_81_unique_goals(layout):
    table = action_table(layout)
    assert table.offsets_m.shape == (N_ACTIONS, 2)
    assert len({tuple(np.round(p, 6)) for p in table.offsets_m}) == N_ACTIONS
    assert not table.offsets_m.flags.writeable
    assert table.same_as(table.to_dict())


def test_the_training_cli_offers_every_layout():
    from export.commands import LAYOUTS as CLI_LAYOUTS           # a copy there: the parser must not import numpy
    assert CLI_LAYOUTS == LAYOUTS


def test_rings6_reaches_the_window_edge():
    r = np.hypot(*action_table("rings6").offsets_m.T)
    assert sorted(set(np.round(r, 6))) == [2.0, 4.0, 6.0]
    assert r.max() < 0.5 * ObservationSpec().window_m          # every goal is inside what the network sees
    bearings = np.round(np.degrees(np.arctan2(*action_table("rings6").offsets_m.T[::-1])), 6)
    assert len(set(bearings)) == N_ACTIONS                      # no two goals share a bearing


def test_layouts_differ_and_the_metadata_check_sees_it():
    tables = {name: action_table(name) for name in LAYOUTS}
    for a in LAYOUTS:
        for b in LAYOUTS:
            if a != b:
                assert not np.allclose(tables[a].offsets_m, tables[b].offsets_m)
                assert not tables[a].same_as(tables[b].to_dict())
    moved = tables["rings"].to_dict()
    moved["offsets_m"][5][0] += 0.01                           # one goal 1 cm off: another table
    assert not tables["rings"].same_as(moved)
    with pytest.raises(ValueError, match="unknown action layout"):
        action_table("hexagons")


def test_goals_follow_the_robot_pose():
    table = action_table("rings")
    goals = table.goals_xy(1.0, 2.0, math.pi / 2)
    assert goals[0] == pytest.approx([1.0, 3.0])              # ring 1, bearing 0: 1 m ahead (= +y here)
    assert table.nearest(1.0, 2.0, math.pi / 2, (1.0, 3.1)) == 0
