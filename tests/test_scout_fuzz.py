"""Fuzzed frames and log lines never raise: every frame is decoded, counted as rejected, or skipped as our own."""
from __future__ import annotations

import math

import can
from hypothesis import HealthCheck, given, settings, strategies as st

from drivers.scout import canlog, codec as c
from drivers.scout.protocol import ScoutDriverStage

KNOWN = sorted({m.frame_id for m in c.ScoutCodec().db.messages} | c.V1_IDS)


@st.composite
def frames(draw):
    extended = draw(st.booleans())
    fid = draw(st.sampled_from(KNOWN) | st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    fd = draw(st.booleans())
    data = draw(st.binary(max_size=64 if fd else 8))
    kind = draw(st.sampled_from(["data", "data", "data", "error", "remote"]))
    dlc = draw(st.integers(0, 15)) if draw(st.booleans()) else len(data)
    return can.Message(arbitration_id=fid, data=None if kind == "remote" else data, dlc=dlc, is_fd=fd,
                       is_extended_id=extended, is_error_frame=kind == "error", is_remote_frame=kind == "remote",
                       check=False)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frames(), max_size=30), st.floats(0, 1e6))
def test_fuzzed_frames_never_raise_and_are_all_accounted_for(msgs, t0):
    stage = ScoutDriverStage()
    stage.receive([(t0 + i * 0.01, m) for i, m in enumerate(msgs)])
    out = stage.tick(t0 + 1.0)
    s = stage.stats
    assert s.rx_frames == len(msgs) == s.rx_decoded + sum(s.rx_rejected.values()) + s.rx_host_frames
    assert set(s.rx_rejected) <= set(c.REASONS)
    assert all(f.arbitration_id in c.HOST_TO_BASE for f in out.frames)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([c.SYSTEM_STATE, c.MOTION_STATE, c.ODOMETRY, c.BMS_BASIC,
                                           c.BMS_EXTENDED, c.RC_STATE]), st.binary(min_size=8, max_size=8)),
                min_size=1, max_size=60))
def test_random_payloads_of_known_frames_keep_the_pose_finite(items):
    stage = ScoutDriverStage()
    for i, (fid, data) in enumerate(items):
        stage.step([(i * 0.02, can.Message(arbitration_id=fid, data=data, is_extended_id=False))], i * 0.02)
    pose = stage.odometry.pose
    assert math.isfinite(pose.x_m) and math.isfinite(pose.y_m) and math.isfinite(pose.yaw_rad)
    assert stage.stats.rx_decoded == len(items)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.text(alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\r\n\x0b\x0c"
                                                "\x1c\x1d\x1e\x85\u2028\u2029"), max_size=60), max_size=20))
def test_junk_candump_lines_are_problems_not_exceptions(tmp_path_factory, lines):
    good = "(1.000000) can0 221#01F4000000000000 R"
    path = tmp_path_factory.mktemp("fuzz") / "junk.log"
    path.write_text("\n".join([good, *lines, good]) + "\n", encoding="utf-8")
    items = list(canlog.read_log(path))
    msgs = [m for m in items if isinstance(m, can.Message)]
    problems = [p for p in items if isinstance(p, canlog.LogProblem)]
    assert len(msgs) >= 2 and len(msgs) + len(problems) <= len(lines) + 2
