"""Robust statistics every stage shares: the median, a channel's white-noise sigma, and how quiet
a channel is against the others."""

from __future__ import annotations

import numpy as np

__all__ = ["median", "noise_ratio", "noise_sigma"]


def noise_sigma(x: np.ndarray, axis: int = -1, *, finite: bool = False) -> np.ndarray:
    """Robust white-noise sigma from first differences (median absolute difference); steps barely move it.
    ``finite``: x is known to hold no NaN (the median's NaN check is skipped)."""
    a = np.asarray(x)
    lead = (slice(None),) * (axis % a.ndim)
    d = a[(*lead, slice(1, None))] - a[(*lead, slice(None, -1))]  # np.diff's values, without its wrapper
    np.abs(d, out=d)
    return median(d, axis, finite=finite, overwrite=True) / 0.6745 / np.sqrt(2.0)


def noise_ratio(sigma: np.ndarray) -> np.ndarray:
    """Noise sigmas (..., 9) in units of each range -> (..., 9): the median of the other channels'
    over each channel's own; NaN where a sigma is not known (or 0), which the medians skip. Above 1
    a channel is quieter than the channels that predict it, and its residual is larger in its own
    sigmas."""
    s = np.asarray(sigma, np.float64)
    s = np.where(np.isfinite(s) & (s > 0), s, np.nan)
    others = np.empty_like(s)
    for c in range(s.shape[-1]):
        rest = np.delete(s, c, axis=-1)
        known = np.isfinite(rest).any(axis=-1)
        others[..., c] = np.nan
        if known.any():
            others[..., c][known] = np.nanmedian(rest[known], axis=-1)
    return others / s


def median(d: np.ndarray, axis: int, *, finite: bool = False, overwrite: bool = False) -> np.ndarray:
    """np.median(d, axis), the same values, by a partition of the middle element(s) (np.median's
    own machinery costs several times as much on arrays as small as the classifier's differences).
    ``finite``: d is known to hold no NaN. ``overwrite``: d is the caller's scratch, partitioned in
    place (a copy fewer)."""
    n = d.shape[axis]
    if n == 0 or (not finite and np.isnan(d).any()):  # np.median's NaN and empty cases
        return np.median(d, axis=axis)
    h = n // 2
    kth = h if n % 2 else (h - 1, h)
    if overwrite:
        d.partition(kth, axis=axis)
        p = d
    else:
        p = np.partition(d, kth, axis=axis)
    if n % 2:
        return np.take(p, h, axis=axis)
    return (np.take(p, h - 1, axis=axis) + np.take(p, h, axis=axis)) / 2.0
