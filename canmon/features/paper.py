"""The paper's image: a window as a jet-coloured 3x224x224 scalogram (the ``paper`` preset)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from canmon.errors import InputError
from canmon.features.spec import feature_spec

__all__ = ["paper_image", "paper_images"]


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
