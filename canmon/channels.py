"""The nine engine sensor channels: the one source of truth for names, units, ranges and messages.

The DBC (``dbc/engine.dbc``) is generated from this table by ``tools/build/make_dbc.py`` and checked
against it by ``tests/test_dbc.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Channel:
    name: str
    description: str
    unit: str
    lo: float
    hi: float
    message: str  # the DBC message that carries it

    @property
    def range(self) -> float:
        """R = hi - lo: fault sizes and noise are fractions of it."""
        return self.hi - self.lo


# Ranges chosen so that the whole flight envelope of the engine model (ground to 6 km, Mach 0 to
# 0.6, idle to maximum power) stays at least 9 % of R clear of both rails (tests/test_engine.py),
# so that a short circuit (within 5 % of lo) or an open circuit (within 3 % of hi) is never normal.
CHANNELS: tuple[Channel, ...] = (
    Channel("PLA", "power lever angle", "deg", 0.0, 120.0, "EngineSensors1"),
    Channel("T1", "compressor inlet total temperature", "K", 200.0, 350.0, "EngineSensors1"),
    Channel("NL", "gas generator speed", "%", 0.0, 120.0, "EngineSensors1"),
    Channel("NH", "power turbine speed", "%", 0.0, 120.0, "EngineSensors2"),
    Channel("T25", "compressor interstage temperature", "K", 200.0, 700.0, "EngineSensors2"),
    Channel("P3", "compressor delivery pressure", "kPa", 0.0, 2500.0, "EngineSensors2"),
    Channel("T45", "power turbine inlet temperature", "K", 300.0, 1500.0, "EngineSensors3"),
    Channel("T5", "exhaust gas temperature", "K", 300.0, 1300.0, "EngineSensors3"),
    Channel("P5", "exhaust pressure", "kPa", 20.0, 200.0, "EngineSensors3"),
)

NAMES: tuple[str, ...] = tuple(c.name for c in CHANNELS)
BY_NAME: dict[str, Channel] = {c.name: c for c in CHANNELS}
INDEX: dict[str, int] = {c.name: i for i, c in enumerate(CHANNELS)}
LO = np.array([c.lo for c in CHANNELS])
HI = np.array([c.hi for c in CHANNELS])
RANGE = HI - LO

SAMPLE_RATE_HZ = 100.0
DT = 1.0 / SAMPLE_RATE_HZ


def channel(name: str) -> Channel:
    """Look a channel up by name, with an error that lists the valid names."""
    try:
        return BY_NAME[name]
    except KeyError:
        from canmon.errors import CanmonError

        raise CanmonError(f"unknown channel {name!r}: expected one of {', '.join(NAMES)}") from None


def messages() -> dict[str, tuple[Channel, ...]]:
    """Sensor message name -> its channels, in signal order."""
    out: dict[str, list[Channel]] = {}
    for c in CHANNELS:
        out.setdefault(c.message, []).append(c)
    return {k: tuple(v) for k, v in out.items()}
