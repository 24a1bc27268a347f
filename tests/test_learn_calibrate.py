"""The residual evidence's per-channel thresholds from its fault-free distribution (canmon.learn.calibrate)."""

from __future__ import annotations

import numpy as np

from canmon.learn.calibrate import cluster_maxima, tail_scales
from canmon.monitor.config import MonitorConfig


def traces(rng: np.random.Generator, n_cases: int, hops: int, spread: np.ndarray) -> list[np.ndarray]:
    """Fault-free (evidence, model error) per hop: evidence ~ N(0, spread) sigmas, model error 2 sigmas."""
    out = []
    for _ in range(n_cases):
        e = rng.standard_normal((hops, 9)) * spread
        e = np.apply_along_axis(lambda c: np.convolve(c, np.ones(3) / 3, "same"), 0, e)  # 3-hop means
        out.append(np.stack([e, np.full((hops, 9), 2.0)], axis=1))
    return out


def test_a_wider_channel_gets_a_larger_multiplier_and_none_goes_under_one() -> None:
    rng = np.random.default_rng(0)
    spread = np.array([1.0, 1.0, 6.0, 1.0, 1.0, 10.0, 1.0, 1.0, 1.0])
    out = tail_scales(traces(rng, 20, 480, spread), hours=20 * 120 / 3600, false_alarms_per_hour=0.1)
    s = np.array(out["tail_scale"])
    assert (s >= 1.0).all()
    assert s[5] > s[2] > max(s[[0, 1, 3, 4, 6, 7, 8]])
    assert out["per_channel"]["P3"]["level"] >= out["per_channel"]["P3"]["max"]  # never under what was seen


def test_a_stricter_target_asks_for_more() -> None:
    rng = np.random.default_rng(1)
    t = traces(rng, 20, 480, np.full(9, 6.0))
    loose = np.array(tail_scales(t, 0.67, 10.0)["tail_scale"])
    strict = np.array(tail_scales(t, 0.67, 0.01)["tail_scale"])
    assert (strict >= loose).all() and (strict > loose).any()


def test_evidence_under_residual_sigmas_never_counts() -> None:
    rng = np.random.default_rng(2)
    small = traces(rng, 5, 480, np.full(9, 0.5))  # |evidence| never reaches 3 sigmas
    assert tail_scales(small, 0.17, 0.1, MonitorConfig())["tail_scale"] == [1.0] * 9
    none_monitored = tail_scales(small, 0.17, 0.1, monitored=np.zeros(9, bool))
    assert none_monitored["tail_scale"] == [1.0] * 9 and "level" not in none_monitored["per_channel"]["NL"]


def test_clusters_are_runs_over_the_threshold_joined_across_short_gaps() -> None:
    x = np.array([0, 5, 6, 0, 0, 7, 0, 0, 0, 0, 0, 0, 9, 0], float)
    assert cluster_maxima(x, 1.0, gap=4).tolist() == [7.0, 9.0]  # 5, 6 and 7 are one excursion
    assert cluster_maxima(x, 1.0, gap=1).tolist() == [6.0, 7.0, 9.0]
    assert cluster_maxima(np.zeros(5), 1.0, gap=4).size == 0


def test_the_level_set_on_minutes_holds_the_target_rate_on_many_hours() -> None:
    # calibrated on 0.67 h, the channels' excursions over the level on 67 fresh hours come at about the
    # target's rate (an extrapolation: within a factor of 3)
    rng = np.random.default_rng(3)
    spread = np.full(9, 4.0)
    target = 9.0  # alarms an hour over nine channels: one a channel
    out = tail_scales(traces(rng, 20, 480, spread), hours=20 * 480 * 0.25 / 3600, false_alarms_per_hour=target)
    cfg = MonitorConfig()
    fresh = traces(rng, 2000, 480, spread)
    hours = 2000 * 480 * 0.25 / 3600
    crossings = np.zeros(9)
    for t in fresh:
        ratio = np.where(np.abs(t[:, 0]) >= cfg.thresholds.residual_sigmas, np.abs(t[:, 0]) / t[:, 1], 0.0)
        kept = np.lib.stride_tricks.sliding_window_view(ratio, cfg.confirm_slow, axis=0).min(axis=-1)
        for c in range(9):
            level = out["tail_scale"][c] * cfg.thresholds.residual_tail
            crossings[c] += len(cluster_maxima(kept[:, c], level, cfg.confirm_slow))
    rate = crossings.sum() / hours
    assert target / 3 <= rate <= target * 3, rate
