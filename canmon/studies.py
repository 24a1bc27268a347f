"""What the studies in ``tools/studies/`` share, kept here so that no script imports another.

``predict``: a model file's classes and probabilities over every window of a dataset
(``model_errors.py``, ``compare_models.py``). ``lever_moving`` and ``LAST``: when a window of the
lever's reading counts as moving, and the window's tail the lever residual is judged over
(``lever_study.py``, ``model_errors.py``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from canmon.channels import RANGE
from canmon.classifier import Classifier
from canmon.sim.dataset import Dataset

__all__ = ["LAST", "MOVING", "PLA_R", "lever_moving", "predict"]

PLA_R = float(RANGE[0])  # the lever's range, deg
LAST = 64  # samples: the window's last 0.64 s (the CNN's last 16 time cells), over which the lever residual is meant
MOVING = 0.02  # a lever "moving": its window's last and first 0.32 s means differ by 2 % of R


def lever_moving(pla: np.ndarray) -> np.ndarray:
    """pla (n, W) windows of the lever's reading -> (n,) whether the lever moves in each."""
    return np.abs(pla[:, -32:].mean(axis=1) - pla[:, :32].mean(axis=1)) / PLA_R >= MOVING


def predict(ds: Dataset, model: Path | None) -> tuple[np.ndarray, np.ndarray]:
    """Classes (n,) and probabilities (n, 7) of every window, in batches of 1,024 (``model``: a model
    file, None: the shipped one)."""
    pred, prob = [], []
    with Classifier.load(model) as clf:
        for a in range(0, len(ds), 1024):
            sl = slice(a, a + 1024)
            res = ds.residual[sl] if clf.needs_residual and ds.residual is not None else None
            c, p = clf.classify(ds.x[sl], ds.channel[sl], residual=res)
            pred.append(c)
            prob.append(p)
    return np.concatenate(pred), np.concatenate(prob)
