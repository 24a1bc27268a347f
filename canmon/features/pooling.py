"""Pooling of full-resolution maps (scales x samples) into the image's cells, and the resizes.

The block poolings, maxabs and mean, reduce cells of consecutive samples (or scales); bilinear
and nearest are image resizes by interpolation matrices. :func:`_pool_phase_major` is the fast path
of uniform cells: the map laid out phase-major, (k, ...), so that each reduction runs over
contiguous blocks.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["POOLINGS"]

POOLINGS: dict[str, str] = {
    "maxabs": "keep the largest-magnitude value of each cell (keeps sign, narrow spikes, 25-50 Hz)",
    "mean": "average of each cell",
    "bilinear": "bilinear resize (half-pixel centres, no anti-aliasing)",
    "nearest": "nearest-neighbour resize",
}
_BLOCK_POOLINGS = ("maxabs", "mean")


def _maxabs_select(mx: np.ndarray, mn: np.ndarray, out: np.ndarray) -> None:
    """out = mx where |mx| >= |mn| else mn (given mx >= mn), from the sign bit of mx + mn.

    Bit operations on integer views of the same width, several times faster than np.where. mn is used as
    scratch; all three are float32 (or all float64) arrays of one shape (out may be a strided view).
    """
    it = np.int32 if out.dtype == np.float32 else np.int64
    o = out.view(it)
    np.add(mx, mn, out=out)
    np.right_shift(o, 8 * out.itemsize - 1, out=o)  # -1 where mn wins (mx + mn < 0), else 0
    a, b = mx.view(it), mn.view(it)
    np.bitwise_xor(b, a, out=b)
    np.bitwise_and(b, o, out=b)
    np.bitwise_xor(b, a, out=o)


def _pool_phase_major(q: np.ndarray, how: str, out: np.ndarray, mx: np.ndarray, mn: np.ndarray) -> None:
    """Pool q (k, ...) over its first axis into out (...); mx, mn: float32 scratch like out."""
    k = q.shape[0]
    if how == "mean" or k == 1:
        np.copyto(out, q[0])
        for i in range(1, k):
            out += q[i]
        if k > 1:
            out *= np.float32(1.0 / k)
        return
    np.maximum.reduce(q, axis=0, out=mx)  # one call over the phases, faster than a loop of k - 1
    np.minimum.reduce(q, axis=0, out=mn)
    _maxabs_select(mx, mn, out)


def _pool_cells(a: np.ndarray, edges: np.ndarray, axis: int, how: str) -> np.ndarray:
    """Pool a along axis over cells starting at edges (any widths)."""
    if how == "mean":
        widths = np.diff(np.r_[edges, a.shape[axis]]).astype(np.float32)
        shape = [1] * a.ndim
        shape[axis] = widths.size
        return np.add.reduceat(a, edges, axis=axis) / widths.reshape(shape)
    mx = np.maximum.reduceat(a, edges, axis=axis)
    mn = np.minimum.reduceat(a, edges, axis=axis)
    out = np.empty_like(mx)
    _maxabs_select(mx, mn, out)
    return out


def _cell_means(q: np.ndarray) -> np.ndarray:
    """q (..., cells, k) -> (..., cells) means: one product with k weights of 1/k (exact for k a
    power of two), the values of ``np.add.reduceat`` over the cells / k to the last bits of float64
    (the sum's order is the product's), and faster than an in-order reduction over a cell-major copy
    or k strided adds. NaN and inf carry into their cells' means, as in a sum."""
    return q @ _mean_weights(q.shape[-1], q.dtype)


@lru_cache(maxsize=8)
def _mean_weights(k: int, dtype: np.dtype) -> np.ndarray:
    """k weights of 1/k, made once per (k, dtype) rather than on every call, and read-only (they are shared)."""
    w = np.full(k, 1.0 / k, dtype=dtype)
    w.flags.writeable = False
    return w


def _edges(n_in: int, n_out: int) -> np.ndarray:
    """Start of each of n_out near-equal cells over n_in."""
    return np.round(np.linspace(0, n_in, n_out + 1)[:-1]).astype(np.intp)


@lru_cache(maxsize=16)
def _resize_matrix(n_in: int, n_out: int, how: str) -> np.ndarray:
    """(n_out, n_in) float32 interpolation matrix with half-pixel centres."""
    src = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
    m = np.zeros((n_out, n_in))
    rows = np.arange(n_out)
    if how == "nearest":
        m[rows, np.clip(np.floor(src + 0.5), 0, n_in - 1).astype(int)] = 1.0
    else:
        src = np.clip(src, 0, n_in - 1)
        i0 = np.floor(src).astype(int)
        w1 = src - i0
        np.add.at(m, (rows, i0), 1.0 - w1)
        np.add.at(m, (rows, np.minimum(i0 + 1, n_in - 1)), w1)
    return m.astype(np.float32)


def _resize(c: np.ndarray, h: int, w: int, how: str) -> np.ndarray:
    """Resize (..., H0, W0) -> (..., h, w) float32."""
    return _resize_matrix(c.shape[-2], h, how) @ (c @ _resize_matrix(c.shape[-1], w, how).T)
