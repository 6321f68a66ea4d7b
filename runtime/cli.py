"""The ``hexplore`` command line.

Command groups register themselves: the runtime's own groups are listed in ``BUILTIN``; groups that live outside
``runtime/`` (the simulator) plug in through the ``hexplore.commands`` entry point, so ``runtime/`` never imports
``drivers.sim``. Every failure a user can cause ends in one line on stderr and exit 1, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from importlib.metadata import entry_points
from typing import Callable

from .config import ConfigError

BUILTIN = (
    "runtime.commands.lidar",
    "runtime.commands.can",
    "runtime.commands.bench",
    "runtime.commands.bench_can",
    "runtime.commands.replay",
)


class CliError(Exception):
    """A user-facing failure: printed as one line, exit status ``code``."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse's convention for usage errors)
        self.exit(2, f"{self.prog}: error: {message}\n")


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

    def command(self, group: str, name: str, help: str, handler: Callable[[argparse.Namespace], int | None],
                group_help: str = "") -> argparse.ArgumentParser:
        """``hexplore GROUP NAME``."""
        if group not in self._groups:
            gp = self._top.add_parser(group, help=group_help or f"{group} commands", description=group_help)
            self._group_parsers[group] = gp
            self._groups[group] = gp.add_subparsers(dest=f"{group}_command", metavar="COMMAND",
                                                    parser_class=ArgumentParser)
        p = self._groups[group].add_parser(name, help=help, description=help)
        p.set_defaults(handler=handler)
        return p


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
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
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
        print(f"hexplore: error: {exc}", file=sys.stderr)
        return exc.code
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
