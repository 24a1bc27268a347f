"""The engine context: what the rest of the engine did in a window's seconds (the ``cwt_ctx`` plane's input)."""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import ArrayLike

from canmon.errors import InputError

__all__ = ["ENGINE_CHANNELS", "engine_context"]

# channels that follow the engine (all but the inlet temperature T1, which follows the flight)
ENGINE_CHANNELS: tuple[int, ...] = (0, 2, 3, 4, 5, 6, 7, 8)


def engine_context(windows9: ArrayLike, eps: float = 1e-8, channels: ArrayLike | None = None) -> np.ndarray:
    """(g, 9, W) windows of the nine channels -> (g, 9, W) engine context of each channel (with
    ``channels`` (g,) int: (g, W), of that one channel of each group, the same values).

    A channel's context is, per sample, the median over the OTHER engine channels of their z-scored
    windows: what the rest of the engine did in the same seconds. An engine transient moves all of
    them together (all rise with power); a sensor fault moves one channel and barely touches the
    median of the others. Missing channels may be NaN rows: the median skips them (zeros if none).
    """
    x = np.asarray(windows9, dtype=np.float64)
    if x.ndim != 3 or x.shape[1] != 9:
        raise InputError(f"engine context needs (groups, 9, window) windows, got shape {x.shape}")
    mu = x.mean(axis=2, keepdims=True)
    sd = x.std(axis=2, keepdims=True)
    z = np.where(sd > eps, (x - mu) / np.where(sd > eps, sd, 1.0), 0.0)
    if channels is not None:  # one channel of each group: its rows alone through the median
        ch = np.asarray(channels, np.intp)
        if ch.shape != (x.shape[0],):
            raise InputError(f"engine context: channels of shape {ch.shape} for {x.shape[0]} groups")
        one = np.zeros((x.shape[0], x.shape[2]), dtype=np.float32)
        for c in np.unique(ch).tolist():
            rows = np.flatnonzero(ch == c)
            one[rows] = _context_of(z[rows], c)
        return one
    out = np.zeros(x.shape, dtype=np.float32)
    for c in range(9):
        out[:, c] = _context_of(z, c)
    return out


def _context_of(z: np.ndarray, c: int) -> np.ndarray:
    """(g, 9, W) z-scored windows -> (g, W): channel c's context, the median of the other engine channels."""
    eng = np.array(ENGINE_CHANNELS)
    sub = z[:, eng[eng != c]]
    if not np.isnan(sub).any():
        return np.median(sub, axis=1).astype(np.float32)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nan_to_num(np.nanmedian(sub, axis=1), nan=0.0).astype(np.float32)
