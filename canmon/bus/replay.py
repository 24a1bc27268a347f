"""Replay: a recorded log -> the monitor core -> output frames (a log) and a report.

Reading is batched (``canmon.bus.logs``), the core is fed whole batches (its fast path); with
``realtime`` the frames are paced by python-can's ``MessageSync`` and fed one by one. Both give
the same flags: the core depends only on the frames.

`no_sensor_frame` and `unused_input` say what a log held that the monitor could not use; ``canmon
replay`` prints them, and ``canmon replay`` of several logs (`canmon.fleet`) puts the first in a failed row.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from canmon.bus.codec import SENSOR_MESSAGES
from canmon.bus.logs import FrameBatch, LogFile, LogStats, LogWriter, open_log
from canmon.monitor import Monitor

_IDS_SHOWN = 8  # most frequent IDs named in a message about the input


@dataclass
class ReplayResult:
    stats: LogStats
    output_frames: int
    wall_s: float
    span_s: float  # frame time covered by the log
    summary: dict[str, Any] = field(default_factory=dict)
    ids_seen: dict[int, int] = field(default_factory=dict)  # arbitration ID -> frames with it, in the input

    @property
    def speed(self) -> float:
        """x real time."""
        return self.span_s / self.wall_s if self.wall_s > 0 else float("inf")

    def report(self) -> dict[str, Any]:
        s = self.stats
        return {
            "input": {"path": s.path, "format": s.format, "lines": s.lines, "frames": s.frames,
                      "skipped": s.skipped, "malformed": s.malformed_count,
                      "malformed_lines": [{"line": b.line_number, "reason": b.reason, "text": b.text}
                                          for b in s.malformed[:1000]]},
            "output_frames": self.output_frames,
            "span_s": self.span_s,
            "wall_s": self.wall_s,
            "x_realtime": self.speed,
            **self.summary,
        }


def replay(monitor: Monitor, path: str | Path | LogFile, *, writer: LogWriter | None = None,
           realtime: bool = False, on_output: Callable[[list[can.Message]], None] | None = None,
           on_progress: Callable[[int], None] | None = None,
           on_input: Callable[[FrameBatch], None] | None = None) -> ReplayResult:
    """Feed the log at ``path`` (or a `LogFile` opened already, not yet read) to ``monitor``.

    ``on_output`` is given the frames the monitor sends, ``on_input`` each batch of the log as it is read,
    ``on_progress`` the frames fed so far after each batch (each frame with ``realtime``)."""
    t0 = time.perf_counter()
    n_out = fed = 0
    first = last = None
    ids: Counter[int] = Counter()
    with path if isinstance(path, LogFile) else open_log(path) as log:
        batches = _observed(log, on_input)
        if realtime:
            frames = (msg for batch in batches for msg in batch.to_messages())
            for msg in can.MessageSync(frames, timestamps=True, gap=0.0):
                ids[msg.arbitration_id] += 1
                n_out += _emit(monitor.feed(msg), writer, on_output)
                first = msg.timestamp if first is None else first
                last = msg.timestamp
                fed += 1
                if on_progress is not None:
                    on_progress(fed)
        else:
            for batch in batches:
                values, counts = np.unique(batch.arbitration_id, return_counts=True)
                ids.update(dict(zip(values.tolist(), counts.tolist(), strict=True)))
                out = monitor.feed_batch(batch)
                n_out += _emit(out, writer, on_output)
                if len(batch):
                    first = float(batch.timestamp[0]) if first is None else first
                    last = float(batch.timestamp[-1])
                fed += len(batch)
                if on_progress is not None:
                    on_progress(fed)
        stats = log.stats
    wall = time.perf_counter() - t0
    span = float(last - first) if first is not None and last is not None else 0.0
    return ReplayResult(stats, n_out, wall, span, monitor.summary(), dict(ids))


def _observed(log: LogFile, on_input: Callable[[FrameBatch], None] | None) -> Iterator[FrameBatch]:
    for batch in log:
        if on_input is not None:
            on_input(batch)
        yield batch


def _emit(out: list[can.Message], writer: LogWriter | None,
          on_output: Callable[[list[can.Message]], None] | None) -> int:
    if writer is not None:
        for m in out:
            writer.write(m)
    if on_output is not None and out:
        on_output(out)
    return len(out)


def id_text(can_id: int) -> str:
    """An arbitration ID as candump writes it: 3 hex digits, 8 for an extended one."""
    return f"0x{can_id:03X}" if can_id <= 0x7FF else f"0x{can_id:08X}"


def ids_seen_text(ids: dict[int, int], names: dict[int, str]) -> str:
    """The most frequent IDs with their counts, canmon's by name: '0x180 SensorHealth x200, 0x1A0 x20
    (and 4 more)'."""
    top = sorted(ids.items(), key=lambda kv: (-kv[1], kv[0]))
    text = ", ".join(f"{id_text(i)}{' ' + names[i] if i in names else ''} x{n}" for i, n in top[:_IDS_SHOWN])
    return text + (f" (and {len(top) - _IDS_SHOWN} more)" if len(top) > _IDS_SHOWN else "")


def sensor_ids(monitor: Monitor) -> dict[int, str]:
    return {monitor.codec.frame_ids[name]: name for name in SENSOR_MESSAGES}


def canmon_ids(monitor: Monitor) -> dict[int, str]:
    return {i: name for name, i in monitor.codec.frame_ids.items()}


def no_sensor_frame(result: ReplayResult, monitor: Monitor) -> str | None:
    """What the log held, when the monitor accepted none of its frames as a sensor frame; else None."""
    c, s = monitor.counters, result.stats
    if c.sensor_frames:
        return None
    sensors = sensor_ids(monitor)
    wanted = ", ".join(f"{name} {id_text(i)}" for i, name in sorted(sensors.items()))
    text = (f"log '{s.path}' holds no usable canmon sensor frame ({wanted}): {s.lines} lines read, "
            f"{s.frames} frames ({s.skipped} lines skipped, {s.malformed_count} malformed)")
    if s.lines == 0 and s.frames == 0:
        return text + "; the file is empty"
    unread = [b for b in (s.malformed[0] if s.malformed else None, s.first_skipped) if b is not None]
    if unread:
        first = min(unread, key=lambda b: b.line_number)
        text += f"; first line not read as a frame: {first}"
    if not result.ids_seen:
        return text + "; no frame read"
    text += f"; IDs seen: {ids_seen_text(result.ids_seen, canmon_ids(monitor))}"
    with_sensor_id = sum(n for i, n in result.ids_seen.items() if i in sensors)
    if with_sensor_id:
        rejected = {"crc errors": c.crc_errors, "dlc errors": c.dlc_errors, "range errors": c.range_errors,
                    "duplicates": c.duplicates, "bad timestamps": c.bad_timestamps,
                    "extended, remote, error or FD frames": c.ignored}
        why = ", ".join(f"{k} {v}" for k, v in rejected.items() if v)
        text += f"; {with_sensor_id} frames carry a sensor ID, none accepted ({why or 'none counted'})"
    return text


def unused_input(result: ReplayResult, monitor: Monitor) -> str | None:
    """A line of counts when the log held sensor frames and also malformed lines or frames that are not
    canmon's. Skipped lines alone say nothing (an ASC header, a comment): they are only counted."""
    c, s = monitor.counters, result.stats
    foreign = c.unknown_ids + c.ignored
    if not (s.malformed_count or foreign):
        return None
    text = (f"{s.path}: {c.sensor_frames} of {s.frames} frames in {s.lines} lines used as sensor frames; "
            f"not used: {s.skipped} lines skipped, {s.malformed_count} malformed")
    if foreign:
        known = canmon_ids(monitor)
        others = {i: n for i, n in result.ids_seen.items() if i not in known}
        text += f", {foreign} frames not canmon's sensor frames (IDs: {ids_seen_text(others, known)})"
    return text
