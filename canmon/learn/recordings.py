"""Reading a user's recordings for ``canmon learn``: CAN logs -> aligned, checked 100 Hz segments.

Each log is read in chunks with canmon's readers (`canmon.bus.logs.open_log`, any format ``canmon
replay`` reads); its sensor frames are decoded in numpy (`Codec.decode_sensor_batch`) and checked
as the monitor's intake checks them: a frame with a bad CRC or a wrong DLC is rejected, a repeated
counter is a duplicate, a skipped counter a gap. A value beyond its signal's range is not used (the
frame's other values are: a signal that is never valid, a sensor "not available" code, is then an
absent channel, not a file without data). Only the decoded samples are kept, never the frames.

**The sample grid.** Every accepted frame gets a sample index on the ECU's 10 ms cycle:

* within one message, the index advances by the number of cycles between two frames that the 4-bit
  counter allows nearest the clock (``n = d + 16 j`` for a counter step ``d``), so timestamp jitter
  of a few ms does not move a frame, and lost frames are counted exactly;
* a message's *run* ends where the counter and the clock disagree by more than `COUNTER_CLOCK_TOL_S`
  (an ECU restart, a counter reset), where it pauses for more than `RUN_BREAK_S`, and where its time
  goes backwards by more than half a period (a *clock jump*: every message's run ends there);
* each new run is placed against the runs of the other messages already on the grid, comparing
  their phases (time minus index, in periods) as medians over its first `PHASE_FRAMES` frames, so
  jitter averages out and the clock drift between ECU and logger cancels (both sides see it). The
  frames of one cycle share a sample: those sent from `CYCLE_EARLY` periods before EngineSensors1 to
  ``1 - CYCLE_EARLY`` after it (each message's lead in the cycle is measured per file), whether the
  ECU sends its three frames together or staggers them through the cycle.

**Segments** are the maximal runs of consecutive samples where every present channel has a valid
value: a lost sample, a pause, a clock jump end a segment; nothing is interpolated. A channel is
*present* if any recording has a valid value of it; the values of absent channels are NaN. A file
in which a present channel never appears gives no segment (each of its samples lacks that channel),
and its report says so.

Everything is accounted for per file (:class:`FileReport`); the frame counts add up to the frames
read (:meth:`FileReport.accounted`). A file that gives nothing next to files that do is reported;
recordings that give nothing at all raise :class:`RecordingsError` naming each file and what it held.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from canmon.bus.codec import SENSOR_MESSAGES, Codec
from canmon.bus.logs import DEFAULT_CHUNK_LINES, READ_SUFFIXES, BadLine, FrameBatch, open_log
from canmon.bus.logs.formats import format_of
from canmon.channels import CHANNELS, DT, HI, LO, NAMES, SAMPLE_RATE_HZ, messages
from canmon.errors import CanmonError, LogFormatError
from canmon.monitor.config import MAX_TIME_S

__all__ = [
    "COUNTER_CLOCK_TOL_S",
    "CYCLE_EARLY",
    "PHASE_FRAMES",
    "RUN_BREAK_S",
    "FileReport",
    "Progress",
    "Recordings",
    "RecordingsError",
    "Segment",
    "read_recordings",
]

N_CH = len(CHANNELS)
N_MSG = len(SENSOR_MESSAGES)
SAMPLES_PER_HOUR = 3600.0 * SAMPLE_RATE_HZ

# A pause longer than this ends a message's run: its next frame is placed by its phase against the
# other messages, not by its counter. Within a second, logger jitter plus a clock drift of even
# 1000 ppm (1 ms) stays far inside the +-80 ms that the 4-bit counter can resolve.
RUN_BREAK_S = 1.0
# The counter's count of cycles between two frames and the clock's may differ by jitter (a few ms
# per frame, more on loggers that timestamp in bursts): beyond 3 periods they disagree (an ECU that
# restarted, a counter reset, a logger clock that jumped forward), and the run ends there.
COUNTER_CLOCK_TOL_S = 3 * DT
# A message's time going back by more than half a period is no jitter of a 10 ms sender: the
# logger's clock jumped back, and every message's run ends there (a new stretch of the grid).
BACKWARDS_TOL_S = DT / 2
# The frames whose median phase places a new run (1 s): enough that jitter of +-3 ms averages out
# to a small fraction of the half period that would put a frame into the wrong sample.
PHASE_FRAMES = 100
# The messages of one cycle are those sent from this many periods before its first message (EngineSensors1)
# to 1 - this after it: messages sent together (each jittered), or staggered through the cycle to
# spread the bus load, share a sample.
CYCLE_EARLY = 0.25
# A run is placed against another message's run only where that run has at least this many frames
# in the new run's first PHASE_FRAMES (fewer, and one jittered frame could decide the phase).
MIN_REFERENCE_FRAMES = 5
# Clock jumps of the messages within this many frames of one another are one jump of the logger's
# clock (each message sees it at its next frame), so one new epoch, and no cycle is split by it.
JUMP_CLUSTER_ROWS = 4 * N_MSG
MAX_MALFORMED_KEPT = 10  # malformed lines kept per file (the count is complete)

#: ``progress(path, frames_read)``: called after each chunk of a file.
Progress = Callable[[str, int], None]


class RecordingsError(CanmonError):
    """The recordings give no usable sample: the message names every file and what it held."""


@dataclass(eq=False)
class Segment:
    """A maximal stretch of consecutive 10 ms samples of one file, every present channel valid.

    ``values`` (n, 9) are physical units in channel order (``canmon.channels``), NaN for the
    channels absent from the recordings. ``start_time`` is the time of sample 0 on the log's clock
    (seconds, as the log's frames are stamped; jitter averaged out); sample i is at
    ``start_time + i * DT``.
    """

    source: str
    start_time: float
    values: np.ndarray

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.values.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n * DT

    @property
    def end_time(self) -> float:
        """Time just after the last sample (``start_time + n * DT``)."""
        return self.start_time + self.n * DT

    def times(self) -> np.ndarray:
        """(n,) sample times on the log's clock."""
        return self.start_time + np.arange(self.n) * DT


@dataclass
class FileReport:
    """What one recording held, counted like the monitor's intake counts it.

    The frame counts add up: ``frames = accepted + duplicates + crc_errors + dlc_errors +
    unknown_ids + non_sensor + other_frames + bad_timestamps`` (:meth:`accounted`).
    ``range_errors`` are accepted frames of which a value was beyond its signal's range: that value
    is not used (``out_of_range`` per channel), the frame's other values are. ``counter_gaps``
    counts the places where a message lost frames (``lost_samples`` of them in all); ``pauses``,
    ``counter_restarts`` and ``clock_jumps`` count where a message's run ended for a longer pause,
    a counter that disagreed with the clock, or time going backwards. ``timestamps_backwards``
    counts frames stamped earlier than a frame before them (the monitor's count; with jitter the
    three messages of a cycle often are, and that is harmless). ``samples`` / ``segments`` are the
    usable samples and segments under the recordings' present channels; ``missing`` names the
    present channels this file never had.
    """

    path: str
    format: str = ""
    sha256: str = ""
    size_bytes: int = 0
    lines: int = 0
    skipped_lines: int = 0
    malformed: int = 0
    malformed_lines: list[BadLine] = field(default_factory=list)
    frames: int = 0
    accepted: int = 0
    accepted_by_message: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SENSOR_MESSAGES, 0))
    crc_errors: int = 0
    dlc_errors: int = 0
    range_errors: int = 0
    out_of_range: dict[str, int] = field(default_factory=lambda: dict.fromkeys(NAMES, 0))
    duplicates: int = 0
    counter_gaps: int = 0
    lost_samples: int = 0
    pauses: int = 0
    counter_restarts: int = 0
    clock_jumps: int = 0
    timestamps_backwards: int = 0
    unknown_ids: int = 0
    unknown_id_set: set[int] = field(default_factory=set)
    non_sensor: int = 0  # frames of the DBC's other messages (SensorHealth, MonitorStatus, commands)
    other_frames: int = 0  # remote, error, CAN FD and extended frames
    bad_timestamps: int = 0  # not finite or beyond MAX_TIME_S (rejected)
    first_time: float | None = None
    last_time: float | None = None
    segments: int = 0
    samples: int = 0
    missing: tuple[str, ...] = ()
    duplicate_of: str | None = None  # the earlier file with the same sha256 (this one is not read)
    error: str | None = None  # why reading stopped early (what was read before is kept)

    @property
    def span_s(self) -> float:
        """Time from the first to the last frame, seconds."""
        if self.first_time is None or self.last_time is None:
            return 0.0
        return self.last_time - self.first_time

    @property
    def hours(self) -> float:
        """Hours of usable samples."""
        return self.samples / SAMPLES_PER_HOUR

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (for a bundle's provenance): the fields, ``unknown_id_set`` sorted, the
        malformed lines as {line, reason, text}, and ``span_s`` / ``hours``."""
        out = {k: v for k, v in vars(self).items() if k not in ("unknown_id_set", "malformed_lines", "missing")}
        out["unknown_id_set"] = sorted(self.unknown_id_set)
        out["malformed_lines"] = [{"line": b.line_number, "reason": b.reason, "text": b.text}
                                  for b in self.malformed_lines]
        out["missing"] = list(self.missing)
        out["span_s"], out["hours"] = self.span_s, self.hours
        return out

    def accounted(self) -> int:
        """The frames that landed in one count each; equals ``frames``."""
        return (self.accepted + self.duplicates + self.crc_errors + self.dlc_errors + self.unknown_ids
                + self.non_sensor + self.other_frames + self.bad_timestamps)

    def describe(self) -> str:
        """One line: what the file held, for a user deciding what is wrong with it."""
        if self.duplicate_of is not None:
            return f"{self.path}: the same file as {self.duplicate_of} (sha256 {self.sha256[:12]}), not read again"
        parts = [_n(self.lines, "line") if self.lines else "", _n(self.frames, "frame"),
                 f"{_n(self.skipped_lines, 'line')} skipped (comments, not frames)" if self.skipped_lines else ""]
        what = [(self.accepted, "accepted sensor frame"), (self.crc_errors, "with a bad CRC"),
                (self.dlc_errors, "with a wrong DLC"), (self.range_errors, "with a value out of range"),
                (self.duplicates, "duplicate"), (self.unknown_ids, "unknown ID"),
                (self.non_sensor, "other DBC message"), (self.other_frames, "remote/error/FD/extended"),
                (self.bad_timestamps, "with a bad timestamp"), (self.malformed, "malformed line")]
        parts += [_n(n, label) for n, label in what if n]
        if self.unknown_id_set:
            shown = sorted(self.unknown_id_set)
            parts.append("unknown IDs " + ", ".join(f"0x{i:X}" for i in shown[:8])
                         + (f" and {len(shown) - 8} more" if len(shown) > 8 else ""))
        if self.counter_gaps:
            parts.append(f"{_n(self.counter_gaps, 'counter gap')} ({_n(self.lost_samples, 'sample')} lost)")
        breaks = [(self.pauses, "pause"), (self.counter_restarts, "counter restart"), (self.clock_jumps, "clock jump")]
        parts += [_n(n, label) for n, label in breaks if n]
        if self.malformed_lines:
            parts.append(f"first malformed: {self.malformed_lines[0]}")
        if self.missing and self.accepted:
            parts.append(f"never has {', '.join(self.missing)} (which other recordings have)")
        if self.error:
            parts.append(f"reading stopped: {self.error}")
        usable = f"{self.hours:.3f} h usable in {_n(self.segments, 'segment')}" if self.samples else "nothing usable"
        return f"{self.path}: {usable}; " + ", ".join(p for p in parts if p)


def _n(n: int, what: str) -> str:
    """'1 frame', '2 frames', '3 with a bad CRC': the count and the phrase, its last word plural
    (a phrase that starts with 'with' or holds a '/' stays as it is)."""
    plural = what if n == 1 or what.startswith("with") or "/" in what else f"{what}s"
    return f"{n:,} {plural}"


@dataclass(eq=False)
class Recordings:
    """The segments of all recordings, the report of each file and which channels are there.

    ``present`` (9,) bool, channel order. ``resolution`` (9,) the smallest step a reading can make
    (its DBC signal's factor), which the screening needs for channels quieter than their LSB.
    """

    segments: list[Segment]
    reports: list[FileReport]
    present: np.ndarray
    resolution: np.ndarray

    @property
    def samples(self) -> int:
        return sum(s.n for s in self.segments)

    @property
    def hours(self) -> float:
        """Hours of usable samples, all files."""
        return self.samples / SAMPLES_PER_HOUR

    @property
    def present_names(self) -> tuple[str, ...]:
        return tuple(n for n, p in zip(NAMES, self.present, strict=True) if p)

    @property
    def absent_names(self) -> tuple[str, ...]:
        return tuple(n for n, p in zip(NAMES, self.present, strict=True) if not p)

    def summary(self) -> str:
        """A few lines for the terminal: hours, channels, each file."""
        logged = sum(r.span_s for r in self.reports) / 3600.0
        lines = [f"{len(self.reports)} recording{'s' if len(self.reports) != 1 else ''}: "
                 f"{self.hours:.3f} h usable in {_n(len(self.segments), 'segment')} ({logged:.3f} h logged)"]
        ch = "channels: " + " ".join(self.present_names)
        if self.absent_names:
            ch += f" (absent: {' '.join(self.absent_names)})"
        lines.append(ch)
        lines += ["  " + r.describe() for r in self.reports]
        return "\n".join(lines)


# --- per file ------------------------------------------------------------------------------------


def _sha256(path: Path) -> tuple[str, int]:
    h = hashlib.sha256()
    size = 0
    with path.open("rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
            size += len(chunk)
    return h.hexdigest(), size


class _Layout:
    """What the reader needs of the codec: ids, channel slots, the half-LSB range tolerance."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.sensor_ids = [codec.frame_ids[m] for m in SENSOR_MESSAGES]
        self.other_ids = np.array(sorted(set(codec.frame_ids.values()) - set(self.sensor_ids)), np.int64)
        self.channel_index = np.asarray(codec.channel_index)  # (3 messages, 3 slots) -> channel
        chans = messages()
        self.resolution = np.zeros(N_CH)
        for name in SENSOR_MESSAGES:
            msg = codec.db.get_message_by_name(name)
            for c in chans[name]:
                self.resolution[NAMES.index(c.name)] = float(msg.get_signal_by_name(c.name).scale)
        ci = self.channel_index
        self.lo = LO[ci] - self.resolution[ci] / 2  # (3, 3): the encoder rounds to the nearest LSB
        self.hi = HI[ci] + self.resolution[ci] / 2


@dataclass
class _Stream:
    """The accepted frames of one sensor message of one file, chunk by chunk."""

    t: list[np.ndarray] = field(default_factory=list)
    counter: list[np.ndarray] = field(default_factory=list)
    values: list[np.ndarray] = field(default_factory=list)
    epoch: list[np.ndarray] = field(default_factory=list)
    last_t: float = np.nan


@dataclass
class _Placed:
    """One message of one file on the grid: per kept frame its time in periods since the file's
    first frame, its epoch (stretch between clock jumps), its sample index and its values."""

    tp: np.ndarray
    epoch: np.ndarray
    g: np.ndarray
    values: np.ndarray


class _FileReader:
    """Takes one file's batches; :meth:`finish` places its frames on the grid and cuts segments."""

    def __init__(self, layout: _Layout, report: FileReport) -> None:
        self.layout = layout
        self.report = report
        self.streams = [_Stream() for _ in SENSOR_MESSAGES]
        self.max_t = -np.inf
        self.epoch = 0

    def add(self, batch: FrameBatch) -> None:
        r = self.report
        lay = self.layout
        n = len(batch)
        r.frames += n
        r.lines += batch.lines
        r.skipped_lines += batch.skipped
        r.malformed += len(batch.malformed)
        room = MAX_MALFORMED_KEPT - len(r.malformed_lines)
        if room > 0:
            r.malformed_lines.extend(batch.malformed[:room])
        if n == 0:
            return
        ts = batch.timestamp
        finite = np.abs(ts) <= MAX_TIME_S  # NaN: False
        r.bad_timestamps += int(n - finite.sum())
        if finite.any():
            ft = ts[finite]
            lo, hi = float(ft.min()), float(ft.max())
            r.first_time = lo if r.first_time is None else min(r.first_time, lo)
            r.last_time = hi if r.last_time is None else max(r.last_time, hi)
            before = np.maximum.accumulate(np.concatenate([[self.max_t], ft]))[:-1]
            r.timestamps_backwards += int((ft < before).sum())
            self.max_t = max(self.max_t, hi)
        other = (batch.is_remote | batch.is_error | batch.is_fd | batch.is_extended) & finite
        r.other_frames += int(other.sum())
        std = finite & ~other
        ids = np.where(std, batch.arbitration_id.astype(np.int64), -1)
        dec = lay.codec.decode_sensor_batch(ids, batch.data, batch.dlc.astype(np.int64))
        sensor = dec.index >= 0
        rest = std & ~sensor
        non_sensor = rest & np.isin(ids, lay.other_ids)
        unknown = rest & ~non_sensor
        r.non_sensor += int(non_sensor.sum())
        r.unknown_ids += int(unknown.sum())
        if unknown.any():
            r.unknown_id_set.update(int(i) for i in np.unique(ids[unknown]))
        r.dlc_errors += int((sensor & ~dec.dlc_ok).sum())
        r.crc_errors += int((sensor & dec.dlc_ok & ~dec.crc_ok).sum())
        good = sensor & dec.dlc_ok & dec.crc_ok
        r.accepted += int(good.sum())
        # per message: its accepted frames, a value beyond its signal's range set to NaN
        rows_of = [np.flatnonzero(good & (dec.index == m)) for m in range(N_MSG)]
        jumps: list[np.ndarray] = []
        for m, rows in enumerate(rows_of):
            if not len(rows):
                continue
            t = ts[rows]
            prev = np.concatenate([[self.streams[m].last_t], t[:-1]])
            jumps.append(rows[t - prev < -BACKWARDS_TOL_S])  # NaN (no previous frame): False
        events = np.sort(np.concatenate(jumps)) if jumps else np.zeros(0, np.int64)
        if len(events) > 1:  # the messages of a cycle see one jump a few frames apart: one epoch
            events = events[np.r_[True, np.diff(events) > JUMP_CLUSTER_ROWS]]
        r.clock_jumps += len(events)
        for m, rows in enumerate(rows_of):
            if not len(rows):
                continue
            s = self.streams[m]
            name = SENSOR_MESSAGES[m]
            r.accepted_by_message[name] += len(rows)
            values = dec.values[rows]
            if not dec.range_ok[rows].all():
                bad = (values < lay.lo[m]) | (values > lay.hi[m])
                r.range_errors += int(bad.any(axis=1).sum())
                for slot, c in enumerate(lay.channel_index[m]):
                    r.out_of_range[NAMES[c]] += int(bad[:, slot].sum())
                values[bad] = np.nan
            s.t.append(ts[rows])
            s.counter.append(dec.counter[rows])
            s.values.append(values)
            # a clock jump in any message starts a new epoch for all: the frame that jumped is the first of it
            s.epoch.append((self.epoch + np.searchsorted(events, rows, side="right")).astype(np.int32))
            s.last_t = float(ts[rows[-1]])
        self.epoch += len(events)

    def finish(self) -> tuple[list[_Placed], float]:
        """Runs per message, placed on one grid per epoch, and the time their ``tp`` counts from
        (the file's first accepted frame); the streams' chunks are released."""
        r = self.report
        firsts = [float(s.t[0][0]) for s in self.streams if s.t]
        t0 = min(firsts) if firsts else 0.0
        runs: list[_Run] = []
        arrays: list[_Arrays] = []
        for m, s in enumerate(self.streams):
            t = np.concatenate(s.t) if s.t else np.zeros(0)
            tp = (t - t0) / DT
            del t
            counter = np.concatenate(s.counter).astype(np.int64) if s.counter else np.zeros(0, np.int64)
            epoch = np.concatenate(s.epoch) if s.epoch else np.zeros(0, np.int32)
            values = np.concatenate(s.values) if s.values else np.zeros((0, 3))
            s.t, s.counter, s.values, s.epoch = [], [], [], []
            n_before = len(tp)
            tp, epoch, k, run_id, values = _runs(tp, counter, epoch, values, r)
            del counter
            r.accepted_by_message[SENSOR_MESSAGES[m]] -= n_before - len(tp)  # its duplicates
            arrays.append((tp, epoch, k, run_id, values))
            if not len(tp):
                continue
            starts = np.flatnonzero(np.diff(run_id, prepend=-1))
            ends = np.append(starts[1:], len(run_id))
            runs += [_Run(m, int(a), int(b), int(epoch[a]), float(tp[a])) for a, b in zip(starts, ends, strict=True)]
        return _place(runs, arrays), t0


@dataclass
class _Run:
    message: int
    start: int  # index range in the message's arrays
    stop: int
    epoch: int
    tp0: float  # time of its first frame, periods


def _runs(tp: np.ndarray, counter: np.ndarray, epoch: np.ndarray, values: np.ndarray,
          r: FileReport) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One message's accepted frames -> (tp, epoch, k, run id, values) without its duplicates:
    ``k`` the frame's sample index within its run, counted by the counter nearest the clock."""
    n = len(tp)
    if n == 0:
        return tp, epoch, np.zeros(0, np.int64), np.zeros(0, np.int64), values
    dtp = np.diff(tp)
    d = np.diff(counter) % 16
    steps = d + 16 * np.round((dtp - d) / 16.0).astype(np.int64)  # the count nearest the clock
    backwards = dtp < -BACKWARDS_TOL_S / DT
    pause = dtp > RUN_BREAK_S / DT
    disagree = ~backwards & ~pause & (np.abs(dtp - steps) > COUNTER_CLOCK_TOL_S / DT)
    new_run = np.ones(n, bool)
    new_run[1:] = (epoch[1:] != epoch[:-1]) | backwards | pause | disagree
    r.pauses += int(pause.sum())
    r.counter_restarts += int(disagree.sum())
    cont = ~new_run[1:]
    dup = cont & (steps == 0)
    gap = cont & (steps >= 2)
    r.duplicates += int(dup.sum())
    r.accepted -= int(dup.sum())
    r.counter_gaps += int(gap.sum())
    r.lost_samples += int((steps[gap] - 1).sum())
    step = np.zeros(n, np.int64)
    step[1:] = np.where(cont, steps, 0)
    cs = np.cumsum(step)
    run_id = (np.cumsum(new_run) - 1).astype(np.int32)
    k = cs - cs[np.flatnonzero(new_run)][run_id]
    if not dup.any():
        return tp, epoch, k, run_id, values
    keep = np.ones(n, bool)
    keep[1:] = ~dup
    return tp[keep], epoch[keep], k[keep], run_id[keep], values[keep]


_Arrays = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # tp, epoch, k, run id, values


class _Frames:
    """Finds, by time, the frames of one run of another message in the same epoch."""

    def __init__(self, arrays: list[_Arrays]) -> None:
        self.arrays = arrays
        self._views: dict[tuple[int, int], tuple[int, np.ndarray]] = {}

    def _view(self, m: int, e: int) -> tuple[int, np.ndarray]:
        """Where message m's frames of epoch e begin, and their times made non-decreasing (within an
        epoch a message's time goes back by jitter only)."""
        if (m, e) not in self._views:
            tq, eq = self.arrays[m][0], self.arrays[m][1]
            a, b = int(np.searchsorted(eq, e, "left")), int(np.searchsorted(eq, e, "right"))
            self._views[(m, e)] = (a, np.maximum.accumulate(tq[a:b]) if b > a else tq[a:b])
        return self._views[(m, e)]

    def near(self, m: int, e: int, lo: float, hi: float, usable: np.ndarray | None = None) -> np.ndarray | None:
        """Rows of message m in epoch e with times in [lo, hi] (and ``usable``), all of one run (the
        one with most of them); None where fewer than MIN_REFERENCE_FRAMES."""
        if not len(self.arrays[m][0]):
            return None
        first, mono = self._view(m, e)
        sel = first + np.arange(int(np.searchsorted(mono, lo, "left")), int(np.searchsorted(mono, hi, "right")))
        if usable is not None:
            sel = sel[usable[sel]]
        if len(sel) < MIN_REFERENCE_FRAMES:
            return None
        rq = self.arrays[m][3][sel]
        ids, counts = np.unique(rq, return_counts=True)
        sel = sel[rq == ids[np.argmax(counts)]]
        return sel if len(sel) >= MIN_REFERENCE_FRAMES else None


def _leads(runs: list[_Run], arrays: list[_Arrays], frames: _Frames, lead_msg: int) -> np.ndarray:
    """Per message, when in the cycle it is sent: its phase less the first message's (periods, in
    [-CYCLE_EARLY, 1 - CYCLE_EARLY)), the median over its runs that overlap one of that message's
    (over the first PHASE_FRAMES frames of the overlap); 0 where none does."""
    leads = np.zeros(N_MSG)
    t1, _, k1, _, _ = arrays[lead_msg]
    for m in range(N_MSG):
        if m == lead_msg:
            continue
        seen = []
        tp, _, k, _, _ = arrays[m]
        for run in (q for q in runs if q.message == m):
            ref = frames.near(lead_msg, run.epoch, float(tp[run.start]), float(tp[run.stop - 1]))
            if ref is None:
                continue
            ref = ref[:PHASE_FRAMES]
            own = frames.near(m, run.epoch, float(t1[ref[0]]) - 0.5, float(t1[ref[-1]]) + 0.5)
            if own is not None:
                seen.append(float(np.median(tp[own] - k[own])) - float(np.median(t1[ref] - k1[ref])))
        if seen:
            leads[m] = float(np.median((np.array(seen) + CYCLE_EARLY) % 1.0)) - CYCLE_EARLY
    return leads


def _place(runs: list[_Run], arrays: list[_Arrays]) -> list[_Placed]:
    """Give every run its offset onto the grid of its epoch.

    The grid's sample k of an epoch is the cycle whose first message (EngineSensors1, or the first
    one the file has) is sent at ``R + k`` periods; every message is sent at its lead (`_leads`)
    after that. A run is placed by the cycle clock ``R`` of another message's run where one has
    frames during its first PHASE_FRAMES, else by the clock the epoch had last (or starts a grid).
    """
    frames = _Frames(arrays)
    lead_msg = next((m for m in range(N_MSG) if len(arrays[m][0])), 0)
    leads = _leads(runs, arrays, frames, lead_msg)
    g = [np.full(len(a[0]), -1, np.int64) for a in arrays]
    last_g: dict[tuple[int, int], int] = {}  # (epoch, message) -> last sample placed
    clock: dict[int, tuple[float, float]] = {}  # epoch -> (end time, cycle clock) of the latest run placed
    for run in sorted(runs, key=lambda q: (q.epoch, q.tp0)):
        m = run.message
        tp, _, k, _, _ = arrays[m]
        head = slice(run.start, min(run.stop, run.start + PHASE_FRAMES))
        phase = float(np.median(tp[head] - k[head])) - leads[m]  # when its cycles begin
        lo, hi = float(tp[head][0]) - 0.5, float(tp[head][-1]) + 0.5
        best: tuple[int, float] | None = None
        for q in range(N_MSG):
            sel = None if q == m else frames.near(q, run.epoch, lo, hi, g[q] >= 0)
            if sel is not None and (best is None or len(sel) > best[0]):
                best = (len(sel), float(np.median(arrays[q][0][sel] - g[q][sel])) - leads[q])
        if best is not None:
            offset = round(phase - best[1])
        elif run.epoch in clock:
            offset = round(phase - clock[run.epoch][1])
        else:
            offset = round(phase)
        prev = last_g.get((run.epoch, m))
        if prev is not None and offset <= prev:  # never before the message's own past (k starts at 0)
            offset = prev + 1
        span = slice(run.start, run.stop)
        g[m][span] = k[span] + offset
        last_g[(run.epoch, m)] = int(g[m][run.stop - 1])
        tail = slice(max(run.start, run.stop - PHASE_FRAMES), run.stop)
        end = float(tp[run.stop - 1])
        if run.epoch not in clock or end >= clock[run.epoch][0]:
            clock[run.epoch] = (end, float(np.median(tp[tail] - g[m][tail])) - leads[m])
    return [_Placed(a[0], a[1], gm, a[4]) for a, gm in zip(arrays, g, strict=True)]


def _segments(placed: list[_Placed], present: np.ndarray, layout: _Layout, source: str,
              t0: float) -> list[Segment]:
    """The maximal runs of consecutive samples, per epoch, where every ``present`` channel is valid."""
    chans = [(m, slot, int(c)) for m in range(N_MSG) for slot, c in enumerate(layout.channel_index[m])
             if present[c]]
    if not chans:
        return []
    epochs = np.unique(np.concatenate([p.epoch for p in placed]))
    out: list[Segment] = []
    for e in epochs:
        bounds: list[np.ndarray] = []
        deltas: list[np.ndarray] = []
        rows: dict[int, np.ndarray] = {}
        for m, slot, _ in chans:
            p = placed[m]
            if m not in rows:
                rows[m] = np.flatnonzero(p.epoch == e)
            gs = p.g[rows[m]][np.isfinite(p.values[rows[m], slot])]
            if not len(gs):
                break
            cut = np.flatnonzero(np.diff(gs) != 1)
            bounds += [gs[np.r_[0, cut + 1]], gs[np.r_[cut, len(gs) - 1]] + 1]
            deltas += [np.ones(len(cut) + 1, np.int64), -np.ones(len(cut) + 1, np.int64)]
        else:
            pos = np.concatenate(bounds)
            order = np.argsort(pos, kind="stable")
            pos, delta = pos[order], np.concatenate(deltas)[order]
            uniq, first = np.unique(pos, return_index=True)
            level = np.cumsum(np.add.reduceat(delta, first))
            full = np.flatnonzero(level == len(chans))
            for i in full:
                a, b = int(uniq[i]), int(uniq[i + 1])
                out.append(_segment(placed, rows, chans, a, b, source, t0))
    return out


def _segment(placed: list[_Placed], rows: dict[int, np.ndarray], chans: list[tuple[int, int, int]],
             a: int, b: int, source: str, t0: float) -> Segment:
    values = np.full((b - a, N_CH), np.nan)
    start = None
    for m, r in rows.items():
        p = placed[m]
        i = r[int(np.searchsorted(p.g[r], a))]  # the message's samples a..b-1 are consecutive rows
        for mm, slot, c in chans:
            if mm == m:
                values[:, c] = p.values[i : i + b - a, slot]
        if start is None:
            head = min(PHASE_FRAMES, b - a)
            start = t0 + DT * float(np.median(p.tp[i : i + head] - np.arange(head)))
    assert start is not None
    return Segment(source, start, values)


# --- all files -----------------------------------------------------------------------------------


def read_recordings(paths: Sequence[str | os.PathLike[str]], codec: Codec | None = None,
                    progress: Progress | None = None, *, chunk_lines: int = DEFAULT_CHUNK_LINES) -> Recordings:
    """Read recordings of a healthy engine into aligned, checked 100 Hz segments (see the module).

    Every path must name a file of a format canmon reads (`READ_SUFFIXES`), else `LogFormatError`
    before anything is read. A file that cannot be read, or gives nothing, is reported in its
    :class:`FileReport`; a file identical to an earlier one (same sha256) is reported and not read
    twice. Raises :class:`RecordingsError` when no file gives a usable sample.
    """
    if not paths:
        raise RecordingsError("no recordings given: expected at least one CAN log")
    files = [Path(p) for p in paths]
    for f in files:
        format_of(f, READ_SUFFIXES, "read")
        if not f.is_file():
            raise LogFormatError(f"cannot read log '{f}': no such file")
    layout = _Layout(codec or Codec())
    reports: list[FileReport] = []
    per_file: list[tuple[np.ndarray, list[Segment]]] = []
    seen: dict[str, str] = {}
    for f in files:
        report = FileReport(str(f), format_of(f, READ_SUFFIXES, "read"))
        reports.append(report)
        report.sha256, report.size_bytes = _sha256(f)
        if report.sha256 in seen:
            report.duplicate_of = seen[report.sha256]
            per_file.append((np.zeros(N_CH, bool), []))
            continue
        seen[report.sha256] = str(f)
        reader = _FileReader(layout, report)
        try:
            with open_log(f, chunk_lines=chunk_lines) as log:
                for batch in log:
                    reader.add(batch)
                    if progress is not None:
                        progress(str(f), report.frames)
        except CanmonError as e:  # what was read before is kept
            report.error = str(e)
        placed, t0 = reader.finish()
        here = np.zeros(N_CH, bool)
        for m, p in enumerate(placed):
            if len(p.values):
                here[layout.channel_index[m]] |= np.isfinite(p.values).any(axis=0)
        per_file.append((here, _segments(placed, here, layout, str(f), t0)))
    present = np.zeros(N_CH, bool)
    for here, _ in per_file:
        present |= here
    segments: list[Segment] = []
    for report, (here, segs) in zip(reports, per_file, strict=True):
        if report.duplicate_of is not None:
            continue
        if not np.array_equal(here, present):
            report.missing = tuple(NAMES[c] for c in np.flatnonzero(present & ~here))
            segs = []
        report.segments = len(segs)
        report.samples = sum(s.n for s in segs)
        segments += segs
    if not segments:
        raise RecordingsError("no usable sensor samples in the recordings (frames of "
                              f"{', '.join(SENSOR_MESSAGES)} with a good CRC and DLC):\n"
                              + "\n".join("  " + r.describe() for r in reports))
    return Recordings(segments, reports, present, layout.resolution.copy())
