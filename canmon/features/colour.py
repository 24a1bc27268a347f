"""matplotlib's 'jet' colour map in numpy, and the symmetric scaling of a signed map into [0, 1]."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["jet"]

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
