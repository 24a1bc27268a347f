"""Frame times on the terminal as flight time: seconds since the monitor's first sensor frame (where its
clock starts: ``Intake.start``), that frame's own time said once, in the header. Reports (JSON) keep the
frames' own, absolute times, as the logs and the bus frames do."""

from __future__ import annotations

import datetime as dt
import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from canmon.monitor import Monitor

# A first timestamp from 1e9 s after the epoch (2001-09-09) on is a wall-clock time: python-can stamps
# live frames with time.time(), and `canmon emulate` in real time does. An earlier one is a log's own
# clock (`canmon emulate --fast` starts at 0, as candump -td / -tz do), not a date.
WALL_CLOCK_FROM = 1e9


def flight_s(monitor: Monitor, t: float) -> float:
    """Frame time ``t`` as seconds since the monitor's first sensor frame (``t`` itself before one)."""
    start = monitor.intake.start
    return t - start if start is not None else t


def start_header(start: float) -> str:
    """What t=0 is, once: 't=0 is the first sensor frame, 2027-01-15 08:00:00.000 UTC'."""
    if math.isfinite(start) and start >= WALL_CLOCK_FROM:
        when = dt.datetime.fromtimestamp(start, dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]
        return f"t=0 is the first sensor frame, {when} UTC; times are seconds since it"
    return (f"t=0 is the first sensor frame, at {start:.3f} s of the log's own clock (not a wall-clock time); "
            "times are seconds since it")
