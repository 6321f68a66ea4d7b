"""The ``hexplore`` command line.

Command groups register themselves: the runtime's own groups are listed in ``BUILTIN``; groups that live outside
``runtime/`` (the simulator) plug in through the ``hexplore.commands`` entry point, so ``runtime/`` never imports
``drivers.sim``. Every failure a user can cause ends in one line on stderr, never a traceback: exit 2 for a command
line argparse refuses (an unknown flag, a missing argument, a value its ``type=`` refuses: ``--speed nan``), exit 1
for everything found once the command runs (a missing file, a bad config, a port in use).

Registration stays light: a command group declares its parsers with light imports only and its handler imports its
heavy modules (numpy, numba, python-can, onnxruntime, torch, cv2) when it runs, so ``hexplore --help`` answers at
once; a group whose declarations themselves need heavy modules registers through ``Commands.lazy``.

Numeric flags take the ``type=`` helpers below (``finite_float``, ``positive_float``, ``non_negative_float``,
``fraction``, ``positive_int``, ``non_negative_int``, ``port``, ``seed``): NaN, inf and out-of-range values are
refused by argparse, in one line, before anything runs.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Callable

from .config import ConfigError

BUILTIN = (
    "runtime.commands.lidar",
    "runtime.commands.can",
    "runtime.bench.commands",
    "runtime.bench.can",
    "runtime.commands.replay",
    "runtime.commands.run",
    "runtime.commands.service",
    "runtime.commands.monitor",
)


class CliError(Exception):
    """A user-facing failure: printed as one line, exit status ``code``."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


# ------------------------------------------------------------------------------------- argparse type= helpers
def _number(text: str, kind: type) -> float | int:
    try:
        value = kind(text, 0) if kind is int else float(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(
            f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def number_type(kind: type = float, low: float | None = None, high: float | None = None, low_open: bool = False,
                high_open: bool = False, name: str | None = None) -> Callable[[str], Any]:
    """An argparse ``type=``: ``kind`` (float: finite only; int: decimal, 0x.. or 0o..) within the bounds."""
    lo_b, hi_b = ("(" if low_open else "["), (")" if high_open else "]")
    lo, hi = (None if v is None else f"{v:d}" if kind is int else f"{v:g}" for v in (low, high))
    if low is not None and high is not None:
        what = f"in {lo_b}{lo}, {hi}{hi_b}"
    elif low is not None:
        what = f"{'>' if low_open else '>='} {lo}"
    elif high is not None:
        what = f"{'<' if high_open else '<='} {hi}"
    else:
        what = ""

    def parse(text: str):
        value = _number(text, kind)
        if ((low is not None and (value <= low if low_open else value < low))
                or (high is not None and (value >= high if high_open else value > high))):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value

    parse.__name__ = name or f"{kind.__name__} {what}".strip()
    return parse


finite_float = number_type(float, name="finite_float")
positive_float = number_type(float, 0.0, low_open=True, name="positive_float")
non_negative_float = number_type(float, 0.0, name="non_negative_float")
fraction = number_type(float, 0.0, 1.0, low_open=True, name="fraction")          # (0, 1]: a coverage target
positive_int = number_type(int, 1, name="positive_int")
non_negative_int = number_type(int, 0, name="non_negative_int")
port = number_type(int, 1, 65535, name="port")
port_or_zero = number_type(int, 0, 65535, name="port_or_zero")                   # 0: pick one
seed = number_type(int, 0, 2 ** 32 - 1, name="seed")                            # numpy's SeedSequence takes >= 0


def json_dumps(obj: Any, **kw) -> str:
    """``json.dumps`` for what a command prints or writes: NaN and +-inf become ``null`` (never the invalid JSON
    tokens ``NaN`` / ``Infinity``), numpy scalars become numbers, paths become strings."""
    return json.dumps(_json_safe(obj), allow_nan=False, **kw)


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    item = getattr(obj, "item", None)            # a numpy scalar (without importing numpy)
    if callable(item) and getattr(obj, "shape", None) == ():
        return _json_safe(item())
    tolist = getattr(obj, "tolist", None)        # a numpy array
    if callable(tolist):
        return _json_safe(tolist())
    return obj                                   # json.dumps raises TypeError for the rest, as before


# ------------------------------------------------------------------------------------------------ the parser
class ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse's convention for usage errors)
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}\n")


class LazyParser(ArgumentParser):
    """A sub-command whose arguments are declared when it is used (parsed, or asked for ``--help``), by a loader
    that may import heavy modules; ``hexplore --help`` lists it from its one-line help alone."""

    _loader: Callable[[argparse.ArgumentParser], None] | None = None

    def _load(self) -> None:
        loader, self._loader = self._loader, None
        if loader is None:
            return
        try:
            loader(self)
        except Exception as exc:     # a broken install: one line, as main's handler errors are
            if os.environ.get("HEXPLORE_DEBUG"):
                raise
            self.exit(2, f"hexplore: internal error: cannot load '{self.prog}': {type(exc).__name__}: "
                         f"{_one_line(exc)} (HEXPLORE_DEBUG=1 shows the traceback)\n")
        refuse_non_finite(self)

    def parse_known_args(self, args=None, namespace=None):
        self._load()
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        self._load()
        return super().format_help()

    def format_usage(self) -> str:
        self._load()
        return super().format_usage()


class _Claim:
    """What a lazy command's ``register(commands)`` sees: the command it declares gets the waiting parser."""

    def __init__(self, commands: "Commands", key: tuple[str | None, str], parser: argparse.ArgumentParser) -> None:
        self._commands, self._key, self._parser = commands, key, parser

    def _claim(self, key, help: str, handler) -> argparse.ArgumentParser:
        if key != self._key:
            raise RuntimeError(f"lazy command {self._key} registered {key} instead")
        self._parser.description = help
        if handler is not None:
            self._parser.set_defaults(handler=handler)
        return self._parser

    def top(self, name: str, help: str, handler=None) -> argparse.ArgumentParser:
        return self._claim((None, name), help, handler)

    def command(self, group: str, name: str, help: str, handler, group_help: str = "") -> argparse.ArgumentParser:
        return self._claim((group, name), help, handler)


def lazy_subparser(subparsers: argparse._SubParsersAction, name: str, help: str,
                   loader: Callable[[argparse.ArgumentParser], None], **kw) -> argparse.ArgumentParser:
    """``subparsers.add_parser(name)`` whose arguments ``loader(parser)`` declares on first use."""
    cls = subparsers._parser_class
    subparsers._parser_class = LazyParser
    try:
        p = subparsers.add_parser(name, help=help, description=help, **kw)
    finally:
        subparsers._parser_class = cls
    p._loader = loader
    return p


class Commands:
    """Hands out argparse sub-parsers by group, creating each group once."""

    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self._top = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=ArgumentParser)
        self._groups: dict[str, argparse._SubParsersAction] = {}
        self._group_parsers: dict[str, argparse.ArgumentParser] = {}

    def top(self, name: str, help: str, handler: Callable[[argparse.Namespace], int | None] | None = None
            ) -> argparse.ArgumentParser:
        """A top-level command (``hexplore NAME``)."""
        p = self._top.add_parser(name, help=help, description=help)
        if handler is not None:
            p.set_defaults(handler=handler)
        return p

    def _group(self, group: str, group_help: str) -> argparse._SubParsersAction:
        if group not in self._groups:
            gp = self._top.add_parser(group, help=group_help or f"{group} commands", description=group_help)
            self._group_parsers[group] = gp
            self._groups[group] = gp.add_subparsers(dest=f"{group}_command", metavar="COMMAND",
                                                    parser_class=ArgumentParser)
        return self._groups[group]

    def command(self, group: str, name: str, help: str, handler: Callable[[argparse.Namespace], int | None],
                group_help: str = "") -> argparse.ArgumentParser:
        """``hexplore GROUP NAME``."""
        p = self._group(group, group_help).add_parser(name, help=help, description=help)
        p.set_defaults(handler=handler)
        return p

    def lazy(self, group: str | None, name: str, help: str, module: str, register: str,
             group_help: str = "") -> argparse.ArgumentParser:
        """``hexplore [GROUP] NAME`` declared by ``module.register(commands)`` only when the command is used, for
        a module that imports heavy libraries at its top; ``help`` is the one line ``--help`` lists."""
        def load(parser: argparse.ArgumentParser) -> None:
            getattr(importlib.import_module(module), register)(_Claim(self, (group, name), parser))
        subparsers = self._top if group is None else self._group(group, group_help)
        return lazy_subparser(subparsers, name, help, load)


def refuse_non_finite(parser: argparse.ArgumentParser) -> None:
    """Every ``type=float`` flag of ``parser`` and its sub-commands takes ``finite_float`` instead: no command
    means anything by NaN or inf, so none is handed one (a lazy command is covered when it loads)."""
    for action in parser._actions:
        if action.type is float:
            action.type = finite_float
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                if not isinstance(sub, LazyParser) or sub._loader is None:
                    refuse_non_finite(sub)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="hexplore", description="Autonomous exploration runtime for a Scout-Mini + VLP-16.")
    from . import __version__
    parser.add_argument("--version", action="version", version=f"hexplore {__version__}")
    commands = Commands(parser)
    parser.set_defaults(_commands=commands)
    for name in BUILTIN:
        importlib.import_module(name).register(commands)
    for ep in sorted(entry_points(group="hexplore.commands"), key=lambda e: e.name):
        ep.load()(commands)
    refuse_non_finite(parser)
    return parser


# -------------------------------------------------------------------------------------- start-up environment
def _writable(path: Path) -> bool:
    return os.access(path, os.W_OK)


def numba_cache_dir(environ: dict | os._Environ = os.environ, package_dirs: list[Path] | None = None,
                    writable: Callable[[Path], bool] | None = None) -> str | None:
    """Where numba's cache must go, or None to leave numba's default (the ``__pycache__`` beside each source).

    An explicit ``NUMBA_CACHE_DIR`` wins. Otherwise, when a package directory (or a ``__pycache__`` in it) is not
    writable, as in a read-only install such as the service's venv: ``$STATE_DIRECTORY/numba`` under systemd
    (``StateDirectory=``), else ``$XDG_CACHE_HOME/hexplore/numba`` (default ``~/.cache/hexplore/numba``)."""
    if environ.get("NUMBA_CACHE_DIR"):
        return None
    writable = writable or _writable
    if package_dirs is None:
        root = Path(__file__).resolve().parent.parent
        package_dirs = [root / name for name in ("runtime", "drivers") if (root / name).is_dir()]
    dirs: list[Path] = []
    for d in package_dirs:
        dirs.append(d)
        try:
            dirs.extend(sub for sub in d.iterdir() if sub.is_dir() and sub.name != "__pycache__")
        except OSError:
            pass
    if all(writable(d) and (not (d / "__pycache__").exists() or writable(d / "__pycache__")) for d in dirs):
        return None
    state = environ.get("STATE_DIRECTORY")
    if state:
        return str(Path(state.split(":")[0]) / "numba")          # systemd may list several, colon-separated
    cache = environ.get("XDG_CACHE_HOME") or str(Path(environ.get("HOME") or Path.home()) / ".cache")
    return str(Path(cache) / "hexplore" / "numba")


def _prepare_environment() -> None:
    """Before any command imports numba: point its cache at a writable directory where the install is read-only."""
    if "numba" in sys.modules:
        return
    target = numba_cache_dir()
    if target is not None:
        os.environ["NUMBA_CACHE_DIR"] = target


# --------------------------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    _prepare_environment()
    try:
        parser = build_parser()
    except Exception as exc:         # a command group that cannot even load (a broken install): one line
        if os.environ.get("HEXPLORE_DEBUG"):
            raise
        print(f"hexplore: internal error: cannot load the commands: {type(exc).__name__}: {_one_line(exc)} "
              f"(HEXPLORE_DEBUG=1 shows the traceback)", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        # a group without its sub-command, or no command at all: show what exists
        group = args._commands._group_parsers.get(getattr(args, "command", None) or "")
        (group or parser).print_help(sys.stderr)
        return 2
    try:
        code = handler(args)
    except CliError as exc:
        print(f"hexplore: error: {_one_line(exc)}", file=sys.stderr)
        return exc.code
    except BrokenPipeError:          # the reader went away (`| head`): stop quietly, as Unix tools do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())   # the interpreter's final flush must not fail again
        return 141
    except (ConfigError, OSError) as exc:
        print(f"hexplore: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("hexplore: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: still one line unless asked for the traceback
        if os.environ.get("HEXPLORE_DEBUG"):
            raise
        print(f"hexplore: internal error: {type(exc).__name__}: {_one_line(exc)} "
              f"(HEXPLORE_DEBUG=1 shows the traceback)", file=sys.stderr)
        return 2
    return int(code or 0)


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.filename is not None:
        return f"{exc.filename}: {exc.strerror or exc}"
    return " ".join(str(exc).split())


if __name__ == "__main__":
    # `python -m runtime.cli`: run the imported module's main, whose CliError is the one commands raise
    from runtime.cli import main as _main
    sys.exit(_main())
