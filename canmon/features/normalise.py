"""Normalisation of windows: the z-score and the range normalisation that the planes are defined on.

:meth:`~canmon.features.spec.FeatureSpec.transform` computes both inside its own fast path; these
are the same definitions as functions, for a window on its own.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from canmon.errors import InputError

__all__ = ["range_normalise", "zscore"]


def zscore(x: ArrayLike, axis: int = -1, eps: float = 1e-8) -> np.ndarray:
    """Per-window z-score (x - mean) / std (population std); a window with std <= eps gives zeros."""
    a = np.asarray(x)
    dt = a.dtype if a.dtype.kind == "f" else np.dtype(np.float64)
    mu = a.mean(axis=axis, keepdims=True, dtype=np.float64)
    sd = a.std(axis=axis, keepdims=True, dtype=np.float64)
    inv = np.divide(1.0, sd, out=np.zeros_like(sd), where=sd > eps)
    return ((a - mu) * inv).astype(dt, copy=False)


def _per_row(v: ArrayLike, x: np.ndarray) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    return a[..., None] if a.ndim and a.ndim == x.ndim - 1 else a


def range_normalise(x: ArrayLike, lo: ArrayLike, hi: ArrayLike) -> np.ndarray:
    """(x - lo) / (hi - lo). lo, hi: scalars, per-row arrays of shape x.shape[:-1], or broadcastable."""
    a = np.asarray(x)
    dt = a.dtype if a.dtype.kind == "f" else np.dtype(np.float64)
    lo_, hi_ = _per_row(lo, a), _per_row(hi, a)
    span = hi_ - lo_
    ok = np.broadcast_to(span > 0, np.broadcast_shapes(span.shape, a.shape))
    if not ok.all():
        row = int(np.argmin(ok.reshape(-1, ok.shape[-1]).all(axis=1))) if ok.ndim else 0
        raise InputError(f"range of row {row}: hi must be finite and > lo")
    return ((a - lo_) / span).astype(dt, copy=False)
