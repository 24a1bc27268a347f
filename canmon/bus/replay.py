"""Replay: a recorded log -> the monitor core -> output frames (a log) and a report.

Reading is batched (``canmon.bus.logs``), the core is fed whole batches (its fast path); with
``realtime`` the frames are paced by python-can's ``MessageSync`` and fed one by one. Both give
the same flags: the core depends only on the frames.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from canmon.bus.logs import LogFile, LogStats, LogWriter, open_log
from canmon.monitor import Monitor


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
           realtime: bool = False, on_output: Callable[[list[can.Message]], None] | None = None) -> ReplayResult:
    """Feed the log at ``path`` (or a `LogFile` opened already, not yet read) to ``monitor``."""
    t0 = time.perf_counter()
    n_out = 0
    first = last = None
    ids: Counter[int] = Counter()
    with path if isinstance(path, LogFile) else open_log(path) as log:
        if realtime:
            for msg in can.MessageSync(log.messages(), timestamps=True, gap=0.0):
                ids[msg.arbitration_id] += 1
                n_out += _emit(monitor.feed(msg), writer, on_output)
                first = msg.timestamp if first is None else first
                last = msg.timestamp
        else:
            for batch in log:
                values, counts = np.unique(batch.arbitration_id, return_counts=True)
                ids.update(dict(zip(values.tolist(), counts.tolist(), strict=True)))
                out = monitor.feed_batch(batch)
                n_out += _emit(out, writer, on_output)
                if len(batch):
                    first = float(batch.timestamp[0]) if first is None else first
                    last = float(batch.timestamp[-1])
        stats = log.stats
    wall = time.perf_counter() - t0
    span = float(last - first) if first is not None and last is not None else 0.0
    return ReplayResult(stats, n_out, wall, span, monitor.summary(), dict(ids))


def _emit(out: list[can.Message], writer: LogWriter | None,
          on_output: Callable[[list[can.Message]], None] | None) -> int:
    if writer is not None:
        for m in out:
            writer.write(m)
    if on_output is not None and out:
        on_output(out)
    return len(out)
