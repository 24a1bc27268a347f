"""The residual evidence's thresholds, from its fault-free distribution and a false-alarm target.

A bias or drift is confirmed where a channel's evidence (its mean residual over the last hops, noise
sigmas) stays over its need, the larger of ``residual_sigmas`` and ``residual_tail`` times the
residual model's own error, for ``confirm_slow`` hops. On healthy data that must happen less often than
the target allows. Per channel, the statistic is the evidence over the model's error, kept over the
last ``confirm_slow`` hops (the smallest of them, where the evidence also clears ``residual_sigmas``):
the level it crosses at the target's rate is where the channel's need must be. Calibration data is
minutes, the target is per hours, so the level is extrapolated from the statistic's upper tail:
peaks over its 98th percentile, an exponential fitted to their excesses (the tail of a maximum of
near-Gaussian evidence is exponential-like), solved for the target's rate. The result is a
per-channel multiplier of the model's error (``MonitorConfig.tail_scale``), never under 1: the card's
own tails stay the floor.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from canmon.channels import NAMES
from canmon.monitor.config import TICK_S, MonitorConfig

__all__ = ["TAIL_QUANTILE", "tail_scales"]

TAIL_QUANTILE = 0.98  # the peaks-over-threshold level: the top 2 % of a channel's statistic
MIN_PEAKS = 20  # fewer peaks than this: the tail is not fitted, the largest seen is the level


def _kept_over(ratio: np.ndarray, clears: np.ndarray, hops: int) -> np.ndarray:
    """(n, 9) per hop: the smallest ratio over the last ``hops`` hops, 0 where one of them did not clear
    ``residual_sigmas`` (its evidence could not count then)."""
    r = np.where(clears, ratio, 0.0)
    if len(r) < hops:
        return np.zeros((0, r.shape[1]))
    win = np.lib.stride_tricks.sliding_window_view(r, hops, axis=0)  # (n - hops + 1, 9, hops)
    return win.min(axis=-1)


def tail_scales(traces: Sequence[np.ndarray], hours: float, false_alarms_per_hour: float,
                config: MonitorConfig | None = None, monitored: np.ndarray | None = None) -> dict[str, Any]:
    """Per channel, the multiplier of the model's error that puts the need where healthy evidence
    crosses it at the target's rate; ``traces``: per fault-free case, its hops' (evidence, model error)
    ``(hops, 2, 9)`` (``canmon.learn.campaign.fly_recorded(traces=True)``); ``hours``: their length.
    -> {"tail_scale": [9 floats], "per_channel": {name: what was measured}}."""
    cfg = config or MonitorConfig()
    n_ch = len(NAMES)
    monitored = np.ones(n_ch, bool) if monitored is None else np.asarray(monitored, bool)
    stats = []
    for t in traces:
        if not len(t):
            continue
        e, me = np.abs(t[:, 0]), t[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(me > 0, e / me, 0.0)
        clears = np.isfinite(e) & (e >= cfg.residual_sigmas)
        stats.append(_kept_over(np.nan_to_num(ratio, nan=0.0), clears, cfg.confirm_slow))
    s = np.concatenate(stats) if stats else np.zeros((0, n_ch))
    hops_per_hour = 3600.0 / cfg.hop_s if cfg.hop_s else 3600.0 / TICK_S
    per_channel_target = false_alarms_per_hour / max(1, int(monitored.sum()))
    p_target = per_channel_target / hops_per_hour  # the share of hops allowed over the level
    scales = np.ones(n_ch)
    report: dict[str, Any] = {}
    for c, name in enumerate(NAMES):
        x = s[:, c] if len(s) else np.zeros(0)
        x = x[np.isfinite(x)]
        if not monitored[c] or not len(x):
            report[name] = {"hops": int(len(x))}
            continue
        u = float(np.quantile(x, TAIL_QUANTILE))
        peaks = x[x > u] - u
        if len(peaks) >= MIN_PEAKS and peaks.mean() > 0:
            beta = float(peaks.mean())  # the exponential's scale, by its maximum likelihood
            share = len(peaks) / len(x)
            level = u + beta * np.log(share / p_target) if share > p_target else u
        else:
            beta, level = float("nan"), float(x.max())
        level = max(level, float(x.max()))  # never under what was seen
        scales[c] = max(1.0, level / cfg.residual_tail)
        report[name] = {"hops": int(len(x)), "p98": round(u, 3), "exp_scale": round(beta, 3),
                        "max": round(float(x.max()), 3), "level": round(float(level), 3),
                        "scale": round(float(scales[c]), 3)}
    return {"tail_scale": [round(float(v), 4) for v in scales], "per_channel": report,
            "hours": round(hours, 4), "target_per_hour": false_alarms_per_hour}
