"""The monitor's streaming core: timestamped frames in, SensorHealth / MonitorStatus frames out.

A pure function of the frames it is fed: it never reads the wall clock, so live monitoring and the
replay of a recorded log give the same flags bit for bit, whatever the batching or the speed.

Time is the frames' own. The monitor keeps a grid of ticks every 50 ms of frame time; a tick at
time b is processed once a frame with timestamp >= b has been seen, using only the samples
received before b:

- every tick: timeouts (``signal_lost`` after 10 sensor periods without a valid frame);
- every ``hop_s`` (default 0.25 s): the latest window of every channel goes through the
  classifier, all channels of all due hops in one batched call, then the decision layer;
- every 100 ms, and at once on any change: a ``SensorHealth`` frame; every 1 s: ``MonitorStatus``.

Frame intake: the three sensor messages are decoded in numpy (``Codec.decode_sensor_batch``) and
checked the AUTOSAR E2E profile 2 way: a bad CRC or a wrong DLC rejects the frame; a repeated
counter rejects it as a duplicate; a skipped counter is counted and the lost samples (up to 3) are
held at the last value, so the window keeps its time base. A value beyond its signal's range, or a
timestamp that is not finite or beyond ``MAX_TIME_S``, rejects the frame. Unknown IDs are counted
and ignored. Every frame fed lands in exactly one of the counters ``Counters.intake`` sums.

Decision layer, per channel (docs/monitor.md tells why each rule is there):
- a range check runs beside the CNN: a hop whose median reading sits in a rail band (within 6.5 %
  of R above lo, 4.5 % below hi; normal operation stays 9 % clear) is a short or open circuit,
  unless the CNN says drift and the window has no jump (a drift that ran into the rail stays a
  drift); it also catches a window that starts inside the fault, after a reset;
- analytical redundancy (``canmon.redundancy.residual``): every hop, each channel is predicted from the other
  eight; its *evidence* is its mean residual over the last ``residual_hops`` hops, in noise sigmas.
  A CNN bias/drift vote counts only with evidence of ``residual_sigmas`` (``..._transient`` while
  the engine moves) and ``residual_tail`` times the model's own error now (its card's p99.9 in
  units of R for the channels left out now, over this hop's noise sigma), that is the largest of
  all, or that leaves the others consistent once this channel is left out of the predictions.
  Without a CNN vote, evidence of ``residual_alone_sigmas`` (and ``residual_alone_tail`` times the
  model's own error) that leaves the others consistent is a vote by itself: drift while the
  residual grows, else bias. Channels latched faulty, or lost, are left out of every prediction;
  the kept hops are recomputed when that set changes. Until the evidence is there (2.8 s of
  history and 3 hops, after the start or a gap) bias/drift votes wait, ``residual_wait_hops``
  at most. The lever (PLA) leads the engine, so no other channel predicts it: its evidence is
  ``canmon.redundancy.lever``'s (its reading drives a model of the control law and the spool, whose NL is
  compared with NL's reading; ``lever_evidence``), doubtful while NL or T1, the readings that model
  runs on, show evidence of their own. Where no residual can be had (a broken history;
  ``residual=False``) the engine-transient gate decides: while ``transient_channels`` or more
  other channels moved within ``transient_hops`` hops, bias and drift votes do not count; PLA's
  need ``confirm_lever`` hops, and out of a transient (``lever_evidence=False``: the learned
  model's residual) a residual of ``lever_residual_sigmas`` (the engine has answered the lever by then);
- a spike vote needs a one-sample jump no engine makes through G(s) (``jump_sigmas``) and a
  window no more crowded with samples off their running median than a spike makes (``CROWDED_OFF``);
  a periodic vote in an engine transient needs the CNN ``transient_periodic_p`` sure; isolated
  sharp pulses ``pulse_vote_sigmas`` off (``pulse_vote``) are a spike vote where the CNN sees none
  (or a periodic disturbance the spectrum shows no line for: ``pulse_vote_unlined``);
- a hop with a jump the CNN's vote does not explain (normal, a doubtful bias/drift, a spike without
  a spike's few pulses) is held (``hold_jumps``): it starts a streak without a class, for the fault
  begins at its window's very end, where the CNN has never seen one begin;
- a channel whose evidence is another's fault seen through its prediction (it halves once that
  other is left out, while the other's keeps: ``echo_check``; judged on each evidence's change since
  ``BASELINE_LAG`` hops before, else on its level: ``echo_by_change``) has no bias/drift vote of its own;
- a periodic disturbance confirms in ``confirm`` hops only where the window's spectrum shows a line
  (``line_ratio`` at least ``periodic_line_ratio``), else in ``confirm_periodic_unlined``;
- ``confirm`` consecutive faulty hops confirm an abrupt fault, ``confirm_slow`` a bias or drift,
  ``confirm_bias_step`` a bias with a jump and the residual's evidence, ``confirm_quick`` where a
  second kind of evidence agrees with the CNN (the range check on a short/open circuit, isolated
  pulses on a spike); the class is the fault class with the largest summed probability over those hops;
- a confirmed fault is latched until a ``MonitorReset`` frame for the channel (or a restart).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import can
import numpy as np

from canmon.bus.codec import (
    ALL_CHANNELS,
    FAULT_CLEAR,
    FAULT_INJECT,
    HEALTH_MESSAGE,
    MONITOR_RESET,
    SENSOR_MESSAGES,
    STATUS_MESSAGE,
    Codec,
    MonitorState,
)
from canmon.channels import DT, LO, NAMES, RANGE
from canmon.errors import ModelError
from canmon.health import LEVEL_FAULTS, FaultClass, Health
from canmon.redundancy.lever import LEVER_RESIDUAL, lever_residuals
from canmon.redundancy.lever import PER_NL as LEVER_PER_NL
from canmon.redundancy.lever import TAIL_R as LEVER_TAIL_R
from canmon.redundancy.residual import HISTORY, STEP, ResidualModel, bin_features, normalised, window_points
from canmon.redundancy.stats import median, noise_ratio, noise_sigma

TICK_S = 0.05
TICK_US = 50_000  # ticks live on the microsecond grid of the frame times: exact comparisons
SLOW = (FaultClass.bias, FaultClass.drift)  # what an engine transient can look like
T1 = NAMES.index("T1")
PLA = NAMES.index("PLA")
NL = NAMES.index("NL")
_LEVER_INPUTS = [PLA, NL, T1]  # the readings canmon.redundancy.lever's model reads
_LEVER_CACHE = 1024  # lever residual series kept: more than the hops of a batch fed at once (4 MiB)
QUICK = (FaultClass.short_circuit, FaultClass.open_circuit, FaultClass.drift)  # with the range check
# A spike, as the fault table has it: at most PULSE_RUNS pulses of at most PULSE_WIDTH samples each;
# the quick confirm wants the last PULSE_QUIET samples quiet after them, and more than CROWDED_OFF
# samples off in one window is no spike (a periodic disturbance keeps making crests)
PULSE_RUNS = 5
PULSE_WIDTH = 3
PULSE_QUIET = 8
PULSE_SHOULDER = 0.25
CROWDED_OFF = 20
# A periodic disturbance is a line in the spectrum: the periodogram of a window's last LINE_SPANS
# samples (0.5 s, 1 s), less a quadratic trend, peaks far above its median (see line_ratio)
LINE_SPANS = (50, 100)
# The echo check also weighs each evidence's change since BASELINE_LAG hops before (1.5 s: before the
# onset of a bias found within that time), which a model's own offset without a channel does not move
BASELINE_LAG = 6
SILENCE_S = 2.0  # ticks this long after the latest frame of any kind are skipped
DENSE_TICKS = 1 << 16  # an advance over more ticks than this never builds the skipped ones (~55 min)
MAX_TIME_S = 1e10  # |timestamp| beyond this (the year 2286) cannot be placed in time: rejected
N_CH = len(NAMES)


class WindowClassifier(Protocol):
    """What the monitor needs of a classifier (``canmon.classifier.Classifier``)."""

    window: int  # samples a window holds (and, where it has no ``cwt_span``, its checks read)

    def classify(self, windows: np.ndarray, channel: np.ndarray, context: np.ndarray | None = None,
                 residual: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class MonitorConfig:
    hop_s: float = 0.25  # classify every channel this often (a multiple of 50 ms)
    confirm: int = 2  # consecutive faulty hops that confirm an abrupt fault (short, open, spike, periodic)
    quick_spike_p: float = 0.9  # ... with the CNN this sure of it
    sure_spike_p: float = 0.99  # a spike vote without isolated pulses confirms only with the CNN this sure
    pulse_vote: bool = True  # isolated pulses and a jump are a spike vote where the CNN sees nothing abrupt
    pulse_vote_sigmas: float = 9.0  # ... pulses this many (robust) noise sigmas off their running median
    pulse_vote_unlined: bool = True  # ... and where the CNN sees a periodic disturbance the spectrum does not show
    pulse_shoulder_sigmas: float = 3.0  # a pulse's neighbours are no further than this (or PULSE_SHOULDER of it) off
    hold_jumps: bool = True  # a jump the CNN's vote does not explain starts a streak
    confirm_quick: int = 1  # ... a short/open circuit the range check sees, a spike that is a pulse
    confirm_slow: int = 4  # ... that confirm a bias or a drift, the classes an engine transient mimics
    confirm_lever: int = 10  # ... a bias or drift of PLA: the time the engine takes to answer a real lever move
    confirm_bias_step: int = 2  # ... a bias that stepped (a jump no engine makes) and the residual confirms
    transient_channels: int = 2  # this many OTHER channels moving: the engine moved, not one sensor
    transient_hops: int = 4  # ... within this many hops (1 s)
    transient_sigmas: float = 6.0  # a channel "moves" when its window's ends differ by this many noise sigmas
    transient_periodic_p: float = 0.9  # in an engine transient a periodic vote needs the CNN this sure
    periodic_latest_p: float = 0.9  # a periodic disturbance confirms on a vote this sure (else waits a hop)
    # ... in ``confirm`` hops where a spectral line shows (line_ratio at least this), else in
    # ``confirm_periodic_unlined`` hops (the CNN's periodic calls in noise, 0.9-1.0 sure for up to 3 hops:
    # line ratios of at most 24, where its real onsets had 33 or more when it confirmed them)
    periodic_line_ratio: float = 40.0
    confirm_periodic_unlined: int = 6
    jump_sigmas: float = 6.0  # a one-sample jump this large (in sigmas of the differences) is no engine's
    rail_short: float = 0.065  # hop median below lo + this * R: at the low rail (short circuit)
    rail_open: float = 0.955  # hop median above lo + this * R: at the top rail (open circuit)
    timeout_periods: int = 10  # sensor periods (10 ms) without a valid frame -> signal_lost
    health_period_s: float = 0.1
    status_period_s: float = 1.0
    max_fill: int = 3  # lost frames (skipped counters) held at the last value; more: a gap
    residual: bool = True  # analytical redundancy (canmon.redundancy.residual) decides bias/drift votes where it can
    residual_max_left_out: int = 1  # with more channels left out (latched or lost), no residual evidence
    residual_hops: int = 3  # hops whose mean residual is the channel's evidence (0.75 s)
    residual_wait_hops: int = 6  # bias/drift votes wait this many hops for the evidence (start, gap); then the gate
    residual_sigmas: float = 3.0  # a bias/drift vote counts when that mean is this many noise sigmas off
    # ... while the engine is in a transient: no more, since the model's own error (residual_tail), measured
    # on flights of aggressive manoeuvres, is part of the need (6 held back biases of 4-5 sigmas on a
    # model good to 1 there: campaign seed 2026 detection 98.8 -> 99.4 %, bias p95 1.50 -> 1.38 s, 0 false alarms)
    residual_sigmas_transient: float = 3.0
    residual_alone_sigmas: float = 3.5  # the residual alone is a bias/drift vote from this many sigmas ...
    residual_alone_sigmas_transient: float = 5.0  # ... or this many in a transient (10 before: seed 2026, one bias
    # more of 1,008 found, 0 false alarms in 10 h either way)
    residual_tail: float = 1.0  # ... and this many times the model's own error now (its card's tails, units of R)
    residual_alone_tail: float = 1.5  # ... and this many times the model's own error now
    residual_noise_power: float = 0.0  # experiment (docs/lever.md section 11): the model's own error times
    # (the other channels' median noise / this channel's) ** this, where > 1; 0: off
    lever_residual_sigmas: float = 3.0  # PLA's bias/drift vote out of a transient needs this residual
    lever_evidence: bool = True  # PLA's evidence is its own model's (redundancy.lever), as for the other channels
    lever_tail: float = 1.5  # ... and its bias/drift votes need this many times that model's own error now
    echo_check: bool = True  # a channel whose evidence is another's fault seen through its prediction is not its own
    echo_by_change: bool = True  # ... judged by each evidence's change since BASELINE_LAG hops before too
    drift_growth: float = 1.5  # a residual-alone vote is a drift while its residual grows this many sigmas a second
    batch_windows: int = 1024  # windows per classifier call

    def ticks(self, seconds: float, what: str) -> int:
        k = round(seconds / TICK_S)
        if k < 1 or abs(k * TICK_S - seconds) > 1e-9:
            raise ValueError(f"{what} = {seconds} s is not a positive multiple of {TICK_S} s")
        return k

    @property
    def timeout_s(self) -> float:
        return self.timeout_periods * DT


@dataclass
class HopView:
    """What one hop saw: each channel's vote from its latest window, and the per-window checks, as
    sets of channels."""

    votes: dict[int, tuple[int, np.ndarray]] = field(default_factory=dict)  # channel -> (class, probabilities)
    moving: set[int] = field(default_factory=set)  # level moved by ``transient_sigmas``
    abrupt: set[int] = field(default_factory=set)  # a one-sample jump no engine makes
    pulses: set[int] = field(default_factory=set)  # isolated sharp pulses, quiet after
    crowded: set[int] = field(default_factory=set)  # more samples off their running median than a spike makes
    sparse: set[int] = field(default_factory=set)  # samples off: no more than a spike's pulses
    strong: set[int] = field(default_factory=set)  # pulses ``pulse_vote_sigmas`` off: no noise makes them
    lined: set[int] = field(default_factory=set)  # a spectral line stands out of the noise (line_ratio)
    at_rail: set[int] = field(default_factory=set)  # the range check gave the class
    residual: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None  # see Monitor._hop_residuals


@dataclass(frozen=True)
class HopTrace:
    """What one hop saw and decided, handed to ``Monitor(on_hop=...)`` after the decision: for tools
    that study the decision layer hop by hop without reaching into the monitor."""

    time: float  # frame time of the hop
    view: HopView  # each channel's vote and the per-window checks
    evidence: np.ndarray  # (9,) each channel's mean residual over the last hops, noise sigmas (NaN: none)
    model_error: np.ndarray  # (9,) what the residual model itself can be off by now, noise sigmas
    latched: tuple[Health | None, ...]  # per channel: the confirmed fault, if any
    health: tuple[Health, ...]  # per channel: the health state after this hop


@dataclass
class Counters:
    frames: int = 0  # every frame fed, but our own output frames
    echoes: int = 0  # SensorHealth / MonitorStatus frames fed back (ignored)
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
    hops: int = 0
    windows_classified: int = 0
    gaps_skipped: int = 0  # long silences fast-forwarded

    @property
    def intake(self) -> int:
        """The frames accounted for: accepted or rejected for one reason each; equals ``frames``."""
        return (self.sensor_frames + self.duplicates + self.crc_errors + self.dlc_errors + self.range_errors
                + self.unknown_ids + self.commands + self.reset_frames + self.ignored + self.bad_timestamps)


@dataclass(frozen=True)
class Detection:
    """A confirmed fault: when the decision was taken, on which channel, which class."""

    time: float
    channel: str
    health: Health
    probability: float


@dataclass
class _Stream:
    """Accepted samples of one sensor message (three channels), oldest first."""

    times: np.ndarray = field(default_factory=lambda: np.empty(0))
    values: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    segment: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    last_counter: int = -1
    next_segment: int = 0
    base: int = 0  # samples trimmed off the front so far: index i is sample base + i of the stream


def rail_band(x: np.ndarray, chans: np.ndarray, config: MonitorConfig) -> np.ndarray:
    """Per stretch of readings (n, k) of channels ``chans``: short_circuit where its median sits on the
    low rail (below lo + ``rail_short`` R), open_circuit on the top rail (above lo + ``rail_open`` R),
    else -1: the monitor's range check."""
    frac = (median(x, 1) - LO[chans]) / RANGE[chans]
    return np.where(frac < config.rail_short, int(FaultClass.short_circuit),
                    np.where(frac > config.rail_open, int(FaultClass.open_circuit), -1))


def _detrender(n: int) -> np.ndarray:
    """(n, n) projection that takes a least-squares quadratic out of n samples."""
    v = np.vander(np.linspace(-1.0, 1.0, n), 3)
    return np.eye(n) - v @ np.linalg.pinv(v)


_DETRENDERS = {n: _detrender(n) for n in LINE_SPANS}


def line_ratio(x: np.ndarray) -> np.ndarray:
    """Per window (rows of x): how far the strongest line of the periodogram of its last 0.5 s, or of
    its last 1 s, stands above that periodogram's median, the larger of the two.

    Each span loses its quadratic trend first (an engine's move through G(s) is smooth), and the
    median of the periodogram is the noise's level, whatever one line adds to it. Measured
    (``python tools/periodic_line.py``): white noise, 13 of 400,000 windows at 40 or more, the largest
    61; a sinusoid of 2 noise sigmas (the fault table's smallest) over the last 1 s, from 2 to 45 Hz, 43 or
    more (at 1-1.5 Hz a quadratic takes most of a period: 3-29); over the last 0.5 s only, 6-88 % of them
    are still under 40.
    """
    out = np.zeros(len(x))
    for n in LINE_SPANS:
        if x.shape[1] < n:
            continue
        y = x[:, -n:].astype(np.float64) @ _DETRENDERS[n].T
        p = np.abs(np.fft.rfft(y, axis=1)[:, 1:]) ** 2
        out = np.maximum(out, p.max(axis=1) / (median(p, 1) + 1e-300))
    return out


# Paeth's median-of-9 network (N. Devillard, "Fast median search", 1998): 19 compare-exchanges, the
# median lands in lane 4. np.median over a sliding window view partitions each run of 9 on its own
# (measured: 208 ms for a replay batch of 2,934 windows, 399 us for one hop's 9); 19 element-wise
# min/max pairs give the same values in 31 ms and 49 us.
_MEDIAN9 = ((1, 2), (4, 5), (7, 8), (0, 1), (3, 4), (6, 7), (1, 2), (4, 5), (7, 8), (0, 3), (5, 8), (4, 7),
            (3, 6), (1, 4), (2, 5), (4, 7), (4, 2), (6, 4), (4, 2))


def running_median9(x: np.ndarray) -> np.ndarray:
    """x (n, T) -> (n, T - 8): the median of each sample's 9-sample neighbourhood (samples 4..T-5),
    np.median's values (NaN where a neighbourhood has one)."""
    lanes = [x[:, i : x.shape[1] - 8 + i].copy() for i in range(9)]
    lo = np.empty_like(lanes[0])
    for a, b in _MEDIAN9:
        np.minimum(lanes[a], lanes[b], out=lo)
        np.maximum(lanes[a], lanes[b], out=lanes[b])
        lanes[a], lo = lo, lanes[a]
    return lanes[4]


def _noise_in_r(history: np.ndarray) -> np.ndarray:
    """(..., T, 9) histories -> (..., 9) noise sigma per channel in units of R (floor 0.1 % of R)."""
    with np.errstate(invalid="ignore"):
        return np.maximum(noise_sigma(history, axis=-2) / RANGE, 1e-3)


def _unbroken(st: _Stream, before: np.ndarray, n: int) -> np.ndarray:
    """Per hop: are the ``n`` samples before index ``before`` there, all from one unbroken segment?"""
    ok = before >= n
    if len(st.segment) >= n:
        i = np.clip(before, n, len(st.segment))
        ok &= st.segment[i - 1] == st.segment[i - n]
    return ok


def _unbroken_length(st: _Stream, before: np.ndarray) -> np.ndarray:
    """Per hop: how many samples before index ``before`` there are in one unbroken segment."""
    if not len(st.segment):
        return np.zeros(len(before), np.int64)
    i = np.clip(before, 1, len(st.segment))
    start = np.searchsorted(st.segment, st.segment[i - 1], side="left")  # segment ids only grow
    return np.where(before > 0, i - start, 0)


class Monitor:
    """The streaming core; feed it frames (:meth:`feed`, :meth:`feed_arrays`), send what it returns."""

    def __init__(self, classifier: WindowClassifier, codec: Codec | None = None,
                 config: MonitorConfig | None = None, residual: ResidualModel | None = None,
                 on_hop: Callable[[HopTrace], None] | None = None) -> None:
        self.classifier = classifier
        self.on_hop = on_hop  # called with each hop's HopTrace, after its decision
        self.codec = codec or Codec()
        self.config = config or MonitorConfig()
        cfg = self.config
        self.residual = residual if residual is not None or not cfg.residual else ResidualModel.load()
        self.window = int(classifier.window)
        # the per-window checks (jumps, pulses, transients, rails, spectral lines) read the samples the
        # CNN's CWT spans: a model whose slow planes reach further back (FeatureSpec.tail) keeps them
        # as they were tuned on 2.56 s windows
        self._check_window = min(self.window, int(getattr(classifier, "cwt_span", self.window)))
        self._tail = self.residual.tail if self.residual is not None else np.zeros(N_CH)
        self._tail_r = self.residual.tail_r if self.residual is not None else np.zeros((N_CH + 1, N_CH))
        self._has_tail_r = bool(self._tail_r.any())  # a card from before the tails: sigma-based tails
        self._hop_evidence = np.full(N_CH, np.nan)  # the latest hop's evidence, for on_hop
        self._model_error = np.zeros(N_CH)  # the residual model's own p99.9 error now, noise sigmas
        self._sigma_r = np.full(N_CH, np.nan)  # the latest hop's noise sigmas, units of R
        self._hop_ticks = cfg.ticks(cfg.hop_s, "hop_s")
        self._hop_samples = self._hop_ticks * round(TICK_S / DT)
        # the CNN takes each window's residual when its model has the residual planes
        self._window_residual = self.residual is not None and bool(getattr(classifier, "needs_residual", False))
        if self._window_residual:
            self._check_residual_of(classifier)
        # the lever's evidence: its own model (canmon.redundancy.lever) over the history a window's residual has
        self._lever_history = HISTORY - 1 + self.window if cfg.lever_evidence and self.residual is not None else 0
        self._history = max(self.window, HISTORY - 1 + self._hop_samples,  # samples a hop reads
                            HISTORY - 1 + self.window if self._window_residual else 0, self._lever_history)
        # the windows' residuals: the prediction at each point, kept while a window still holds it
        self._points = window_points(self.window)
        self._point_cache: dict[tuple[int, int, int, int], np.ndarray] = {}
        # the lever model's residual series, by the readings it ran on (see _lever_residuals)
        self._lever_cache: dict[bytes, np.ndarray] = {}
        self._health_ticks = cfg.ticks(cfg.health_period_s, "health_period_s")
        self._status_ticks = cfg.ticks(cfg.status_period_s, "status_period_s")
        self._streams = [_Stream() for _ in SENSOR_MESSAGES]
        self._msg_of_channel = np.zeros(N_CH, np.int64)
        self._slot_of_channel = np.zeros(N_CH, np.int64)
        for m, row in enumerate(self.codec.channel_index):
            for s, c in enumerate(row):
                self._msg_of_channel[c], self._slot_of_channel[c] = m, s
        ids = self.codec.frame_ids
        self._sensor_ids = {ids[n]: i for i, n in enumerate(SENSOR_MESSAGES)}
        self._reset_id = ids[MONITOR_RESET]
        self._known_ids = {ids[n] for n in (FAULT_INJECT, FAULT_CLEAR)}
        self._output_ids = np.array([ids[HEALTH_MESSAGE], ids[STATUS_MESSAGE]])
        self.counters = Counters()
        self.clock = -math.inf  # latest frame time seen
        self._start: float | None = None
        self._tick: int | None = None  # index of the last processed tick
        self.health = [Health.not_available] * N_CH
        self.latched: list[Health | None] = [None] * N_CH
        self._streak = np.zeros(N_CH, np.int64)
        self._held = np.zeros(N_CH, bool)  # the streak began with a held jump, not a vote
        self._streak_prob = np.zeros((N_CH, len(FaultClass)))
        self._lost = [False] * N_CH
        self._recent_slow: list[set[int]] = []  # per recent hop: channels whose level moved
        # per recent hop: mean residual per channel (sigmas), the channels left out, the histories
        self._recent_residual: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._without: dict[tuple[int, bool], np.ndarray] = {}  # this hop's evidence with a channel left out
        # the channels left out and the histories of the last residual_hops + BASELINE_LAG hops, the
        # channels left out now, and the evidence BASELINE_LAG hops ago (with a channel left out too)
        self._older: list[tuple[np.ndarray, np.ndarray]] = []
        self._want = np.zeros(N_CH, bool)
        self._base: dict[int | None, np.ndarray] = {}
        self._hop_means: list[np.ndarray] = []  # the last 8 hops' residual means, for the shape of a fault
        self._no_evidence = np.zeros(N_CH, np.int64)  # hops in a row each channel has gone without evidence
        self.detections: list[Detection] = []
        self.last_class = [FaultClass.normal] * N_CH  # the latest window's class, for display
        self.last_value = np.full(N_CH, np.nan)
        self.bus_error = False  # set by the live runner when the bus fails
        self._cum: tuple[np.ndarray, tuple[int, int, int], tuple[np.ndarray, ...]] | None = None

    def _check_residual_of(self, classifier: WindowClassifier) -> None:
        """A CNN given residuals must get those it was trained on: the same residual model, the same step."""
        assert self.residual is not None
        card = getattr(classifier, "card", None)
        want = card.get("residual") if isinstance(card, dict) else None
        if not isinstance(want, dict):
            return  # a classifier without a card (a test's own): nothing to check against
        where = getattr(classifier, "model_path", "the classifier")
        got = self.residual.card.get("sha256")
        if want.get("sha256") != got or want.get("step") != STEP:
            raise ModelError(
                f"model {where} was trained on the residuals of residual model sha256 "
                f"{str(want.get('sha256'))[:12]}... (step {want.get('step')}), the monitor loaded "
                f"{self.residual.path} (sha256 {str(got)[:12]}..., step {STEP}): rebuild one to match (make model)")
        if want.get("lever") != LEVER_RESIDUAL:
            raise ModelError(
                f"model {where} was trained on lever residuals {want.get('lever') or 'of the learned model'}, "
                f"this canmon gives the CNN {LEVER_RESIDUAL}'s: rebuild it (make model)")

    # --- intake ----------------------------------------------------------------------------------

    def feed(self, frames: Sequence[can.Message] | can.Message) -> list[can.Message]:
        """Feed ``can.Message``s (one or many, in arrival order); returns the frames to send."""
        if isinstance(frames, can.Message):
            frames = [frames]
        n = len(frames)
        if n == 0:
            return []
        ts = np.fromiter((m.timestamp for m in frames), np.float64, n)
        ids = np.fromiter((m.arbitration_id for m in frames), np.int64, n)
        dlc = np.fromiter((len(m.data) for m in frames), np.int64, n)
        ext = np.fromiter((m.is_extended_id for m in frames), bool, n)
        other = np.fromiter((m.is_remote_frame or m.is_error_frame or m.is_fd for m in frames), bool, n)
        data = np.zeros((n, 8), np.uint8)
        for i, m in enumerate(frames):
            d = bytes(m.data[:8])
            data[i, : len(d)] = np.frombuffer(d, np.uint8)
        return self.feed_arrays(ts, ids, data, dlc, ext, other)

    def feed_batch(self, batch: object) -> list[can.Message]:
        """Feed a ``canmon.bus.logs.FrameBatch`` (the fast replay path)."""
        b = batch  # duck-typed to keep canmon.bus.logs out of the core
        other = b.is_remote | b.is_error | b.is_fd  # type: ignore[attr-defined]
        data = b.data  # type: ignore[attr-defined]  # at least 8 bytes wide
        return self.feed_arrays(b.timestamp, b.arbitration_id.astype(np.int64), data,  # type: ignore[attr-defined]
                                b.dlc.astype(np.int64), b.is_extended, other)  # type: ignore[attr-defined]

    def feed_arrays(self, ts: np.ndarray, ids: np.ndarray, data: np.ndarray, dlc: np.ndarray,
                    is_extended: np.ndarray, ignore: np.ndarray) -> list[can.Message]:
        """Feed frames as arrays (one row per frame, arrival order); returns the frames to send."""
        ids = np.asarray(ids, np.int64)
        own = np.isin(ids, self._output_ids) & ~np.asarray(is_extended, bool)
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
            if echo_ts.size and echo_ts[-1] > self.clock:
                out = self._advance(float(echo_ts[-1]), [], echo_ts)
                self.clock = float(echo_ts[-1])
                return out
            return []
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
        mono = np.maximum.accumulate(np.concatenate([[self.clock], ts]))[1:]
        c.timestamps_backwards += int((ts < mono).sum() - bad_ts.sum())
        ext = np.asarray(is_extended, bool)
        c.ignored += int(((np.asarray(ignore, bool) | ext) & ~bad_ts).sum())
        std = ~(np.asarray(ignore, bool) | ext | bad_ts)
        dec = self.codec.decode_sensor_batch(np.where(std, ids, -1), data, dlc)
        sensor = dec.index >= 0
        resets = std & (ids == self._reset_id)
        short_resets = resets & (np.asarray(dlc) < 1)
        known = np.isin(ids, list(self._known_ids)) & std
        c.unknown_ids += int((std & ~sensor & ~resets & ~known).sum())
        c.commands += int(known.sum())
        c.reset_frames += int((resets & ~short_resets).sum())
        c.dlc_errors += int((sensor & ~dec.dlc_ok).sum() + short_resets.sum())
        c.crc_errors += int((sensor & dec.dlc_ok & ~dec.crc_ok).sum())
        c.range_errors += int((sensor & dec.dlc_ok & dec.crc_ok & ~dec.range_ok).sum())
        good = dec.ok
        if self._start is None and good.any():  # the clock starts with the first valid sensor frame
            self._start = float(mono[np.argmax(good)])
        seq_err = np.zeros(n, bool)
        for m, stream in enumerate(self._streams):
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
        out = self._advance(new_clock, reset_list, times)
        self.clock = max(self.clock, new_clock)
        return out

    def _append(self, s: _Stream, t: np.ndarray, counter: np.ndarray, values: np.ndarray) -> np.ndarray:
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

    def _trim(self) -> None:
        keep = self._history + 64
        for s in self._streams:
            if len(s.times) > keep:
                s.base += len(s.times) - keep
                s.times, s.values, s.segment = s.times[-keep:], s.values[-keep:], s.segment[-keep:]

    # --- time ------------------------------------------------------------------------------------

    def advance_to(self, t: float) -> list[can.Message]:
        """Let frame-less time pass (a live runner calls this when the bus is silent)."""
        if not abs(t) <= MAX_TIME_S or t <= self.clock:
            return []
        out = self._advance(t, [], np.empty(0))
        self.clock = t
        return out

    def _advance(self, new_clock: float, resets: list[tuple[float, int]],
                 frame_times: np.ndarray) -> list[can.Message]:
        out: list[can.Message] = []
        if self._start is None or not math.isfinite(new_clock):
            return out
        last = round(new_clock * 1e6) // TICK_US
        if self._tick is None:
            self._tick = round(self._start * 1e6) // TICK_US
        first = self._tick + 1
        if last < first:
            self._apply_resets(resets, new_clock + 1.0)
            return out
        # A long silence (no frame at all) is fast-forwarded: ticks more than 2 s after the latest
        # frame are skipped, which is enough for every timeout to show.
        seen = np.concatenate([[self.clock], frame_times])
        ticks = self._candidate_ticks(first, last, seen)
        tt = ticks * TICK_US / 1e6  # the same float as a frame stamped at that microsecond
        before = seen[np.maximum(np.searchsorted(seen, tt, side="left") - 1, 0)]
        quiet = tt - before > SILENCE_S
        if quiet.any() or len(ticks) < last - first + 1:
            kept = ticks[~quiet]  # runs of skipped ticks, over the whole range first..last
            self.counters.gaps_skipped += 1 if not len(kept) else (
                int(kept[0] > first) + int(np.count_nonzero(np.diff(kept) > 1)) + int(kept[-1] < last))
            ticks = kept
            tt = tt[~quiet]
        # per stream: how many samples came before each tick, and is the stream silent then
        before_tick = [np.searchsorted(st.times, tt, side="left") for st in self._streams]
        lost_stream = np.stack([self._silent(st, i, tt) for st, i in zip(self._streams, before_tick)], axis=1)
        lost = lost_stream[:, self._msg_of_channel]  # (ticks, channels)
        is_hop = ticks % self._hop_ticks == 0
        hops = np.flatnonzero(is_hop)
        latched_when_classified = self._latched_mask()
        results = self._classify_hops(hops, tt, before_tick, lost)
        r = 0
        pending = sorted(resets)
        for j, k in enumerate(ticks):
            b = float(tt[j])
            while pending and pending[0][0] < b:
                self._reset(pending.pop(0)[1])
            row = lost[j].tolist()
            changed = self._update_lost(row) if row != self._lost else False
            if is_hop[j]:
                if self._window_residual and not np.array_equal(self._latched_mask(), latched_when_classified):
                    # a latch or a reset earlier in this batch changed the channels left out of the
                    # windows' residuals: the hops from here on again, as a smaller batch would have them
                    latched_when_classified = self._latched_mask()
                    results[r:] = self._classify_hops(hops[r:], tt, before_tick, lost, count=False)
                changed |= self._decide(b, results[r])
                if self.on_hop is not None:
                    self.on_hop(HopTrace(b, results[r], self._hop_evidence.copy(), self._model_error.copy(),
                                         tuple(self.latched), tuple(self.health)))
                r += 1
            if changed or k % self._health_ticks == 0:
                out.append(self.codec.encode_health([int(h) for h in self.health], timestamp=b))
            if k % self._status_ticks == 0:
                out.append(self._status_frame(b))
        self._apply_resets(pending, math.inf)
        self._tick = int(last)
        for ch in range(N_CH):
            st = self._streams[self._msg_of_channel[ch]]
            if len(st.values):
                self.last_value[ch] = st.values[-1, self._slot_of_channel[ch]]
        self._trim()
        return out

    @staticmethod
    def _candidate_ticks(first: int, last: int, seen: np.ndarray) -> np.ndarray:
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

    def _silent(self, st: _Stream, before: np.ndarray, tt: np.ndarray) -> np.ndarray:
        """Per tick: has the stream had no sample for longer than the timeout?"""
        start = self._start if self._start is not None else -np.inf
        last = np.where(before > 0, st.times[np.maximum(before - 1, 0)] if len(st.times) else start, start)
        return tt - last > self.config.timeout_s

    def _apply_resets(self, resets: list[tuple[float, int]], before: float) -> None:
        for t, ch in sorted(resets):
            if t < before:
                self._reset(ch)

    # --- classification --------------------------------------------------------------------------

    def _classify_hops(self, hops: np.ndarray, tt: np.ndarray, before_tick: list[np.ndarray],
                       lost: np.ndarray, count: bool = True) -> list[HopView]:
        """For each hop (an index into the ticks): what it saw (:class:`HopView`), each channel's vote
        from its latest window.

        A channel's window is the last W samples before the hop, all from one unbroken segment.
        """
        W = self.window
        results = [HopView() for _ in hops]
        if count:
            self.counters.hops += len(hops)
        if not len(hops):
            return results
        parts, owners_h, owners_c = [], [], []
        for m, st in enumerate(self._streams):
            i = before_tick[m][hops]
            ok = _unbroken(st, i, W)
            chans = np.flatnonzero(self._msg_of_channel == m)
            for ch in chans:
                good = np.flatnonzero(ok & ~lost[hops, ch])
                if not len(good):
                    continue
                rows = i[good][:, None] - W + np.arange(W)
                parts.append(st.values[rows, self._slot_of_channel[ch]])
                owners_h.append(good)
                owners_c.append(np.full(len(good), ch))
        if not parts:
            return results
        x = np.concatenate(parts).astype(np.float32)
        hop_of = np.concatenate(owners_h)
        chans = np.concatenate(owners_c)
        order = np.lexsort((chans, hop_of))  # hop-major: results do not depend on the batching
        x, hop_of, chans = x[order], hop_of[order], chans[order]
        context = self._context(x, hop_of, chans, len(hops)) if getattr(self.classifier, "needs_context", False) \
            else None
        residual = self._window_residuals(hops, before_tick, lost)[hop_of, :, chans] if self._window_residual \
            else None
        step = self.config.batch_windows
        checked = x[:, -self._check_window :]
        rail, arrived = self._rail_check(checked, chans)
        moving, abrupt, pulse, crowded, sparse, strong = self._moving(checked)
        lined = line_ratio(checked) >= self.config.periodic_line_ratio
        for h, view in enumerate(results):
            mine = hop_of == h
            view.moving, view.abrupt = set(chans[mine & moving].tolist()), set(chans[mine & abrupt].tolist())
            view.pulses, view.crowded = set(chans[mine & pulse].tolist()), set(chans[mine & crowded].tolist())
            view.sparse, view.strong = set(chans[mine & sparse].tolist()), set(chans[mine & strong].tolist())
            view.lined = set(chans[mine & lined].tolist())
        if self.residual is not None:
            for view, hop_residual in zip(results, self._hop_residuals(hops, before_tick, lost)):
                view.residual = hop_residual
        for a in range(0, len(x), step):
            extra: dict[str, np.ndarray] = {}
            if context is not None:
                extra["context"] = context[a : a + step]
            if residual is not None:
                extra["residual"] = residual[a : a + step]
            cls, prob = self.classifier.classify(x[a : a + step], chans[a : a + step], **extra)
            # the range check overrides the CNN (a window that starts inside a short/open circuit
            # looks flat to it, one that holds its onset looks like a bias step); a drift that ran
            # into the rail stays a drift (it has no jump: a short or open circuit does), if the window
            # holds its arrival (one wholly on the rail, after a reset, is the rail's whatever the CNN says)
            r = np.where((cls != FaultClass.drift) | abrupt[a : a + step] | ~arrived[a : a + step],
                         rail[a : a + step], -1)
            # ... and a reading that went onto the rail smoothly, without a jump, drifted there
            r = np.where((rail[a : a + step] >= 0) & arrived[a : a + step] & ~abrupt[a : a + step],
                         int(FaultClass.drift), r)
            cls = np.where(r >= 0, r, cls)
            prob = np.where(r[:, None] >= 0, np.eye(len(FaultClass))[np.maximum(r, 0)], prob)
            for j in range(len(cls)):
                hop_j, ch_j = int(hop_of[a + j]), int(chans[a + j])
                results[hop_j].votes[ch_j] = (int(cls[j]), prob[j])
                if r[j] >= 0:
                    results[hop_j].at_rail.add(ch_j)
        if count:
            self.counters.windows_classified += len(x)
        return results

    def _hop_residuals(self, hops: np.ndarray, before_tick: list[np.ndarray],
                       lost: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Per hop: (mean residual per channel over the hop's samples in noise sigmas (9,), the channels
        left out of the predictions (9,) bool, the nine aligned histories (T, 9) it came from, their
        noise sigmas in units of R (9,)).

        The nine channels' histories are aligned by sample index (the three messages are sent
        together every 10 ms). Left out: the channels latched faulty now and those lost at the hop;
        a hop where another channel lacks an unbroken history gets NaN. :meth:`_decide` recomputes a
        hop whose left-out set has changed since (a latch or a reset earlier in the same batch).
        """
        short = HISTORY - 1 + self._hop_samples
        # the lever's longer history where a hop has it, else as much as it has (at least ``short``):
        # the other channels' evidence needs only ``short``, 2.8 s after a start or a gap, where a
        # full lever history held it back until HISTORY - 1 + W (7.67 s at W = 512; campaign seed
        # 2026 at W = 512, biases begun before it: delay p50 0.93 s against 0.45 s after it)
        hist = self._aligned_history(hops, before_tick, max(short, self._lever_history), at_least=short)
        left_out = lost[hops] | self._latched_mask()[None, :]
        out = np.full((len(hops), N_CH), np.nan)
        for mask in np.unique(left_out, axis=0):
            sel = np.flatnonzero((left_out == mask).all(axis=1))
            out[sel] = self._residual_means(hist[sel], mask)
        sigma = _noise_in_r(hist[:, -short:])  # (hops, 9): for the model's own error in sigmas (NaN: unknown)
        return [(out[h], left_out[h], hist[h], sigma[h]) for h in range(len(hops))]

    def _aligned_history(self, hops: np.ndarray, before_tick: list[np.ndarray], T: int,
                         at_least: int | None = None) -> np.ndarray:
        """(hops, T, 9): the last T samples of every channel before each hop, aligned by sample index
        (the three messages are sent together every 10 ms); NaN where a message's are not all there
        from one unbroken segment. With ``at_least``: a message with only n < T such samples, n at
        least ``at_least``, gives its last n (the first T - n NaN)."""
        hist = np.full((len(hops), T, N_CH), np.nan)
        for m, st in enumerate(self._streams):
            i = before_tick[m][hops]
            if at_least is None:
                n = np.where(_unbroken(st, i, T), T, 0)
            else:
                n = np.minimum(_unbroken_length(st, i), T)
                n[n < at_least] = 0
            good = np.flatnonzero(n > 0)
            if not len(good):
                continue
            rows = i[good][:, None] - T + np.arange(T)
            chans = np.flatnonzero(self._msg_of_channel == m)
            vals = np.moveaxis(st.values[np.maximum(rows, 0)][..., self._slot_of_channel[chans]], 2, 1)
            if (n[good] < T).any():  # a shorter history: its first T - n samples are not its own
                have = np.arange(T)[None, :] >= (T - n[good])[:, None]  # (good, T)
                vals = np.where(have[:, None, :], vals, np.nan)
            hist[good[:, None], :, chans[None, :]] = vals
        return hist

    def _window_residuals(self, hops: np.ndarray, before_tick: list[np.ndarray], lost: np.ndarray) -> np.ndarray:
        """(hops, W, 9) float32: each channel's residual over its window, as ``canmon.sim.dataset`` made
        them for training (``ResidualModel.window_residuals``), with the channels latched faulty or
        lost left out of the predictions; NaN where not known (a history not all there, a channel
        left out, too many left out). The CNN then classifies that window alone.

        A window's points (every STEP-th sample back from its last) are the last hop's, shifted by
        the hop: each point's prediction is computed once, by the first hop that holds it, and kept
        by its samples' absolute indices and the channels left out (measured, replay of a 600 s log:
        130x real time, 111x with all 52 points of every window computed at every hop).
        """
        assert self.residual is not None
        W, n_points = self.window, int(self._points[0]) + 1
        left_out = lost[hops] | self._latched_mask()[None, :]
        # the history each hop has: the shortest unbroken one of the messages whose channels are used
        # (shorter than the full one after a start or a gap: the window's first residuals are NaN then)
        length = np.full(len(hops), HISTORY - 1 + W)
        for m, st in enumerate(self._streams):
            used = ~left_out[:, self._msg_of_channel == m].all(axis=1)
            length = np.where(used, np.minimum(length, _unbroken_length(st, before_tick[m][hops])), length)
        ok = left_out.sum(axis=1) <= self.config.residual_max_left_out
        valid = np.where(ok & (length >= W), np.minimum(n_points - 1, (length - HISTORY) // STEP), -1)  # newest k
        end = np.stack([st.base + before_tick[m][hops] for m, st in enumerate(self._streams)], axis=1)
        bits = left_out @ (1 << np.arange(N_CH))

        def key(h: int, k: int) -> tuple[int, int, int, int]:
            e0 = int(end[h, 0]) - 1 - STEP * k
            return e0, int(end[h, 1] - end[h, 0]), int(end[h, 2] - end[h, 0]), int(bits[h])

        # the points not kept yet, each from the hop that holds it nearest its end
        owner: dict[tuple[int, int, int, int], tuple[int, int]] = {}
        for h in range(len(hops)):
            for k in range(int(valid[h]) + 1):
                kk = key(h, k)
                if kk not in self._point_cache and (kk not in owner or owner[kk][1] > k):
                    owner[kk] = (h, k)
        newest: dict[int, int] = {}
        for h, k in owner.values():
            newest[h] = max(newest.get(h, -1), k)
        groups: dict[tuple[int, int], list[int]] = {}
        for h, k in newest.items():
            groups.setdefault((int(bits[h]), k), []).append(h)
        for (_, kmax), members in groups.items():
            sel = np.array(members)
            mask = left_out[sel[0]]
            T = HISTORY + STEP * kmax
            u = normalised(self._aligned_history(hops[sel], before_tick, T), mask)
            at = T - 1 - STEP * np.arange(kmax + 1)
            pred = self.residual.predict_normalised(bin_features(u, 0, at), mask)  # (g, kmax + 1, 9)
            for j, h in enumerate(members):
                for k in range(kmax + 1):
                    kk = key(h, k)
                    if owner.get(kk) == (h, k):
                        self._point_cache[kk] = pred[j, k]
        # each window: its readings less the predictions of its points
        out = np.full((len(hops), W, N_CH), np.nan, np.float32)
        has = np.flatnonzero(valid >= 0)
        if len(has):
            P = np.full((len(has), n_points, N_CH), np.nan)
            for j, h in enumerate(has.tolist()):
                for k in range(int(valid[h]) + 1):
                    P[j, k] = self._point_cache[key(h, k)]
            u = normalised(self._aligned_history(hops[has], before_tick, W), None)
            r = (u - P[:, self._points]).astype(np.float32)
            # the lever's: its own model, over the history each hop has (as residual.lever_window runs it)
            span = np.minimum(length[has], HISTORY - 1 + W)
            for n in np.unique(span).tolist():
                sel = np.flatnonzero(span == n)
                lever = self._lever_residuals(self._aligned_history(hops[has[sel]], before_tick, n), None)
                r[sel, :, PLA] = lever[:, -W:]
            r[np.broadcast_to(left_out[has][:, None, :], r.shape)] = np.nan
            r[left_out[has][:, NL] | left_out[has][:, T1], :, PLA] = np.nan
            out[has] = r
            oldest = int(end[:, 0].max()) - 1 - STEP * n_points - 2 * self._hop_samples
            if len(self._point_cache) > 4 * n_points:
                self._point_cache = {kk: v for kk, v in self._point_cache.items() if kk[0] >= oldest}
        return out

    def _residual_means(self, hist: np.ndarray, left_out: np.ndarray, lever: bool = True) -> np.ndarray:
        """hist (g, T, 9) -> (g, 9) mean residual of the last hop in noise sigmas (NaN: unknown;
        the lever's too with ``lever=False``, which spares its model's run)."""
        assert self.residual is not None
        out = np.full((len(hist), N_CH), np.nan)
        if left_out.sum() > self.config.residual_max_left_out:
            return out  # the model was trained with one channel missing at most: no evidence
        short = hist[:, -(HISTORY - 1 + self._hop_samples):]
        full = np.flatnonzero(~np.isnan(short[:, :, ~left_out]).any(axis=(1, 2)))
        if len(full):
            h = short[full]
            r = self.residual.mean_residuals(h, self._hop_samples, left_out)  # (g, 9), units of R
            sigma = _noise_in_r(h)  # (g, 9)
            out[full] = np.where(left_out, np.nan, r / sigma)
            if lever and self._lever_history and not left_out[PLA]:
                # the lever's: its own model's, over the longer history, or as much of it as the hop
                # has after a start or a gap (as the window plane runs it: _window_residuals)
                hf = hist[full]
                have = np.isfinite(hf[:, :, _LEVER_INPUTS]).all(axis=2).sum(axis=1)  # NaN lead only
                own = np.full(len(full), np.nan)
                for n in np.unique(have[have >= short.shape[1]]).tolist():
                    sel = np.flatnonzero(have == n)
                    own[sel] = self._lever_residuals(hf[sel, -n:], left_out)[:, -self._hop_samples:].mean(axis=1)
                out[full, PLA] = own / sigma[:, PLA]
        return out

    def _lever_residuals(self, hist: np.ndarray, missing: np.ndarray | None) -> np.ndarray:
        """:func:`canmon.redundancy.lever.lever_residuals` of ``hist`` (g, T, 9), each history's run once: a hop's
        window plane, its evidence and its evidence without another channel (``_evidence_without``) run
        the lever's model over the same readings. Kept by a digest of the readings it reads (PLA, NL,
        T1), so no caller needs to know where its history came from. (``make bench``, when its per-sample
        loop ran on arrays, ~5 ms a run: run twice a hop, it took live CPU from 5.0 to 9.8 % of a core; once, 7.3 %.)"""
        if missing is not None and (missing[NL] or missing[T1]):
            return np.full(hist.shape[:2], np.nan)
        # (a digest, not the 12 KiB of readings: 1,024 of those would be 12 MiB of keys; the 24 h soak's RSS
        # was 200 MiB with them, 168 before the cache)
        keys = [hashlib.blake2b(row.tobytes(), digest_size=16).digest() for row in hist[:, :, _LEVER_INPUTS]]
        todo = [i for i, k in enumerate(keys) if k not in self._lever_cache]
        for i, r in zip(todo, lever_residuals(hist[todo]) if todo else ()):
            self._lever_cache[keys[i]] = r
        out = np.stack([self._lever_cache[k] for k in keys])
        for old in list(self._lever_cache)[: max(0, len(self._lever_cache) - _LEVER_CACHE)]:
            del self._lever_cache[old]  # the oldest first (dicts keep insertion order)
        return out

    def _latched_mask(self) -> np.ndarray:
        """Channels latched with a fault that moves their level (a spike or a periodic disturbance
        leaves the level, and the channel's use for the others' predictions, in place)."""
        return np.array([h in LEVEL_FAULTS for h in self.latched])

    def _context(self, x: np.ndarray, hop_of: np.ndarray, chans: np.ndarray, n_hops: int) -> np.ndarray:
        """Each window's engine context: the other channels' windows of the same hop (missing: skipped)."""
        from canmon.features import engine_context

        groups = np.full((n_hops, N_CH, x.shape[1]), np.nan)
        groups[hop_of, chans] = x
        return engine_context(groups)[hop_of, chans]

    def _moving(self, x: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per window: (did its level change by more than ``transient_sigmas`` noise sigmas,
        does it hold a one-sample jump of more than ``jump_sigmas`` sigmas of the sample differences,
        does it hold pulses: 1 to ``PULSE_RUNS`` runs of samples more than ``jump_sigmas`` noise sigmas
        off the running median of their 9 neighbours (which follows steps and ramps, so only pulses
        leave samples off it), at most ``PULSE_WIDTH`` samples a run and quiet after them,
        is it crowded: more than ``CROWDED_OFF`` samples off, more than any spike makes,
        are its samples off sparse: no more runs and samples than a spike's pulses make, overlapping
        or not, the last perhaps still going on; are they strong: pulses ``pulse_vote_sigmas`` off).

        Every real signal reaches us through the sensor's G(s) (overdamped, poles at 4.5 and 18 rad/s):
        its sample-to-sample change is a few per cent of its step at most, so a jump far above the
        noise is the sensor's own doing, never the engine's.
        """
        hop = self._hop_samples
        d = np.abs(np.diff(x, axis=1))
        sd_diff = median(d, 1) / 0.6745 + 1e-9
        noise = sd_diff / np.sqrt(2)
        step = np.abs(x[:, -hop:].mean(axis=1) - x[:, :hop].mean(axis=1))
        jump = d.max(axis=1) / sd_diff > self.config.jump_sigmas
        off = np.abs(x[:, 4:-4] - running_median9(x))
        is_off = off > self.config.jump_sigmas * noise[:, None]
        n_off = np.count_nonzero(is_off, axis=1)
        runs = np.count_nonzero(is_off[:, 1:] & ~is_off[:, :-1], axis=1) + is_off[:, 0]
        # a spike is a few short pulses and quiet after them; a periodic disturbance just begun makes
        # a few crests too, but keeps making them (measured: 2 of 120 onsets at 6-20 Hz passed for
        # spikes on the old rule, 1 to 6 samples off anywhere in the window)
        # quiet after a pulse, any of them: a train's later pulses may still be coming (quiet after the
        # last one held a train's confirmation back while its pulses kept coming: seed-11 campaign, 20
        # of 168 spikes over 0.5 s; after the first only, two pulses within 8 samples never were)
        m = is_off.shape[1]
        next_off = np.minimum.accumulate(np.where(is_off, np.arange(m), m)[:, ::-1], axis=1)[:, ::-1]
        quiet_for = next_off - np.arange(m)  # quiet samples from each one on
        ended = is_off[:, :-1] & ~is_off[:, 1:]  # a run ends before sample i + 1
        quiet = (ended & (quiet_for[:, 1:] >= PULSE_QUIET)).any(axis=1)
        few_runs = (runs >= 1) & (runs <= PULSE_RUNS)
        sparse = few_runs & (n_off <= PULSE_WIDTH * PULSE_RUNS)
        # ... and a pulse rises from its baseline within a sample: the samples beside it sit near their
        # running median, where a slow oscillation's crest has shoulders (measured on the campaign's
        # 3-10 Hz crests that passed for pulses: 3.3-5.8 sigmas, a third to two thirds of the crest;
        # spikes: 0.1-2.8 sigmas, under a tenth of the pulse)
        beside = np.zeros_like(is_off)
        beside[:, 1:] |= is_off[:, :-1]
        beside[:, :-1] |= is_off[:, 1:]
        shoulders = np.max(np.where(beside & ~is_off, off, 0.0), axis=1, initial=0.0)
        peak = off.max(axis=1)
        sharp = shoulders <= np.maximum(self.config.pulse_shoulder_sigmas * noise, PULSE_SHOULDER * peak)
        pulse = few_runs & (n_off <= PULSE_WIDTH * runs) & quiet & sharp
        crowded = n_off > CROWDED_OFF
        strong = pulse & (peak > self.config.pulse_vote_sigmas * noise)
        return step / noise > self.config.transient_sigmas, jump, pulse, crowded, sparse, strong

    def _rail_check(self, x: np.ndarray, chans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Range check per window: (short/open circuit class where the last hop sits on a rail, else -1;
        did the first hop sit off the rails, so that the window holds the arrival)."""
        hop = self._hop_samples
        return rail_band(x[:, -hop:], chans, self.config), rail_band(x[:, :hop], chans, self.config) < 0

    # --- decisions -------------------------------------------------------------------------------

    def _set(self, ch: int, state: Health) -> bool:
        if self.health[ch] == state:
            return False
        self.health[ch] = state
        return True

    def _update_lost(self, lost: list[bool]) -> bool:
        changed = False
        for ch, now in enumerate(lost):
            if now and not self._lost[ch]:
                self.counters.timeouts += 1
                self._streak[ch] = 0
                self._held[ch] = False
                self._streak_prob[ch] = 0
            self._lost[ch] = now
            if now:
                changed |= self._set(ch, Health.signal_lost)
            elif self.health[ch] == Health.signal_lost:
                changed |= self._set(ch, self.latched[ch] or Health.not_available)
        return changed

    def _decide(self, b: float, hop: HopView) -> bool:
        cfg = self.config
        votes, abrupt, at_rail, pulses = hop.votes, hop.abrupt, hop.at_rail, hop.pulses
        crowded, sparse, strong = hop.crowded, hop.sparse, hop.strong
        moving = hop.moving - {T1}  # the inlet temperature follows the flight, not the engine
        self._recent_slow = [*self._recent_slow[-(cfg.transient_hops - 1):], moving]
        recent = set().union(*self._recent_slow)
        evidence = self._evidence(hop.residual)
        self._hop_evidence = evidence
        windowed = np.isin(np.arange(N_CH), list(votes))  # the channels with a window
        self._no_evidence = np.where(np.isfinite(evidence), 0, self._no_evidence + windowed)
        mag = np.abs(np.where(np.isfinite(evidence), evidence, 0.0))
        lever = bool(self._lever_history)  # the lever's evidence is its own model's (canmon.redundancy.lever)
        # never another channel's strongest: the learned model's lever residual is large in every
        # transient, and the lever's own model's echoes NL's faults (an NL drift, 25 sigmas, was held
        # back as weaker than the lever's 58, with T45 latched)
        mag[PLA] = 0.0

        def strongest_other(ch: int) -> float:
            return float(np.max(np.delete(mag, ch)))

        changed = False
        for ch in range(N_CH):
            if self._lost[ch] or ch not in votes:
                continue
            cls, prob = votes[ch]
            by_pulses = False  # the vote is the pulse check's, not the CNN's
            self.last_class[ch] = FaultClass(cls)
            if self.latched[ch] is not None:
                continue
            # the rest of the engine moves too
            transient = len(recent - {ch}) >= cfg.transient_channels
            if (ch != PLA or lever) and np.isfinite(evidence[ch]):
                # analytical redundancy: a bias or drift must show against what the other channels
                # predict, and more than on any other; or, with this channel left out, the others
                # must agree among themselves (a fault here moves their predictions; one elsewhere stays)
                need = self._need(ch, transient)
                e = abs(evidence[ch])
                doubtful = e < need or (cls in SLOW and e < strongest_other(ch)
                                        and self._kept_without(ch, need, evidence, transient))
                # ... and it must be this channel's own: not another's fault seen through the predictions
                doubtful = doubtful or (cls in SLOW and self._leans_on_another(ch, evidence, need, transient))
                # the lever's model runs on NL and T1: their own fault moves it
                doubtful = doubtful or (ch == PLA and cls in SLOW
                                        and self._lever_leans_on_its_inputs(evidence, transient))
                # ... but a lever bias that jumped needs no more (no lever move through G(s) jumps, and
                # the lever's model is slow, the spool's lag, or blind, the schedule's ends)
                doubtful = doubtful and not (ch == PLA and cls == FaultClass.bias and ch in abrupt)
            elif ((ch != PLA or lever) and self.residual is not None
                  and self._no_evidence[ch] <= cfg.residual_wait_hops):
                # the residual's history (2.8 s) and its hops are not there yet: just after the
                # start or a gap, when the transient gate alone once raised false drifts; wait for them
                doubtful = True
            else:
                # ... and this channel's change is smooth like the engine's (the lever leads the
                # engine by up to ~2 s, so its residual is large in every move: it is left to this gate)
                doubtful = transient and not (cls == FaultClass.bias and ch in abrupt)
                if ch == PLA and not lever and not doubtful and np.isfinite(evidence[ch]):
                    # out of a transient the engine has answered the lever: an offset must show, and
                    # be the lever's own (an NL drift moved the lever's prediction: a false lever drift)
                    need = cfg.lever_residual_sigmas
                    doubtful = abs(evidence[ch]) < need or (cls in SLOW and self._leans_on_another(
                        ch, evidence, need, transient))
            if cls == FaultClass.normal and (ch != PLA or lever) and np.isfinite(evidence[ch]):
                # the residual alone: an offset too small, or a drift too slow, for the CNN to see in
                # one window; stricter: well above what the model itself misses by on fault-free
                # flights, and the others consistent once this channel is left out
                e = abs(evidence[ch])
                own = self._model_error[ch] if self._has_tail_r else self._tail[ch]  # older cards: sigmas
                alone = max(cfg.residual_alone_sigmas_transient if transient else cfg.residual_alone_sigmas,
                            cfg.residual_alone_tail * own)
                if (e >= alone and not self._leans_on_another(ch, evidence, alone, transient)
                        and not (ch == PLA and self._lever_leans_on_its_inputs(evidence, transient))):
                    _, others = self._strongest_without(ch)
                    if math.isinf(others):
                        # one channel is left out already and the model takes no second: the others
                        # as they are (a latched bias elsewhere once kept a fast drift unseen for 12 s)
                        others = strongest_other(ch)
                    shape = self._residual_shape(ch) if others < max(cfg.residual_sigmas, 0.5 * e) else None
                    if shape is not None:
                        cls = shape
                        prob = np.eye(len(FaultClass))[cls]
            if ch in at_rail:
                doubtful = False  # on a rail no engine reaches: the range check is evidence enough
            # a spike is a jump no engine makes (through G(s)); a window without one is no spike
            no_jump = cls == FaultClass.spike and (ch not in abrupt or ch in crowded)
            # an engine transient seen through a pressure's dynamics can pass for a slow oscillation
            unsure = cls == FaultClass.periodic_disturbance and transient and prob[cls] < cfg.transient_periodic_p
            if (cfg.pulse_vote and ch in strong and ch in abrupt and ch not in crowded and ch not in at_rail
                    and (cls in (FaultClass.normal, *SLOW) or (cfg.pulse_vote_unlined and ch not in hop.lined
                                                                and cls == FaultClass.periodic_disturbance))):
                # isolated pulses, quiet after, far beyond any noise, and a jump no engine makes: a spike
                # vote whatever the CNN says (it is slow to see a lone small pulse, or the lever's); never
                # a quick one. (At 6 robust sigmas a 4.6-sigma noise sample passed: 1 false spike in 10 h.)
                # A periodic call without a spectral line too: the CNN called 5 of the seed-2026 campaign's
                # lever pulses periodic (0.56-0.89) the hop after the first, which reset their streak
                cls, prob = int(FaultClass.spike), 0.5 * np.eye(len(FaultClass))[FaultClass.spike]
                by_pulses, unsure = True, False
            if (cfg.hold_jumps and ch in abrupt and ch not in crowded and ch not in at_rail and (
                    cls == FaultClass.normal or (doubtful and cls in SLOW) or cls == FaultClass.drift
                    or (cls == FaultClass.spike and ch not in sparse))):
                # a jump no engine makes, in a window the CNN calls normal or a doubtful bias/drift, or
                # a spike without a spike's few pulses (an oscillation's crests): something abrupt at
                # the window's very end (the first pulse of a spike, the first crest of a periodic
                # disturbance), where the CNN has never seen a fault begin (its training windows have
                # their onset by 75 %). It starts a streak (or keeps one going), without a class: the
                # next hop's vote names it (a spike or a periodic disturbance is confirmed a hop sooner)
                self._held[ch] |= self._streak[ch] == 0
                self._streak[ch] = max(self._streak[ch], 1)
                continue
            if cls == FaultClass.normal or (doubtful and cls in SLOW) or no_jump or unsure:
                self._streak[ch] = 0
                self._held[ch] = False
                self._streak_prob[ch] = 0
                changed |= self._set(ch, Health.normal)
                continue
            self._streak[ch] += 1
            self._streak_prob[ch] += prob
            p = self._streak_prob[ch].copy()
            p[FaultClass.normal] = -1.0
            # the class must fit the latest window, which has seen most of the fault:
            if ch in crowded or (ch not in pulses and cls != FaultClass.spike):
                # no spike where more samples are off than any spike makes (an earlier hop's spike
                # vote was a periodic disturbance's first crests: 12 Hz on T5, 1 of 25 onset phases),
                # nor where the CNN and the pulse check now both see none (a bias step at the very
                # end of a window passed for a pulse's start: 7 biases called spikes in the campaign)
                p[FaultClass.spike] = -1.0
            if ch not in at_rail:
                # a short or open circuit sits on its rail (3 large biases called short circuits)
                p[[FaultClass.short_circuit, FaultClass.open_circuit]] = -1.0
            if p.max() <= 0.0:
                continue  # no class fits the latest window yet: keep the streak, decide next hop
            if cls == FaultClass.spike and ch not in pulses and prob[cls] < cfg.sure_spike_p:
                # the CNN is unsure of a spike the pulse check does not see: a periodic disturbance
                # just begun looks like one (28-35 Hz, 0.3 s in); keep the streak, decide next hop
                continue
            found = Health(int(np.argmax(p)))
            if found == cls == FaultClass.periodic_disturbance and prob[cls] < cfg.periodic_latest_p:
                # the latest window has seen most of an oscillation: the CNN grows surer of a real one
                # (noise it once took for one, in steady flight: p 0.94-0.99, then 0.62-0.64 a hop
                # later, 2 false alarms in 10 h of the seed-7 campaign); keep the streak, decide next hop
                continue
            # the lever's bias or drift waits for the engine to have had time to answer, unless the
            # reading jumped: a bias step, which no lever move through G(s) makes
            lever_wait = ch == PLA and not (found == FaultClass.bias and ch in abrupt) and not (
                lever and np.isfinite(evidence[ch]))  # (its own model's evidence has seen the engine answer)
            needed = cfg.confirm if found not in SLOW else cfg.confirm_lever if lever_wait else cfg.confirm_slow
            if found == FaultClass.periodic_disturbance and ch not in hop.lined:
                # an oscillation the spectrum does not show yet (small, slow, or just begun) must last:
                # the CNN's periodic calls in noise did not last (up to 3 hops; seed 11 campaign: 2 false
                # alarms in 10 fault-free hours before this, 0 after, every other figure unchanged)
                needed = max(needed, cfg.confirm_periodic_unlined)
            if found == cls and ((found in QUICK and ch in at_rail) or (
                    found == FaultClass.spike and ch in pulses and prob[cls] >= cfg.quick_spike_p)):
                needed = cfg.confirm_quick  # the CNN and a second kind of evidence agree
            if (found == cls == FaultClass.bias and (ch != PLA or lever) and ch in abrupt
                    and np.isfinite(evidence[ch]) and not doubtful):
                needed = min(needed, cfg.confirm_bias_step)  # three kinds of evidence: CNN, jump, residual
            sure = found == cls and prob[cls] >= (cfg.quick_spike_p if ch in pulses else cfg.sure_spike_p)
            if (found == FaultClass.spike and self._held[ch] and self._streak[ch] - 1 < needed
                    and not (by_pulses or ch in strong or sure)):
                # a spike on the held jump and one CNN vote needs that vote as sure as a quick one (a
                # periodic disturbance's first crests: the CNN 0.63-0.83 sure of a spike, then periodic),
                # or the pulse check's strong pulses beside it (a lone pulse: the CNN 0.57 sure, a hop later)
                continue
            if self._streak[ch] >= needed:
                self.latched[ch] = found
                self.detections.append(Detection(b, NAMES[ch], found, float(p[found] / self._streak[ch])))
                changed |= self._set(ch, found)
            elif self.health[ch] == Health.not_available:
                changed |= self._set(ch, Health.normal)  # the window is full: no longer unknown
        return changed

    def _evidence(self, hop: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None) -> np.ndarray:
        """Each channel's mean residual over the last ``residual_hops`` hops (noise sigmas; NaN: unknown).

        The hops are kept with their histories; when the channels left out change (one latched
        faulty, or reset), the kept hops are recomputed without them, so a fault found on one
        channel stops weighing on the others' evidence at once.
        """
        cfg = self.config
        self._without, self._base = {}, {}
        if hop is None:
            self._older = []
            return np.full(N_CH, np.nan)
        res, left_out, hist, sigma = hop
        want = left_out | self._latched_mask()
        self._want = want
        self._older = [*self._older[-(cfg.residual_hops + BASELINE_LAG - 1):], (left_out, hist)]
        self._recent_residual = [*self._recent_residual[-(cfg.residual_hops - 1):], (res, left_out, hist)]
        self._hop_means = [*self._hop_means[-7:], res]
        kept = []
        for r, used, h in self._recent_residual:
            if not np.array_equal(used | want, used):
                used = used | want
                r = self._residual_means(h[None], used)[0]
            kept.append((r, used, h))
        self._recent_residual = kept
        # what the model itself can be off by now, in this hop's noise sigmas (its card's tails in
        # units of R, for the channel left out now, if one is)
        used = kept[-1][1]
        row = 1 + int(np.flatnonzero(used)[0]) if used.sum() == 1 else 0
        tail = self._tail_r[row].copy()
        if self._lever_history:
            tail[PLA] = LEVER_TAIL_R
        if cfg.residual_noise_power:  # a channel quieter than those that predict it
            ratio = np.maximum(np.nan_to_num(noise_ratio(sigma), nan=1.0), 1.0)
            tail = tail * ratio**cfg.residual_noise_power
        self._model_error = tail / np.nan_to_num(sigma, nan=1.0)
        self._sigma_r = sigma  # this hop's noise sigmas, units of R
        if len(kept) < cfg.residual_hops:
            return np.full(N_CH, np.nan)
        return np.mean([r for r, _, _ in kept], axis=0)

    def _residual_shape(self, ch: int) -> int | None:
        """Bias or drift, from the channel's hop residuals: still growing, away from zero, is a drift
        (None until 6 hops of them are there to tell)."""
        m = np.array([r[ch] for r in self._hop_means])
        if len(m) < 6 or not np.isfinite(m[-6:]).all():
            return None
        recent, older = float(np.mean(m[-2:])), float(np.mean(m[-6:-4]))  # 1 s apart
        growing = recent * older > 0 and abs(recent) - abs(older) > self.config.drift_growth
        return int(FaultClass.drift if growing else FaultClass.bias)

    def _evidence_without(self, ch: int, lever: bool = False) -> np.ndarray:
        """Every channel's evidence over the kept hops with ``ch`` left out too (NaN where that leaves
        too many out for the model; the lever's unless ``lever``). Kept for the hop: one vote's checks ask
        for the same channel left out up to four times."""
        if (ch, lever) not in self._without:
            gone = np.zeros(N_CH, bool)
            gone[ch] = True
            self._without[ch, lever] = self._mean_evidence([(used, h) for _, used, h in self._recent_residual],
                                                           gone, lever)
        return self._without[ch, lever]

    def _mean_evidence(self, hops: list[tuple[np.ndarray, np.ndarray]], also_out: np.ndarray,
                       lever: bool) -> np.ndarray:
        """The mean over ``hops`` (the channels each left out, its history) of their residual means
        with ``also_out`` left out too: evidence recomputed for another set of channels left out."""
        return np.mean([self._residual_means(h[None], used | also_out, lever)[0] for used, h in hops], axis=0)

    def _baseline(self, gone: int | None = None) -> np.ndarray:
        """Every channel's evidence ``BASELINE_LAG`` hops before this one, with the channels left out
        now (and ``gone`` too; NaN where unknown, the lever's always). Kept for the hop."""
        if gone not in self._base:
            n = self.config.residual_hops
            base = np.full(N_CH, np.nan)
            if len(self._older) == n + BASELINE_LAG:
                extra = np.zeros(N_CH, bool)
                if gone is not None:
                    extra[gone] = True
                base = self._mean_evidence(self._older[:n], self._want | extra, lever=False)
            self._base[gone] = base
        return self._base[gone]

    def _leans_on_another(self, ch: int, evidence: np.ndarray, need: float, transient: bool = False) -> bool:
        """Is ``ch``'s evidence another channel's fault seen through the predictions: does it
        collapse (under ``need`` and under half of what it was) once the lever, or the channel with
        the strongest other evidence, is left out too? (A drifting lever sensor moved the NL and P3
        predictions; the CNN, given their residuals, called them drifts before the lever's own was
        confirmed.) A fault of ``ch`` stays in its reading whatever the others' predictions lean on,
        give or take the model's error without that channel (a T45 bias at 6.2 sigmas in a
        transient, 6 then needed, kept 5.6 without the lever: a plain 'under need' held it back 2.7 s).
        Or is it that channel's echo (:meth:`_echoes`)?"""
        mag = np.abs(np.nan_to_num(evidence))
        mag[[ch, PLA]] = 0.0
        own = abs(float(evidence[ch]))
        for k in sorted({PLA, int(np.argmax(mag))} - {ch}):
            e = self._evidence_without(k, lever=ch == PLA)[ch]
            if (np.isfinite(e) and abs(e) < min(need, 0.5 * own)
                    # ... where the model without k is not merely offset: k's evidence is ch's echo
                    # by the changes since the baseline (a P3 bias: P3's 7.9 was 2.6 without P5,
                    # -5.4 before the fault; P5's -18.3 was -18.6 without P3, -16.4 before)
                    and not (self.config.echo_check and self._echoes_by_change(k, ch, evidence, transient))):
                return True
        # (a P3 bias moves the NL and the P5 predictions: P5's strongest other is NL's echo, not P3)
        return self.config.echo_check and any(self._echoes(ch, k, evidence, transient) for k in range(N_CH)
                                              if k != ch and mag[k] >= self._need(k, transient))

    def _strongest_without(self, ch: int) -> tuple[int | None, float]:
        """The channel (not the lever) with the largest evidence once ``ch`` is left out too, and its
        size (None and infinite where that leaves too many out for the model: not consistent)."""
        wo = self._evidence_without(ch)
        if not np.isfinite(np.delete(wo, [ch, PLA])).any():
            return None, math.inf
        mag = np.abs(np.where(np.isfinite(wo), wo, 0.0))
        mag[[ch, PLA]] = 0.0
        k = int(np.argmax(mag))
        return k, float(mag[k])

    def _kept_without(self, ch: int, need: float, evidence: np.ndarray, transient: bool) -> bool:
        """With ``ch`` left out too, do the others still disagree: does one keep ``need`` and half of
        ``ch``'s evidence (a fault elsewhere stays; one of ``ch``'s leaves with it), unless that one's
        is ``ch``'s echo?"""
        k, others = self._strongest_without(ch)
        return others >= max(need, 0.5 * abs(float(evidence[ch]))) and not (
            self.config.echo_check and k is not None and self._echoes(k, ch, evidence, transient))

    def _echoes(self, k: int, ch: int, evidence: np.ndarray, transient: bool) -> bool:
        """Is ``k``'s evidence ``ch``'s fault seen through ``k``'s prediction, and not the other way
        round: with ``ch`` left out, ``k``'s falls under half of what it was (in its own
        direction), while ``ch``'s, with ``k`` left out, keeps its need and half of itself, with its
        sign? Where one model is poor without the other, its
        evidence does not collapse to nothing: a P3 bias drags the P5 prediction, which leans on it, and
        P5's evidence (10 sigmas) outgrew P3's own (6.5) while staying at 3.7 without P3, P5's model's
        own offset there before the fault (4.1): P5's drift was confirmed, P3's bias missed (6 of the
        three campaigns' 21 misses: seeds 2026, 7, 11). Judged on each evidence's change since before
        the onset (:meth:`_echoes_by_change`), or else on the levels, unless the changes say the reverse.
        Never the lever's (its evidence is its own model's)."""
        if PLA in (k, ch) or k == ch or not (np.isfinite(evidence[k]) and np.isfinite(evidence[ch])):
            return False
        if self._echoes_by_change(k, ch, evidence, transient):
            return True
        # ... by the levels, unless the changes say the reverse (the model without k offset: k's fault
        # seen through ch's prediction, ch's evidence collapsing without k by that offset alone)
        return (self._echo(k, ch, evidence, self._evidence_without(ch)[k], self._evidence_without(k)[ch], transient)
                and not self._echoes_by_change(ch, k, evidence, transient))

    def _echoes_by_change(self, k: int, ch: int, evidence: np.ndarray, transient: bool) -> bool:
        """:meth:`_echoes` on each evidence's change since ``BASELINE_LAG`` hops before: where the
        model without the other channel is offset (P5's without P3: -16 sigmas in steady flight), its
        level says nothing of the fault, its change does (seed-7 campaign: 2 P3 biases taken for P5's
        fault, P3's own evidence also collapsing without P5, which offset it by -5)."""
        if PLA in (k, ch) or k == ch or not self.config.echo_by_change:
            return False
        base = self._baseline()
        return self._echo(k, ch, evidence - base, self._evidence_without(ch)[k] - self._baseline(ch)[k],
                          self._evidence_without(k)[ch] - self._baseline(k)[ch], transient)

    def _echo(self, k: int, ch: int, evidence: np.ndarray, k_without: float, ch_without: float,
              transient: bool) -> bool:
        """k's evidence halves in its own direction without ch, while ch's keeps its need and half of
        itself without k (``evidence``: each channel's, or its change)."""
        if not (np.isfinite(evidence[k]) and np.isfinite(evidence[ch])
                and np.isfinite(k_without) and np.isfinite(ch_without)):
            return False
        # signed: what is left of each in its own direction (P5's -6.7 became +4.6 without P3: no part of it)
        k_left = k_without * np.sign(evidence[k])
        ch_left = ch_without * np.sign(evidence[ch])
        return bool(k_left < 0.5 * abs(evidence[k])
                    and ch_left >= max(self._need(ch, transient), 0.5 * abs(evidence[ch])))

    def _lever_leans_on_its_inputs(self, evidence: np.ndarray, transient: bool) -> bool:
        """Is the lever's evidence a fault of NL or T1, the readings its model runs on? NL reading 1 %
        high makes the lever's residual 2 deg low (``canmon.redundancy.lever.PER_NL``): where NL's own residual
        (predicted without the lever) is off by ``residual_sigmas`` and, so converted, makes at least
        half of the lever's, with its sign, the lever's evidence is NL's (a small NL bias, 3-5 sigmas
        of NL's noise, is 10-20 of a quiet lever's; an NL drift reaches the lever's residual before
        NL's own confirms: 3 and 5 false lever drifts in the campaign before this). T1 (the corrected
        speed's temperature): its own evidence where it counts."""
        cfg = self.config
        without = self._evidence_without(PLA)
        own = float(evidence[PLA])
        # (with another channel left out already the model takes no second: NL's evidence as it is)
        nl = without[NL] if np.isfinite(without[NL]) else evidence[NL]
        if np.isfinite(nl) and abs(nl) >= cfg.residual_sigmas:
            nl_pct = nl * self._sigma_r[NL] * RANGE[NL]
            expected = LEVER_PER_NL * nl_pct / RANGE[PLA] / self._sigma_r[PLA]  # in the lever's sigmas
            if np.isfinite(expected) and expected * own > 0 and abs(expected) >= 0.5 * abs(own):
                return True
        return bool(np.isfinite(without[T1]) and abs(without[T1]) >= self._need(T1, transient))

    def _need(self, ch: int, transient: bool) -> float:
        """The evidence a bias/drift vote of ``ch`` needs: ``residual_sigmas`` (``..._transient``) and
        ``residual_tail`` times the model's own error now (the lever's model: ``lever_tail``, a heavier tail)."""
        cfg = self.config
        tail = cfg.lever_tail if ch == PLA else cfg.residual_tail
        return max(cfg.residual_sigmas_transient if transient else cfg.residual_sigmas, tail * self._model_error[ch])

    def _reset(self, ch: int) -> None:
        targets = range(N_CH) if ch == ALL_CHANNELS else ([ch] if 0 <= ch < N_CH else [])
        self.counters.resets += 1
        for c in targets:
            self.latched[c] = None
            self._streak[c] = 0
            self._held[c] = False
            self._streak_prob[c] = 0
            if not self._lost[c] and self.health[c] != Health.not_available:
                self.health[c] = Health.normal

    # --- status ----------------------------------------------------------------------------------

    def state(self) -> MonitorState:
        if self.bus_error:
            return MonitorState.bus_error
        if all(h == Health.not_available for h in self.health):
            return MonitorState.starting
        if any(self._lost):
            return MonitorState.degraded
        return MonitorState.running

    def _status_frame(self, b: float) -> can.Message:
        frames, rejected, seq = self._counts_before(b)
        return self.codec.encode_status(self.state(), frames_received=frames, crc_errors=rejected,
                                        counter_errors=seq, timeouts=self.counters.timeouts, timestamp=b)

    def _counts_before(self, b: float) -> tuple[int, int, int]:
        """(frames, rejected, counter errors) of the frames received before time b."""
        c = self.counters
        if self._cum is None:
            return c.frames, c.crc_errors + c.dlc_errors + c.range_errors, c.counter_errors + c.duplicates
        mono, base, inc = self._cum
        i = int(np.searchsorted(mono, b, side="left"))
        return tuple(int(x) + (int(d[i - 1]) if i else 0) for x, d in zip(base, inc))  # type: ignore[return-value]

    def summary(self) -> dict[str, object]:
        """Counters, first confirmed fault per channel, and every detection (for reports)."""
        first: dict[str, dict[str, object]] = {}
        for d in self.detections:
            first.setdefault(d.channel, {"class": d.health.name, "time": d.time, "probability": d.probability})
        return {
            "counters": vars(self.counters).copy(),
            "health": {NAMES[i]: h.name for i, h in enumerate(self.health)},
            "first_fault": {ch: first.get(ch) for ch in NAMES},
            "detections": [{"time": d.time, "channel": d.channel, "class": d.health.name,
                            "probability": d.probability} for d in self.detections],
        }
