"""The normal class's decision threshold, chosen on a held-out calibration set.

The accuracy target counts every normal window but only the fault windows with SNR >= 5, while the
training set holds faults of every size: its faint ones (a drift that has barely moved, a lever
ramp the engine has not answered yet) read like normal windows and teach the net to call doubtful
normal windows faults. A constant added to the normal class's logit moves that threshold back.
It is chosen on its own simulator seed (``CALIB_SEED``), never on the test set: the offset that
gives the best worst class on the target's windows, then the fewest errors, then the smallest
offset. It goes into the network's last bias, so the exported model carries it.

It helps most where the net's normal errors are its least sure calls. ``tools/build/build_model.py``
records the offset chosen and every offset tried in the model card (``training.calibration``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from canmon.health import FaultClass

OFFSETS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)
MIN_SNR = 5.0  # the target's fault windows


def _predict(logits: np.ndarray, offset: float) -> np.ndarray:
    """Classes with ``offset`` added to the normal logit."""
    z = np.array(logits, dtype=np.float64, copy=True)
    z[:, int(FaultClass.normal)] += offset
    return z.argmax(axis=1)


def _target(label: np.ndarray, snr: np.ndarray) -> np.ndarray:
    """The target's windows: every normal one, the faults with SNR >= MIN_SNR."""
    return (label == FaultClass.normal) | (snr >= MIN_SNR)


def _per_class(pred: np.ndarray, label: np.ndarray, sel: np.ndarray) -> np.ndarray:
    acc = np.full(len(FaultClass), np.nan)
    for c in FaultClass:
        m = sel & (label == c)
        if m.any():
            acc[int(c)] = float((pred[m] == c).mean())
    return acc


def target_accuracies(logits: np.ndarray, label: np.ndarray, snr: np.ndarray, offset: float = 0.0) -> np.ndarray:
    """(7,) accuracy per class on the target's windows (normal: all; faults: SNR >= MIN_SNR), with
    ``offset`` added to the normal logit; NaN for a class without such windows."""
    return _per_class(_predict(logits, offset), label, _target(label, snr))


def choose_normal_offset(logits: np.ndarray, label: np.ndarray, snr: np.ndarray,
                         offsets: tuple[float, ...] = OFFSETS) -> tuple[float, list[dict[str, Any]]]:
    """-> (the chosen offset, one row per offset tried: offset, worst class accuracy, errors)."""
    sel = _target(label, snr)
    rows = []
    for o in offsets:
        pred = _predict(logits, o)
        acc = _per_class(pred, label, sel)
        rows.append({"offset": float(o), "worst": float(np.nanmin(acc)), "errors": int((pred[sel] != label[sel]).sum()),
                     "per_class": [round(float(a), 5) for a in acc]})
    best = max(rows, key=lambda r: (r["worst"], -r["errors"], -r["offset"]))
    return best["offset"], rows


def add_to_class_logit(net: nn.Module, cls: int, offset: float) -> None:
    """Add ``offset`` to class ``cls``'s logit: to the bias of the net's last linear layer."""
    last = [m for m in net.modules() if isinstance(m, nn.Linear)][-1]
    if last.bias is None:
        raise ValueError(f"{type(net).__name__}: its last linear layer has no bias to carry the offset")
    with torch.no_grad():
        last.bias[cls] += float(offset)
