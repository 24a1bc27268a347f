"""The residual evidence's thresholds, from its fault-free distribution and a false-alarm target.

A bias or drift is confirmed where a channel's evidence (its mean residual over the last hops, noise
sigmas) stays over its need, the larger of ``residual_sigmas`` and ``residual_tail`` times the
residual model's own error, for ``confirm_slow`` hops. On healthy data that must happen less often than
the target allows. Per channel, the statistic is the evidence over the model's error, kept over the
last ``confirm_slow`` hops (the smallest of them, where the evidence also clears ``residual_sigmas``):
the level it crosses at the target's rate is where the channel's need must be. Calibration data is
minutes, the target is per hours, so the level is extrapolated from the statistic's upper tail by
declustered peaks over threshold (Coles, *An Introduction to Statistical Modeling of Extreme Values*,
5.3): the hops over a high quantile of the statistic (where it is not 0) are grouped into clusters (runs apart by fewer
than ``confirm_slow`` hops: one excursion of the evidence, which is one alarm at most), the clusters'
maxima over the threshold fitted by an exponential, and the level is where the clusters' rate per hour
times the exponential's tail is the channel's share of the target. The result is a per-channel
multiplier of the model's error (``Thresholds.tail_scale``), never under 1: the card's own tails
stay the floor.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from canmon.channels import NAMES
from canmon.monitor.config import MonitorConfig

__all__ = ["TAIL_QUANTILES", "cluster_maxima", "kept_ratios", "tail_excesses", "tail_scales"]

TAIL_QUANTILES = (0.95, 0.9, 0.75, 0.5)  # the peaks-over-threshold level, the first with MIN_PEAKS excursions
MIN_PEAKS = 10  # fewer clusters than this: the tail is not fitted, the largest seen is the level


def _kept_over(ratio: np.ndarray, clears: np.ndarray, hops: int) -> np.ndarray:
    """(n, 9) per hop: the smallest ratio over the last ``hops`` hops, 0 where one of them did not clear
    ``residual_sigmas`` (its evidence could not count then)."""
    r = np.where(clears, ratio, 0.0)
    if len(r) < hops:
        return np.zeros((0, r.shape[1]))
    win = np.lib.stride_tricks.sliding_window_view(r, hops, axis=0)  # (n - hops + 1, 9, hops)
    return win.min(axis=-1)


def cluster_maxima(x: np.ndarray, u: float, gap: int) -> np.ndarray:
    """The maxima of ``x``'s runs over ``u``, runs fewer than ``gap`` samples apart counted as one."""
    over = np.flatnonzero(x > u)
    if not len(over):
        return np.zeros(0)
    starts = np.r_[0, np.flatnonzero(np.diff(over) > gap) + 1]
    return np.maximum.reduceat(x[over], starts)


def kept_ratios(traces: Sequence[np.ndarray], cfg: MonitorConfig) -> list[np.ndarray]:
    """Per fault-free case, per hop and channel: the evidence over the model's error, kept over the last
    ``confirm_slow`` hops where it also clears ``residual_sigmas`` (0 where not)."""
    stats = []  # per case: (hops, 9)
    for t in traces:
        if not len(t):
            continue
        e, me = np.abs(t[:, 0]), t[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(me > 0, e / me, 0.0)
        clears = np.isfinite(e) & (e >= cfg.thresholds.residual_sigmas)
        stats.append(_kept_over(np.nan_to_num(ratio, nan=0.0), clears, cfg.confirm_slow))
    return stats


def tail_excesses(cols: list[np.ndarray], gap: int) -> tuple[float, np.ndarray]:
    """The peaks-over-threshold level of one channel's statistic (``cols``: per case) and its clusters'
    excesses over it: the first of ``TAIL_QUANTILES`` of the hops whose evidence counts at all (most hops'
    does not: a point mass at 0) with ``MIN_PEAKS`` excursions, or the last tried."""
    x = np.concatenate(cols) if cols else np.zeros(0)
    positive = x[x > 0]
    u, peaks = float(x.max()) if len(x) else 0.0, np.zeros(0)
    for q in TAIL_QUANTILES:
        if not len(positive):
            break
        u = float(np.quantile(positive, q))
        peaks = np.concatenate([cluster_maxima(col, u, gap) for col in cols]) - u
        if len(peaks) >= MIN_PEAKS:
            break
    return u, peaks


def tail_scales(traces: Sequence[np.ndarray], hours: float, false_alarms_per_hour: float,
                config: MonitorConfig | None = None, monitored: np.ndarray | None = None) -> dict[str, Any]:
    """Per channel, the multiplier of the model's error that puts the need where healthy evidence
    crosses it at the target's rate; ``traces``: per fault-free case, its hops' (evidence, model error)
    ``(hops, 2, 9)`` (``canmon.learn.campaign.fly_recorded(traces=True)``); ``hours``: their length.
    -> {"tail_scale": [9 floats], "per_channel": {name: what was measured}}."""
    cfg = config or MonitorConfig()
    n_ch = len(NAMES)
    monitored = np.ones(n_ch, bool) if monitored is None else np.asarray(monitored, bool)
    stats = kept_ratios(traces, cfg)
    per_channel_target = false_alarms_per_hour / max(1, int(monitored.sum()))  # alarms an hour a channel
    scales = np.ones(n_ch)
    report: dict[str, Any] = {}
    for c, name in enumerate(NAMES):
        cols = [st[:, c][np.isfinite(st[:, c])] for st in stats]
        x = np.concatenate(cols) if cols else np.zeros(0)
        if not monitored[c] or not len(x):
            report[name] = {"hops": int(len(x))}
            continue
        u, peaks = tail_excesses(cols, cfg.confirm_slow)
        if len(peaks) >= MIN_PEAKS and peaks.mean() > 0:
            beta = float(peaks.mean())  # the exponential's scale, by its maximum likelihood
            rate = len(peaks) / hours  # excursions over u an hour
            level = u + beta * np.log(rate / per_channel_target) if rate > per_channel_target else u
        else:
            beta, level = float("nan"), float(x.max())
        level = max(level, float(x.max()))  # never under what was seen
        scales[c] = max(1.0, level / cfg.thresholds.residual_tail)
        report[name] = {"hops": int(len(x)), "threshold": round(u, 3), "clusters": int(len(peaks)),
                        "exp_scale": round(beta, 3), "max": round(float(x.max()), 3), "level": round(float(level), 3),
                        "scale": round(float(scales[c]), 3)}
    return {"tail_scale": [round(float(v), 4) for v in scales], "per_channel": report,
            "hours": round(hours, 4), "target_per_hour": false_alarms_per_hour}
