"""The frame clock: a grid of ticks every 50 ms of frame time (``TICK_S``). A tick at time b is
processed once a frame with timestamp >= b has been seen; ticks long after the latest frame are
skipped, so that a silence of hours never builds its ticks."""

from __future__ import annotations

import numpy as np

from canmon.monitor.config import TICK_US
from canmon.monitor.intake import Stream

SILENCE_S = 2.0  # ticks this long after the latest frame of any kind are skipped
DENSE_TICKS = 1 << 16  # an advance over more ticks than this never builds the skipped ones (~55 min)


def candidate_ticks(first: int, last: int, seen: np.ndarray) -> np.ndarray:
    """Ticks first..last that may be within ``SILENCE_S`` after a frame (all of them unless the
    range is long), so that a gap of hours or years never builds its skipped ticks."""
    if last - first < DENSE_TICKS:
        return np.arange(first, last + 1, dtype=np.int64)
    per_s = 1e6 / TICK_US
    s = np.sort(seen[np.isfinite(seen)])
    lo = np.floor(s * per_s).astype(np.int64) - 1  # one tick of margin each side: the exact
    hi = np.floor((s + SILENCE_S) * per_s).astype(np.int64) + 1  # test runs on these afterwards
    head = np.floor(seen[0] * per_s) + 1 if np.isfinite(seen[0]) else first - 1  # ticks up to the clock
    lo = np.maximum(np.concatenate([[first], lo]), first)
    hi = np.minimum(np.concatenate([[int(head)], hi]), last)
    ok = lo <= hi
    lo, hi = lo[ok], hi[ok]
    if not len(lo):
        return np.empty(0, np.int64)
    reach = np.maximum.accumulate(hi)
    new = np.concatenate([[True], lo[1:] > reach[:-1] + 1])  # lo is sorted: merge overlapping spans
    starts = lo[new]
    ends = reach[np.concatenate([np.flatnonzero(new)[1:] - 1, [len(lo) - 1]])]
    lengths = ends - starts + 1
    return np.repeat(starts - np.cumsum(lengths) + lengths, lengths) + np.arange(int(lengths.sum()))


def silent(st: Stream, before: np.ndarray, tt: np.ndarray, start: float | None, timeout_s: float) -> np.ndarray:
    """Per tick: has the stream had no sample for longer than the timeout?"""
    start = start if start is not None else -np.inf
    last = np.where(before > 0, st.times[np.maximum(before - 1, 0)] if len(st.times) else start, start)
    return tt - last > timeout_s
