"""The V2 codec: the manual's example bytes, round trips for every frame, independent byte layouts, rejections."""
from __future__ import annotations

import struct

import can
import pytest
from hypothesis import given, settings, strategies as st

from drivers.scout import codec as c
from drivers.scout.codec import Decoded, Rejected, ScoutCodec

CODEC = ScoutCodec()

ISSUE_IDS = {0x111, 0x121, 0x421, 0x441, 0x211, 0x221, 0x231, 0x241, 0x251, 0x252, 0x253, 0x254,
             0x261, 0x262, 0x263, 0x264, 0x311, 0x361, 0x362}


def frame(fid: int, data: bytes, **kw) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False, **kw)


def test_every_issue_frame_is_in_the_dbc_big_endian():
    ids = {m.frame_id for m in CODEC.db.messages}
    assert ids == ISSUE_IDS
    for m in CODEC.db.messages:
        assert m.length == 8 and not m.is_extended_frame
        assert all(s.byte_order == "big_endian" for s in m.signals), m.name


def test_manual_examples():
    assert bytes(CODEC.motion_command(0.15, 0.0).data) == bytes.fromhex("0096000000000000")
    assert bytes(CODEC.motion_command(0.0, 0.05).data) == bytes.fromhex("0000003200000000")
    r = CODEC.decode(frame(0x111, bytes.fromhex("0096000000000000")))
    assert r.name == "MotionCommand" and r.signals["linear_velocity_mps"] == pytest.approx(0.15)


def test_layouts_against_struct():
    # 0x221: int16 mm/s and mrad/s, signed
    r = CODEC.decode(frame(0x221, struct.pack(">hh4x", -1234, 567)))
    assert r.signals["linear_velocity_mps"] == pytest.approx(-1.234)
    assert r.signals["angular_velocity_radps"] == pytest.approx(0.567)
    # 0x311: int32 mm, negative allowed
    r = CODEC.decode(frame(0x311, struct.pack(">ii", 123456, -62)))
    assert r.signals["left_odometer_m"] == pytest.approx(123.456)
    assert r.signals["right_odometer_m"] == pytest.approx(-0.062)
    # 0x211: state, mode, uint16 battery x0.1 V, uint16 fault word (byte 4 high), count
    r = CODEC.decode(frame(0x211, struct.pack(">BBHHxB", 1, 3, 254, 0x0104, 77)))
    assert (r.signals["vehicle_state"], r.signals["control_mode"], r.signals["fault_code"], r.signals["count"]) \
        == (1, 3, 0x0104, 77)
    assert r.signals["battery_voltage_v"] == pytest.approx(25.4)
    # 0x251: int16 rpm, int16 0.1 A, int32 pulses
    r = CODEC.decode(frame(0x253, struct.pack(">hhi", -300, 15, -100000)))
    assert (r.name, r.signals["motor_speed_rpm"], r.signals["motor_position_pulses"]) == \
        ("ActuatorHighSpeed3", -300, -100000)
    assert r.signals["motor_current_a"] == pytest.approx(1.5)
    # 0x241: switch bit fields in byte 0 (SWA 1:0, SWB 3:2, SWC 5:4, SWD 7:6), int8 sticks
    r = CODEC.decode(frame(0x241, bytes([0b10_11_01_10, 0xFF, 5, 0x80, 0, 0, 0, 9])))
    s = r.signals
    assert (s["swa"], s["swb"], s["swc"], s["swd"], s["stick_right_h"], s["stick_left_v"], s["count"]) == \
        (2, 1, 3, 2, -1, -128, 9)
    # 0x421: DLC 1 as the manual has it, DLC 8 as ugv_sdk sends it
    assert CODEC.decode(frame(0x421, b"\x01")).signals["control_mode"] == 1
    assert bytes(CODEC.control_mode_command(1).data) == bytes.fromhex("0100000000000000")


def _value_strategy(sig):
    lo, hi = sig.minimum, sig.maximum
    raw_lo, raw_hi = round((lo - sig.offset) / sig.scale), round((hi - sig.offset) / sig.scale)
    return st.integers(raw_lo, raw_hi).map(lambda raw: raw * sig.scale + sig.offset)


@pytest.mark.parametrize("fid", sorted(ISSUE_IDS))
@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_round_trip_every_frame(fid, data):
    m = CODEC.db.get_message_by_frame_id(fid)
    values = {s.name: data.draw(_value_strategy(s), label=s.name) for s in m.signals}
    msg = CODEC.encode(fid, values)
    assert len(msg.data) == 8
    r = CODEC.decode(frame(fid, bytes(msg.data)))
    assert isinstance(r, Decoded) and r.name == m.name
    for name, v in values.items():
        sig = m.get_signal_by_name(name)
        assert r.signals[name] == pytest.approx(v, abs=sig.scale / 2), name


@pytest.mark.parametrize("msg,reason", [
    (frame(0x7FF, bytes(8)), "unknown_id"),
    (frame(0x221, bytes(3)), "wrong_dlc"),
    (frame(0x311, bytes(2)), "wrong_dlc"),
    (frame(0x421, b""), "wrong_dlc"),
    (can.Message(is_error_frame=True), "error_frame"),
    (frame(0x211, None, is_remote_frame=True, dlc=8), "remote_frame"),
    (can.Message(arbitration_id=0x211, data=bytes(8), is_extended_id=True), "extended_id"),
])
def test_rejections_are_results_not_exceptions(msg, reason):
    r = ScoutCodec().decode(msg)
    assert isinstance(r, Rejected) and r.reason == reason and r.reason in c.REASONS


def test_v1_base_is_reported_not_misdecoded():
    codec = ScoutCodec()
    v2_state = frame(0x211, struct.pack(">BBHHxB", 0, 1, 254, 0, 1))
    assert isinstance(codec.decode(v2_state), Decoded)
    r = codec.decode(frame(0x151, bytes(8)))
    assert isinstance(r, Rejected) and r.reason == "protocol_v1" and r.detail == "protocol V1 base, not supported"
    # from now on 0x211 is V1's value-set state, not a V2 system state
    r = codec.decode(v2_state)
    assert isinstance(r, Rejected) and r.reason == "protocol_v1"


def test_fault_flags_read_either_byte():
    assert c.fault_flags(0) == {"battery_fault": False, "battery_warning": False, "rc_signal_loss": False}
    assert c.fault_flags(0x0400)["rc_signal_loss"] and c.fault_flags(0x0004)["rc_signal_loss"]
    assert c.fault_flags(0x0100)["battery_fault"] and not c.fault_flags(0x0100)["battery_warning"]
    assert c.fault_flags(0x0002) == {"battery_fault": False, "battery_warning": True, "rc_signal_loss": False}


def test_encode_refuses_out_of_range_and_non_finite():
    with pytest.raises(Exception):
        CODEC.motion_command(40.0, 0.0)       # beyond int16 mm/s
    with pytest.raises(ValueError):
        CODEC.motion_command(float("nan"), 0.0)
