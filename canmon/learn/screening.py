"""Screening healthy recordings for what is not normal, before anything is fit on them.

"Healthy" logs still hold faults now and then: a sensor stuck, spiking, on a rail, or stepping. A
fit on them would learn the fault as normal, so :func:`screen` finds such stretches per channel with
robust statistics of the recordings alone (no canmon model) and cuts them out, with a margin:

* **stuck**: the channel's samples do not change, or change far less than its own noise elsewhere,
  for `STUCK_MIN_S` or longer (its local noise, over windows of `STUCK_WINDOW` samples, below
  `STUCK_RATIO` of its noise sigma over all recordings);
* **spike**: samples more than `SPIKE_SIGMAS` noise sigmas off the running median of their 9
  neighbours (the monitor's pulse check, ``canmon.monitor.checks.running_median9``); the median
  follows steps and ramps, so only pulses leave samples off it;
* **rail**: the running median within `RAIL_LOW` of R above lo or `RAIL_HIGH` of R below hi, where
  canmon calls a short or an open circuit (the fault table's levels, ``canmon.sim.faults``);
* **step**: a jump of more than `STEP_SIGMAS` sigmas of the sample differences within one sample that
  holds (the level after it differs from the level before by about the jump) and that no other
  channel shares: where `STEP_SHARED_CHANNELS` other channels jump at the same instant, the engine
  (or the ECU) moved, not one sensor (the lever, PLA, is the pilot's input: its step is shared where
  the engine answers it within `LEVER_ANSWER_S`). A step and the next step back of about its size enclose a
  biased stretch, all of it cut; a step without one is cut to the end of its segment.

A noise sigma is the robust one of first differences (`canmon.redundancy.stats.noise_sigma`), of
each channel in each file, over its 1 s windows that change at all (so that stuck stretches, however
long, do not pull it down); the recordings' where a file's is below `STUCK_RATIO` of that (a file of a
stuck sensor); never below the channel's resolution (one LSB of its signal). Every
threshold is a multiple of it, chosen for a false-finding rate far below one in the hours a user
records, not tuned on a log.

:class:`ChannelStats` describe each channel on what is kept: its noise, operating envelope and
rates of change, as they go into the model bundle (:meth:`ChannelStats.to_dict`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from canmon.channels import CHANNELS, DT, HI, LO, NAMES, RANGE
from canmon.learn.recordings import SAMPLES_PER_HOUR, Recordings, Segment
from canmon.monitor.checks import running_median9
from canmon.redundancy.stats import median, noise_sigma
from canmon.sim.faults import OPEN_LEVEL, SHORT_LEVEL

__all__ = [
    "MARGIN_S",
    "MIN_SEGMENT_S",
    "RAIL_HIGH",
    "RAIL_LOW",
    "SPIKE_SIGMAS",
    "STEP_SHARED_CHANNELS",
    "STEP_SIGMAS",
    "STUCK_MIN_S",
    "STUCK_RATIO",
    "STUCK_WINDOW",
    "ChannelStats",
    "Excluded",
    "Finding",
    "Screened",
    "screen",
]

N_CH = len(CHANNELS)

# --- the rules' thresholds -------------------------------------------------------------------------
# stuck: the local noise, from the mean absolute difference over 1 s (100 differences: its relative
# error is about 10 %; an engine's move only adds to it), below a tenth of the channel's noise sigma:
# many standard errors away, and a sensor's noise does not drop tenfold between operating points;
# "for seconds": 2 s of it
STUCK_WINDOW = 100  # samples
STUCK_RATIO = 0.1
STUCK_MIN_S = 2.0
# ... its ends trimmed back to where the samples change by less than this (sigmas) from one to the next
STUCK_TRIM = 3 * STUCK_RATIO
STUCK_CORE = 10
# a channel whose noise sigma is under one LSB repeats its value most of the time: unchanged samples
# are what it gives when healthy, and no stuck finding can be told from that
STUCK_MIN_LSB = 1.0
# spike: a Gaussian sample 9 sigma off its neighbours' median is a 1e-19 event (the monitor's
# pulse_vote_sigmas is 9 too); real noise has heavier tails, and the fault table's spikes (5-30 % of R)
# are still 5-200 sigma for sensors of 0.15-1 % of R noise
SPIKE_SIGMAS = 9.0
# rail: the fault table's short and open circuit levels (within 5 % of R of lo, 3 % of R of hi); the
# ranges are chosen so that the engine's envelope stays 9 % of R clear of both (canmon.channels)
RAIL_LOW = SHORT_LEVEL[1]
RAIL_HIGH = OPEN_LEVEL[1]
# step: a one-sample difference of 9 sigmas of the differences (a 1e-19 event for noise), and at
# least STEP_HOLD of the level change across it (medians of STEP_LEVEL samples either side): every
# real signal reaches the bus through its sensor's lag, which spreads a change of the engine over
# many samples, where a bias or a connector's step is complete within one
STEP_SIGMAS = 9.0
STEP_LEVEL = 10  # samples (0.1 s) either side
STEP_HOLD = 0.5
# ... not shared: this many other channels jumping by STEP_SHARED_SIGMAS (of their differences) within
# STEP_COINCIDENCE samples is the engine or the ECU (the monitor's transient_channels is 2 too)
STEP_SHARED_CHANNELS = 2
STEP_SHARED_SIGMAS = 5.0
STEP_COINCIDENCE = 3  # samples
# ... but the lever (PLA) is the pilot's input, which can step: its step is shared when, LEVER_ANSWER_S
# later, the engine has answered it (STEP_SHARED_CHANNELS other channels' levels moved by STEP_SHARED_SIGMAS)
LEVER = NAMES.index("PLA")
LEVER_ANSWER_S = 2.0
# a step back within a factor of 2 of the step's size ends the biased stretch
STEP_BACK_FACTOR = 2.0
# findings of one kind on one channel closer than this are one finding (a spike train, a level
# flickering at a rail's edge)
MERGE_S = 1.0
# what is cut: each finding's stretch and this much either side: the detectors' edges are within a
# second, and a fault's lead-in (a drift before a step, a connector working loose) is not normal either
MARGIN_S = 3.0
# pieces shorter than this are left out: they hold no 1 s difference (ChannelStats.rate_1s) and too
# little to estimate a noise from
MIN_SEGMENT_S = 1.0

_SIGMA_OF_MEAN_ABS_DIFF = math.sqrt(math.pi) / 2.0  # sigma = E|d| * sqrt(pi) / 2 for d ~ N(0, 2 sigma^2)
_SIGMA_OF_MEDIAN_ABS_DIFF = 1.0 / 0.6745 / math.sqrt(2.0)  # noise_sigma's scale of median |d|
_MEDIAN_CHUNK = 1 << 16  # samples per running-median call (bounds its nine lane copies)


@dataclass(frozen=True)
class Finding:
    """One stretch of one channel that is not normal. Times are on the log's clock, seconds."""

    channel: str
    source: str
    start_time: float
    end_time: float
    kind: str  # "stuck", "spike", "rail", "step"
    why: str

    def __str__(self) -> str:
        return f"{self.channel} {self.kind} {self.start_time:.2f}-{self.end_time:.2f} s in {self.source}: {self.why}"


@dataclass(frozen=True)
class Excluded:
    """A stretch left out of a segment: its time span and why (the findings' kinds and channels, or
    "shorter than MIN_SEGMENT_S")."""

    source: str
    start_time: float
    end_time: float
    reason: str

    @property
    def hours(self) -> float:
        return (self.end_time - self.start_time) / 3600.0


def _json_number(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


@dataclass
class ChannelStats:
    """One channel on the kept segments, physical units. NaN where it is absent or has no samples.

    ``noise_sigma``: robust white-noise sigma of first differences over all kept segments
    (``noise_sigma_per_segment``: each segment's, in order). Envelope: ``p001`` / ``p50`` / ``p999``
    are the 0.1 / 50 / 99.9 percentiles of the readings, ``minimum`` / ``maximum``. Rates:
    ``rate_10ms`` / ``rate_1s`` the 99.9 percentile of |change| over 10 ms and over 1 s.
    ``resolution`` is the signal's LSB.
    """

    name: str
    unit: str
    present: bool
    samples: int
    resolution: float
    noise_sigma: float
    noise_sigma_per_segment: list[float] = field(default_factory=list)
    p001: float = math.nan
    p50: float = math.nan
    p999: float = math.nan
    minimum: float = math.nan
    maximum: float = math.nan
    rate_10ms: float = math.nan
    rate_1s: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types; NaN becomes None."""
        out: dict[str, Any] = {"name": self.name, "unit": self.unit, "present": self.present,
                               "samples": self.samples}
        for k in ("resolution", "noise_sigma", "p001", "p50", "p999", "minimum", "maximum", "rate_10ms", "rate_1s"):
            out[k] = _json_number(getattr(self, k))
        out["noise_sigma_per_segment"] = [_json_number(x) for x in self.noise_sigma_per_segment]
        return out


@dataclass(eq=False)
class Screened:
    """The recordings with what is not normal cut out.

    ``segments``: the pieces kept (views into the recordings' arrays); ``findings``: what was found;
    ``excluded``: each stretch left out (findings with their margins, pieces too short); ``stats``:
    one :class:`ChannelStats` per channel, channel order; ``noise_sigma`` (9,) each channel's over
    all recordings before screening (as the rules measure it, see the module), ``rule_sigma`` the
    sigmas the rules used per file; ``notes``: what the rules could not judge.
    """

    segments: list[Segment]
    findings: list[Finding]
    excluded: list[Excluded]
    stats: list[ChannelStats]
    present: np.ndarray
    noise_sigma: np.ndarray
    hours_in: float
    rule_sigma: dict[str, np.ndarray] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def hours(self) -> float:
        """Hours kept."""
        return sum(s.n for s in self.segments) / SAMPLES_PER_HOUR

    @property
    def excluded_hours(self) -> float:
        return sum(e.hours for e in self.excluded)

    def stats_dict(self) -> dict[str, Any]:
        """The channel statistics by name, for the model bundle."""
        return {s.name: s.to_dict() for s in self.stats}

    def report(self) -> str:
        """A few lines for the terminal: what was found and what was left out."""
        share = self.excluded_hours / self.hours_in if self.hours_in else 0.0
        lines = [f"screening: {len(self.findings)} finding{'s' if len(self.findings) != 1 else ''}; "
                 f"{self.hours:.3f} h kept in {len(self.segments)} segment{'s' if len(self.segments) != 1 else ''}, "
                 f"{self.excluded_hours:.3f} h "
                 f"left out ({100 * share:.1f} %)"]
        lines += [f"  {f}" for f in self.findings]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


# --- statistics helpers ----------------------------------------------------------------------------


def _pooled_sigma(diffs: list[np.ndarray]) -> float:
    """noise_sigma over several segments at once: its scale of the median |difference|, pooled."""
    d = np.abs(np.concatenate(diffs)) if diffs else np.zeros(0)
    if not len(d):
        return math.nan
    return float(median(d, 0, finite=True, overwrite=True)) * _SIGMA_OF_MEDIAN_ABS_DIFF


def _live_differences(segs: list[Segment], c: int) -> np.ndarray:
    """|first differences| of channel c within the windows of STUCK_WINDOW samples of the segments
    whose noise_sigma is not 0 (where the sensor changes at all)."""
    out = []
    for s in segs:
        if s.n < STUCK_WINDOW:
            continue
        d = np.abs(np.diff(s.values[: s.n // STUCK_WINDOW * STUCK_WINDOW, c].reshape(-1, STUCK_WINDOW), axis=1))
        out.append(d[median(d, 1, finite=True) > 0].ravel())
    return np.concatenate(out) if out else np.zeros(0)


def _sigma_of(live: list[np.ndarray], segs: list[Segment], c: int) -> float:
    """A channel's noise sigma for the rules: noise_sigma's, of the differences of its windows that
    change at all (stretches of a stuck sensor, however long, do not pull it down; the median over
    all of them, not per window, is not pulled up by the engine's transients); with no such window,
    of all its differences."""
    d = np.concatenate(live) if live else np.zeros(0)
    if len(d):
        return float(median(d, 0, finite=True, overwrite=True)) * _SIGMA_OF_MEDIAN_ABS_DIFF
    return _pooled_sigma([np.diff(s.values[:, c]) for s in segs if s.n > 1])


def _median9(x: np.ndarray) -> np.ndarray:
    """The running median of each sample's 9-sample neighbourhood, for every sample (the ends
    reflected), in chunks so that the nine lanes stay small."""
    n = len(x)
    padded = np.pad(x, 4, mode="reflect") if n > 4 else np.pad(x, 4, mode="edge")
    out = np.empty(n)
    for a in range(0, n, _MEDIAN_CHUNK):
        b = min(n, a + _MEDIAN_CHUNK)
        out[a:b] = running_median9(padded[None, a : b + 8])[0]
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True."""
    if not len(mask):
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[False], mask, [False]]).astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _merge(runs: list[tuple[int, int]], gap: int) -> list[list[tuple[int, int]]]:
    """Group runs (sorted) whose gaps are at most ``gap`` samples."""
    groups: list[list[tuple[int, int]]] = []
    for r in runs:
        if groups and r[0] - groups[-1][-1][1] <= gap:
            groups[-1].append(r)
        else:
            groups.append([r])
    return groups


def _fmt(x: float, unit: str) -> str:
    a = abs(x)
    digits = 3 if a < 1 else 2 if a < 10 else 1 if a < 1000 else 0
    return f"{x:.{digits}f} {unit}"


# --- the rules -------------------------------------------------------------------------------------


@dataclass
class _Hit:
    """A finding within one segment: sample range [a, b) and its text."""

    channel: int
    a: int
    b: int
    kind: str
    why: str


def _stuck(x: np.ndarray, c: int, sigma: float) -> list[_Hit]:
    if len(x) <= STUCK_WINDOW:
        return []
    local = _local_noise(x)
    flagged = local < STUCK_RATIO * sigma  # window j covers samples j .. j + STUCK_WINDOW
    if not flagged.any():
        return []
    n = len(x)
    cover = np.zeros(n + 1, np.int64)  # samples covered by a flagged window
    starts = np.flatnonzero(flagged)
    np.add.at(cover, starts, 1)
    np.add.at(cover, starts + STUCK_WINDOW + 1, -1)
    mask = np.cumsum(cover)[:n] > 0
    ch = CHANNELS[c]
    out = []
    small = np.abs(np.diff(x)) <= STUCK_TRIM * sigma
    for a, b in _runs(mask):
        # a window flagged at the stretch's edge may reach a few live samples: trim them off, back to
        # the first and last STUCK_CORE small changes in a row (live noise makes that many by chance
        # with a probability of 1e-8)
        core = [r for r in _runs(small[a : b - 1]) if r[1] - r[0] >= STUCK_CORE]
        if not core:
            continue
        a, b = a + core[0][0], a + core[-1][1] + 1
        if (b - a) * DT < STUCK_MIN_S - 1e-9:
            continue
        spread = float(np.ptp(x[a:b]))
        what = "unchanged" if spread == 0.0 else f"within {_fmt(spread, ch.unit)}"
        out.append(_Hit(c, a, b, "stuck", f"{ch.name} {what} for {(b - a) * DT:.1f} s where its noise "
                                          f"elsewhere is {_fmt(sigma, ch.unit)}"))
    return out


def _local_noise(x: np.ndarray) -> np.ndarray:
    """Per window of STUCK_WINDOW + 1 samples (one per start): sigma from its mean |difference|."""
    cs = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(x)))])
    return (cs[STUCK_WINDOW:] - cs[:-STUCK_WINDOW]) / STUCK_WINDOW * _SIGMA_OF_MEAN_ABS_DIFF


def _spikes_and_rails(x: np.ndarray, c: int, sigma: float) -> list[_Hit]:
    ch = CHANNELS[c]
    med = _median9(x)
    out: list[_Hit] = []
    off = np.abs(x - med)
    is_off = off > SPIKE_SIGMAS * sigma
    merge = int(round(MERGE_S / DT))
    if is_off.any():
        for group in _merge(_runs(is_off), merge):
            a, b = group[0][0], group[-1][1]
            peak = float(off[a:b].max())
            widths = sorted({q - p for p, q in group})
            pulses = f"{len(group)} pulse{'s' if len(group) > 1 else ''}"
            within = f" within {(b - a) * DT:.2f} s" if len(group) > 1 else ""
            wide = f"{widths[0]}-{widths[-1]}" if widths[0] != widths[-1] else str(widths[0])
            out.append(_Hit(c, a, b, "spike",
                            f"{ch.name}: {pulses}{within}, {wide} sample{'s' if widths[-1] > 1 else ''} wide, up to "
                            f"{_fmt(peak, ch.unit)} ({peak / sigma:.0f} sigma, {100 * peak / ch.range:.1f} % of "
                            f"R) off the median of their neighbours"))
    low = med < LO[c] + RAIL_LOW * RANGE[c]
    high = med > HI[c] - RAIL_HIGH * RANGE[c]
    for mask, rail, pct, reads in ((low, "low", RAIL_LOW, "a short circuit"), (high, "top", RAIL_HIGH,
                                                                            "an open circuit")):
        if not mask.any():
            continue
        level = ch.lo if rail == "low" else ch.hi
        for group in _merge(_runs(mask), merge):
            a, b = group[0][0], group[-1][1]
            out.append(_Hit(c, a, b, "rail",
                            f"{ch.name} within {100 * pct:.0f} % of R of its {rail} rail ({_fmt(level, ch.unit)}) "
                            f"for {(b - a) * DT:.2f} s (median {_fmt(float(np.median(x[a:b])), ch.unit)}): canmon "
                            f"reads this as {reads}"))
    return out


def _steps(values: np.ndarray, c: int, sigma: np.ndarray, present: np.ndarray, explained: np.ndarray) -> list[_Hit]:
    """Steps of channel c; ``explained`` (n,) marks the samples near its other findings (a stuck
    sensor letting go, a short circuit's onset), whose jumps are theirs."""
    x = values[:, c]
    n = len(x)
    d = np.diff(x)
    sd = math.sqrt(2.0) * sigma[c]
    cand = np.flatnonzero(np.abs(d) > STEP_SIGMAS * sd)
    cand = cand[~explained[cand]]
    if not len(cand):
        return []
    others = np.array([j for j in np.flatnonzero(present) if j != c], np.int64)
    answer = int(round(LEVER_ANSWER_S / DT))
    steps: list[tuple[int, float, float]] = []  # (i: the jump is between i and i + 1, its size, level change)
    for i in cand:
        i = int(i)
        lo, hi = max(0, i + 1 - STEP_LEVEL), min(n, i + 1 + STEP_LEVEL)
        level = float(np.median(x[i + 1 : hi]) - np.median(x[lo : i + 1]))
        jump = float(d[i])
        if level * jump <= 0 or abs(level) < STEP_HOLD * abs(jump) or abs(jump) < STEP_HOLD * abs(level):
            continue  # it does not hold (a pulse), or the level moved over many samples (the engine)
        if c == LEVER:  # the pilot's input: the engine answers it later, with its lags
            after = min(n, i + 1 + answer)
            level_j = (np.median(values[max(i + 1, after - STEP_LEVEL) : after, others], axis=0)
                       - np.median(values[lo : i + 1, others], axis=0))
            moved = int((np.abs(level_j) > STEP_SHARED_SIGMAS * sigma[others]).sum())
        else:
            a, b = max(0, i - STEP_COINCIDENCE), min(n - 1, i + STEP_COINCIDENCE + 1)
            near = np.abs(np.diff(values[a : b + 1, others], axis=0)).max(axis=0, initial=0.0)
            moved = int((near > STEP_SHARED_SIGMAS * math.sqrt(2.0) * sigma[others]).sum())
        if moved >= STEP_SHARED_CHANNELS:
            continue
        if steps and i - steps[-1][0] <= STEP_COINCIDENCE:  # one step over adjacent samples
            continue
        steps.append((i, jump, level))
    ch = CHANNELS[c]
    out: list[_Hit] = []
    k = 0
    while k < len(steps):
        i, jump, level = steps[k]
        back = None
        for q in range(k + 1, len(steps)):
            _, _, lq = steps[q]
            if lq * level < 0 and abs(level) / STEP_BACK_FACTOR <= abs(lq) <= abs(level) * STEP_BACK_FACTOR:
                back = q
                break
        size = f"{'+' if level > 0 else '-'}{_fmt(abs(level), ch.unit)} ({abs(level) / sigma[c]:.0f} sigma)"
        alone = (f"the engine not answering within {LEVER_ANSWER_S:g} s" if c == LEVER
                 else "no other channel with it")
        text = f"{ch.name} stepped by {size} within one sample, {alone}"
        if back is not None:
            j = steps[back][0]
            out.append(_Hit(c, i + 1, j + 1, "step", f"{text}; stepped back after {(j - i) * DT:.2f} s"))
            k = back + 1
        else:
            out.append(_Hit(c, i + 1, n, "step", f"{text}; no step back: left out to the segment's end "
                                             f"({(n - i) * DT:.1f} s)"))
            break
    return out


# --- screen --------------------------------------------------------------------------------------


def screen(recordings: Recordings) -> Screened:
    """Find what is not normal in the recordings (see the module), cut it out, describe the rest."""
    present = np.asarray(recordings.present, bool)
    resolution = np.asarray(recordings.resolution, np.float64)
    segs = recordings.segments
    notes: list[str] = []
    # each file's own noise: recordings of one engine on other days, loggers or sensors differ
    by_file: dict[str, list[Segment]] = {}
    for s in segs:
        by_file.setdefault(s.source, []).append(s)
    windows = {source: [_live_differences(in_file, c) if present[c] else np.zeros(0) for c in range(N_CH)]
               for source, in_file in by_file.items()}
    sigma = np.array([_sigma_of([w[c] for w in windows.values()], segs, c) if present[c] else np.nan
                      for c in range(N_CH)])
    rule_sigma: dict[str, np.ndarray] = {}
    for source, in_file in by_file.items():
        here = np.array([_sigma_of([windows[source][c]], in_file, c) if present[c] else np.nan for c in range(N_CH)])
        # ... unless it is far below the others' (a file of a stuck sensor): then theirs
        here = np.where(here >= STUCK_RATIO * sigma, here, sigma)
        rule_sigma[source] = np.where(np.isfinite(here), np.maximum(here, resolution), np.nan)
    stuck_ok = sigma >= STUCK_MIN_LSB * resolution  # NaN: False
    for c in np.flatnonzero(present & ~stuck_ok):
        values = {float(v) for s in segs for v in (np.min(s.values[:, c]), np.max(s.values[:, c]))}
        if len(values) == 1:
            notes.append(f"{NAMES[c]} is {_fmt(values.pop(), CHANNELS[c].unit)} in every sample of every recording: "
                         "a sensor not fitted, or stuck throughout; nothing can be learnt of it")
            continue
        notes.append(f"{NAMES[c]}'s noise ({_fmt(float(sigma[c]), CHANNELS[c].unit)}) is under "
                     f"{STUCK_MIN_LSB:g} LSB ({_fmt(STUCK_MIN_LSB * resolution[c], CHANNELS[c].unit)}): "
                     "it repeats its value when healthy, so a stuck sensor cannot be told from it")
    findings: list[Finding] = []
    excluded: list[Excluded] = []
    kept: list[Segment] = []
    margin = int(round(MARGIN_S / DT))
    shortest = int(round(MIN_SEGMENT_S / DT))
    for s in segs:
        hits: list[_Hit] = []
        sig = rule_sigma[s.source]
        for c in np.flatnonzero(present):
            x = s.values[:, c]
            own = _stuck(x, int(c), float(sig[c])) if stuck_ok[c] else []
            own += _spikes_and_rails(x, int(c), float(sig[c]))
            explained = np.zeros(s.n, bool)
            for h in own:
                if h.kind != "spike":
                    explained[max(0, h.a - margin) : min(s.n, h.b + margin)] = True
            hits += own + _steps(s.values, int(c), sig, present, explained)
        hits.sort(key=lambda h: (h.a, h.channel))
        t = s.start_time
        findings += [Finding(NAMES[h.channel], s.source, t + h.a * DT, t + h.b * DT, h.kind, h.why) for h in hits]
        # the cuts: each hit with its margin, merged
        cut = np.zeros(s.n, bool)
        for h in hits:
            cut[max(0, h.a - margin) : min(s.n, h.b + margin)] = True
        for a, b in _runs(cut):
            inside = [h for h in hits if h.a < b and h.b > a]
            why = ", ".join(sorted({f"{NAMES[h.channel]} {h.kind}" for h in inside}))
            excluded.append(Excluded(s.source, t + a * DT, t + b * DT, why))
        for a, b in _runs(~cut):
            if b - a < shortest:
                excluded.append(Excluded(s.source, t + a * DT, t + b * DT, f"shorter than {MIN_SEGMENT_S:g} s"))
            else:
                kept.append(Segment(s.source, t + a * DT, s.values[a:b]))
    excluded.sort(key=lambda e: (e.source, e.start_time))
    stats = [_channel_stats(c, kept, bool(present[c]), float(resolution[c])) for c in range(N_CH)]
    return Screened(kept, findings, excluded, stats, present, sigma, recordings.hours, rule_sigma, notes)


def _channel_stats(c: int, segs: list[Segment], present: bool, resolution: float) -> ChannelStats:
    ch = CHANNELS[c]
    usable = [s for s in segs if s.n > 1] if present else []
    n = sum(s.n for s in usable)
    st = ChannelStats(ch.name, ch.unit, present, n, resolution, math.nan)
    if not usable:
        return st
    st.noise_sigma = _pooled_sigma([np.diff(s.values[:, c]) for s in usable])
    st.noise_sigma_per_segment = [float(noise_sigma(s.values[:, c])) for s in usable]
    x = np.concatenate([s.values[:, c] for s in usable])
    st.p001, st.p50, st.p999 = (float(v) for v in np.percentile(x, [0.1, 50.0, 99.9]))
    st.minimum, st.maximum = float(x.min()), float(x.max())
    del x
    st.rate_10ms = float(np.percentile(np.abs(np.concatenate([np.diff(s.values[:, c]) for s in usable])), 99.9))
    lag = int(round(1.0 / DT))
    one_s = [np.abs(s.values[lag:, c] - s.values[:-lag, c]) for s in usable if s.n > lag]
    if one_s:
        st.rate_1s = float(np.percentile(np.concatenate(one_s), 99.9))
    return st
