"""Frame intake: frames decoded and checked the AUTOSAR E2E profile 2 way, accepted samples kept per
sensor message, every frame accounted for in one counter.

The three sensor messages are decoded in numpy (``Codec.decode_sensor_batch``): a bad CRC or a wrong
DLC rejects a frame; a repeated counter rejects it as a duplicate; a skipped counter is counted and the
lost samples (up to ``max_fill``) are held at the last value, so the window keeps its time base. A value
beyond its signal's range, or a timestamp that is not finite or beyond ``MAX_TIME_S``, rejects the frame;
a signal beyond its range in most of its frames is a DBC that is not the ECU's (:mod:`~canmon.monitor.dbcfit`).
Unknown IDs are counted and ignored. Every frame fed lands in exactly one of the counters
``Counters.intake`` sums. The monitor's own SensorHealth / MonitorStatus / MonitorLoad frames (a log of a
live run holds them) are not input, but their times let time pass.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from canmon.bus.codec import (
    FAULT_CLEAR,
    FAULT_INJECT,
    HEALTH_MESSAGE,
    LOAD_MESSAGE,
    MONITOR_RESET,
    SENSOR_MESSAGES,
    STATUS_MESSAGE,
    Codec,
)
from canmon.channels import DT
from canmon.monitor.config import MAX_TIME_S, N_CH, MonitorConfig
from canmon.monitor.dbcfit import DbcFit


@dataclass
class Counters:
    frames: int = 0  # every frame fed, but our own output frames
    echoes: int = 0  # SensorHealth / MonitorStatus / MonitorLoad frames fed back (ignored)
    sensor_frames: int = 0  # accepted sensor frames
    crc_errors: int = 0
    dlc_errors: int = 0  # sensor or MonitorReset frames too short (or long) for their message
    range_errors: int = 0  # sensor frames with a value beyond its signal's range (rejected)
    counter_errors: int = 0  # skipped counters (frames lost upstream; the frame itself is accepted)
    duplicates: int = 0  # repeated counters (rejected)
    unknown_ids: int = 0
    commands: int = 0  # FaultInject / FaultClear (the emulator's, ignored)
    reset_frames: int = 0  # MonitorReset frames obeyed
    ignored: int = 0  # remote, error, CAN FD and extended frames
    bad_timestamps: int = 0  # not finite or beyond MAX_TIME_S (rejected)
    timestamps_backwards: int = 0  # earlier than a frame before (placed at that frame's time, not rejected)
    timeouts: int = 0  # channel transitions into signal_lost
    resets: int = 0
    hops: int = 0  # hops classified
    hops_skipped: int = 0  # hops not classified: the live runner was behind (``Monitor.feed(shed_before=)``)
    windows_classified: int = 0
    gaps_skipped: int = 0  # long silences fast-forwarded

    @property
    def intake(self) -> int:
        """The frames accounted for: accepted or rejected for one reason each; equals ``frames``."""
        return (self.sensor_frames + self.duplicates + self.crc_errors + self.dlc_errors + self.range_errors
                + self.unknown_ids + self.commands + self.reset_frames + self.ignored + self.bad_timestamps)


@dataclass
class Stream:
    """Accepted samples of one sensor message (three channels), oldest first."""

    times: np.ndarray = field(default_factory=lambda: np.empty(0))
    values: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    segment: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    last_counter: int = -1
    next_segment: int = 0
    base: int = 0  # samples trimmed off the front so far: index i is sample base + i of the stream


@dataclass
class Taken:
    """What one batch of frames brought: the clock it moves to, the MonitorReset frames in it as
    (time, channel), and the times of every frame in it (the clock's ticks are placed between them)."""

    clock: float
    resets: list[tuple[float, int]]
    times: np.ndarray


class Intake:
    """Decodes and checks frames, appends accepted samples to one :class:`Stream` per sensor message."""

    def __init__(self, codec: Codec, config: MonitorConfig) -> None:
        self.codec = codec
        self.config = config
        self.counters = Counters()
        self.streams = [Stream() for _ in SENSOR_MESSAGES]
        self.start: float | None = None  # time of the first valid sensor frame: the clock starts there
        # where each channel's samples are: the message (stream) and the slot in it
        self.msg_of_channel = np.zeros(N_CH, np.int64)
        self.slot_of_channel = np.zeros(N_CH, np.int64)
        for m, row in enumerate(codec.channel_index):
            for s, c in enumerate(row):
                self.msg_of_channel[c], self.slot_of_channel[c] = m, s
        ids = codec.frame_ids
        self.reset_id = ids[MONITOR_RESET]
        self.known_ids = {ids[n] for n in (FAULT_INJECT, FAULT_CLEAR)}
        self.output_ids = np.array([ids[n] for n in (HEALTH_MESSAGE, STATUS_MESSAGE, LOAD_MESSAGE) if n in ids])
        self._cum: tuple[np.ndarray, tuple[int, int, int], tuple[np.ndarray, ...]] | None = None
        self.dbc_fit = DbcFit(N_CH)  # whether the DBC fits what the ECU sends, per channel

    def take(self, ts: np.ndarray, ids: np.ndarray, data: np.ndarray, dlc: np.ndarray,
             is_extended: np.ndarray, ignore: np.ndarray, clock: float) -> Taken | None:
        """Take frames as arrays (one row per frame, arrival order) at monitor clock ``clock``; None
        where they bring nothing that moves time."""
        ids = np.asarray(ids, np.int64)
        own = np.isin(ids, self.output_ids) & ~np.asarray(is_extended, bool)
        echo_ts = np.empty(0)
        if own.any():
            # our own SensorHealth / MonitorStatus (a log of a live run holds them): not input, but
            # their times still let time pass, as the live runner's wall clock did when they were sent
            self.counters.echoes += int(own.sum())
            echo_ts = np.asarray(ts, np.float64)[own]
            echo_ts = np.sort(np.round(echo_ts[np.abs(echo_ts) <= MAX_TIME_S] * 1e6) / 1e6)  # NaN: False
            keep = ~own
            ts, ids, data, dlc = ts[keep], ids[keep], data[keep], dlc[keep]
            is_extended, ignore = np.asarray(is_extended)[keep], np.asarray(ignore)[keep]
        n = len(ts)
        if n == 0:
            if echo_ts.size and echo_ts[-1] > clock:
                return Taken(float(echo_ts[-1]), [], echo_ts)
            return None
        c = self.counters
        base = (c.frames, c.crc_errors + c.dlc_errors + c.range_errors, c.counter_errors + c.duplicates)
        c.frames += n
        ts = np.asarray(ts, np.float64)
        bad_ts = ~(np.abs(ts) <= MAX_TIME_S)  # NaN too
        if bad_ts.any():  # cannot be placed in time: rejected like a bad frame
            c.bad_timestamps += int(bad_ts.sum())
            ts = np.where(bad_ts, -np.inf, ts)
        # microsecond time base: what every log format keeps, so a live run and the replay of its
        # log see the same times
        ts = np.round(ts * 1e6) / 1e6
        mono = np.maximum.accumulate(np.concatenate([[clock], ts]))[1:]
        c.timestamps_backwards += int((ts < mono).sum() - bad_ts.sum())
        ext = np.asarray(is_extended, bool)
        c.ignored += int(((np.asarray(ignore, bool) | ext) & ~bad_ts).sum())
        std = ~(np.asarray(ignore, bool) | ext | bad_ts)
        dec = self.codec.decode_sensor_batch(np.where(std, ids, -1), data, dlc)
        sensor = dec.index >= 0
        resets = std & (ids == self.reset_id)
        short_resets = resets & (np.asarray(dlc) < 1)
        known = np.isin(ids, list(self.known_ids)) & std
        c.unknown_ids += int((std & ~sensor & ~resets & ~known).sum())
        c.commands += int(known.sum())
        c.reset_frames += int((resets & ~short_resets).sum())
        c.dlc_errors += int((sensor & ~dec.dlc_ok).sum() + short_resets.sum())
        c.crc_errors += int((sensor & dec.dlc_ok & ~dec.crc_ok).sum())
        c.range_errors += int((sensor & dec.dlc_ok & dec.crc_ok & ~dec.range_ok).sum())
        decoded = sensor & dec.dlc_ok & dec.crc_ok  # frames whose values are what the ECU sent, as the DBC reads them
        for ch in range(N_CH):
            rows = np.flatnonzero(decoded & (dec.index == self.msg_of_channel[ch]))
            if len(rows):
                self.dbc_fit.take(ch, mono[rows], ~dec.in_range[rows, self.slot_of_channel[ch]])
        good = dec.ok
        if self.start is None and good.any():  # the clock starts with the first valid sensor frame
            self.start = float(mono[np.argmax(good)])
        seq_err = np.zeros(n, bool)
        for m, stream in enumerate(self.streams):
            rows = np.flatnonzero(good & (dec.index == m))
            if len(rows):
                seq_err[rows] = self._append(stream, mono[rows], dec.counter[rows].astype(np.int64), dec.values[rows])
        # running counts per frame, so that a MonitorStatus at time b reports the frames before b
        rejected = (sensor & ~dec.ok) | short_resets
        self._cum = (mono, base, (np.arange(1, n + 1), np.cumsum(rejected), np.cumsum(seq_err)))
        reset_list = [(float(mono[i]), int(data[i, 0])) for i in np.flatnonzero(resets & ~short_resets)]
        new_clock = float(mono[-1])
        times = mono
        if echo_ts.size:
            new_clock = max(new_clock, float(echo_ts[-1]))
            times = np.sort(np.concatenate([mono, echo_ts]))
        return Taken(new_clock, reset_list, times)

    def _append(self, s: Stream, t: np.ndarray, counter: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Append accepted frames of one message; returns per frame whether its counter was wrong."""
        cfg = self.config
        c = self.counters
        prev_t = np.concatenate([[s.times[-1] if len(s.times) else -np.inf], t[:-1]])
        prev_c = np.concatenate([[s.last_counter], counter[:-1]])
        delta = (counter - prev_c) % 16
        fresh = (prev_c < 0) | (t - prev_t > cfg.timeout_s)  # after a silence the counter restarts
        dup = (delta == 0) & ~fresh
        c.duplicates += int(dup.sum())
        skipped = (delta > 1) & ~fresh
        c.counter_errors += int(skipped.sum())
        seq_err = dup | skipped
        keep = ~dup
        t, counter, values, delta, skipped = t[keep], counter[keep], values[keep], delta[keep], skipped[keep]
        fresh = fresh[keep]
        if not len(t):
            return seq_err
        c.sensor_frames += len(t)
        fill = np.where(skipped & (delta - 1 <= cfg.max_fill), delta - 1, 0)
        prev_v = np.concatenate([s.values[-1:] if len(s.values) else values[:1], values[:-1]])
        reps = 1 + fill
        src = np.repeat(np.arange(len(t)), reps)
        pos = np.arange(len(src)) - np.repeat(np.cumsum(reps) - reps, reps)  # 0..fill within a group
        is_fill = pos < fill[src]
        vals = np.where(is_fill[:, None], prev_v[src], values[src])
        times = t[src] - (fill[src] - pos) * DT
        # a new segment (an empty window) after a silence longer than the timeout
        seg = (s.next_segment - 1) + np.cumsum(fresh)
        s.next_segment = int(seg[-1]) + 1
        segs = seg[src]
        s.times = np.concatenate([s.times, times])
        s.values = np.concatenate([s.values, vals])
        s.segment = np.concatenate([s.segment, segs])
        s.last_counter = int(counter[-1])
        return seq_err

    def trim(self, history: int) -> None:
        """Drop the samples older than ``history`` (and a margin) that no window or history reads."""
        keep = history + 64
        for s in self.streams:
            if len(s.times) > keep:
                s.base += len(s.times) - keep
                s.times, s.values, s.segment = s.times[-keep:], s.values[-keep:], s.segment[-keep:]

    def counts_before(self, b: float) -> tuple[int, int, int]:
        """(frames, rejected, counter errors) of the frames received before time b."""
        c = self.counters
        if self._cum is None:
            return c.frames, c.crc_errors + c.dlc_errors + c.range_errors, c.counter_errors + c.duplicates
        mono, base, inc = self._cum
        i = int(np.searchsorted(mono, b, side="left"))
        return tuple(int(x) + (int(d[i - 1]) if i else 0) for x, d in zip(base, inc))  # type: ignore[return-value]
