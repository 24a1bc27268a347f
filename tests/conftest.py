"""Shared fixtures: a fixture that fails a test which leaks a python-can bus (as python-can's own)."""

from __future__ import annotations

import gc
import itertools
from collections.abc import Iterator

import can
import pytest

_names = itertools.count()


@pytest.fixture
def channel_name() -> str:
    """A fresh virtual-bus channel name, so tests never hear each other."""
    return f"test-{next(_names)}"


@pytest.fixture(autouse=True)
def no_leaked_virtual_buses() -> Iterator[None]:
    from can.interfaces import virtual

    before = {k: len(v) for k, v in virtual.channels.items()}
    yield
    gc.collect()
    leaked = {k: len(v) - before.get(k, 0) for k, v in virtual.channels.items() if len(v) > before.get(k, 0)}
    assert not leaked, f"test leaked open virtual buses: {leaked}"


def virtual_bus(channel: str, **kwargs: object) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, **kwargs)


def candump_screen_lines(msgs: list[can.Message], timing: str) -> list[str]:
    """The frames as ``candump -t<timing> -x`` prints them on screen (can-utils' candump.c and lib.c)."""
    out, first, last = [], None, None
    for m in msgs:
        micros = round(m.timestamp * 1e6)
        first = micros if first is None else first
        since = {"a": micros, "z": micros - first, "d": micros - (micros if last is None else last)}[timing]
        last = micros
        sec, usec = divmod(since, 1_000_000)
        ts = f"({sec:010d}.{usec:06d})" if timing == "a" else f"({sec:03d}.{usec:06d})"
        can_id = f"{m.arbitration_id:08X}" if m.is_extended_id else f"     {m.arbitration_id:03X}"
        extra = (f"{'RX' if m.is_rx else 'TX'} {'B' if m.bitrate_switch else '-'} "
                 f"{'E' if m.error_state_indicator else '-'}")
        if m.is_remote_frame:
            body = f"[{m.dlc}]  remote request"
        elif m.is_fd:
            body = f"[{len(m.data):02d}] " + "".join(f" {b:02X}" for b in m.data)
        else:
            body = f"[{len(m.data)}] " + "".join(f" {b:02X}" for b in m.data)
            if len(m.data) <= 8:
                body += " " * (3 * (8 - len(m.data)) + 3) + "'" + "".join(
                    chr(b) if 0x1F < b < 0x7F else "." for b in m.data) + "'"
        out.append(f"{ts}  {m.channel}  {extra}  {can_id}  {body}")
    return out


def dbc_without_load(text: str) -> str:
    """The DBC text as it was before MonitorLoad (0x182 = 386) was added."""
    out, skip = [], False
    for line in text.splitlines(keepends=True):
        skip = skip or line.startswith("BO_ 386 ")
        if skip:
            skip = line.strip() != ""
            continue
        if " 386 " not in line:
            out.append(line)
    return "".join(out)
