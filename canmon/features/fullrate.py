"""The full-rate planes: made from every sample of the window, where the CWT planes may see its
decimated means or its tail only.

``pulse`` (and ``pulse_before_tail``) holds the largest local deviation of each time cell, and
``residual`` the cell means of the window's residual, both over the window's noise sigma;
``residual_known`` tells the model which cells have a residual. Each function returns the plane's
(n, out_time) rows; :class:`~canmon.features.spec.FeatureSpec` repeats them over the scales.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from canmon.errors import InputError
from canmon.features.pooling import _cell_means, _edges, _pool_cells, _pool_phase_major
from canmon.redundancy.stats import noise_sigma


def _full_rate_cell(window: int, out_time: int) -> int:
    """Samples in each time cell of the full-rate planes (pulse, residual): 0 where the cells
    are not all of one width (then pooled over ``_edges``)."""
    return window // out_time if window % out_time == 0 else 0


def _noise_scale(x: np.ndarray, span: np.ndarray, floor: float) -> np.ndarray:
    """(n,) each window's noise sigma in units of its range, floored at ``floor`` (the spec's residual_floor)."""
    sigma = noise_sigma(x, axis=1, finite=True) / span  # from first differences: steps and pulses barely
    return np.hypot(sigma, floor)  # move it; x is checked finite


def _pulse_plane(x: np.ndarray, span: np.ndarray, scale: np.ndarray, window: int, out_time: int,
                before: int | None = None) -> np.ndarray:
    """-> (n, out_time) pulse plane rows (see PLANES['pulse']); 0 at the two samples of each end.
    ``before``: of the first this many samples only, whole cells (each of them as in the whole
    window's plane), and 0 in the later cells (PLANES['pulse_before_tail'])."""
    n = x.shape[0]
    m = window if before is None else before  # the samples pooled
    width = m + 2 if m < window else window  # the deviations of the first m read 2 more
    # 2 (x[t] - (x[t-2] + x[t+2]) / 2) = g[t-2] - g[t] with g[t] = x[t+2] - x[t]: two passes, the
    # 1/2 folded into the scale; g from the float64 readings, then float32 (noise-sized values)
    g = np.empty((n, width - 2), np.float32)
    np.subtract(x[:, 2:width], x[:, : width - 2], out=g)
    dev = np.zeros((n, width), np.float32)
    np.subtract(g[:, :-2], g[:, 2:], out=dev[:, 2:-2])
    dev = dev[:, :m]
    k = _full_rate_cell(window, out_time)
    cells = out_time if before is None else m // k
    if k:  # phase-major, as the CWT maps are pooled (a reduction over a last axis of k is far slower)
        pooled, mx, mn = (np.empty((n, cells), np.float32) for _ in range(3))
        _pool_phase_major(dev.reshape(n, cells, k).transpose(2, 0, 1).copy(), "maxabs", pooled, mx, mn)
    else:
        pooled = _pool_cells(dev, _edges(window, out_time), axis=1, how="maxabs")
    pooled *= (0.25 / (span * scale)).astype(np.float32)[:, None]
    np.arcsinh(pooled, out=pooled)  # on the contiguous cells either way: the same loop, the same bits
    if before is None:
        return pooled
    row = np.zeros((n, out_time), np.float32)
    row[:, :cells] = pooled
    return row


def _residual_plane(residual: ArrayLike | None, scale: np.ndarray, n: int, window: int,
                   out_time: int) -> tuple[np.ndarray, np.ndarray]:
    """-> (n, out_time) residual plane rows and (n, out_time) known rows (1.0 where every sample
    of the time cell has its residual)."""
    if residual is None:
        return np.zeros((n, out_time), np.float32), np.zeros((n, out_time), np.float32)
    res = np.ascontiguousarray(residual, dtype=np.float64)  # cast and laid out by rows in one copy
    if res.shape != (n, window):
        raise InputError(f"residual has shape {res.shape}: expected ({n}, {window})")
    k = _full_rate_cell(window, out_time)
    known: np.ndarray
    if k:  # uniform cells: a cell's mean is finite where all its samples are (NaN and inf carry)
        with np.errstate(invalid="ignore"):  # inf - inf in a cell
            pooled = _cell_means(res.reshape(n, out_time, k))
        known = np.isfinite(pooled)
    else:
        finite = np.isfinite(res)
        edges = _edges(window, out_time)
        known = _pool_cells(finite.astype(np.float64), edges, axis=1, how="mean") == 1.0
        pooled = _pool_cells(np.where(finite, res, 0.0), edges, axis=1, how="mean")
    v = np.multiply(pooled, (0.5 / scale)[:, None], out=np.empty(pooled.shape, np.float32))
    np.arcsinh(v, out=v)
    if not known.all():
        v[~known] = 0.0
    return v, known.astype(np.float32)
