"""Helpers shared by subcommands: python-can's own bus flags, signals, log writers."""

from __future__ import annotations

import argparse
import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

import can
import can.cli

from canmon.errors import CanmonError

DEFAULT_INTERFACE = "virtual"
DEFAULT_CHANNELS = {"virtual": "canmon", "socketcan": "vcan0"}


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's -i/-c/-b (and --fd, --bus-kwargs ...) flags, default interface ``virtual``."""
    can.cli.add_bus_arguments(parser)


def open_bus(args: argparse.Namespace, **kwargs: Any) -> can.BusABC:
    """The bus the flags name; ``virtual`` by default, ``vcan0`` by default for socketcan."""
    ns = argparse.Namespace(**vars(args))
    if "interface" not in ns:
        ns.interface = DEFAULT_INTERFACE
    if "channel" not in ns and ns.interface in DEFAULT_CHANNELS:
        ns.channel = DEFAULT_CHANNELS[ns.interface]
    where = f"interface={ns.interface!r} channel={getattr(ns, 'channel', None)!r}"
    try:
        return can.cli.create_bus_from_namespace(ns, **kwargs)
    except argparse.ArgumentError as e:
        cause = e.__cause__ or e
        raise CanmonError(f"cannot open bus {where}: {cause}") from None
    except Exception as e:  # whatever the interface raises (refused connection, missing driver, ...)
        raise CanmonError(f"cannot open bus {where}: {type(e).__name__}: {e}") from e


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
