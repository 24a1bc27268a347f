"""The live terminal table (rich): per channel value, last window class, health; frame counters."""

from __future__ import annotations

from rich.table import Table

from canmon.channels import CHANNELS
from canmon.health import Health
from canmon.monitor import Monitor

STYLE = {Health.normal: "green", Health.not_available: "dim", Health.signal_lost: "magenta"}


def table(monitor: Monitor, title: str = "canmon") -> Table:
    c = monitor.counters
    t = Table(title=f"{title}  t={monitor.clock if monitor.clock > 0 else 0:.2f}s  {monitor.state().name}",
              caption=f"frames {c.frames}  accepted {c.sensor_frames}  crc {c.crc_errors}  dlc {c.dlc_errors}  "
                      f"counter {c.counter_errors}  dup {c.duplicates}  unknown {c.unknown_ids}  "
                      f"timeouts {c.timeouts}  windows {c.windows_classified}")
    for col in ("channel", "value", "unit", "window class", "health"):
        t.add_column(col, justify="right" if col == "value" else "left")
    for i, ch in enumerate(CHANNELS):
        h = monitor.health[i]
        style = STYLE.get(h, "bold red")
        t.add_row(ch.name, f"{monitor.last_value[i]:.2f}", ch.unit, monitor.last_class[i].name,
                  f"[{style}]{h.name}[/{style}]")
    return t
