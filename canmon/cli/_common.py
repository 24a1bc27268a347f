"""Helpers shared by subcommands: arguments defined when a command runs, python-can's own bus flags,
output paths checked before a run, a closed stdout, signals."""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canmon.errors import CanmonError

if TYPE_CHECKING:
    import can

    from canmon.bus.config import BusChoice

#: The status after stdout's reader closed the pipe: 128 + SIGPIPE, what a shell reports for a C tool
#: (`yes | head -1`), so that `set -o pipefail` sees the output was cut; the run itself had finished
#: (what it writes to files is complete: the replay's report is written before its summary is printed).
EXIT_BROKEN_PIPE = 141


def stdout_to_devnull() -> None:
    """Point stdout at /dev/null, so the interpreter's last flush of what was left does not fail too."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, ValueError, io.UnsupportedOperation):  # not a file (a test's capture)
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


class CommandParser(argparse.ArgumentParser):
    """A subcommand's parser that is given its arguments the first time it parses or prints its usage:
    ``canmon --help`` lists every command without defining (and importing) what each one takes, and
    ``canmon info`` defines only its own arguments (``emulate`` and ``monitor`` need python-can for theirs)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._define: Callable[[argparse.ArgumentParser], object] | None = None

    def define_later(self, define: Callable[[argparse.ArgumentParser], object]) -> None:
        self._define = define

    def _defined(self) -> None:
        define, self._define = self._define, None
        if define is not None:
            define(self)

    def parse_known_args(self, args: Sequence[str] | None = None,  # type: ignore[override]
                         namespace: argparse.Namespace | None = None) -> tuple[argparse.Namespace, list[str]]:
        self._defined()
        return super().parse_known_args(args, namespace)

    def format_usage(self) -> str:
        self._defined()
        return super().format_usage()

    def format_help(self) -> str:
        self._defined()
        return super().format_help()


def define_arguments(parser: argparse.ArgumentParser, define: Callable[[argparse.ArgumentParser], object]) -> None:
    """Have ``define(parser)`` add a command's arguments when the command is used (at once for a parser
    that is not a :class:`CommandParser`)."""
    if isinstance(parser, CommandParser):
        parser.define_later(define)
    else:
        define(parser)


def output_path(path: Path, flag: str) -> Path:
    """Check, before a run, that ``path`` (given with ``flag``) can be written: its folder is created
    where missing; a folder in its place or an unwritable folder is a `CanmonError` naming both."""
    if path.is_dir():
        raise CanmonError(f"{flag} '{path}' is a folder; give a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CanmonError(f"cannot create the folder of {flag} '{path}': {e.strerror or e}") from None
    if not os.access(path.parent, os.W_OK):
        raise CanmonError(f"cannot write {flag} '{path}': folder '{path.parent}' is not writable")
    return path


def write_output(path: Path, text: str, flag: str) -> None:
    """Write ``text`` to ``path`` (given with ``flag``); an I/O error is a `CanmonError` naming both."""
    try:
        path.write_text(text)
    except OSError as e:
        raise CanmonError(f"writing {flag} '{path}' failed: {e.strerror or e}") from None


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's -i/-c/-b (and --fd, --bus-kwargs ...) flags; without -i, the bus python-can's
    config names (CAN_INTERFACE, ~/.canrc ...), else ``virtual:canmon`` (canmon.bus.config)."""
    import can.cli

    can.cli.add_bus_arguments(parser)


# the namespace's python-can bus flags (can.cli.create_bus_from_namespace reads the same ones)
_BUS_FLAGS = ("channel", "interface", "bitrate", "fd", "data_bitrate", "can_filters", "timing")


def bus_choice(args: argparse.Namespace, **kwargs: Any) -> BusChoice:
    """The bus the flags name, else python-can's config, else canmon's default, with where it came from."""
    from canmon.bus.config import resolve_bus

    given: dict[str, Any] = {"single_handle": True, **kwargs}
    given.update({k: getattr(args, k) for k in _BUS_FLAGS if k in args})
    given.update(getattr(args, "bus_kwargs", None) or {})
    return resolve_bus(given)


def open_bus(choice: BusChoice) -> can.BusABC:
    """Open the bus ``choice`` names; a failure is a `CanmonError` naming the bus and where it came from."""
    import can

    where = f"interface={choice.interface!r} channel={choice.channel!r}"
    try:
        return can.Bus(**choice.kwargs)
    except Exception as e:  # whatever the interface raises (refused connection, missing driver, ...)
        raise CanmonError(f"cannot open bus {where}: {type(e).__name__}: {e} (bus {choice.where()})") from e


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An Event set by SIGTERM (and SIGINT), so loops end cleanly and flush their logs."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    old = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}

    def handler(signum: int, frame: object) -> None:
        # Event.set takes the event's lock, and the main thread holds it for a moment in each
        # stop.wait(): a signal landing then would make set() wait on its own thread's lock for good
        # (a hang after SIGTERM). A thread of its own sets it once the wait lets go.
        threading.Thread(target=stop.set, name="canmon-stop", daemon=True).start()

    for s in old:
        signal.signal(s, handler)
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)
