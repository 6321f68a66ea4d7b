"""The struct fast path of the Scout codec against cantools, the reference: same bytes, same values, same errors."""
from __future__ import annotations

import math
import struct

import can
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from drivers.scout import codec as c

FAST = c.ScoutCodec()
REFERENCE = c.ScoutCodec(fast=False)
FAST_IDS = sorted(c._layouts(str(c.DBC_PATH)))
HOT_IDS = (c.MOTION_COMMAND, c.SYSTEM_STATE, c.MOTION_STATE, c.ODOMETRY)


def _outcome(fn):
    """(bytes, None) or (None, (exception type, message)): what one encode path did."""
    try:
        return bytes(fn().data), None
    except Exception as exc:  # the comparison is the point: whatever cantools raises, the fast path must too
        return None, (type(exc), str(exc))


def _same_encoding(fid: int, signals: dict) -> None:
    fast = _outcome(lambda: FAST.encode(fid, dict(signals)))
    ref = _outcome(lambda: REFERENCE.encode(fid, dict(signals)))
    assert fast == ref, (hex(fid), signals)


def test_the_hot_frames_take_the_fast_path_and_bit_fields_do_not():
    assert set(HOT_IDS) <= set(FAST_IDS)
    assert 0x241 not in FAST_IDS                  # RcState: 2-bit switch fields, cantools only
    for fid in FAST_IDS:
        layout = c._layouts(str(c.DBC_PATH))[fid]
        assert layout.struct.size == 8
        assert set(layout.names) == {s.name for s in REFERENCE.db.get_message_by_frame_id(fid).signals}


def test_the_layouts_are_the_documented_ones():
    layouts = c._layouts(str(c.DBC_PATH))
    assert layouts[c.MOTION_COMMAND].struct.format == ">hhhh"
    assert layouts[c.MOTION_STATE].struct.format == ">hhhh"
    assert layouts[c.ODOMETRY].struct.format == ">ii"
    assert layouts[c.SYSTEM_STATE].struct.format == ">BBHHxB"


def _signal_value(sig):
    """Values on the raw grid, between it, and a little beyond both limits (where strict encoding refuses)."""
    lo, hi = sig.minimum, sig.maximum
    raw_lo, raw_hi = round((lo - sig.offset) / sig.scale), round((hi - sig.offset) / sig.scale)
    on_grid = st.integers(raw_lo, raw_hi).map(lambda raw: raw * sig.scale + sig.offset)
    between = st.floats(lo - 3 * sig.scale, hi + 3 * sig.scale, allow_nan=False)
    ints = st.integers(int(math.floor(lo)) - 2, int(math.ceil(hi)) + 2)
    return st.one_of(on_grid, between, ints, st.sampled_from([lo, hi, 0, 0.0, -0.0]))


@pytest.mark.parametrize("fid", FAST_IDS)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_encode_matches_cantools(fid, data):
    m = REFERENCE.db.get_message_by_frame_id(fid)
    names = data.draw(st.lists(st.sampled_from([s.name for s in m.signals]), unique=True), label="signals")
    signals = {n: data.draw(_signal_value(m.get_signal_by_name(n)), label=n) for n in names}
    _same_encoding(fid, signals)


@pytest.mark.parametrize("fid", FAST_IDS)
@settings(max_examples=60, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8))
def test_decode_matches_cantools(fid, payload):
    msg = can.Message(arbitration_id=fid, data=payload, is_extended_id=False)
    fast = c.ScoutCodec().decode(msg)
    ref = c.ScoutCodec(fast=False).decode(msg)
    assert isinstance(fast, c.Decoded) and fast == ref
    assert list(fast.signals) == list(ref.signals)                       # same order, same keys
    assert [type(v) for v in fast.signals.values()] == [type(v) for v in ref.signals.values()]
    assert fast.signals == REFERENCE.decode_reference(fid, payload)


@pytest.mark.parametrize("signals", [
    {"linear_velocity_mps": 40.0},                       # beyond int16 mm/s
    {"linear_velocity_mps": -32.8},
    {"linear_velocity_mps": float("nan")},
    {"linear_velocity_mps": float("inf")},
    {"linear_velocity_mps": np.float64(0.5)},            # numpy scalar: cantools decides
    {"linear_velocity_mps": np.int64(1)},
    {"linear_velocity_mps": "fast"},
    {"no_such_signal": 1.0},
    {"linear_velocity_mps": 32.767, "angular_velocity_radps": -32.768},
    {"linear_velocity_mps": True},
])
def test_odd_values_behave_as_in_cantools(signals):
    _same_encoding(c.MOTION_COMMAND, signals)


@pytest.mark.parametrize("fid,signals", [
    (c.SYSTEM_STATE, {"control_mode": 3, "battery_voltage_v": 6553.5, "fault_code": 65535, "count": 255}),
    (c.SYSTEM_STATE, {"battery_voltage_v": 6553.6}),
    (c.SYSTEM_STATE, {"vehicle_state": 3}),
    (c.SYSTEM_STATE, {"count": -1}),
    (c.ODOMETRY, {"left_odometer_m": -2147483.648, "right_odometer_m": 2147483.647}),
    (c.ODOMETRY, {"left_odometer_m": 2147483.648}),
    (c.CONTROL_MODE_COMMAND, {"control_mode": 1}),
    (c.CONTROL_MODE_COMMAND, {"control_mode": 5}),
])
def test_limits_and_enumerations_behave_as_in_cantools(fid, signals):
    _same_encoding(fid, signals)


def test_short_and_odd_frames_still_go_through_the_checks():
    short = can.Message(arbitration_id=c.CONTROL_MODE_COMMAND, data=b"\x01", is_extended_id=False)
    assert FAST.decode(short) == REFERENCE.decode(short)
    wrong = can.Message(arbitration_id=c.MOTION_STATE, data=bytes(3), is_extended_id=False)
    assert FAST.decode(wrong).reason == REFERENCE.decode(wrong).reason == "wrong_dlc"
    remote = can.Message(arbitration_id=c.ODOMETRY, is_remote_frame=True, dlc=8, is_extended_id=False)
    assert FAST.decode(remote).reason == "remote_frame"


def test_the_manual_bytes_through_the_fast_path():
    assert bytes(FAST.motion_command(0.15, 0.0).data) == bytes.fromhex("0096000000000000")
    r = FAST.decode(can.Message(arbitration_id=c.ODOMETRY, data=struct.pack(">ii", 123456, -62),
                                is_extended_id=False))
    assert r.signals == {"left_odometer_m": 123456 * 0.001, "right_odometer_m": -62 * 0.001}


def test_a_frame_copies_as_a_plain_message_with_its_own_payload():
    import copy
    frame = FAST.motion_command(0.25, -0.5, timestamp=12.5)
    plain = can.Message(arbitration_id=frame.arbitration_id, data=bytes(frame.data), is_extended_id=False,
                        is_rx=False, timestamp=12.5)
    mine, theirs = copy.deepcopy(frame), copy.deepcopy(plain)
    assert type(mine) is can.Message and mine.data is not frame.data
    for name in can.Message.__slots__:
        if not name.startswith("__"):
            assert getattr(mine, name) == getattr(theirs, name), name
    frame.data[0] ^= 0xFF                               # the copy does not share the payload
    assert mine.data == theirs.data
