"""Scores of a classifier on labelled windows (numpy only): per-class accuracy, accuracy against
SNR, confusion matrix, precision / recall / F1."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from canmon.health import CLASS_NAMES

N = len(CLASS_NAMES)
SNR_BINS: tuple[tuple[float, float], ...] = ((0.0, 2.0), (2.0, 5.0), (5.0, 10.0), (10.0, np.inf))
SNR_LABELS = ("< 2", "2-5", "5-10", ">= 10")


@dataclass
class Scores:
    """Predictions of one model on one labelled set."""

    name: str
    y: np.ndarray  # (n,) true class
    pred: np.ndarray  # (n,) predicted class
    snr: np.ndarray  # (n,) fault SNR (0 for normal)

    @property
    def overall(self) -> float:
        return float((self.pred == self.y).mean())

    def per_class(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Recall of each class (NaN where the class has no window under the mask)."""
        m = np.ones(len(self.y), bool) if mask is None else mask
        out = np.full(N, np.nan)
        for c in range(N):
            sel = m & (self.y == c)
            if sel.any():
                out[c] = float((self.pred[sel] == c).mean())
        return out

    def counts(self, mask: np.ndarray | None = None) -> np.ndarray:
        m = np.ones(len(self.y), bool) if mask is None else mask
        return np.bincount(self.y[m], minlength=N)

    def high_snr_mask(self, threshold: float = 5.0) -> np.ndarray:
        """Windows with SNR >= threshold, and all normal windows (they have no fault to see)."""
        return (self.y == 0) | (self.snr >= threshold)

    def snr_table(self) -> np.ndarray:
        """(N, len(SNR_BINS)) accuracy per fault class and SNR bin; row 0 (normal) is NaN."""
        out = np.full((N, len(SNR_BINS)), np.nan)
        for j, (a, b) in enumerate(SNR_BINS):
            m = (self.snr >= a) & (self.snr < b) & (self.y != 0)
            out[:, j] = self.per_class(m)
        out[0] = np.nan
        return out

    def snr_counts(self) -> np.ndarray:
        out = np.zeros((N, len(SNR_BINS)), int)
        for j, (a, b) in enumerate(SNR_BINS):
            m = (self.snr >= a) & (self.snr < b) & (self.y != 0)
            out[:, j] = self.counts(m)
        return out

    def confusion(self) -> np.ndarray:
        cm = np.zeros((N, N), int)
        np.add.at(cm, (self.y.astype(int), self.pred.astype(int)), 1)
        return cm

    def prf(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Precision, recall, F1 per class."""
        cm = self.confusion().astype(float)
        tp = np.diag(cm)
        precision = np.divide(tp, cm.sum(0), out=np.zeros(N), where=cm.sum(0) > 0)
        recall = np.divide(tp, cm.sum(1), out=np.zeros(N), where=cm.sum(1) > 0)
        f1 = np.divide(
            2 * precision * recall, precision + recall, out=np.zeros(N), where=precision + recall > 0
        )
        return precision, recall, f1
