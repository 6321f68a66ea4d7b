"""CAN logs: read candump ``.log`` (tolerant, line by line), ``.asc`` and ``.blf`` through python-can's readers;
record through python-can's writers (direction kept: candump ``R``/``T``); replay a log onto a bus.

A malformed candump line is reported (``LogProblem``) and skipped, never raised: the reader restarts python-can's
``CanutilsLogReader`` after it. A file that cannot be read at all raises ``LogError`` with a one-line message.
"""
from __future__ import annotations

import copy
import gzip
import io
from dataclasses import dataclass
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


class _Lines(io.TextIOBase):
    """A text stream over an iterator of lines that remembers the current line number."""

    def __init__(self, fh) -> None:
        self._fh = fh
        self.number = 0
        self.current = ""

    def __iter__(self):
        return self

    def __next__(self) -> str:
        line = next(self._fh)
        self.number += 1
        self.current = line
        return line

    def readable(self) -> bool:
        return True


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


def _open_text(p: Path, kind: str):
    try:
        return gzip.open(p, "rt", encoding="utf-8") if kind == ".log.gz" else p.open("r", encoding="utf-8")
    except OSError as exc:
        raise LogError(f"{p}: cannot open ({exc.strerror or exc})") from None


def _read_candump(p: Path, kind: str) -> Iterator[LogItem]:
    fh = _open_text(p, kind)
    lines = _Lines(fh)
    try:
        while True:
            reader = can.CanutilsLogReader(lines)
            try:
                for msg in reader:
                    yield msg
                return
            except UnicodeDecodeError:          # (a ValueError too: catch it first)
                raise LogError(f"{p}: not a text candump log (binary data at line {lines.number + 1})") from None
            except (ValueError, IndexError, TypeError) as exc:   # python-can's parse of one bad line
                text = lines.current.strip()
                yield LogProblem(lines.number, text[:80], f"not a candump -l line ({type(exc).__name__})")
            except (OSError, EOFError) as exc:
                raise LogError(f"{p}: cannot read ({exc})") from None
    finally:
        fh.close()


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
