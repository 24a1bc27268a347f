"""Which CAN bus a command opens, found as every python-can tool finds it (``can.util.load_config``):
the command line's -i/-c first, then python-can's ``can.rc``, its environment variables
(``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_CONFIG``) and its config files (``~/.canrc``,
``/etc/can.conf`` ...), and only where none names an interface canmon's default, ``virtual:canmon``.
Where each part came from is kept, so that the terminal can say it: a monitor and an emulator that
found different buses hear nothing of each other, silently."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import can
import can.util

from canmon.errors import CanmonError

DEFAULT_INTERFACE = "virtual"
# canmon's channel for an interface none of the sources gave a channel for
DEFAULT_CHANNELS: dict[str, str] = {"virtual": "canmon", "socketcan": "vcan0"}
DEFAULT_ORIGIN = "canmon's default: no -i/--interface, CAN_INTERFACE or python-can config file names a bus"
_FLAGS = {"interface": "-i/--interface", "channel": "-c/--channel"}
_ENV = {"interface": "CAN_INTERFACE", "channel": "CAN_CHANNEL"}


@dataclass(frozen=True)
class BusChoice:
    """The bus to open: ``kwargs`` for ``can.Bus`` and where its interface and channel came from."""

    kwargs: dict[str, Any]
    origin: dict[str, str]  # "interface" / "channel" -> the flag, variable or file that gave it

    @property
    def interface(self) -> str:
        return str(self.kwargs["interface"])

    @property
    def channel(self) -> object:
        return self.kwargs.get("channel")

    @property
    def name(self) -> str:
        """'virtual:canmon', 'socketcan:vcan0', 'remote:ws://127.0.0.1:5000/'."""
        return f"{self.interface}:{self.channel}"

    def where(self) -> str:
        """Where it came from: 'from ~/.canrc', 'interface from -i/--interface, channel from CAN_CHANNEL'."""
        i = self.origin["interface"]
        c = self.origin.get("channel", i)
        return f"from {i}" if i == c else f"interface from {i}, channel from {c}"


def _origin(key: str, given: dict[str, Any]) -> str | None:
    """The first source, in ``can.util.load_config``'s order, that sets ``key``; None: none does."""
    if given.get(key) is not None:
        return _FLAGS.get(key, key)
    if can.rc.get(key) or (key == "interface" and can.rc.get("bustype")):
        return "python-can's can.rc"
    if key in can.util.load_environment_config():
        return _ENV[key] if os.environ.get(_ENV[key]) else "CAN_CONFIG"
    found = None
    for path in can.util.CONFIG_FILES:  # read in this order, a later file replacing an earlier one's values
        cfg = can.util.load_file_config(os.path.expanduser(path))
        if cfg.get(key) or (key == "interface" and cfg.get("bustype")):
            found = path
    return found


def resolve_bus(given: dict[str, Any]) -> BusChoice:
    """The bus for ``can.Bus`` keyword arguments ``given`` (the command line's), completed from
    python-can's config sources, else canmon's default; a `CanmonError` names an unknown interface and
    where it came from."""
    given = {k: v for k, v in given.items() if v is not None or k not in ("interface", "channel")}
    origin: dict[str, str] = {}
    interface_from = _origin("interface", given)
    if interface_from is None:  # nothing names a bus: canmon's own, in-process one
        given["interface"] = DEFAULT_INTERFACE
        interface_from = DEFAULT_ORIGIN
    origin["interface"] = interface_from
    try:
        config = dict(can.util.load_config(config=dict(given)))
    except can.exceptions.CanInterfaceNotImplementedError as e:
        raise CanmonError(f"{e} (from {interface_from}); python-can knows "
                          f"{', '.join(sorted(can.util.VALID_INTERFACES))}") from None
    channel_from = _origin("channel", given)
    if config.get("channel") is None and config["interface"] in DEFAULT_CHANNELS:
        config["channel"] = DEFAULT_CHANNELS[config["interface"]]
        channel_from = interface_from if interface_from == DEFAULT_ORIGIN \
            else f"canmon's default for {config['interface']}"
    if channel_from is not None:
        origin["channel"] = channel_from
    # can.Bus completes the rest (bitrate ...) from the same sources itself: give it what was given
    return BusChoice({**given, "interface": config["interface"], "channel": config.get("channel")}, origin)
