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
