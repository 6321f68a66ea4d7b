"""CAN logs: read candump ``.log`` (tolerant, line by line), ``.asc`` and ``.blf`` through python-can's readers;
record through python-can's writers (direction kept: candump ``R``/``T``); replay a log onto a bus.

A ``.log`` holds ``candump -L`` lines (``(1765600000.020000) can0 211#0000010000000001``, parsed by python-can's
``CanutilsLogReader``) or candump's default output (``  can0  211   [8]  00 00 01 00 00 00 00 01``, optionally with
``-t`` stamps and ``-x`` flags; python-can has no reader for it), mixed freely. A malformed line, or one that is not
UTF-8 text, is reported (``LogProblem``, with its 1-based line number in the file) and skipped, never raised: it
costs that line only. A file that cannot be read at all raises ``LogError`` with a one-line message.
"""
from __future__ import annotations

import copy
import gzip
import io
import re
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Iterable, Iterator, Literal, Union

import can

READ_SUFFIXES = (".log", ".asc", ".blf")
Direction = Literal["rx", "tx", "all"]


class LogError(ValueError):
    """A log that cannot be read at all (one line, names the file)."""


@dataclass(frozen=True)
class LogProblem:
    line: int                  # 1-based line number (0 when the format has no lines)
    text: str                  # the offending text, shortened
    reason: str


LogItem = Union[can.Message, LogProblem]


def _suffix(path: Path) -> str:
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes[-2:] == [".log", ".gz"]:
        return ".log.gz"
    return suffixes[-1] if suffixes else ""


def read_log(path: str | Path) -> Iterator[LogItem]:
    """Frames (``can.Message``, timestamps as the log has them) and problems, in file order."""
    p = Path(path)
    if not p.exists():
        raise LogError(f"{p}: no such file")
    if p.is_dir():
        raise LogError(f"{p}: is a directory")
    kind = _suffix(p)
    if kind in (".log", ".log.gz"):
        return _read_candump(p, kind)
    if kind in (".asc", ".blf"):
        return _read_with_python_can(p)
    raise LogError(f"{p}: unsupported log format {kind or '(no suffix)'!r} (use .log, .asc or .blf)")


def _open_binary(p: Path, kind: str):
    try:
        return gzip.open(p, "rb") if kind == ".log.gz" else p.open("rb")
    except OSError as exc:
        raise LogError(f"{p}: cannot open ({exc.strerror or exc})") from None


BINARY_PROBE = 4096            # most lines in this much not UTF-8 text: a binary file, refused as a whole

# candump -L / -l (python-can's CanutilsLogReader parses it): ``(1765600000.020000) can0 211#0000010000000001 R``
_LOG_LINE = re.compile(r"^\([^)]*\)\s+\S+\s+[0-9A-Fa-f]+#")
# candump's default output (no -L), with optional -t stamp and -x flags:
# ``(1765600000.020000)  can0  RX - -  211   [8]  00 00 01 00 00 00 00 01   '........'``
_PLAIN_LINE = re.compile(r"^(?:\((?P<ts>[^)]*)\)\s+)?(?P<chan>\S+)\s+(?:(?P<dir>RX|TX)\s+\S\s+\S\s+)?"
                         r"(?P<id>[0-9A-Fa-f]{1,8})\s+\[(?P<len>\d{1,2})\]\s*(?P<rest>.*)$")
_HEX_BYTE = re.compile(r"^[0-9A-Fa-f]{2}$")
CAN_ERR_FLAG = 0x20000000


def _read_candump(p: Path, kind: str) -> Iterator[LogItem]:
    """Line by line (numbers are 1-based lines of the file, ``\\n``-separated): ``candump -L`` lines through
    python-can, plain ``candump`` lines through ``parse_plain_line``; any other line, one that is not UTF-8 text
    included, is a ``LogProblem`` and costs that line only."""
    fh = _open_binary(p, kind)
    try:
        try:
            head = fh.peek(BINARY_PROBE)[:BINARY_PROBE] if hasattr(fh, "peek") else b""
        except (OSError, EOFError) as exc:
            raise LogError(f"{p}: cannot read ({exc})") from None
        binary_at = _binary_line(head)
        if binary_at:
            raise LogError(f"{p}: not a text candump log (binary data at line {binary_at})")
        number = 0
        while True:
            try:
                raw = fh.readline()
            except (OSError, EOFError) as exc:
                raise LogError(f"{p}: cannot read after line {number} ({exc})") from None
            if not raw:
                return
            number += 1
            item = parse_line(raw, number)
            if item is not None:
                yield item
    finally:
        fh.close()


def _binary_line(head: bytes) -> int:
    """The first line that is not UTF-8 text when most of ``head``'s lines are not (a binary file), else 0."""
    lines = head.split(b"\n")
    if len(head) >= BINARY_PROBE and len(lines) > 1:
        lines = lines[:-1]                    # cut at the probe's end: maybe mid-character
    numbered = [(n, line) for n, line in enumerate(lines, 1) if line.strip()]      # blank lines say nothing
    bad = []
    for number, line in numbered:
        try:
            line.decode("utf-8")
        except UnicodeDecodeError:
            bad.append(number)
    return bad[0] if bad and 2 * len(bad) > len(numbered) else 0


def parse_line(raw: bytes | str, number: int = 0) -> LogItem | None:
    """One candump line (either format) as a frame, a ``LogProblem``, or None for a blank line."""
    if isinstance(raw, bytes):
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            return LogProblem(number, _shown(raw.decode("utf-8", "replace").strip()), "not UTF-8 text")
    else:
        text = raw
    text = text.strip()
    if not text:
        return None
    try:
        if _LOG_LINE.match(text):
            return _parse_log_line(text)
        msg = parse_plain_line(text)
        if msg is not None:
            return msg
    except (ValueError, IndexError, TypeError, OverflowError) as exc:
        return LogProblem(number, _shown(text), f"not a candump line ({exc or type(exc).__name__})")
    return LogProblem(number, _shown(text), "not a candump line")


def _parse_log_line(text: str) -> can.Message:
    frame = text.split()[2]
    data = frame.split("#", 1)[1].lstrip("#")
    if data[:1] in ("R", "r"):
        data = ""
    elif frame.count("##") == 1:
        data = data[1:]                          # CAN FD: the flags nibble
    if len(data) % 2:
        raise ValueError(f"odd number of hex digits in {frame!r}")
    msg = next(iter(can.CanutilsLogReader(io.StringIO(text + "\n"))), None)
    if msg is None:
        raise ValueError("empty frame")
    if len(msg.data) > (64 if msg.is_fd else 8):
        raise ValueError(f"{len(msg.data)} data bytes is more than {64 if msg.is_fd else 8}")
    return msg


def _shown(text: str) -> str:
    """A line as a problem quotes it: at most 80 characters, control characters as ``?``."""
    return "".join(c if c.isprintable() else "?" for c in text[:80])


def parse_plain_line(text: str) -> can.Message | None:
    """A line of candump's default output (``  can0  211   [8]  00 00 01 00 00 00 00 01``; ``-t`` stamps,
    ``-x`` direction flags, ``-a`` ASCII, ``remote request`` and CAN FD ``[12]`` lengths too), or None when the
    line is not in that format. Without a ``-t`` stamp the frame's timestamp is 0."""
    m = _PLAIN_LINE.match(text)
    if m is None:
        return None
    can_id = int(m["id"], 16)
    n = int(m["len"])
    tokens = m["rest"].split()
    remote = tokens[:2] == ["remote", "request"]
    if remote:
        data = b""
    else:
        if len(tokens) < n or not all(_HEX_BYTE.match(t) for t in tokens[:n]):
            raise ValueError(f"expected {n} data bytes")
        if len(tokens) > n and not (tokens[n].startswith("'") or tokens[n] == "ERRORFRAME"):
            raise ValueError(f"more than {n} data bytes")
        data = bytes(int(t, 16) for t in tokens[:n])
    fd = len(m["len"]) == 2                                      # candump prints an FD length as [%02d]
    if n > (64 if fd else 8):
        raise ValueError(f"length {n} is more than {64 if fd else 8} bytes")
    if can_id & CAN_ERR_FLAG:
        return can.Message(timestamp=_plain_stamp(m["ts"]), is_error_frame=True, channel=m["chan"])
    return can.Message(timestamp=_plain_stamp(m["ts"]), arbitration_id=can_id & 0x1FFFFFFF,
                       is_extended_id=len(m["id"]) > 3, is_remote_frame=remote, is_fd=fd,
                       is_rx=m["dir"] != "TX", dlc=n, data=None if remote else data, channel=m["chan"])


def _plain_stamp(ts: str | None) -> float:
    if ts is None:
        return 0.0
    try:
        return float(ts)                                         # -t a / -t d / -t z
    except ValueError:
        return datetime.strptime(ts.strip(), "%Y-%m-%d %H:%M:%S.%f").timestamp()     # -t A (local time)


def _read_with_python_can(p: Path) -> Iterator[LogItem]:
    try:
        reader = can.LogReader(str(p))
    except Exception as exc:  # python-can raises format-specific errors (BLFParseError, ValueError, ...)
        raise LogError(f"{p}: not a readable {p.suffix} log ({type(exc).__name__}: {exc})") from None
    try:
        for msg in reader:
            yield msg
    except Exception as exc:  # a damaged tail: keep what was read, report the rest
        yield LogProblem(0, "", f"log damaged after this point ({type(exc).__name__}: {exc})")
    finally:
        reader.stop()


def frames(items: Iterable[LogItem]) -> Iterator[can.Message]:
    """Only the frames of ``read_log``'s output."""
    return (m for m in items if isinstance(m, can.Message))


def direction_of(msg: can.Message) -> str:
    return "rx" if msg.is_rx else "tx"


class LogRecorder:
    """Writes frames to a log through ``can.Logger`` (the format follows the suffix: .log, .asc, .blf, ...).
    ``write`` stamps a copy, so the caller's message is never changed."""

    def __init__(self, path: str | Path, channel: str = "can0") -> None:
        self.path = Path(path)
        try:
            self._writer = can.Logger(str(self.path), channel=channel)
        except ValueError as exc:
            raise LogError(f"{self.path}: {exc}") from None
        self.frames = 0

    def write(self, msg: can.Message, stamp_s: float | None = None, is_rx: bool | None = None) -> None:
        m = copy.copy(msg)
        if stamp_s is not None:
            m.timestamp = stamp_s
        if is_rx is not None:
            m.is_rx = is_rx
        self._writer.on_message_received(m)
        self.frames += 1

    def close(self) -> None:
        self._writer.stop()

    def __enter__(self) -> "LogRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def select(msgs: Iterable[can.Message], direction: Direction = "rx",
           ids: frozenset[int] | None = None) -> Iterator[can.Message]:
    """Frames of one direction (``rx`` = what the host received, i.e. the base's frames) and optional ids;
    error frames never."""
    for m in msgs:
        if m.is_error_frame:
            continue
        if direction != "all" and direction_of(m) != direction:
            continue
        if ids is not None and m.arbitration_id not in ids:
            continue
        yield m


def replay(msgs: Iterable[can.Message], bus: can.BusABC, realtime: bool = True, skip_gap_s: float = 5.0) -> int:
    """Send frames onto ``bus``, at their recorded pace (python-can's MessageSync) or as fast as possible."""
    source = can.MessageSync(msgs, timestamps=True, skip=skip_gap_s) if realtime else msgs
    sent = 0
    for m in source:
        out = copy.copy(m)
        out.is_rx = False
        bus.send(out)
        sent += 1
    return sent
