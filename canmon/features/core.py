"""Window -> image features: z-score, range normalisation, a Morlet CWT filter bank and feature specs.

numpy only. :class:`MorletBank` reproduces ``pywt.cwt(x, scales, 'morl', method='fft')`` with
everything that does not depend on ``x`` computed once (``tests/test_features.py`` checks it against
pywt). :class:`FeatureSpec` is the JSON-able recipe a model card carries, so that the monitor
rebuilds exactly the features the model was trained on; :func:`feature_spec` names the presets.
"""

from __future__ import annotations

import math
import threading
import warnings
from dataclasses import dataclass, fields, replace
from functools import cached_property, lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from canmon.errors import CanmonError, InputError
from canmon.redundancy.stats import noise_sigma

__all__ = [
    "COMPACT_SCALES",
    "ENGINE_CHANNELS",
    "FEATURES_VERSION",
    "PAPER_SCALES",
    "PLANES",
    "POOLINGS",
    "PRESETS",
    "FeatureSpec",
    "MorletBank",
    "engine_context",
    "feature_spec",
    "jet",
    "paper_image",
    "paper_images",
    "range_normalise",
    "zscore",
]

FEATURES_VERSION = 1
PAPER_SCALES: tuple[float, ...] = tuple(float(s) for s in range(1, 101))
COMPACT_SCALES: tuple[float, ...] = tuple(float(s) for s in np.geomspace(1.0, 100.0, 32))

PLANES: dict[str, str] = {
    "cwt_range": "signed CWT of the range-normalised window, times range_gain",
    "cwt_z": "signed CWT of the z-scored window",
    "cwt_range_pooled": "cwt_range from the pooled cwt_z: range_gain * (std / R * the pooled cwt_z + (mean - lo) / R "
    "* the pooled CWT of a window of ones), where cwt_range pools their sum (a third of its cost)",
    "abs_cwt_z": "|CWT| of the z-scored window",
    "jet_z": "signed CWT of the z-scored window, symmetric-normalised, jet colour map (3 planes)",
    "level": "range-normalised window, mean-pooled (or resized) to the time grid, repeated over scales",
    "cwt_ctx": "signed CWT of the engine context (the median z-scored window of the other engine channels)",
    "residual": "the window's residual (reading minus the prediction from the other eight channels), "
    "mean-pooled to the time grid, over the noise sigma (floored at residual_floor of the range), "
    "arcsinh(v / 2), repeated over scales; 0 where the residual is not known",
    "residual_known": "1 in the time cells where the window's residual is given, 0 where not, repeated over scales",
    "pulse": "the full-rate local deviation x[t] - (x[t-2] + x[t+2]) / 2 (a pulse of 1-3 samples keeps its height), "
    "max-abs pooled to the time grid, over the noise sigma as in 'residual', arcsinh(v / 2), repeated over scales: "
    "what a decimated window's planes average away, and the pulses before a tail spec's CWT (FeatureSpec.tail)",
    "pulse_before_tail": "the 'pulse' plane of the samples before a tail spec's CWT only, 0 in the tail's time cells "
    "(the CWT sees those pulses at full rate): half the cost at tail = window / 2",
}
_PULSE_PLANES = ("pulse", "pulse_before_tail")
_EXTRA_PLANES = ("cwt_ctx", "residual", "residual_known", *_PULSE_PLANES)  # planes not made by the window's fast path
POOLINGS: dict[str, str] = {
    "maxabs": "keep the largest-magnitude value of each cell (keeps sign, narrow spikes, 25-50 Hz)",
    "mean": "average of each cell",
    "bilinear": "bilinear resize (half-pixel centres, no anti-aliasing)",
    "nearest": "nearest-neighbour resize",
}
PRESETS: dict[str, str] = {
    "paper": "3x224x224: z-score, signed CWT at scales 1..100, symmetric jet colour map, bilinear resize",
    "compact": "3x32x64: signed CWT of range-normalised and z-scored window + level plane, maxabs pooled",
    "zabs": "1x32x64: |CWT| of the z-scored window (the paper-like ablation), max pooled",
    "context": "4x32x64: compact + the signed CWT of the engine context (cross-channel redundancy)",
    "residual": "5x32x64: compact + the residual plane and its known flag (analytical redundancy)",
}
_BLOCK_POOLINGS = ("maxabs", "mean")
_MAP_OF_PLANE = {"cwt_range": "range", "cwt_z": "z", "jet_z": "z", "abs_cwt_z": "abs"}
_CHUNK = 16  # rows per pass: bounds the working set and the per-thread buffers


# --------------------------------------------------------------------------------------------------
# Normalisation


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


# --------------------------------------------------------------------------------------------------
# Morlet CWT filter bank


def _next_fast_len(n: int) -> int:
    """Smallest 5-smooth integer >= n (a fast pocketfft size)."""
    m = max(int(n), 1)
    while True:
        r = m
        for p in (2, 3, 5):
            while r % p == 0:
                r //= p
        if r == 1:
            return m
        m += 1


@lru_cache(maxsize=4)
def _int_morlet(precision: int) -> tuple[np.ndarray, np.ndarray]:
    """pywt's integrated 'morl' wavelet: x on [-8, 8] with 2**precision points, cumsum(psi) * step."""
    x = np.linspace(-8.0, 8.0, 2**precision)
    psi = np.exp(-(x**2) / 2.0) * np.cos(5.0 * x)
    return np.cumsum(psi) * (x[1] - x[0]), x


def _taps(scale: np.float64, n: int, dtype: np.dtype, precision: int) -> np.ndarray:
    """The 2n-1 taps h[d], d = -(n-1)..n-1, such that pywt's coef[t] = sum_i x[i] h[t-i]."""
    int_psi, x = _int_morlet(precision)
    xd = x.astype(dtype)  # pywt casts x to the data dtype before taking the step
    step = xd[1] - xd[0]
    j = (np.arange(scale * (xd[-1] - xd[0]) + 1) / (scale * step)).astype(int)
    j = j[j < int_psi.size]
    k = int_psi[j][::-1]  # pywt's kernel; coef = -sqrt(s) * diff(full conv)[f : f + n]
    if k.size < 2:
        raise CanmonError(f"scale {float(scale)!r} is too small for the Morlet CWT: {k.size}-tap kernel")
    f = (k.size - 2) // 2
    kp = np.zeros(k.size + 2 * n + 2)
    kp[n + 1 : n + 1 + k.size] = k
    d = np.arange(-(n - 1), n) + n + 1 + f
    return -math.sqrt(scale) * (kp[d + 1] - kp[d])


class MorletBank:
    """Precomputed rfft filter bank of pywt's Morlet CWT ('morl') for windows of n samples.

    ``bank(x)`` equals ``pywt.cwt(x, scales, 'morl', method='fft')[0]`` moved to shape
    (..., n_scales, n): pywt's kernels, cut to the 2n-1 taps that reach the output, applied as a
    circular convolution of length ``nfft >= 2n - 1`` (one rfft, one multiply, one irfft).
    """

    def __init__(
        self, n: int, scales: ArrayLike | None = None, dtype: DTypeLike = np.float32, *, precision: int = 12
    ) -> None:
        if int(n) < 1:
            raise CanmonError(f"MorletBank window length n={n!r}: must be >= 1")
        self.n = int(n)
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise CanmonError(f"MorletBank dtype {self.dtype}: must be float32 or float64")
        s = np.atleast_1d(np.arange(1, 101) if scales is None else np.asarray(scales)).astype(np.float64)
        if s.ndim != 1 or s.size == 0 or not np.all(s > 0):
            raise CanmonError("MorletBank scales: must be a non-empty 1-D array of positive values")
        self.scales = s
        self.nfft = _next_fast_len(2 * self.n - 1)
        g = np.zeros((s.size, self.nfft))
        d = np.arange(-(self.n - 1), self.n) % self.nfft
        for i, sc in enumerate(s):
            g[i, d] = _taps(np.float64(sc), self.n, self.dtype, precision)
        f64 = np.fft.rfft(g, axis=-1)
        self.filters: np.ndarray = f64.astype(np.complex64 if self.dtype == np.float32 else np.complex128)
        """(n_scales, nfft // 2 + 1) rfft of the circular filters."""
        ones = np.fft.irfft(np.fft.rfft(np.ones(self.n), self.nfft) * f64, self.nfft)[:, : self.n]
        self.ones_response: np.ndarray = np.ascontiguousarray(ones, dtype=self.dtype)
        """(n_scales, n) CWT of a window of ones: the edge effect of a constant level."""

    @property
    def n_scales(self) -> int:
        return int(self.scales.size)

    def __repr__(self) -> str:
        return f"MorletBank(n={self.n}, n_scales={self.n_scales}, dtype={self.dtype.name}, nfft={self.nfft})"

    def __call__(self, x: ArrayLike) -> np.ndarray:
        """CWT of x (..., n) -> (..., n_scales, n) in the bank's dtype (a view of a wider array)."""
        a = np.asarray(x, dtype=self.dtype)
        if a.ndim == 0 or a.shape[-1] != self.n:
            raise InputError(f"CWT input has shape {a.shape}: the last axis must have n={self.n} samples")
        a2 = a.reshape(-1, self.n)
        rows, f = a2.shape[0], self.filters.shape[1]
        spec = np.empty((rows, f), dtype=self.filters.dtype)
        prod = np.empty((rows, self.n_scales, f), dtype=self.filters.dtype)
        y = np.empty((rows, self.n_scales, self.nfft), dtype=self.dtype)
        return self._apply(a2, spec, prod, y).reshape(*a.shape[:-1], self.n_scales, self.n)

    def _apply(self, a: np.ndarray, spec: np.ndarray, prod: np.ndarray, y: np.ndarray) -> np.ndarray:
        """a (rows, n) -> (rows, n_scales, n) view of y, using the caller's buffers."""
        np.fft.rfft(a, self.nfft, axis=-1, out=spec)
        np.multiply(spec[:, None, :], self.filters, out=prod)
        np.fft.irfft(prod, self.nfft, axis=-1, out=y)
        return y[..., : self.n]


@lru_cache(maxsize=16)
def _bank(n: int, scales: tuple[float, ...]) -> MorletBank:
    return MorletBank(n, np.array(scales), np.float32)


# --------------------------------------------------------------------------------------------------
# Colour map and resizing (numpy stand-ins for matplotlib's 'jet' and an image resize)

_JET = {
    "red": ((0.0, 0.0), (0.35, 0.0), (0.66, 1.0), (0.89, 1.0), (1.0, 0.5)),
    "green": ((0.0, 0.0), (0.125, 0.0), (0.375, 1.0), (0.64, 1.0), (0.91, 0.0), (1.0, 0.0)),
    "blue": ((0.0, 0.5), (0.11, 1.0), (0.34, 1.0), (0.65, 0.0), (1.0, 0.0)),
}


@lru_cache(maxsize=1)
def _jet_lut() -> np.ndarray:
    """matplotlib's 256-entry 'jet' table, (3, 256) float32."""
    t = np.linspace(0.0, 1.0, 256)
    rgb = [np.interp(t, [p for p, _ in _JET[c]], [v for _, v in _JET[c]]) for c in ("red", "green", "blue")]
    return np.stack(rgb).astype(np.float32)


def jet(v: ArrayLike) -> np.ndarray:
    """Colour-map values in [0, 1] with 'jet' as matplotlib does (256 levels): (...) -> (3, ...)."""
    a = np.asarray(v, dtype=np.float32)
    out = np.empty((3, *a.shape), dtype=np.float32)
    _jet_into(a, out)
    return out


def _jet_into(v: np.ndarray, out: np.ndarray) -> None:
    """Write jet(v) into out[0], out[1], out[2] (any strides)."""
    idx = (v * np.float32(256.0)).astype(np.intp)  # 1.0 -> 256, clipped to 255 by take
    lut = _jet_lut()
    for c in range(3):
        np.take(lut[c], idx, out=out[c], mode="clip")


def _symmetric_unit(c: np.ndarray) -> np.ndarray:
    """Signed map -> [0, 1] with 0 at 0.5, scaled per image (last two axes) by its max |value|."""
    m = np.abs(c).max(axis=(-2, -1), keepdims=True)
    half = np.divide(0.5, m, out=np.zeros_like(m), where=m > 0)
    return c * half + np.float32(0.5)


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


# --------------------------------------------------------------------------------------------------
# The paper's image


def paper_images(windows: ArrayLike) -> np.ndarray:
    """(n, W) windows -> (n, 3, 224, 224) float32 in [0, 1]: z-score, signed CWT 1..100, jet, resize."""
    a = np.asarray(windows, dtype=np.float64)
    if a.ndim != 2:
        raise InputError(f"windows have shape {a.shape}: expected (rows, samples)")
    return feature_spec("paper", a.shape[1]).transform(a, 0.0, 1.0)


def paper_image(window: ArrayLike) -> np.ndarray:
    """One window (W,) -> (3, 224, 224) float32 in [0, 1] (see :func:`paper_images`)."""
    a = np.asarray(window, dtype=np.float64)
    if a.ndim != 1:
        raise InputError(f"window has shape {a.shape}: expected (samples,)")
    return paper_images(a[None])[0]


# --------------------------------------------------------------------------------------------------
# Pooling


def _maxabs_select(mx: np.ndarray, mn: np.ndarray, out: np.ndarray) -> None:
    """out = mx where |mx| >= |mn| else mn (given mx >= mn), from the sign bit of mx + mn.

    Bit operations on integer views of the same width, ~4x faster than np.where. mn is used as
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
    np.maximum.reduce(q, axis=0, out=mx)  # one call over the phases (a loop of k - 1: up to 2.6x slower)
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
    (the sum's order is the product's). Measured on the classifier's (9, 64, 8): 17 -> 3.5 us
    against an in-order reduction over a cell-major copy, and 11 -> 3.4 us against k strided adds
    at k = 4. NaN and inf carry into their cells' means, as in a sum."""
    return q @ _mean_weights(q.shape[-1], q.dtype)


@lru_cache(maxsize=8)
def _mean_weights(k: int, dtype: np.dtype) -> np.ndarray:
    """k weights of 1/k, made once per (k, dtype) and read-only (np.full on every call: ~1.5 us each)."""
    w = np.full(k, 1.0 / k, dtype=dtype)
    w.flags.writeable = False
    return w


def _edges(n_in: int, n_out: int) -> np.ndarray:
    """Start of each of n_out near-equal cells over n_in."""
    return np.round(np.linspace(0, n_in, n_out + 1)[:-1]).astype(np.intp)


# --------------------------------------------------------------------------------------------------
# Feature specs


def _check_windows(windows: ArrayLike, window: int) -> np.ndarray:
    """-> (n, window) float64; InputError names the first bad row."""
    try:
        a = np.asarray(windows, dtype=np.float64)
    except (ValueError, TypeError):
        for i, row in enumerate(windows):  # type: ignore[arg-type]
            if np.shape(row) != (window,):
                raise InputError(f"window row {i} has shape {np.shape(row)}: expected ({window},)") from None
        raise InputError("windows: cannot be read as a float array") from None
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2:
        raise InputError(f"windows have shape {a.shape}: expected (rows, {window})")
    if a.shape[1] != window:
        raise InputError(f"window row 0 has {a.shape[1]} samples: expected {window}")
    if not np.isfinite(a).all():
        i = int(np.argmin(np.isfinite(a).all(axis=1)))
        raise InputError(f"window row {i} contains NaN or inf: every sample must be finite")
    return a


def _check_limits(lo: ArrayLike, hi: ArrayLike, n: int) -> tuple[np.ndarray, np.ndarray]:
    lo_, hi_ = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    try:
        if lo_.shape != (n,) or hi_.shape != (n,):
            lo_, hi_ = np.broadcast_to(lo_, (n,)), np.broadcast_to(hi_, (n,))
    except ValueError:
        raise InputError(f"lo/hi have shapes {np.shape(lo)}/{np.shape(hi)}: expected scalars or ({n},)") from None
    ok = hi_ - lo_ > 0  # False for NaN as well
    if not ok.all():
        i = int(np.argmin(ok))
        raise InputError(f"window row {i}: range lo={lo_[i]!r} hi={hi_[i]!r} must be finite with hi > lo")
    return lo_, hi_


@dataclass(frozen=True)
class FeatureSpec:
    """Recipe (window,) -> (P, H, W) float32 image; JSON-able via :meth:`to_dict` for the model card.

    scales: Morlet scales computed (pywt 'morl', in samples); planes: kinds from PLANES, in output
    order; out_scales x out_time: the image size (maxabs/mean pooling pools cells of consecutive
    scales when out_scales < len(scales)); pooling: one of POOLINGS; range_gain multiplies
    'cwt_range' (4: a mid-window step of 10 % of the range changes it by up to ~1, the edge response
    of a mid-range level is ~3.7, like the z plane's values); eps: a window whose std is <= eps
    z-scores to zeros. decimate: the window's own planes (CWT and level) are made from the means of
    runs of ``decimate`` samples (``cwt_window`` of them; scales are in those samples), while the
    residual planes keep every sample: a 512-sample window at decimate 2 costs about what 256
    samples do (docs/lever.md section 7). tail: the CWT planes are made from the window's last
    ``tail`` samples at full rate (``cwt_window`` = tail), while the level plane and the full-rate
    planes (pulse, residual) span the whole window: a long memory for the slow planes at the cost
    of a short CWT (docs/lever.md section 8). 0: the CWT reads the whole window.
    """

    name: str
    window: int = 256
    scales: tuple[float, ...] = COMPACT_SCALES
    planes: tuple[str, ...] = ("cwt_range", "cwt_z", "level")
    out_scales: int = 32
    out_time: int = 64
    pooling: str = "maxabs"
    range_gain: float = 4.0
    eps: float = 1e-8
    residual_floor: float = 0.003  # 'residual' plane: noise sigmas floored at this fraction of the range
    decimate: int = 1  # the CWT planes see the window's means over runs of this many samples
    tail: int = 0  # the CWT planes see only the window's last this many samples (0: all)

    def __post_init__(self) -> None:
        object.__setattr__(self, "scales", tuple(float(s) for s in self.scales))
        object.__setattr__(self, "planes", tuple(str(p) for p in self.planes))
        where = f"feature spec {self.name!r}"
        bad = [p for p in self.planes if p not in PLANES]
        if bad or not self.planes:
            raise CanmonError(f"{where}: planes {list(self.planes)}: each must be one of {list(PLANES)}")
        if self.pooling not in POOLINGS:
            raise CanmonError(f"{where}: pooling {self.pooling!r}: must be one of {list(POOLINGS)}")
        if not self.scales or not all(s > 0 and math.isfinite(s) for s in self.scales):
            raise CanmonError(f"{where}: scales must be a non-empty list of positive numbers")
        if min(self.window, self.out_scales, self.out_time, self.decimate) < 1:
            raise CanmonError(f"{where}: window, out_scales, out_time and decimate must be >= 1")
        if self.window % self.decimate:
            raise CanmonError(f"{where}: decimate {self.decimate} must divide the window ({self.window})")
        if not 0 <= self.tail <= self.window or (self.tail and self.decimate != 1):
            raise CanmonError(f"{where}: tail {self.tail} must be 0 or 1..window ({self.window}), without decimate")
        cell = self.window // self.out_time if self.window % self.out_time == 0 else 0
        if "pulse_before_tail" in self.planes and not (self.tail and cell and (self.window - self.tail) % cell == 0):
            raise CanmonError(f"{where}: pulse_before_tail needs a tail and whole time cells of window / out_time "
                              f"samples before it (window {self.window}, tail {self.tail}, out_time {self.out_time})")
        if self.pooling in _BLOCK_POOLINGS and (self.out_time > self.cwt_window or self.out_scales > len(self.scales)):
            raise CanmonError(
                f"{where}: {self.pooling} pooling needs out_time <= window / decimate or tail ({self.cwt_window}) "
                f"and out_scales <= len(scales) ({len(self.scales)})"
            )

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k in _FIELDS}  # buffers and cached values stay behind

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    @property
    def cwt_window(self) -> int:
        """Samples the CWT planes are made from: the window's last ``tail``, or its ``decimate``
        means (then the level plane's too)."""
        return self.tail or self.window // self.decimate

    @cached_property  # of the fields only (a frozen dataclass: they never change)
    def n_planes(self) -> int:
        return sum(3 if p == "jet_z" else 1 for p in self.planes)

    @cached_property  # of the fields only (a frozen dataclass: they never change)
    def shape(self) -> tuple[int, int, int]:
        """(P, H, W) of one transformed window."""
        return (self.n_planes, self.out_scales, self.out_time)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (with a version) that :meth:`from_dict` turns back into an equal spec."""
        return {
            "version": FEATURES_VERSION,
            "name": self.name,
            "window": self.window,
            "scales": list(self.scales),
            "planes": list(self.planes),
            "out_scales": self.out_scales,
            "out_time": self.out_time,
            "pooling": self.pooling,
            "range_gain": self.range_gain,
            "eps": self.eps,
            "residual_floor": self.residual_floor,
            **({"decimate": self.decimate} if self.decimate != 1 else {}),  # older cards: no key, 1
            **({"tail": self.tail} if self.tail else {}),  # older cards: no key, 0
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureSpec:
        """Inverse of :meth:`to_dict`; every key is required (but residual_floor, decimate and tail,
        newer than the cards of the first models) and no other is allowed."""
        keys = set(cls(name="_").to_dict()) | {"decimate", "tail"}
        d = {"residual_floor": cls.residual_floor, "decimate": cls.decimate, "tail": cls.tail, **d}
        missing, extra = sorted(keys - set(d)), sorted(set(d) - keys)
        if missing or extra:
            raise CanmonError(f"feature spec dict: missing keys {missing}, unknown keys {extra}")
        if d["version"] != FEATURES_VERSION:
            raise CanmonError(f"feature spec version {d['version']!r}: this canmon reads {FEATURES_VERSION}")
        return cls(
            name=str(d["name"]),
            window=int(d["window"]),
            scales=tuple(float(s) for s in d["scales"]),
            planes=tuple(str(p) for p in d["planes"]),
            out_scales=int(d["out_scales"]),
            out_time=int(d["out_time"]),
            pooling=str(d["pooling"]),
            range_gain=float(d["range_gain"]),
            eps=float(d["eps"]),
            residual_floor=float(d["residual_floor"]),
            decimate=int(d["decimate"]),
            tail=int(d["tail"]),
        )

    @cached_property  # of the fields only (a frozen dataclass: they never change)
    def needs_context(self) -> bool:
        """Whether :meth:`transform` needs the engine context (see :func:`engine_context`)."""
        return "cwt_ctx" in self.planes

    @cached_property  # of the fields only (a frozen dataclass: they never change)
    def needs_residual(self) -> bool:
        """Whether :meth:`transform` takes each window's residual (``ResidualModel.window_residuals``)."""
        return "residual" in self.planes or "residual_known" in self.planes

    @cached_property
    def _has_extras(self) -> bool:
        return any(p in _EXTRA_PLANES for p in self.planes)

    def transform(
        self, windows: ArrayLike, lo: ArrayLike, hi: ArrayLike, *, out: np.ndarray | None = None,
        context: ArrayLike | None = None, residual: ArrayLike | None = None, checked: bool = False,
    ) -> np.ndarray:
        """(n, window) windows in physical units, lo/hi per row (n,) or scalars -> float32 (n, P, H, W).

        lo/hi are checked (finite, hi > lo) even when no plane uses them. ``out``: an optional
        float32 (n, P, H, W) array to write into. ``context`` (n, window): each row's engine context,
        required by the ``cwt_ctx`` plane. ``residual`` (n, window): each row's residual in units of
        its range, for the ``residual`` planes; NaN where it is not known (the first seconds after
        a start or a gap; ``residual=None``: nowhere), which the ``residual_known`` plane tells the
        model. InputError names the first bad row. ``checked``: the caller has made sure of what
        these checks would (windows a finite float64 (n, window) array, lo/hi finite (n,) arrays with
        hi > lo), as ``Classifier.features`` does: they are skipped.
        """
        if self.needs_context and context is None:
            raise InputError(f"feature spec {self.name!r} has a 'cwt_ctx' plane: it needs the engine context")
        x: np.ndarray
        lo_: np.ndarray
        hi_: np.ndarray
        if checked:
            x, lo_, hi_ = np.asarray(windows), np.asarray(lo), np.asarray(hi)
        else:
            x = _check_windows(windows, self.window)
            lo_, hi_ = _check_limits(lo, hi, x.shape[0])
        shape = (x.shape[0], *self.shape)
        if out is None:
            out = np.empty(shape, dtype=np.float32)
        elif out.shape != shape or out.dtype != np.float32:
            raise InputError(f"out has shape {out.shape} and dtype {out.dtype}: expected {shape} float32")
        if self._has_extras:
            self._with_extras(x, lo_, hi_, out, context, residual)
        else:
            self._run(x, lo_, hi_, out)
        return out

    def _run(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, out: np.ndarray) -> None:
        """The window's own planes of checked inputs into out (n, P, H, W), which may be a view."""
        engine = self.__dict__.get("_engine")
        if engine is None:  # built on first use, kept on the instance (not a field: not compared)
            engine = self.__dict__["_engine"] = _Engine(self)
        for i in range(0, x.shape[0], _CHUNK):
            j = i + _CHUNK
            engine.run(x[i:j], lo[i:j], hi[i:j], out[i:j])

    def _with_extras(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, out: np.ndarray,
                     context: ArrayLike | None, residual: ArrayLike | None) -> None:
        """The window's own planes through the fast path (straight into out when they come first),
        then the planes that need more than it."""
        parts = self.__dict__.get("_parts")
        if parts is None:  # the plan, made once per spec (not a field: not compared)
            own = tuple(p for p in self.planes if p not in _EXTRA_PLANES)
            own_spec = replace(self, name=self.name + "-own", planes=own)
            pulses = [p for p in self.planes if p in _PULSE_PLANES]
            parts = self.__dict__["_parts"] = (
                own_spec,
                replace(self, name=self.name + "-ctx", planes=("cwt_z",)),
                self.planes[: len(own)] == own,  # the own planes come first: made straight into out
                # the pulse plane's extent: False none, None the whole window, n the first n samples
                (self.window - self.tail if pulses[0] == "pulse_before_tail" else None) if pulses else False,
                [(k, p) for k, p in enumerate(self.planes) if p in _EXTRA_PLANES],
                [k for k, p in enumerate(self.planes) if p not in _EXTRA_PLANES],
            )
        own_spec, ctx_spec, in_front, before, extras, own_at = parts
        n = x.shape[0]
        a = out[:, : own_spec.n_planes] if in_front else np.empty((n, *own_spec.shape), dtype=np.float32)
        own_spec._run(x, lo, hi, a)
        rows: dict[str, np.ndarray] = {}  # each extra plane's (n, out_time) row or (n, H, W) map
        span = hi - lo
        scale = self._noise_scale(x, span) if self.needs_residual or before is not False else None
        if before is not False:
            rows["pulse"] = rows["pulse_before_tail"] = self._pulse_plane(x, span, scale, before)  # type: ignore[arg-type]
        if self.needs_context:
            ctx = np.asarray(context, dtype=np.float64)
            if ctx.shape != (n, self.window):
                raise InputError(f"context has shape {ctx.shape}: expected ({n}, {self.window})")
            rows["cwt_ctx"] = ctx_spec.transform(ctx, 0.0, 1.0)[:, 0]
        if self.needs_residual:
            rows["residual"], rows["residual_known"] = self._residual_plane(x, span, residual, scale)  # type: ignore[arg-type]
        for k, p in extras:
            v = rows[p]
            out[:, k] = v if v.ndim == 3 else v[:, None, :]
        if not in_front:
            for i, k in enumerate(own_at):
                out[:, k] = a[:, i]

    @property
    def _full_rate_cell(self) -> int:
        """Samples in each time cell of the full-rate planes (pulse, residual): 0 where the cells
        are not all of one width (then pooled over ``_edges``)."""
        return self.window // self.out_time if self.window % self.out_time == 0 else 0

    def _noise_scale(self, x: np.ndarray, span: np.ndarray) -> np.ndarray:
        """(n,) each window's noise sigma in units of its range, floored at residual_floor."""
        sigma = noise_sigma(x, axis=1, finite=True) / span  # from first differences: steps and pulses barely
        return np.hypot(sigma, self.residual_floor)  # move it; x is checked finite

    def _pulse_plane(self, x: np.ndarray, span: np.ndarray, scale: np.ndarray, before: int | None = None) -> np.ndarray:
        """-> (n, out_time) pulse plane rows (see PLANES['pulse']); 0 at the two samples of each end.
        ``before``: of the first this many samples only, whole cells (each of them as in the whole
        window's plane), and 0 in the later cells (PLANES['pulse_before_tail'])."""
        n = x.shape[0]
        m = self.window if before is None else before  # the samples pooled
        width = m + 2 if m < self.window else self.window  # the deviations of the first m read 2 more
        # 2 (x[t] - (x[t-2] + x[t+2]) / 2) = g[t-2] - g[t] with g[t] = x[t+2] - x[t]: two passes, the
        # 1/2 folded into the scale; g from the float64 readings, then float32 (noise-sized values)
        g = np.empty((n, width - 2), np.float32)
        np.subtract(x[:, 2:width], x[:, : width - 2], out=g)
        dev = np.zeros((n, width), np.float32)
        np.subtract(g[:, :-2], g[:, 2:], out=dev[:, 2:-2])
        dev = dev[:, :m]
        k = self._full_rate_cell
        cells = self.out_time if before is None else m // k
        if k:  # phase-major, as the CWT maps are pooled (a reduction over a last axis of k: ~10x slower)
            pooled, mx, mn = (np.empty((n, cells), np.float32) for _ in range(3))
            _pool_phase_major(dev.reshape(n, cells, k).transpose(2, 0, 1).copy(), "maxabs", pooled, mx, mn)
        else:
            pooled = _pool_cells(dev, _edges(self.window, self.out_time), axis=1, how="maxabs")
        pooled *= (0.25 / (span * scale)).astype(np.float32)[:, None]
        np.arcsinh(pooled, out=pooled)  # on the contiguous cells either way: the same loop, the same bits
        if before is None:
            return pooled
        row = np.zeros((n, self.out_time), np.float32)
        row[:, :cells] = pooled
        return row

    def _residual_plane(self, x: np.ndarray, span: np.ndarray, residual: ArrayLike | None,
                        scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """-> (n, out_time) residual plane rows and (n, out_time) known rows (1.0 where every sample
        of the time cell has its residual)."""
        n = x.shape[0]
        if residual is None:
            return np.zeros((n, self.out_time), np.float32), np.zeros((n, self.out_time), np.float32)
        res = np.ascontiguousarray(residual, dtype=np.float64)  # one copy (column-major: two, 11.1 -> 10.2 us)
        if res.shape != (n, self.window):
            raise InputError(f"residual has shape {res.shape}: expected ({n}, {self.window})")
        k = self._full_rate_cell
        known: np.ndarray
        if k:  # uniform cells: a cell's mean is finite where all its samples are (NaN and inf carry)
            with np.errstate(invalid="ignore"):  # inf - inf in a cell
                pooled = _cell_means(res.reshape(n, self.out_time, k))
            known = np.isfinite(pooled)
        else:
            finite = np.isfinite(res)
            edges = _edges(self.window, self.out_time)
            known = _pool_cells(finite.astype(np.float64), edges, axis=1, how="mean") == 1.0
            pooled = _pool_cells(np.where(finite, res, 0.0), edges, axis=1, how="mean")
        v = np.multiply(pooled, (0.5 / scale)[:, None], out=np.empty(pooled.shape, np.float32))
        np.arcsinh(v, out=v)
        if not known.all():
            v[~known] = 0.0
        return v, known.astype(np.float32)


_FIELDS = frozenset(f.name for f in fields(FeatureSpec))  # what a pickled spec keeps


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


class _Engine:
    """What FeatureSpec.transform needs that does not depend on the windows, and per-thread buffers."""

    def __init__(self, spec: FeatureSpec) -> None:
        self.spec = spec
        w, ot = spec.cwt_window, spec.out_time
        need = {_MAP_OF_PLANE[p] for p in spec.planes if p in _MAP_OF_PLANE}
        if "cwt_range_pooled" in spec.planes:
            need.add("z")
        self.maps = [m for m in ("range", "z", "abs") if m in need]
        self.block = spec.pooling in _BLOCK_POOLINGS
        self.k = w // ot if self.block and w % ot == 0 else 0  # uniform time cells of k samples
        self.t_edges = _edges(w, ot)
        self.s_edges = _edges(len(spec.scales), spec.out_scales)
        self.mean_weights = _mean_weights(w, np.dtype(np.float64))
        if self.maps:
            self.bank = _bank(w, spec.scales)
            c1 = self.bank.ones_response
            # phase-major (1, k * S * ot), so that it lines up with a row of the pooling buffer
            self.c1 = c1.reshape(c1.shape[0], ot, self.k).transpose(2, 0, 1).reshape(1, -1).copy() if self.k else c1
        if "cwt_range_pooled" in spec.planes:  # the pooled CWT of a window of ones, (out_scales, out_time)
            ones = _bank(w, spec.scales).ones_response.astype(np.float32)
            self.ones_pooled = np.ascontiguousarray(self._pool_image(ones), dtype=np.float32)
        lw = spec.window if spec.tail else w  # the level plane spans the whole window, the CWT its tail
        self.k_level = lw // ot if self.block and lw % ot == 0 else 0
        if self.block:
            cells = np.r_[_edges(lw, ot), lw]
            self.level_matrix = np.zeros((lw, ot))
            for j in range(ot):
                self.level_matrix[cells[j] : cells[j + 1], j] = 1.0 / (cells[j + 1] - cells[j])
        else:
            self.level_matrix = _resize_matrix(lw, ot, spec.pooling).T.astype(np.float64)
        # pool straight into the output when the maps are consecutive planes in map order
        cwt = [i for i, p in enumerate(spec.planes) if p in _MAP_OF_PLANE]
        direct = (
            bool(cwt)
            and self.k > 0
            and "jet_z" not in spec.planes
            and spec.out_scales == len(spec.scales)
            and [_MAP_OF_PLANE[spec.planes[i]] for i in cwt] == self.maps
            and cwt == list(range(cwt[0], cwt[0] + len(cwt)))
        )
        self.direct_at: int | None = cwt[0] if direct else None
        self._local = threading.local()

    def _buffers(self) -> dict[str, np.ndarray]:
        ws: dict[str, np.ndarray] | None = getattr(self._local, "ws", None)
        if ws is None:
            b, spec = self.bank, self.spec
            c, s, f, nm, ot = _CHUNK, b.n_scales, b.filters.shape[1], len(self.maps), spec.out_time
            ws = {
                "v": np.empty((c, spec.cwt_window), np.float32),
                "spec": np.empty((c, f), np.complex64),
                "prod": np.empty((c, s, f), np.complex64),
                "y": np.empty((c, s, b.nfft), np.float32),
            }
            if self.k:  # flat: each chunk of m rows takes a contiguous (nm, m, k, s, ot) view (_pool_maps)
                ws["full"] = np.empty(nm * self.k * c * s * ot, np.float32)
                for name in ("res", "mx", "mn"):
                    ws[name] = np.empty(nm * c * s * ot, np.float32)
            self._local.ws = ws
        return ws

    def run(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, out: np.ndarray) -> None:
        """One chunk: x (m, window) float64 -> out (m, P, H, W)."""
        spec = self.spec
        pooled: dict[str, np.ndarray] = {}
        span = hi - lo
        if spec.decimate > 1:  # every plane of the window's own from the means of decimate samples
            x = _cell_means(x.reshape(x.shape[0], spec.cwt_window, spec.decimate))
        whole, x = x, x[:, -spec.cwt_window :]  # the CWT's samples: all, or the tail
        if self.maps:
            ws = self._buffers()
            m, n = x.shape
            mu = x @ self.mean_weights  # the rows' means (x.mean(axis=1) to the last bits; 3x faster)
            d = x - mu[:, None]
            sd = np.sqrt(np.vecdot(d, d) * (1.0 / n))
            ok = sd > spec.eps  # a window with sd <= eps z-scores to zeros (and its CWT is 0)
            every = ok.all()
            inv = 1.0 / sd if every else np.where(ok, 1.0 / np.where(ok, sd, 1.0), 0.0)
            v = ws["v"][:m]
            np.multiply(d, inv[:, None], out=v)
            c = self.bank._apply(v, ws["spec"][:m], ws["prod"][:m], ws["y"][:m])  # (m, S, window)
            # rn = (mu - lo) / R + (sd / R) * z, so CWT(rn) = ((mu - lo) / R) CWT(1) + (sd / R) CWT(z):
            # both signed planes come from one transform of the z-scored window.
            g = spec.range_gain / span
            a_rn = (sd * g if every else np.where(ok, sd, 0.0) * g).astype(np.float32)
            b_rn = ((mu - lo) * g).astype(np.float32)
            d0 = self.direct_at
            dest = None if d0 is None else out[:, d0 : d0 + len(self.maps)]
            pooled = self._pool_maps(c, a_rn, b_rn, ws, dest)
        i = 0
        for p in spec.planes:
            if p == "level":
                row = ((self._level(whole) - lo[:, None]) / span[:, None]).astype(np.float32)
                out[:, i] = row[:, None, :]  # cast, then broadcast over the scales (10.6 -> 9.5 us)
            elif p == "cwt_range_pooled":
                np.multiply(pooled["z"], a_rn[:, None, None], out=out[:, i])
                out[:, i] += b_rn[:, None, None] * self.ones_pooled
            elif p == "jet_z":
                _jet_into(_symmetric_unit(pooled["z"]), out[:, i : i + 3].swapaxes(0, 1))
                i += 2
            elif self.direct_at is None:
                out[:, i] = pooled[_MAP_OF_PLANE[p]]
            i += 1

    def _level(self, x: np.ndarray) -> np.ndarray:
        """x (m, window) -> (m, out_time) cell means (uniform cells: :func:`_cell_means`)."""
        k = self.k_level
        return _cell_means(x.reshape(x.shape[0], -1, k)) if k else x @ self.level_matrix

    def _pool_maps(
        self,
        c: np.ndarray,
        a_rn: np.ndarray,
        b_rn: np.ndarray,
        ws: dict[str, np.ndarray],
        dest: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """Full-resolution maps from c (m, S, window), each pooled to (m, out_scales, out_time).

        dest: (m, n_maps, out_scales, out_time) view of the output to write the pooled maps into, when the
        maps are consecutive output planes and no scale pooling follows.
        """
        spec, k = self.spec, self.k
        m, s, w = c.shape
        ot = spec.out_time
        nm = len(self.maps)
        if k:  # uniform cells: (map, m, k, S, ot), phase-major within each row, so that pooling runs on
            # contiguous blocks and each map is one block. With the maps interleaved, (k, m, map, S, ot),
            # each ufunc between two maps copied one of them first (numpy's overlap check sees their
            # bounds overlap): the range map's add took 19.5 us against 3.6 us, its product 18 against 4.
            src = c.reshape(m, s, ot, k).transpose(0, 3, 1, 2)
            full = ws["full"][: nm * m * k * s * ot].reshape(nm, m, k, s, ot)
            maps = list(full)
        else:
            src = c
            full = np.empty((m, nm, s, w), dtype=np.float32)
            maps = [full[:, j] for j in range(nm)]
        dst = dict(zip(self.maps, maps, strict=True))
        if "z" in dst:  # one strided read of the bank output; the other maps read the contiguous copy
            np.copyto(dst["z"], src)
            src = dst["z"]
        if "range" in dst:
            # a CWT(z) + b CWT(1) = a (CWT(z) + (b / a) CWT(1)), and every pooling commutes with a
            # factor a > 0: the map is made without a's full-size product, the pooled one takes it
            # (a = 0, a flat window: CWT(z) = 0, and the map is b CWT(1) itself)
            pos = a_rn > 0
            post = a_rn if pos.all() else np.where(pos, a_rn, np.float32(1.0))
            shift = b_rn / post
            if k:  # one outer product, (m, 1) x (1, k * S * ot)
                np.multiply(shift[:, None], self.c1, out=dst["range"].reshape(m, -1))
            else:
                np.multiply(self.c1, shift[:, None, None], out=dst["range"])
            dst["range"] += src
        if "abs" in dst:
            np.abs(src, out=dst["abs"])
        if k:  # into the contiguous buffer, then one copy into dest: the selection's bit operations on
            # dest's strided view took 1.5x as long (measured: 37 -> 25 us at (9, 2, 16, 64))
            res, mx, mn = (ws[name][: nm * m * s * ot].reshape(nm, m, s, ot) for name in ("res", "mx", "mn"))
            _pool_phase_major(full.transpose(2, 0, 1, 3, 4), spec.pooling, res, mx, mn)
            res = self._pool_scales(res.swapaxes(0, 1))  # (m, map, S, ot)
        else:
            res = self._pool_image(full)
        if "range" in dst:
            res[:, self.maps.index("range")] *= post[:, None, None]
        if dest is not None:
            np.copyto(dest, res)
            res = dest
        return {name: res[:, j] for j, name in enumerate(self.maps)}

    def _pool_image(self, a: np.ndarray) -> np.ndarray:
        """(..., n_scales, window) -> (..., out_scales, out_time) by the spec's pooling (or resize),
        without the phase-major buffers."""
        spec = self.spec
        if not self.block:
            return _resize(a, spec.out_scales, spec.out_time, spec.pooling)
        return self._pool_scales(_pool_cells(a, self.t_edges, axis=-1, how=spec.pooling))

    def _pool_scales(self, res: np.ndarray) -> np.ndarray:
        """Block pooling's cells of consecutive scales, where out_scales < n_scales."""
        if len(self.spec.scales) == self.spec.out_scales:
            return res
        return _pool_cells(res, self.s_edges, axis=-2, how=self.spec.pooling)


def feature_spec(name: str, window: int = 256) -> FeatureSpec:
    """A named preset (see PRESETS) for windows of ``window`` samples."""
    return _preset(str(name), int(window))


@lru_cache(maxsize=32)
def _preset(name: str, window: int) -> FeatureSpec:
    if name == "paper":
        return FeatureSpec(name, window, PAPER_SCALES, ("jet_z",), 224, 224, "bilinear")
    if name == "compact":
        return FeatureSpec(name, window, COMPACT_SCALES, ("cwt_range", "cwt_z", "level"), 32, 64, "maxabs")
    if name == "context":
        return FeatureSpec(name, window, COMPACT_SCALES, ("cwt_range", "cwt_z", "level", "cwt_ctx"), 32, 64, "maxabs")
    if name == "residual":
        return FeatureSpec(name, window, COMPACT_SCALES, ("cwt_range", "cwt_z", "level", "residual", "residual_known"),
                           32, 64, "maxabs")
    if name == "zabs":
        return FeatureSpec(name, window, COMPACT_SCALES, ("abs_cwt_z",), 32, 64, "maxabs")
    raise CanmonError(f"unknown feature preset {name!r}: expected one of {', '.join(PRESETS)}")
