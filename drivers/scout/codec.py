"""Scout-Mini protocol V2 frames <-> SI values, through cantools and ``scout_mini.dbc``.

The DBC is the only source of the layouts. cantools is the reference path for every frame; for the messages whose
signals are all byte-aligned big-endian integers of 8, 16 or 32 bits (0x111, 0x211, 0x221, 0x311 and most others:
the 50 Hz control and feedback traffic), a ``StructLayout`` derived from cantools' own message object at load time
packs and unpacks them with one precompiled ``struct`` call, using the very conversion objects, range limits and
choice tables cantools uses, so the bytes and values are the same (tests compare the two paths on random values of
every such frame). Anything the fast path does not take for granted -- an unknown signal name, a value outside its
range, a non-numeric value, a short or odd frame -- goes through cantools, which raises exactly what it always did.
``ScoutCodec(fast=False)`` uses cantools alone.

Decoding never raises: a frame that cannot be decoded comes back as a ``Rejected`` with a reason from ``REASONS``
(counted by the caller). Protocol V1 frames are recognised by id and rejected as "protocol V1 base, not
supported" instead of being misdecoded (V1 reuses 0x211 for something else, so once a V1-only id has been seen
0x211 is rejected too).
"""
from __future__ import annotations

import copy
import functools
import math
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Union

import can
import cantools

DBC_PATH = Path(__file__).with_name("scout_mini.dbc")

# ids (protocol V2)
MOTION_COMMAND = 0x111
LIGHT_COMMAND = 0x121
CONTROL_MODE_COMMAND = 0x421
ERROR_CLEAR_COMMAND = 0x441
SYSTEM_STATE = 0x211
MOTION_STATE = 0x221
LIGHT_STATE = 0x231
RC_STATE = 0x241
ODOMETRY = 0x311
BMS_BASIC = 0x361
BMS_EXTENDED = 0x362

HOST_TO_BASE = frozenset({MOTION_COMMAND, LIGHT_COMMAND, CONTROL_MODE_COMMAND, ERROR_CLEAR_COMMAND})

# 0x211 enumerations
VEHICLE_NORMAL, VEHICLE_ESTOP, VEHICLE_EXCEPTION = 0, 1, 2
MODE_STANDBY, MODE_CAN, MODE_SERIAL, MODE_RC = 0, 1, 2, 3

# Protocol V1 ids a V1 base emits or expects (ugv_sdk protocol_v1 header, Scout manual v1.2.16); 0x151 is the id
# ugv_sdk's protocol detector keys on.
V1_IDS = frozenset({0x130, 0x131, 0x140, 0x141, 0x151, 0x200, 0x201, 0x202, 0x203, 0x210})
V1_AMBIGUOUS_IDS = frozenset({SYSTEM_STATE})   # V1's 0x211 is the "value-set state", not V2's system state
V1_ERROR = "protocol V1 base, not supported"

# The manual gives 0x421/0x441 a DLC of 1 while ugv_sdk sends 8: accept anything from 1 to 8 for those.
_SHORT_OK = {CONTROL_MODE_COMMAND: 1, ERROR_CLEAR_COMMAND: 1}

REASONS = ("unknown_id", "wrong_dlc", "error_frame", "remote_frame", "extended_id", "protocol_v1", "undecodable")


@dataclass(frozen=True)
class Decoded:
    frame_id: int
    name: str                          # the DBC message name
    signals: dict                      # SI values; enumerations as ints


@dataclass(frozen=True)
class Rejected:
    frame_id: int
    reason: str                        # one of REASONS
    detail: str


DecodeResult = Union[Decoded, Rejected]


def fault_flags(fault_code: int) -> dict[str, bool]:
    """The three fault flags every source agrees on, read from either byte of the raw 0x211 word.

    The Scout V2 manual puts them in byte 4 (the word's high byte), ugv_sdk and the Tracer Mini manual in byte 5,
    so a bit in either byte sets the flag. Everything else in the word stays raw (unverified on a Scout Mini).
    """
    both = ((fault_code >> 8) | fault_code) & 0xFF
    return {"battery_fault": bool(both & 0x01), "battery_warning": bool(both & 0x02),
            "rc_signal_loss": bool(both & 0x04)}


class Frame(can.Message):
    """The ``can.Message`` the codec builds. python-can's virtual bus deep-copies every frame once per receiver;
    ``can.Message.__deepcopy__`` copies the payload through ``copy.deepcopy``'s generic reduce path, which costs
    more than the rest of sending. This copy is the same plain ``can.Message``, field for field, with its own
    payload, built directly."""
    __slots__ = ()

    def __deepcopy__(self, memo) -> can.Message:
        channel = self.channel if isinstance(self.channel, (str, int, type(None))) else copy.deepcopy(self.channel,
                                                                                                      memo)
        return can.Message(timestamp=self.timestamp, arbitration_id=self.arbitration_id,
                           is_extended_id=self.is_extended_id, is_remote_frame=self.is_remote_frame,
                           is_error_frame=self.is_error_frame, channel=channel, dlc=self.dlc,
                           data=bytearray(self.data), is_fd=self.is_fd, is_rx=self.is_rx,
                           bitrate_switch=self.bitrate_switch, error_state_indicator=self.error_state_indicator)


@functools.lru_cache(maxsize=4)
def _load_dbc(path: str) -> cantools.database.Database:
    """Parsed once per process (5 ms each); treated as read-only."""
    return cantools.database.load_file(path, strict=True)


_STRUCT_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h", (32, False): "I",
                 (32, True): "i"}
_FALLBACK = (ArithmeticError, TypeError, ValueError, struct.error)   # let cantools decide (and raise) instead
_NUMERIC = (float, int, bool)          # exactly these types; anything else (numpy scalars, names) goes to cantools


class StructLayout:
    """One DBC message as a precompiled ``struct`` format, or ``None`` from ``of`` when its layout is not plain
    byte-aligned big-endian integers. Values go through the signal's own cantools conversion object."""

    def __init__(self, message, fmt: str, signals: list, order: tuple[str, ...]) -> None:
        self.message = message
        self.struct = struct.Struct(fmt)
        self.names = tuple(s.name for s in signals)      # in byte order, as packed
        self._name_set = frozenset(self.names)
        self._order = order                               # cantools' order, for the decoded dict
        # per signal: cantools' own conversion methods and its strict range check, precomputed with its own
        # expression (Message._assert_signal_values_valid: limits widened by scale * 1e-6, choices exempt)
        self._encoders = tuple((s.name, s.conversion.numeric_scaled_to_raw,
                                None if s.minimum is None else s.minimum - abs(s.conversion.scale) * 1e-6,
                                None if s.maximum is None else s.maximum + abs(s.conversion.scale) * 1e-6,
                                s.conversion.choices or None) for s in signals)
        self._decoders = tuple((s.name, s.conversion.raw_to_scaled) for s in signals)

    @classmethod
    def of(cls, message) -> "StructLayout | None":
        if message.is_container or message.is_multiplexed() or message.length != 8:
            return None
        ordered = message._codecs["signals"]          # cantools' own signal order: the decoded dict's order
        by_byte = {}
        for s in ordered:
            code = _STRUCT_CODES.get((s.length, bool(s.is_signed)))
            if s.byte_order != "big_endian" or s.conversion.is_float or code is None or s.start % 8 != 7:
                return None
            by_byte[s.start // 8] = (s, code)
        fmt, pos = ">", 0
        for byte in sorted(by_byte):
            s, code = by_byte[byte]
            if byte < pos:
                return None                              # overlapping signals
            fmt += "x" * (byte - pos) + code
            pos = byte + s.length // 8
        if pos > message.length:
            return None
        fmt += "x" * (message.length - pos)
        return cls(message, fmt, [by_byte[b][0] for b in sorted(by_byte)], tuple(s.name for s in ordered))

    def encode(self, signals: dict) -> bytes | None:
        """The frame's bytes, or None where cantools must decide (it then raises or encodes, as it always has).
        Signals left out are 0, as in ``ScoutCodec.encode``."""
        if not self._name_set.issuperset(signals):
            return None
        raws = []
        try:
            for name, to_raw, lo, hi, choices in self._encoders:
                value = signals.get(name, 0)
                if type(value) not in _NUMERIC:
                    return None
                raw = to_raw(value)
                if ((lo is not None and value < lo) or (hi is not None and value > hi)) \
                        and not (choices and raw in choices):
                    return None
                raws.append(raw)
            return self.struct.pack(*raws)
        except _FALLBACK:
            return None

    def decode(self, data: bytes) -> dict:
        """Scaled values, in cantools' order, for exactly ``message.length`` bytes."""
        values = {name: to_scaled(raw, False) for (name, to_scaled), raw in zip(self._decoders,
                                                                                self.struct.unpack(data))}
        return values if self._order == self.names else {name: values[name] for name in self._order}


@functools.lru_cache(maxsize=4)
def _layouts(path: str) -> dict[int, StructLayout]:
    return {m.frame_id: layout for m in _load_dbc(path).messages if (layout := StructLayout.of(m)) is not None}


class ScoutCodec:
    """Encode/decode through the DBC. One instance per stream: it remembers whether a V1 base was seen.
    ``fast`` (default): the precompiled struct path for the messages that allow it (see the module docstring)."""

    def __init__(self, dbc_path: Path = DBC_PATH, fast: bool = True) -> None:
        self.db = _load_dbc(str(dbc_path))
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self._fast = _layouts(str(dbc_path)) if fast else {}
        self.v1_seen = False

    def message_name(self, frame_id: int) -> str | None:
        m = self._by_id.get(frame_id)
        return m.name if m is not None else None

    def enum_names(self, frame_id: int) -> dict[str, dict[int, str]]:
        """Signal -> {value: name} for the enumerated signals of a message."""
        m = self._by_id.get(frame_id)
        if m is None:
            return {}
        return {s.name: {int(k): str(v) for k, v in s.choices.items()} for s in m.signals if s.choices}

    # --- decoding -------------------------------------------------------------------------------------------
    def decode(self, msg: can.Message) -> DecodeResult:
        fid = int(msg.arbitration_id)
        if msg.is_error_frame:
            return Rejected(fid, "error_frame", "error frame")
        if msg.is_remote_frame:
            return Rejected(fid, "remote_frame", "remote frame")
        if msg.is_extended_id:
            return Rejected(fid, "extended_id", "29-bit id (the Scout uses 11-bit ids)")
        if fid in V1_IDS:
            self.v1_seen = True
            return Rejected(fid, "protocol_v1", V1_ERROR)
        if self.v1_seen and fid in V1_AMBIGUOUS_IDS:
            return Rejected(fid, "protocol_v1", V1_ERROR)
        m = self._by_id.get(fid)
        if m is None:
            return Rejected(fid, "unknown_id", "unknown id")
        data = bytes(msg.data or b"")
        if len(data) == m.length and msg.dlc == m.length:
            layout = self._fast.get(fid)
            if layout is not None:
                return Decoded(fid, m.name, layout.decode(data))
        min_len = _SHORT_OK.get(fid, m.length)
        if not (min_len <= len(data) <= m.length) or msg.dlc != len(data):
            return Rejected(fid, "wrong_dlc", f"wrong length {len(data)} (expected {m.length})")
        try:
            values = m.decode(data.ljust(m.length, b"\0"), decode_choices=False, scaling=True)
        except Exception as exc:  # cantools raises its own DecodeError and struct/bitstruct errors
            return Rejected(fid, "undecodable", f"{type(exc).__name__}: {exc}")
        return Decoded(fid, m.name, dict(values))

    # --- encoding -------------------------------------------------------------------------------------------
    def encode(self, frame_id: int, signals: dict, *, timestamp: float = 0.0) -> Frame:
        """A V2 frame from SI values; signals left out are 0. Out-of-range values raise (cantools strict)."""
        layout = self._fast.get(frame_id)
        data = layout.encode(signals) if layout is not None else None
        if data is None:
            data = self.encode_reference(frame_id, signals)
        return Frame(arbitration_id=frame_id, data=data, is_extended_id=False, is_rx=False, timestamp=timestamp)

    def encode_reference(self, frame_id: int, signals: dict) -> bytes:
        """The frame's bytes through cantools alone (strict): the reference the fast path must equal."""
        m = self._by_id[frame_id]
        values = {s.name: 0 for s in m.signals}
        values.update(signals)
        return m.encode(values, strict=True)

    def decode_reference(self, frame_id: int, data: bytes) -> dict:
        """Scaled values through cantools alone, for exactly the message's length of bytes."""
        return dict(self._by_id[frame_id].decode(data, decode_choices=False, scaling=True))

    def motion_command(self, v_mps: float, omega_radps: float, *, timestamp: float = 0.0) -> can.Message:
        if not (math.isfinite(v_mps) and math.isfinite(omega_radps)):
            raise ValueError("motion command must be finite")
        return self.encode(MOTION_COMMAND, {"linear_velocity_mps": v_mps, "angular_velocity_radps": omega_radps},
                           timestamp=timestamp)

    def control_mode_command(self, mode: int = MODE_CAN, *, timestamp: float = 0.0) -> can.Message:
        return self.encode(CONTROL_MODE_COMMAND, {"control_mode": mode}, timestamp=timestamp)

    def error_clear_command(self, code: int = 0, *, timestamp: float = 0.0) -> can.Message:
        return self.encode(ERROR_CLEAR_COMMAND, {"error_clear_code": code}, timestamp=timestamp)
