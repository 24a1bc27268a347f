"""The per-window checks beside the CNN: the range check (rail bands), jumps, pulses and transients,
and the spectral line of a periodic disturbance. Pure functions of a batch of windows."""

from __future__ import annotations

import numpy as np

from canmon.channels import LO, RANGE
from canmon.health import FaultClass
from canmon.monitor.config import MonitorConfig
from canmon.redundancy.stats import median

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


def rail_band(x: np.ndarray, chans: np.ndarray, config: MonitorConfig) -> np.ndarray:
    """Per stretch of readings (n, k) of channels ``chans``: short_circuit where its median sits on the
    low rail (below lo + ``rail_short`` R), open_circuit on the top rail (above lo + ``rail_open`` R),
    else -1: the monitor's range check."""
    frac = (median(x, 1) - LO[chans]) / RANGE[chans]
    return np.where(frac < config.thresholds.rail_short, int(FaultClass.short_circuit),
                    np.where(frac > config.thresholds.rail_open, int(FaultClass.open_circuit), -1))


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
    (``python tools/studies/periodic_line.py``): white noise, 13 of 400,000 windows at 40 or more, the largest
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
# median lands in lane 4. np.median over a sliding window view partitions each run of 9 on its own;
# 19 element-wise min/max pairs over whole lanes give the same values several times faster.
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


def window_checks(x: np.ndarray, hop: int, config: MonitorConfig) -> tuple[np.ndarray, ...]:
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
    d = np.abs(np.diff(x, axis=1))
    sd_diff = median(d, 1) / 0.6745 + 1e-9
    noise = sd_diff / np.sqrt(2)
    step = np.abs(x[:, -hop:].mean(axis=1) - x[:, :hop].mean(axis=1))
    jump = d.max(axis=1) / sd_diff > config.thresholds.jump_sigmas
    off = np.abs(x[:, 4:-4] - running_median9(x))
    is_off = off > config.thresholds.jump_sigmas * noise[:, None]
    n_off = np.count_nonzero(is_off, axis=1)
    runs = np.count_nonzero(is_off[:, 1:] & ~is_off[:, :-1], axis=1) + is_off[:, 0]
    # a spike is a few short pulses and quiet after them; a periodic disturbance just begun makes
    # a few crests too, but keeps making them (a count of samples off alone lets its onset pass)
    # quiet after a pulse, any of them: not only after the last (a train's later pulses may still be
    # coming), nor only after the first (two pulses within PULSE_QUIET samples never would be)
    m = is_off.shape[1]
    next_off = np.minimum.accumulate(np.where(is_off, np.arange(m), m)[:, ::-1], axis=1)[:, ::-1]
    quiet_for = next_off - np.arange(m)  # quiet samples from each one on
    ended = is_off[:, :-1] & ~is_off[:, 1:]  # a run ends before sample i + 1
    quiet = (ended & (quiet_for[:, 1:] >= PULSE_QUIET)).any(axis=1)
    few_runs = (runs >= 1) & (runs <= PULSE_RUNS)
    sparse = few_runs & (n_off <= PULSE_WIDTH * PULSE_RUNS)
    # ... and a pulse rises from its baseline within a sample: the samples beside it sit near their
    # running median, where a slow oscillation's crest has shoulders (in canmon campaign's flights a
    # 3-10 Hz crest's are 3.3-5.8 sigmas, a third to two thirds of the crest; a spike's 0.1-2.8 sigmas,
    # under a tenth of the pulse)
    beside = np.zeros_like(is_off)
    beside[:, 1:] |= is_off[:, :-1]
    beside[:, :-1] |= is_off[:, 1:]
    shoulders = np.max(np.where(beside & ~is_off, off, 0.0), axis=1, initial=0.0)
    peak = off.max(axis=1)
    sharp = shoulders <= np.maximum(config.thresholds.pulse_shoulder_sigmas * noise, PULSE_SHOULDER * peak)
    pulse = few_runs & (n_off <= PULSE_WIDTH * runs) & quiet & sharp
    crowded = n_off > CROWDED_OFF
    strong = pulse & (peak > config.thresholds.pulse_vote_sigmas * noise)
    return step / noise > config.thresholds.transient_sigmas, jump, pulse, crowded, sparse, strong


def rail_check(x: np.ndarray, chans: np.ndarray, hop: int, config: MonitorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Range check per window: (short/open circuit class where the last hop sits on a rail, else -1;
    did the first hop sit off the rails, so that the window holds the arrival)."""
    return rail_band(x[:, -hop:], chans, config), rail_band(x[:, :hop], chans, config) < 0
