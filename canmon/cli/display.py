"""The live terminal table (rich): per channel value, last window class, health; frame counters."""

from __future__ import annotations

import math

from rich.table import Table

from canmon.channels import CHANNELS
from canmon.cli._times import flight_s, start_header
from canmon.health import Health
from canmon.monitor import Monitor

STYLE = {Health.normal: "green", Health.not_available: "dim", Health.signal_lost: "magenta"}


def table(monitor: Monitor, title: str = "canmon") -> Table:
    """The table; its title has the time in seconds since the first sensor frame, and what t=0 is."""
    c = monitor.counters
    start = monitor.intake.start
    when = "t=0.00s" if start is None or not math.isfinite(monitor.clock) else \
        f"t={flight_s(monitor, monitor.clock):.2f}s ({start_header(start).split('; ')[0]})"
    state = monitor.state().name + (f": {c.hops_skipped} hops skipped" if monitor.shedding else "")
    t = Table(title=f"{title}  {when}  {state}",
              caption=f"frames {c.frames}  accepted {c.sensor_frames}  crc {c.crc_errors}  dlc {c.dlc_errors}  "
                      f"counter {c.counter_errors}  dup {c.duplicates}  unknown {c.unknown_ids}  "
                      f"timeouts {c.timeouts}  windows {c.windows_classified}  hops skipped {c.hops_skipped}  "
                      f"dropped {monitor.frames_dropped}")
    for col in ("channel", "value", "unit", "window class", "health"):
        t.add_column(col, justify="right" if col == "value" else "left")
    for i, ch in enumerate(CHANNELS):
        h = monitor.health[i]
        style = STYLE.get(h, "bold red")
        t.add_row(ch.name, f"{monitor.last_value[i]:.2f}", ch.unit, monitor.last_class[i].name,
                  f"[{style}]{h.name}[/{style}]")
    return t
