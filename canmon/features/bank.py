"""The Morlet CWT filter bank: pywt's 'morl' wavelet as a precomputed rfft filter bank.

:class:`MorletBank` reproduces ``pywt.cwt(x, scales, 'morl', method='fft')`` with everything that
does not depend on ``x`` computed once (``tests/test_features.py`` checks it against pywt).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from canmon.errors import CanmonError, InputError

__all__ = ["MorletBank"]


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
    """The float32 bank for windows of n samples at these scales, one per (n, scales), shared by the specs."""
    return MorletBank(n, np.array(scales), np.float32)
