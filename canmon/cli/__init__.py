"""``canmon <command>``: one module per subcommand, each with ``add_subparser(subparsers)``.

The modules import only argparse and light canmon modules at the top; what a command needs is imported
when it runs, and its arguments are defined when it is used (:class:`~canmon.cli._common.CommandParser`),
so ``canmon --help``, ``canmon <cmd> --help`` and ``canmon info`` start quickly (tests/test_startup.py).

Tracebacks only with ``--debug``; a :class:`CanmonError` prints one line and exits 1; Ctrl-C
exits 130 without a traceback; a closed stdout (``| head -1``) ends quietly with 141 (`EXIT_BROKEN_PIPE`).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from canmon import __version__
from canmon.cli._common import EXIT_BROKEN_PIPE, CommandParser, stdout_to_devnull
from canmon.errors import CanmonError

# subcommand modules under canmon.cli, in the order `canmon --help` lists them
COMMANDS = ("demo", "emulate", "monitor", "replay", "learn", "hil", "campaign", "dataset", "train", "evaluate",
            "classify", "info", "figure")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canmon", description="Sensor-fault monitor for aero-engine CAN buses.")
    parser.add_argument("--version", action="version", version=f"canmon {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="<command>", parser_class=CommandParser)
    sub.required = True
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"canmon.cli.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"canmon.cli.{name}":
                continue  # not written yet
            raise
        module.add_subparser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)  # argparse's own output (--help) ignores a closed stdout
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not as a traceback at the interpreter's exit
        return code
    except BrokenPipeError:  # stdout's reader went away (`canmon replay x.log | head -1`)
        if args.debug:
            raise
        stdout_to_devnull()
        return EXIT_BROKEN_PIPE
    except CanmonError as e:
        if args.debug:
            raise
        print(f"canmon {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
