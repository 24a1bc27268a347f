"""The end of a run on the terminal (``canmon replay``, ``canmon monitor``): what the JSON report holds, in
short lines. The frames accepted and every error by kind (counts of zero left out: 'errors: none'), the
frames that were not sensor frames, what the clock met (timestamps backwards, long silences), every signal
lost, and each channel's first confirmed fault with its class and flight time (`canmon.cli._times`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING

from canmon.cli._times import flight_s

if TYPE_CHECKING:
    from canmon.monitor import Monitor

__all__ = ["count_lines", "fault_lines", "lost_lines", "summary_lines"]

# Counters' fields that are errors: the frame rejected, or frames lost before it (counter errors)
# (the live table's names for them: canmon.cli.display)
ERRORS = (("crc_errors", "crc"), ("dlc_errors", "dlc"), ("range_errors", "range"), ("counter_errors", "counter"),
          ("duplicates", "duplicates"), ("bad_timestamps", "bad timestamps"))
SHOWN = 8  # signal losses (grouped) and later faults listed; the rest are counted, the report has them


def summary_lines(monitor: Monitor, ids_seen: Mapping[int, int] | None = None) -> list[str]:
    """The summary's lines; ``ids_seen`` (arbitration ID -> frames, where the input was counted, as a
    replay's is) names the IDs of the frames that are not canmon's."""
    return [*count_lines(monitor, ids_seen), *lost_lines(monitor), *fault_lines(monitor)]


def count_lines(monitor: Monitor, ids_seen: Mapping[int, int] | None = None) -> list[str]:
    """'sensor frames accepted: 8,997 of 9,600; errors: crc 2, counter 1', then a line of
    the other frames and one of what the clock met, each where it has something to say."""
    c = monitor.counters
    errors = ", ".join(f"{label} {getattr(c, name):,}" for name, label in ERRORS if getattr(c, name))
    lines = [f"sensor frames accepted: {c.sensor_frames:,} of {c.frames:,}; errors: {errors or 'none'}"]
    other = []
    if c.unknown_ids:
        other.append(f"{c.unknown_ids:,} with unknown IDs{_ids_of_others(monitor, ids_seen)}")
    for n, what in ((c.ignored, "extended, remote, error or CAN FD frames"),
                    (c.echoes, "the monitor's own (SensorHealth, MonitorStatus, MonitorLoad)"),
                    (c.commands, "FaultInject / FaultClear"), (c.reset_frames, "MonitorReset (obeyed)")):
        if n:
            other.append(f"{n:,} {what}")
    if other:
        lines.append("other frames: " + "; ".join(other))
    clock = []
    if c.timestamps_backwards:
        clock.append(f"{_n(c.timestamps_backwards, 'timestamp')} backwards (each taken at the time before it)")
    if c.gaps_skipped:
        from canmon.monitor.clock import SILENCE_S

        clock.append(f"{_n(c.gaps_skipped, 'silence')} of over {SILENCE_S:g} s without any frame (skipped over)")
    if clock:
        lines.append("time: " + "; ".join(clock))
    return lines


def _n(count: int, thing: str) -> str:
    return f"{count:,} {thing}{'s' * (count != 1)}"


def _ids_of_others(monitor: Monitor, ids_seen: Mapping[int, int] | None) -> str:
    if not ids_seen:
        return ""
    from canmon.bus.replay import canmon_ids, ids_seen_text

    known = canmon_ids(monitor)
    others = {i: n for i, n in ids_seen.items() if i not in known}
    return f" ({ids_seen_text(others, known)})" if others else ""


def lost_lines(monitor: Monitor) -> list[str]:
    """Every signal lost, the channels lost together on one line: 'signal lost: T45 T5 P5 t=8.10-10.05 s
    (1.95 s)', or '... t=20.00 s to the end (10.00 s)' for one lost still."""
    groups: dict[tuple[float, float | None], list[str]] = {}
    for s in monitor.signal_lost:
        groups.setdefault((s.start, s.end), []).append(s.channel)
    lines = [f"signal lost: {' '.join(chans)} {_period(monitor, start, end)}"
             for (start, end), chans in list(groups.items())[:SHOWN]]
    if len(groups) > SHOWN:
        lines.append(f"signal lost: {len(groups) - SHOWN} more times (the report has every one)")
    return lines


def _period(monitor: Monitor, start: float, end: float | None) -> str:
    t0 = flight_s(monitor, start)
    if end is not None:
        return f"t={t0:.2f}-{flight_s(monitor, end):.2f} s ({end - start:.2f} s)"
    last = monitor.clock if math.isfinite(monitor.clock) else start
    return f"t={t0:.2f} s to the end ({last - start:.2f} s)"


def fault_lines(monitor: Monitor) -> list[str]:
    """Each channel's first confirmed fault (class, flight time) and final health, one row each; then
    the faults confirmed after a channel's first (after a MonitorReset)."""
    from canmon.channels import NAMES

    first: dict[str, tuple[str, float]] = {}
    later = []
    for d in monitor.detections:
        if d.channel in first:
            later.append(f"{d.channel} {d.health.name} t={flight_s(monitor, d.time):.2f}")
        else:
            first[d.channel] = (d.health.name, flight_s(monitor, d.time))
    lines = [f"{'channel':8s} {'first confirmed fault':24s} {'t, s':>12s}  final health"]
    for i, ch in enumerate(NAMES):
        what, when = first[ch] if ch in first else ("-", math.nan)
        lines.append(f"{ch:8s} {what:24s} {'' if math.isnan(when) else f'{when:.2f}':>12s}  {monitor.health[i].name}")
    if later:
        lines.append("confirmed later: " + ", ".join(later[:SHOWN])
                     + (f" and {len(later) - SHOWN} more (the report has every one)" if len(later) > SHOWN else ""))
    return lines

